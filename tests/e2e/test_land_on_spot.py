"""End to end, real processes, real time: fly 5 m and land on a marked spot, measured in the
sim's truth (issue 18, "flying and landing where asked").

``morphogear sim`` (its ``--mocap`` sends the MuJoCo body's truth pose, 0.3 mm noise, to this
test as ATT_POS_MOCAP), ``morphogear companion``, and a MAVSDK mission through the companion's
scripts endpoint (:func:`morphogear.mission.run_mission`, as ``morphogear mission`` runs it):
take off to 3 m, fly 5 m north, land. The marked spot is 5 m north of where the body stood
before takeoff, in the truth frame (the FC flies by its own, noisy, estimate).

Asserted from the truth track, not from any process's verdict:

* the miss: the body's final horizontal position is within 0.3 m of the spot;
* no swing back: the body never went more than 0.1 m further north than where it landed (a
  LAND that holds where it began flies past the spot and back);
* the fly step ended arrived and slowed: at its end the body was within 0.3 m of the spot.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from morphogear.commands.demo_cmd import free_port, stop_all
from morphogear.mission import Step, run_mission
from tests.e2e.vehicle_priority import start_vehicle

pytestmark = pytest.mark.timeout(300)

FLY_NORTH_M = 5.0
ALTITUDE_M = 3.0
MISS_LIMIT_M = 0.3
SWING_BACK_LIMIT_M = 0.1


class TruthTrack:
    """ATT_POS_MOCAP from the sim on a UDP port: (monotonic time, north, east, down) of the body."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        self.samples: list[tuple[float, float, float, float]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.conn.recv_match(type="ATT_POS_MOCAP", blocking=True, timeout=0.1)
            except OSError:
                return
            if m is not None:
                with self._lock:
                    self.samples.append((time.monotonic(), m.x, m.y, m.z))

    def array(self) -> np.ndarray:
        with self._lock:
            return np.array(self.samples)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


def _step_end(stamped: list[tuple[float, str]], step: Step) -> float:
    """Monotonic time the mission runner reported ``step`` over (its "ok in" line)."""
    begun = next(i for i, (_, text) in enumerate(stamped) if text.endswith(f"{step.describe()} ..."))
    return next(t for t, text in stamped[begun:] if "ok in" in text or "FAILED" in text)


def _wait_settled(truth: TruthTrack, still_m: float = 0.002, still_s: float = 1.0, timeout_s: float = 20.0) -> None:
    """After the land step (it ends when the FC disarms), the landing gear still levels the body
    and stands it: wait until the body's height has held within ``still_m`` for ``still_s``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        time.sleep(0.2)
        track = truth.array()
        recent = track[track[:, 0] >= track[-1, 0] - still_s] if len(track) else track
        if len(track) and track[-1, 0] - track[0, 0] > still_s and np.ptp(recent[:, 3]) < still_m:
            return


def test_fly_5_m_and_land_on_the_marked_spot(tmp_path, record_property):
    mocap_port = free_port(socket.SOCK_DGRAM)
    truth = TruthTrack(mocap_port)
    procs = []
    stamped: list[tuple[float, str]] = []
    fly = Step("fly", {"north_m": FLY_NORTH_M, "east_m": 0.0})
    steps = [Step("wait_healthy", {"timeout_s": 60.0}), Step("arm"), Step("takeoff", {"altitude_m": ALTITUDE_M}),
             fly, Step("land")]
    try:
        procs, connection = start_vehicle(tmp_path, free_port(), free_port(socket.SOCK_DGRAM),
                                          sim_args=("--mocap", f"udpout:127.0.0.1:{mocap_port}"))
        deadline = time.monotonic() + 30.0
        while not len(truth.array()) and time.monotonic() < deadline:
            time.sleep(0.1)
        start = truth.array()
        assert len(start), "no truth pose (ATT_POS_MOCAP) from the sim"
        home, ground_down = start[-1, 1:3].copy(), start[-1, 3]
        report = asyncio.run(asyncio.wait_for(run_mission(
            steps, connection, discover_timeout_s=60.0,
            log=lambda *a, **k: stamped.append((time.monotonic(), " ".join(map(str, a))))), 240.0))
        _wait_settled(truth)
    finally:
        stop_all(procs)
        truth.close()
    print("\n".join(text for _, text in stamped))
    assert report.ok, [(r.step.kind, r.error) for r in report.results if not r.ok]
    assert report.final_armed is False

    track = truth.array()
    spot = home + np.array([FLY_NORTH_M, 0.0])
    final = track[-1, 1:3]
    miss = float(np.hypot(*(final - spot)))
    swing_back = float(track[:, 1].max() - final[0])
    fly_end = track[track[:, 0] <= _step_end(stamped, fly)][-1, 1:3]
    fly_off = float(np.hypot(*(fly_end - spot)))
    for name, value in (("miss_m", miss), ("swing_back_m", swing_back), ("fly_end_off_spot_m", fly_off),
                        ("landed_north_m", final[0] - home[0]), ("landed_east_m", final[1] - home[1])):
        print(f"land on spot: {name} = {value:.3f}")
        record_property(name, round(float(value), 4))
    assert abs(track[-1, 3] - ground_down) < 0.05, "not back on the ground at the end"
    assert miss < MISS_LIMIT_M, f"landed {miss:.2f} m from the spot ({final - home} m from home)"
    assert swing_back < SWING_BACK_LIMIT_M, f"went {swing_back:.2f} m past where it landed and came back"
    assert fly_off < MISS_LIMIT_M, f"the fly step ended {fly_off:.2f} m from its target"
