"""``morphogear calibrate --json`` on the robot: the progress goes to stderr (the sim's --json
document is checked by tests/companion/test_calibration.py, in the sim run it already makes)."""

from __future__ import annotations

import argparse
import asyncio

from foundation import protocol as P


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
