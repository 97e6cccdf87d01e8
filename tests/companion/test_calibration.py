"""Calibration: the file (validated loader, servo-map folding, atomic write with a backup), the
hip-yaw fit on exact geometry, and ``morphogear calibrate --sim`` on the MuJoCo robot."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from companion.calibration import (
    ROUTINE_POSES,
    CalibrationError,
    Hold,
    combine,
    identify_hip_yaw,
    routine_feet,
    write_calibration,
)
from foundation import protocol as P
from foundation.params import (
    ParamsError,
    apply_calibration,
    default_params_dir,
    load_calibration,
    load_gait,
    load_robot,
)
from modes.walk.engine import GaitEngine
from modes.walk.kinematics import LegKinematics
from tests import REPO

ROBOT = load_robot()
NAMES = ROBOT.leg_names
KIN = LegKinematics.from_params(ROBOT)


def test_default_file_is_all_zero_and_loads():
    cal = load_calibration()
    assert cal.source == "none" and np.all(cal.offsets_rad == 0.0)
    assert cal.hip_yaw_sigma_rad == pytest.approx(math.radians(1.0))


@pytest.mark.parametrize("old,new,match", [
    ("right_front = [0.0000, 0.0000, 0.0000]", "right_front = [9.0, 0.0, 0.0]", r"right_front\[0\].*outside"),
    ("right_front = [0.0000, 0.0000, 0.0000]\n", "", r"right_front.*missing key"),
    ("right_front = [0.0000, 0.0000, 0.0000]", "right_front = [0.0, 0.0]", "list of 3"),
    ('source = "none"', "source = 3", "expected a string"),
    ('source = "none"', 'source = "none"\nowner = "x"', "calibration.owner.*unknown key"),
    ("hip_yaw_sigma_deg = 1.0000", "hip_yaw_sigma_deg = 0", "outside"),
    ("[joint_zero_offset_deg]", "[joint_zero_offset]", "unknown section"),
    ("version = 1", "version = 1\n[[[", "not valid TOML"),
])
def test_bad_files_name_the_key(tmp_path, old, new, match):
    text = (default_params_dir() / "calibration.toml").read_text()
    assert old in text
    p = tmp_path / "calibration.toml"
    p.write_text(text.replace(old, new, 1))
    with pytest.raises(ParamsError, match=match):
        load_calibration(p, NAMES)


def test_calibration_folds_into_the_servo_zeros_with_the_direction():
    import dataclasses

    base = load_calibration()
    off = np.zeros((4, 3))
    off[1, 0], off[2, 2] = math.radians(0.5), math.radians(-0.3)
    cal = dataclasses.replace(base, offsets_rad=off)
    robot = apply_calibration(ROBOT, cal)
    for s0, s1 in zip(ROBOT.servos, robot.servos, strict=True):
        want = 0.0
        if (s0.leg, s0.joint) == (NAMES[1], "hip_yaw"):
            want = off[1, 0]
        if (s0.leg, s0.joint) == (NAMES[2], "knee"):
            want = off[2, 2]
        # the joint the servo map reports at a servo angle moves by +c: zero' = zero - dir * c
        servo_rad = 0.3
        j0 = (servo_rad - s0.zero_offset_rad) / s0.direction
        j1 = (servo_rad - s1.zero_offset_rad) / s1.direction
        assert j1 - j0 == pytest.approx(want)


def _holds(offset_yaw_rad, rng, noise_m=0.0003, poses=ROUTINE_POSES):
    eng = GaitEngine(ROBOT, load_gait())
    stand = eng.standing_feet()
    out = []
    for x, y, psi in poses:
        q_true = KIN.ik(routine_feet(stand, (x, y, psi)))
        q_meas = q_true.copy()
        q_meas[:, 0] -= offset_yaw_rad
        out.append(Hold(q_meas, x + rng.normal(0, noise_m), y + rng.normal(0, noise_m), psi, 0.0, 0.0))
    return out


def test_fit_recovers_hip_yaw_zeros_from_exact_geometry():
    rng = np.random.default_rng(1)
    truth = np.radians([0.8, -0.5, 0.3, -1.2])
    fit = identify_hip_yaw(KIN, _holds(truth, rng, noise_m=0.0001))
    err = fit.correction_rad - truth
    assert np.all(np.abs(err) < 3 * fit.sigma_rad)
    assert np.all(fit.sigma_rad < math.radians(0.1))
    assert fit.spread_after_m < 0.3 * fit.spread_before_m
    new, sigma = combine(np.zeros(4), math.radians(1.0), fit)      # a first calibration takes ~all
    assert np.allclose(new, fit.correction_rad, atol=math.radians(0.01)) and sigma < fit.sigma_rad.max()


def test_fit_refuses_what_it_cannot_see():
    rng = np.random.default_rng(2)
    with pytest.raises(CalibrationError, match="at least 6"):
        identify_hip_yaw(KIN, _holds(np.zeros(4), rng)[:5])
    still = [(0.0, 0.0, 0.0)] * 8                 # the body never moves: no information
    with pytest.raises(CalibrationError, match="not (determined|observable)"):
        identify_hip_yaw(KIN, _holds(np.zeros(4), rng, poses=still))
    noisy = _holds(np.zeros(4), rng, noise_m=0.02)            # 2 cm pose noise: too vague
    with pytest.raises(CalibrationError, match="standard error"):
        identify_hip_yaw(KIN, noisy)
    bad = _holds(np.zeros(4), rng)
    bad[3] = Hold(bad[3].joints_rad, math.nan, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(CalibrationError, match="non-finite"):
        identify_hip_yaw(KIN, bad)


def test_a_foot_that_slips_is_refused_as_noisy_data_naming_the_foot_and_the_hold():
    rng = np.random.default_rng(3)
    stand = GaitEngine(ROBOT, load_gait()).standing_feet()
    holds = []
    for k, (x, y, psi) in enumerate(ROUTINE_POSES):
        feet = routine_feet(stand, (x, y, psi))
        if k >= 12:                     # left_front slid 15 mm forward in the world, and stayed there
            feet[3] += np.array([math.cos(psi), -math.sin(psi), 0.0]) * 0.015
        holds.append(Hold(KIN.ik(feet), x + rng.normal(0, 3e-4), y + rng.normal(0, 3e-4), psi, 0.0, 0.0))
    with pytest.raises(CalibrationError, match=r"standard error .* most left_front .* hold (1[2-9]|20)") as exc:
        identify_hip_yaw(KIN, holds)
    assert exc.value.retryable
    with pytest.raises(CalibrationError) as exc:           # a fault in the file is not the data's
        write_calibration("/nonexistent-dir/calibration.toml", np.zeros((4, 3)), NAMES, source="robot",
                          method="test", hip_yaw_sigma_rad=0.01)
    assert not exc.value.retryable


def test_write_keeps_a_backup_and_never_writes_half_way(tmp_path):
    p = tmp_path / "calibration.toml"
    p.write_text((default_params_dir() / "calibration.toml").read_text())
    before = p.read_text()
    off = np.zeros((4, 3))
    off[:, 0] = np.radians([0.1, -0.2, 0.3, -0.4])
    backup = write_calibration(p, off, NAMES, source="sim seed 0", method="test",
                               hip_yaw_sigma_rad=math.radians(0.2), now=0.0)
    assert backup is not None and backup.read_text() == before
    assert backup.name == "calibration.toml.bak-19700101-000000"
    cal = load_calibration(p, NAMES)
    assert np.allclose(cal.offsets_rad, off) and cal.source == "sim seed 0"
    written = p.read_text()
    off[2, 0] = math.radians(9.0)                             # beyond +-7.2 deg
    with pytest.raises(CalibrationError, match="does not validate"):
        write_calibration(p, off, NAMES, source="sim seed 0", method="test", hip_yaw_sigma_rad=0.01, now=1.0)
    assert p.read_text() == written
    assert sorted(f.name for f in tmp_path.iterdir()) == ["calibration.toml", backup.name]


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "morphogear.cli", "calibrate", *args], capture_output=True,
                          text=True, timeout=120, cwd=REPO)


def test_calibrate_sim_twice_improves_then_converges(tmp_path):
    pytest.importorskip("mujoco")
    d = tmp_path / "params"
    d.mkdir()
    for f in default_params_dir().iterdir():
        if f.suffix in (".toml", ".parm") and not f.name.startswith("calibration_sim"):
            (d / f.name).write_text(f.read_text())
    # the hand-set simulated robot, where the gate below was measured (a robot with 1.1 deg of
    # hip-yaw play has seed 0's second pass refused as noisy: 0.64 deg > 0.5 deg)
    (d / "sim_robot.toml").write_text((REPO / "morphogear/examples/sim_robots/hand_set.toml").read_text())
    first = _cli("--sim", "--seed", "0", "--dir", str(d))
    assert first.returncode == 0, first.stdout + first.stderr
    path = d / "calibration_sim_seed0.toml"
    cal1 = load_calibration(path, NAMES)
    assert cal1.source == "sim seed 0" and np.any(cal1.offsets_rad[:, 0] != 0.0)
    line = next(x for x in first.stdout.splitlines() if x.startswith("hip-yaw zero error"))
    before, after = (float(v) for v in line.split(":")[1].replace("deg before,", "").replace("deg after", "").split())
    assert after < 0.5 * before                                     # the sim knows the truth
    assert (d / "calibration.toml").read_text() == (default_params_dir() / "calibration.toml").read_text()
    # again, as --json: the whole of stdout is one document, the progress goes to stderr
    second = _cli("--sim", "--seed", "0", "--dir", str(d), "--json")
    assert second.returncode == 0, second.stdout + second.stderr
    data = json.loads(second.stdout)
    assert data["mode"] == "sim" and data["ok"] and not data["dry_run"] and data["saved"] == str(path)
    assert data["significant"] == [] and "converged" in second.stderr       # nothing left above 3 sigma
    assert set(data["legs"]) == set(NAMES) and all(leg["sigma_deg"] > 0 for leg in data["legs"].values())
    assert data["hip_yaw_error_rms_deg"]["after"] < 0.5 * before and "hip yaw, deg" in second.stderr
    assert list(d.glob("calibration_sim_seed0.toml.bak-*"))          # the first run's file kept
    # another robot's file is not silently built upon; a corrupt one stops before anything runs
    other = _cli("--sim", "--seed", "1", "--dir", str(d), "--file", str(path), "--dry-run")
    assert other.returncode == 2 and "--from-zero" in other.stderr
    path.write_text(path.read_text().replace("right_front = [", "right_front = [[", 1))
    broken = path.read_text()
    bad = _cli("--sim", "--dir", str(d))
    assert bad.returncode == 2 and "calibration_sim_seed0.toml" in bad.stderr
    assert path.read_text() == broken


def test_params_show_includes_the_calibration_and_the_estimator():
    import json

    out = subprocess.run([sys.executable, "-m", "morphogear.cli", "params", "show", "--json"], capture_output=True,
                         text=True, timeout=60, cwd=REPO)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["calibration"]["joint_zero_offset_deg"][NAMES[0]] == [0.0, 0.0, 0.0]
    assert data["estimator"]["forward"]["rate_hz"] == 10.0


class _FakeCalibrator:
    """A MorphoGearClient's calibrate/status, answering from a script of outcomes."""

    def __init__(self, outcomes):
        self.outcomes = list(outcomes)
        self.status = None
        self.calls = []

    async def calibrate(self, **kw):
        self.calls.append(kw)
        out = self.outcomes.pop(0)
        if isinstance(out, Exception):
            raise out
        return out


