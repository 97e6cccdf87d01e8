"""End to end, real processes, real time: the FC uses the companion's ground-pose estimate as
its position (ArduPilot's ExternalNav: ``VISO_TYPE 1``, ``EK3_SRC1_POSXY 6``).

``morphogear sim`` (GPS noise off, so GPS_RAW_INT is the truth to compare against) and
``morphogear companion`` run as processes; a pymavlink script on the scripts port commands a
0.5 m trot. The companion's estimator runs on the servos' encoder angles (leg odometry) and the
FC's ATTITUDE only -- no mocap -- and forwards VISION_POSITION_ESTIMATE to the FC at 10 Hz.

Tolerance: the FC's LOCAL_POSITION_NED must move by the truth's displacement within 20 % of
the distance walked (10 cm at 0.5 m). Why 20 %: leg odometry cannot see a foot that slips,
and the MuJoCo feet slip by about 10 % of the distance in a trot (the lockstep estimator test
measures it), plus a few centimetres of body sway at the moment of sampling; GPS on this FC
would be exact (noise off), so anything beyond that would mean the FC is not taking the
companion's estimate. A second check pins that down: the FC's position equals the companion's
published estimate (mg_pos_n/e) within 2 cm (10 Hz forwarding at 9 cm/s), and it is not the
GPS when the two disagree.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil

from foundation import protocol as P
from morphogear.commands.demo_cmd import free_port, stop_all
from tests.e2e.vehicle_priority import start_vehicle

pytestmark = pytest.mark.timeout(240)

EARTH_R_M = 6378137.0


class Script:
    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                               source_component=190)
        self.latest: dict = {}
        self.named: dict = {}
        self.acks: list = []

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            t = m.get_type()
            src = (m.get_srcSystem(), m.get_srcComponent())
            if src == (1, 1):
                self.latest[t] = m
            if t == "NAMED_VALUE_FLOAT" and src == (1, 191):
                self.named[m.name] = m.value
            if t == "COMMAND_ACK" and src == (1, 191):
                self.acks.append(m)

    def wait(self, cond, timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump(0.1)
            if cond():
                return
        raise AssertionError(f"timed out waiting for {what}")

    def positions(self, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean FC local (x, y), GPS (lat, lon in deg) and companion estimate over ``seconds``."""
        loc, gps, est = [], [], []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump(0.1)
            lp, g = self.latest.get("LOCAL_POSITION_NED"), self.latest.get("GPS_RAW_INT")
            loc.append((lp.x, lp.y))
            gps.append((g.lat * 1e-7, g.lon * 1e-7))
            est.append((self.named["mg_pos_n"], self.named["mg_pos_e"]))
        return np.mean(loc, axis=0), np.mean(gps, axis=0), np.mean(est, axis=0)


def _gps_ne(a, b):
    """(north, east) m from GPS point a to b (flat earth: fine over metres)."""
    return np.array([math.radians(b[0] - a[0]) * EARTH_R_M,
                     math.radians(b[1] - a[1]) * EARTH_R_M * math.cos(math.radians(a[0]))])


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    out = tmp_path_factory.mktemp("extnav_walk")
    port = free_port(socket.SOCK_DGRAM)
    procs = []
    try:
        procs, _ = start_vehicle(out, free_port(), port,
                                 sim_args=("--param", "VISO_TYPE=1", "--param", "EK3_SRC1_POSXY=6",
                                           "--param", "SIM_POS_NOISE=0"))
        s = Script(port)
        s.wait(lambda: "LOCAL_POSITION_NED" in s.latest and "GPS_RAW_INT" in s.latest
               and "mg_pos_n" in s.named, 30.0, "FC position and the companion's estimate")
        before = s.positions(1.5)
        sent = time.monotonic()
        cmd = s.conn.mav.command_long_encode(1, 191, P.CMD_WALK, 0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
        while not s.acks and time.monotonic() - sent < 3.0:     # resend until acknowledged
            s.conn.mav.send(cmd)
            s.pump(0.5)
        s.wait(lambda: any(a.command == P.CMD_WALK and a.result != 5 for a in s.acks), 60.0, "the walk's final ack")
        final = [a for a in s.acks if a.command == P.CMD_WALK and a.result != 5][-1]
        s.pump(1.0)
        after = s.positions(1.5)
        return before, after, final, out
    finally:
        stop_all(procs)


def test_walk_completed(walk):
    _, _, final, out = walk
    assert final.result == 0, f"WALK ended with {final.result} (logs in {out})"


def test_fc_position_moved_by_the_walked_distance(walk):
    (loc0, gps0, _), (loc1, gps1, _), _, _ = walk
    truth = _gps_ne(gps0, gps1)
    fc = loc1 - loc0
    walked = float(np.linalg.norm(truth))
    assert walked > 0.35, truth                     # the robot did walk (GPS = truth here)
    err = float(np.linalg.norm(fc - truth))
    print(f"walked {walked:.3f} m (truth {truth.round(3)}), FC local moved {fc.round(3)}, "
          f"error {err * 100:.1f} cm")
    assert err < 0.2 * walked


def test_fc_position_is_the_companions_estimate(walk):
    (_, _, _), (loc1, _, est1), _, _ = walk
    assert np.linalg.norm(loc1 - est1) < 0.02
