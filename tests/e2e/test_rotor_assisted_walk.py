"""End to end, real processes, real time: ``morphogear sim`` + ``morphogear companion`` and a
pymavlink client on UDP. ROTOR_ASSIST 0.4 then WALK canter 0.42 m: the companion switches the
FC stub to GUIDED_NOGPS, arms it and spins the rotors up before the gait, the walk completes,
and the FC is disarmed after it. What is asserted is what the FC itself sends (HEARTBEAT mode
and armed bit, BATTERY_STATUS current), not the companion's own account."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink import mavutil

from companion import protocol as P
from companion.commands.demo_cmd import free_port, start_vehicle, stop_all

pytestmark = pytest.mark.timeout(240)

IDLE_CA = 100        # the stub's idle current, 1 A, in BATTERY_STATUS centiamps


def test_rotor_assisted_canter_arms_spins_walks_and_disarms(tmp_path):
    port = free_port(socket.SOCK_DGRAM)
    procs = []
    try:
        procs, _ = start_vehicle(tmp_path, free_port(), port)
        mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)
        samples = []          # (time, phase, armed, custom_mode, current_cA)
        acks = []
        state = {"armed": False, "mode": -1, "current": 0, "phase": "before"}

        def pump(seconds, until=None):
            end = time.monotonic() + seconds
            next_hb = 0.0
            while time.monotonic() < end:
                if time.monotonic() >= next_hb:
                    mav.mav.heartbeat_send(6, 8, 0, 0, 0)      # GCS, so the router learns us
                    next_hb = time.monotonic() + 1.0
                m = mav.recv_match(blocking=True, timeout=0.1)
                if m is None:
                    continue
                src = (m.get_srcSystem(), m.get_srcComponent())
                t = m.get_type()
                if src == (1, 1) and t == "HEARTBEAT":
                    state["armed"], state["mode"] = bool(m.base_mode & 128), m.custom_mode
                elif src == (1, 1) and t == "BATTERY_STATUS":
                    state["current"] = m.current_battery
                    samples.append((time.monotonic(), state["phase"], state["armed"], state["mode"], m.current_battery))
                elif src == (1, 191) and t == "COMMAND_ACK":
                    acks.append((m.command, m.result))
                if until is not None and until():
                    return True
            return False

        assert pump(30, until=lambda: state["mode"] >= 0), "no FC heartbeat through the companion"
        pump(2)
        mav.mav.command_long_send(1, 191, P.CMD_ROTOR_ASSIST, 0, 0.4, 1, 0, 0, 0, 0, 0)
        assert pump(5, until=lambda: (P.CMD_ROTOR_ASSIST, 0) in acks), acks
        assert not state["armed"]                     # set, not spun up: nothing until the walk
        state["phase"] = "walk"
        mav.mav.command_long_send(1, 191, P.CMD_WALK, 0, 0.42, 0, 1, 0, 0, 0, 0)   # canter
        final = lambda: any(c == P.CMD_WALK and r != 5 for c, r in acks)          # noqa: E731
        assert pump(90, until=final), f"walk did not finish; acks {acks[-5:]}"
        assert (P.CMD_WALK, 0) in acks, acks          # ACCEPTED: the walk completed
        state["phase"] = "after"
        assert pump(15, until=lambda: not state["armed"]), "FC still armed after the walk"
        pump(1.5)
    finally:
        stop_all(procs)
    during = [s for s in samples if s[1] == "walk"]
    assert any(s[2] and s[3] == 20 for s in during), "never armed in GUIDED_NOGPS during the walk"
    # rotors carrying about 0.4 of the weight: the battery model draws 1 + 33 x 0.4^1.5 = 9.3 A
    # (hover, the whole weight, would be 34 A)
    peak_a = max(s[4] for s in during) / 100.0
    assert 6.0 < peak_a < 20.0, peak_a
    assert not samples[-1][2] and samples[-1][4] <= 2 * IDLE_CA   # disarmed, rotors off