@pytest.mark.parametrize("reason, retries, want_calls, want_ok", [
    ("leg left_hind hip yaw not determined ... (nothing written) " + P.CALIBRATION_RETRYABLE, 1, 2, True),
    ("leg left_hind hip yaw not determined ... (nothing written) " + P.CALIBRATION_RETRYABLE, 0, 1, False),
    ("aborted, nothing written: external pose 1.4 s old", 3, 1, False),      # an abort is never retried
])
def test_calibrate_robot_retries_only_a_fit_refused_as_noisy(reason, retries, want_calls, want_ok, capsys):
    import argparse
    import asyncio

    from foundation.protocol import MavResult
    from morphogear.client import CompanionCommandError
    from morphogear.commands.calibrate_cmd import calibrate_attempts

    mg = _FakeCalibrator([CompanionCommandError(P.CMD_CALIBRATE, MavResult.FAILED, reason), ["dry run"]])
    args = argparse.Namespace(retries=retries, dry_run=True, hold_s=0.8, move_s=1.2, max_sigma_deg=0.5)
    lines = asyncio.run(calibrate_attempts(mg, args, 0.0))
    assert len(mg.calls) == want_calls and all(c["save"] is False for c in mg.calls)
    assert (lines == ["dry run"]) is want_ok and (lines is None) is (not want_ok)
    out = capsys.readouterr().out
    assert "calibration FAILED: " + reason in out
    assert ("attempt 2 of" in out) is (want_calls == 2)


def test_an_installed_packages_bundled_params_are_not_written(tmp_path, monkeypatch):
    """In site-packages the bundled params are replaced by the next upgrade: a calibration
    written there would vanish, so it is refused with the way to a folder of the robot's own."""
    import foundation.params as fp

    site = tmp_path / "site-packages" / "foundation" / "params_data"
    site.mkdir(parents=True)
    monkeypatch.setattr(fp, "bundled_params_dir", lambda: site)
    assert fp.is_installed_bundle(site) and not fp.is_installed_bundle(tmp_path)
    off = np.zeros((4, 3))
    with pytest.raises(CalibrationError, match="params init"):
        write_calibration(site / "calibration.toml", off, NAMES, source="robot", method="test",
                          hip_yaw_sigma_rad=0.01)
    assert list(site.iterdir()) == []
    (tmp_path / "site-packages" / "pyproject.toml").write_text("")    # a checkout: the project's own files
    assert not fp.is_installed_bundle(site)
    write_calibration(site / "calibration.toml", off, NAMES, source="robot", method="test", hip_yaw_sigma_rad=0.01)
    assert (site / "calibration.toml").exists()
