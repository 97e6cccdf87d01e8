"""MAVProxy (the real ground station, run as a subprocess) connects and shows modes and arming."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mavproxy_exe import MAVPROXY, needs_mavproxy

pytestmark = [pytest.mark.timeout(90), needs_mavproxy]


def _mavproxy() -> list[str]:
    return [sys.executable, MAVPROXY]


def test_mavproxy_shows_mode_names_and_armed(stub, client, tmp_path):
    proc = subprocess.Popen(_mavproxy() + [f"--master=tcp:127.0.0.1:{stub.port}", "--daemon", "--nowait",
                                            "--source-system=254", "--state-basedir", str(tmp_path)],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        # wait until MAVProxy has seen the vehicle: the stub has a second TCP link
        deadline = time.monotonic() + 30.0
        while len(stub.server.links) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(stub.server.links) >= 2, "MAVProxy did not connect"
        time.sleep(2.0)
        ack = client.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        ack = client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        end = stub.fc.time_s + 2.5       # two heartbeats of the vehicle's time
        while stub.fc.time_s < end and time.monotonic() < deadline + 30.0:
            time.sleep(0.1)
    finally:
        proc.terminate()
        try:
            out = proc.communicate(timeout=15)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()[0]
    assert "Detected vehicle 1:1" in out, out
    assert "STABILIZE>" in out or "Mode STABILIZE" in out, out      # mode name before
    assert "GUIDED>" in out or "Mode GUIDED" in out, out            # and after the change
    lines = out.splitlines()
    assert "ARMED" in lines, out                                      # MAVProxy's arming notice
    assert "AP: Arming motors" in out, out                            # our STATUSTEXT, as AP shows them
