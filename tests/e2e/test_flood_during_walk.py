"""A flood during a walk, end to end (issue 17): ``morphogear sim`` and ``morphogear companion``
as processes, the companion's ground-station endpoint sending to a port a flooder process binds
(it learns the companion's address from the companion's own heartbeat there, as a misbehaving
ground station would be addressed), the script on the scripts endpoint.

While the robot trots 1 m, the ground-station peer sends 2,000 malformed datagrams (bad CRC,
truncated, unknown ids, oversized lengths, random bytes), then valid broadcasts at 5,000
frames/s for the rest of the walk. The walk must complete where it was asked to go (the sim's
truth), the script's commands must still be answered during the flood, the companion must have
dropped and counted what it refused (its router report names the reasons), and it must keep
running. The loop's timing under a flood is the bench's (``bench/flood.py``), not asserted.
"""

from __future__ import annotations

import re
import socket
import time

import pytest

from foundation import protocol as P
from foundation.protocol import MavResult
from mav_sim_stub.disturbances import Flood, malformed_burst, valid_flood
from morphogear.commands.demo_cmd import free_port
from tests.e2e.vehicle_harness import Vehicle, report

pytestmark = pytest.mark.timeout(240)

REQUEST_MESSAGE = 512            # MAV_CMD_REQUEST_MESSAGE
AUTOPILOT_VERSION = 148


def _router_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("router: ")]


def test_a_walk_completes_through_a_flood_at_the_ground_station_port(tmp_path):
    gcs = free_port(socket.SOCK_DGRAM)
    bad = Flood(gcs, malformed_burst(2000), 2000.0, 1.0)
    with Vehicle(tmp_path, truth=True, companion_args=("--gcs", f"udpout:127.0.0.1:{gcs}",
                                                       "--loop-report-s", "1")) as v:
        bad.start()
        sent_bad = bad.join(20.0)[0]
        good = Flood(gcs, valid_flood(), 5000.0, 12.0)
        try:
            t_walk = v.link.walk(1.0)
            v.link.wait_state(P.SupervisorState.WALKING, t_walk, 20.0)
            good.start()
            # the script is still answered while the flood runs: REQUEST_MESSAGE to the companion
            time.sleep(1.0)
            answered = []
            for _ in range(3):
                t = v.link.command(REQUEST_MESSAGE, AUTOPILOT_VERSION)
                answered.append(v.link.wait_ack(REQUEST_MESSAGE, t, 2.0, comp=191)[0] - t)
                time.sleep(0.5)
            t_end, result = v.link.wait_ack(P.CMD_WALK, t_walk, 90.0)
            sent_good, flood_s, _ = good.join(30.0)
        finally:
            good.stop()
        assert result == MavResult.ACCEPTED, v.link.companion_texts(t_walk)
        walked = v.truth.moved_m(t_walk, t_end + 0.5)
        assert 0.9 < walked < 1.1, walked
        assert v.companion.poll() is None
        time.sleep(1.5)                                  # one more router report after the flood
        lines = _router_lines(v.companion_log())
        assert lines, v.companion_log()[-2000:]
        last = lines[-1]
        gcs_part = next(p for p in last[len("router: "):].split("; ") if p.startswith("gcs "))
        rx = int(re.search(r"rx (\d+)", gcs_part).group(1))
        dropped = dict((k, int(n)) for k, n in re.findall(r"(\w+) (\d+)", gcs_part.split("dropped", 1)[1])) \
            if "dropped" in gcs_part else {}
        # every malformed kind is refused and counted by its reason
        for reason in ("bad_crc", "truncated", "unknown_id"):
            assert dropped.get(reason, 0) > 0, (reason, gcs_part)
        # the valid flood was read at most at the endpoint's rate; the rest the kernel dropped, counted
        assert rx < sent_good, (rx, sent_good)
        assert dropped.get("rx_overflow", 0) > 0 or "rate pauses" in gcs_part, gcs_part
        report("flood during a walk", malformed=sent_bad, valid=sent_good, flood_s=f"{flood_s:.1f}",
               walked=f"{walked:.3f} m", ack_s=" ".join(f"{a:.3f}" for a in answered), gcs=gcs_part)
