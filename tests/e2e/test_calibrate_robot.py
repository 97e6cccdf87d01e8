"""End to end, real processes, real time: ``morphogear calibrate --robot`` against a running
companion whose (simulated) robot has hip-yaw zero errors.

``morphogear sim --hip-yaw-zero-deg`` gives the MuJoCo robot's hip yaws known zero errors
(physical = commanded + error) and ``--mocap`` sends its truth pose (0.3 mm noise) as
ATT_POS_MOCAP at 50 Hz to the companion's ground-station endpoint (``--gcs udpin:...``), as a
mocap bridge would; ``morphogear companion`` runs on the sim's pty and TCP FC link with a copy of
the params (calibration.toml all zero, "none"). The CLI sends CALIBRATE, the companion plays the
routine (default timing, 41 s), fits and writes calibration.toml with a backup.

Tolerance 0.3 deg per leg: the lockstep path (``calibrate --sim``) and the real-time one
recover the hip yaws to about a tenth of a degree (``morphogear results --only calibration``
prints the lockstep figures); 0.3 deg leaves margin for a loaded machine, and is well under the
0.5-0.9 deg injected, so a fit that did nothing, or got a sign wrong, fails. Then the companion
is restarted (it applies the new file at start-up) and a shorter dry run (0.4 s holds, 0.6 s
moves: 21 s) must find what is left inside 3 of its standard errors (or 0.15 deg).

Each run may retry once when the companion refuses the fit as noisy data (the CLI's
``--retries``); a run refused twice fails. Noisy holds had a cause: the leg loop's process
imported the calibration's optimiser when the first routine arrived, which on a busy computer
held its interpreter for over a second (the 200 Hz loop and its heartbeat reader stalled;
``tests/companion/leg_loop/test_leg_loop.py`` now checks that no message imports anything).
"""

from __future__ import annotations

import math
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from foundation.params import load_calibration, load_robot
from morphogear.commands.demo_cmd import free_port, stop_all, wait_line
from tests import REPO
from tests.e2e.vehicle_priority import vehicle_args

pytestmark = pytest.mark.timeout(240)

INJECTED_DEG = (0.8, -0.6, 0.5, -0.9)       # right_front, right_hind, left_hind, left_front
TOLERANCE_DEG = 0.3
LINE = re.compile(r"(\w+) hip yaw ([+-]\d+\.\d+) \+- (\d+\.\d+) deg")


def _companion(out: Path, params: Path, fc_port: int, servos: str, scripts_port: int, gcs_port: int, tag: str):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    log = out / f"companion-{tag}.log"
    proc = subprocess.Popen([sys.executable, "-m", "morphogear.cli", "companion", "--fc", f"tcp:127.0.0.1:{fc_port}",
                             "--servos", servos, "--scripts", f"udpout:127.0.0.1:{scripts_port}",
                             "--gcs", f"udpin:127.0.0.1:{gcs_port}", "--params", str(params), "--log-dir", "none"],
                            stdout=log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=REPO)
    wait_line(proc, log, r"companion 1/191 up", 60.0)
    return proc


