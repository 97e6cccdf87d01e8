"""``morphogear calibrate --json``: one JSON document on stdout, the progress on stderr."""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys

import pytest

from foundation import protocol as P
from foundation.params import default_params_dir
from tests import REPO

pytestmark = pytest.mark.timeout(240)


def test_calibrate_sim_json_is_the_result_and_nothing_else(tmp_path):
    pytest.importorskip("mujoco")
    d = tmp_path / "params"
    d.mkdir()
    for f in default_params_dir().iterdir():
        if f.suffix in (".toml", ".parm") and not f.name.startswith("calibration_sim"):
            (d / f.name).write_text(f.read_text())
    r = subprocess.run([sys.executable, "-m", "morphogear.cli", "calibrate", "--sim", "--seed", "0", "--dir", str(d),
                        "--dry-run", "--json"], capture_output=True, text=True, timeout=200, cwd=REPO)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)                      # the whole of stdout is one document
    assert data["mode"] == "sim" and data["ok"] and data["dry_run"] and data["saved"] is None
    assert set(data["legs"]) == {"right_front", "right_hind", "left_hind", "left_front"}
    leg = data["legs"]["right_front"]
    assert leg["sigma_deg"] > 0 and leg["new_deg"] != leg["current_deg"]         # a correction was fitted
    assert data["hip_yaw_error_rms_deg"]["after"] < data["hip_yaw_error_rms_deg"]["before"]
    assert "hip yaw, deg" in r.stderr and not (d / "calibration_sim_seed0.toml").exists()


class _Fake:
    def __init__(self, outcomes):
        self.outcomes, self.status, self.calls = list(outcomes), None, []

    async def calibrate(self, **kw):
        self.calls.append(kw)
        out = self.outcomes.pop(0)
        if isinstance(out, Exception):
            raise out
        return out


def test_calibrate_robot_progress_goes_to_stderr_under_json(capsys):
    from morphogear.client import CompanionCommandError
    from morphogear.commands.calibrate_cmd import calibrate_attempts

    mg = _Fake([CompanionCommandError(P.CMD_CALIBRATE, P.MavResult.FAILED, "noisy " + P.CALIBRATION_RETRYABLE),
                ["dry run: ..."]])
    args = argparse.Namespace(retries=1, dry_run=True, hold_s=0.8, move_s=1.2, max_sigma_deg=0.5, json=True)
    assert asyncio.run(calibrate_attempts(mg, args, 0.0)) == ["dry run: ..."]
    out = capsys.readouterr()
    assert out.out == "" and "calibration FAILED: noisy" in out.err and "attempt 2 of 2" in out.err
    assert args.attempts == 2 and args.refusal.startswith("FAILED")
