"""End to end, real processes: ``morphogear mission run --json`` against ``morphogear sim`` and
``morphogear companion``. Stdout is one JSON document (MAVSDK's and the runner's progress go to
stderr); a step the companion refuses is reported failed with the companion's reason, the steps
after it not run, and the exit code is 1."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import pytest

from morphogear.commands.demo_cmd import free_port, stop_all
from tests.e2e.vehicle_priority import start_vehicle

pytestmark = pytest.mark.timeout(240)

MISSION = """\
version = 1
name = "json report"

[[step]]
kind = "wait_healthy"
timeout_s = 60

[[step]]
kind = "sleep"
seconds = 0.5

[[step]]
kind = "limb"          # 0.9 m out: past the leg's reach (femur + tibia 0.43 m), so refused
leg = 1
x_m = 0.9
y_m = 0.0
z_m = 0.3

[[step]]
kind = "sleep"
seconds = 0.5
"""


def test_mission_run_json_reports_each_step(tmp_path):
    mission = tmp_path / "mission.toml"
    mission.write_text(MISSION)
    procs = []
    try:
        procs, connection = start_vehicle(tmp_path, free_port(), free_port(socket.SOCK_DGRAM))
        run = subprocess.run([sys.executable, "-m", "morphogear.cli", "mission", "run", "--json", str(mission),
                              "--connection", connection], capture_output=True, text=True, timeout=180)
    finally:
        stop_all(procs)
    assert run.returncode == 1, run.stdout[-2000:] + run.stderr[-3000:]
    report = json.loads(run.stdout)                 # the whole of stdout is one document
    assert report["file"] == str(mission) and report["ok"] is False
    steps = report["steps"]
    assert [s["kind"] for s in steps] == ["wait_healthy", "sleep", "limb", "sleep"]
    assert [s["result"] for s in steps] == ["ok", "ok", "failed", "not run"]
    assert steps[2]["args"] == {"leg": 1, "x_m": 0.9, "y_m": 0.0, "z_m": 0.3}
    assert "LIMB_MOVE" in steps[2]["error"] and "beyond the stretched leg" in steps[2]["error"]   # the companion's reason
    assert steps[3]["error"] is None and steps[3]["seconds"] is None
    assert steps[1]["seconds"] >= 0.5
    final = report["final_ned_m"]
    assert set(final) == {"north_m", "east_m", "down_m"} and report["final_armed"] is False
    assert "[ 1/4] wait_healthy" in run.stderr and "FAILED" in run.stderr    # progress went to stderr