def _calibrate(scripts_port: int, *extra: str) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "morphogear.cli", "calibrate", "--robot", "--connect",
                          f"udpin://127.0.0.1:{scripts_port}", *extra], capture_output=True, text=True,
                         timeout=150, cwd=REPO, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    return res, time.monotonic() - t0


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    out = tmp_path_factory.mktemp("calibrate_robot")
    params = out / "params"
    shutil.copytree(REPO / "foundation" / "params_data", params)
    shutil.copy(REPO / "foundation" / "params_data" / "calibration.toml", params / "calibration.toml")   # the all-zero one
    fc_port, scripts_port, gcs_port = free_port(), free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sim_log = out / "sim.log"
    procs = []
    try:
        sim = subprocess.Popen([sys.executable, "-m", "morphogear.cli", "sim", "--master", f"tcp:127.0.0.1:{fc_port}",
                                *vehicle_args(),
                                "--hip-yaw-zero-deg", ",".join(str(v) for v in INJECTED_DEG),
                                "--mocap", f"udpout:127.0.0.1:{gcs_port}", "--mocap-hz", "50"],
                               stdout=sim_log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=REPO)
        procs.append(sim)
        servos = wait_line(sim, sim_log, r"servo bus: (\S+)", 60.0).group(1)
        comp = _companion(out, params, fc_port, servos, scripts_port, gcs_port, "1")
        procs.append(comp)
        # the default sigma gate (0.5 deg: a looser gate lets a noisy fit write a zero of the
        # wrong sign, which the gate is there to stop), and one retry if the fit is refused so
        before_first = (params / "calibration.toml").read_text()
        first, first_s = _calibrate(scripts_port, "--retries", "1")
        comp.terminate()
        comp.wait(10)
        procs.remove(comp)
        after_first = (params / "calibration.toml").read_text()
        comp = _companion(out, params, fc_port, servos, scripts_port, gcs_port, "2")
        procs.append(comp)
        second, second_s = _calibrate(scripts_port, "--dry-run", "--hold-s", "0.4", "--move-s", "0.6",
                                      "--retries", "1")
        return {"out": out, "params": params, "first": first, "first_s": first_s, "before_first": before_first,
                "after_first": after_first,
                "second": second, "second_s": second_s}
    finally:
        stop_all(procs)


def _logs(out: Path) -> str:
    """The tails of the sim's and the companions' logs, for a failure's message (CI keeps no files)."""
    parts = []
    for log in sorted(out.glob("*.log")):
        lines = log.read_text(errors="replace").splitlines()
        parts.append(f"--- {log.name} (last 25 of {len(lines)} lines)\n" + "\n".join(lines[-25:]))
    return "\n".join(parts)


def test_first_run_writes_the_injected_errors(calibrated):
    res, out = calibrated["first"], calibrated["out"]
    print(res.stdout[-1500:])
    assert res.returncode == 0, f"{res.stdout[-2000:]}\n{res.stderr[-2000:]}\n{_logs(out)}"
    params = calibrated["params"]
    robot = load_robot(params / "robot.toml")
    cal = load_calibration(params / "calibration.toml", robot.leg_names)
    assert cal.source == "robot"
    got = [math.degrees(v) for v in cal.offsets_rad[:, 0]]
    print(f"calibration {calibrated['first_s']:.1f} s: written {[round(g, 3) for g in got]} deg, "
          f"injected {INJECTED_DEG}")
    for name, g, want in zip(robot.leg_names, got, INJECTED_DEG, strict=True):
        assert abs(g - want) < TOLERANCE_DEG, f"{name}: {g:+.3f} deg written, {want:+.3f} injected\n{_logs(out)}"
    backups = list(params.glob("calibration.toml.bak-*"))
    assert len(backups) == 1 and "source = \"none\"" in backups[0].read_text()
    assert "applies at the next companion start" in res.stdout


def test_second_run_after_restart_finds_what_is_left_in_the_noise(calibrated):
    res, out = calibrated["second"], calibrated["out"]
    print(res.stdout[-1500:])
    assert res.returncode == 0, f"{res.stdout[-2000:]}\n{res.stderr[-2000:]}\n{_logs(out)}"
    legs = LINE.findall(res.stdout)
    assert len(legs) == 4, res.stdout
    for name, corr, sigma in legs:
        c, s = float(corr), float(sigma)
        assert abs(c) < max(3.0 * s, 0.15), f"{name}: {c:+.3f} +- {s:.3f} deg left after the calibration"
    assert "dry run, nothing written" in res.stdout
    # the dry run wrote nothing
    assert (calibrated["params"] / "calibration.toml").read_text() == calibrated["after_first"]
    print(f"second run (dry, 0.4 s holds) {calibrated['second_s']:.1f} s")
