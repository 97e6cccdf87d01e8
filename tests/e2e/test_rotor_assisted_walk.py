"""End to end, real processes, real time: ``morphogear sim`` + ``morphogear companion`` and a
pymavlink client on UDP. ROTOR_ASSIST 0.4 then WALK canter 0.42 m: the companion switches the
FC stub to GUIDED_NOGPS, arms it and spins the rotors up before the gait, the walk completes,
and the FC is disarmed after it. What is asserted is what the FC itself sends (HEARTBEAT mode
and armed bit, BATTERY_STATUS current, LOCAL_POSITION_NED, ATTITUDE), not the companion's own
account.

The same vehicle then walks the two canter plans with the same assist: WALK canter with
param6 = 1 (the paper's zig-zag plan, as asked) and WALK canter with param6 = 0 (auto: with
enough assist the companion walks ``canter_assisted``, the straight-body plan, and says so);
the FC's own position shows the straight plan staying nearer the line. Without assist, WALK
canter_assisted is DENIED with the reason."""

from __future__ import annotations

import math
import socket
import time

import pytest
from pymavlink import mavutil

from foundation import protocol as P
from morphogear.commands.demo_cmd import free_port, stop_all
from tests.e2e.vehicle_priority import start_vehicle

pytestmark = pytest.mark.timeout(300)

IDLE_CA = 100        # the stub's idle current, 1 A, in BATTERY_STATUS centiamps


def _lateral_m(track, yaw0_rad):
    """Largest and RMS distance (m) of the FC's positions from the line through the first one
    along the heading the walk started with (the walk is straight ahead, body frame)."""
    x0, y0 = track[0]
    ux, uy = math.cos(yaw0_rad), math.sin(yaw0_rad)
    d = [abs(-(x - x0) * uy + (y - y0) * ux) for x, y in track]
    return max(d), math.sqrt(sum(v * v for v in d) / len(d))


def _zigzag_m(track):
    """Largest and RMS distance (m) of the positions from their own best-fit straight line:
    the side-to-side motion, whatever heading the walk took (the FC's heading estimate and
    the robot's slow turn drop out)."""
    n = len(track)
    mx, my = sum(x for x, _ in track) / n, sum(y for _, y in track) / n
    sxx = sum((x - mx) ** 2 for x, _ in track)
    syy = sum((y - my) ** 2 for _, y in track)
    sxy = sum((x - mx) * (y - my) for x, y in track)
    ang = 0.5 * math.atan2(2 * sxy, sxx - syy)          # principal direction
    ux, uy = math.cos(ang), math.sin(ang)
    d = [abs(-(x - mx) * uy + (y - my) * ux) for x, y in track]
    return max(d), math.sqrt(sum(v * v for v in d) / n)


def test_rotor_assisted_canter_arms_spins_walks_and_disarms(tmp_path):
    port = free_port(socket.SOCK_DGRAM)
    procs = []
    walks = {}           # phase -> {"track": [(n, e)], "yaw0": rad, "att": [(roll, pitch)]}
    texts = []
    try:
        procs, _ = start_vehicle(tmp_path, free_port(), port)
        mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)
        samples = []          # (time, phase, armed, custom_mode, current_cA)
        acks = []
        state = {"armed": False, "mode": -1, "current": 0, "phase": "before", "walking": False, "yaw": None}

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
                w = walks.get(state["phase"])
                if src == (1, 1) and t == "HEARTBEAT":
                    state["armed"], state["mode"] = bool(m.base_mode & 128), m.custom_mode
                elif src == (1, 1) and t == "BATTERY_STATUS":
                    state["current"] = m.current_battery
                    samples.append((time.monotonic(), state["phase"], state["armed"], state["mode"], m.current_battery))
                elif src == (1, 1) and t == "ATTITUDE":
                    state["yaw"] = m.yaw
                    if w is not None and state["walking"]:
                        w["att"].append((math.degrees(m.roll), math.degrees(m.pitch)))
                elif src == (1, 1) and t == "LOCAL_POSITION_NED" and w is not None and state["walking"]:
                    if w["yaw0"] is None:
                        w["yaw0"] = state["yaw"]
                    w["track"].append((m.x, m.y))
                elif src == (1, 191) and t == "NAMED_VALUE_FLOAT":
                    name = m.name if isinstance(m.name, str) else m.name.decode()
                    if name.rstrip("\x00") == "mg_walked":
                        state["walking"] = m.value > 0.005 and state["phase"] in walks
                elif src == (1, 191) and t == "STATUSTEXT":
                    texts.append(m.text if isinstance(m.text, str) else m.text.decode(errors="replace"))
                elif src == (1, 191) and t == "COMMAND_ACK":
                    acks.append((m.command, m.result))
                if until is not None and until():
                    return True
            return False

        def walk(phase, gait, plan):
            walks[phase] = {"track": [], "yaw0": None, "att": []}
            state["phase"], state["walking"] = phase, False
            n0 = len(acks)
            mav.mav.command_long_send(1, 191, P.CMD_WALK, 0, 0.42, 0, gait, 0, 0, plan, 0)
            final = lambda: any(c == P.CMD_WALK and r != 5 for c, r in acks[n0:])      # noqa: E731
            assert pump(90, until=final), f"{phase}: walk did not finish; acks {acks[-5:]}"
            assert (P.CMD_WALK, 0) in acks[n0:], (phase, acks[n0:], texts[-5:])      # ACCEPTED
            state["phase"] = "after"
            assert pump(15, until=lambda: not state["armed"]), f"{phase}: FC still armed after the walk"
            pump(1.5)

        assert pump(30, until=lambda: state["mode"] >= 0), "no FC heartbeat through the companion"
        pump(2)
        # the straight-body plan asked for without assist: DENIED with the reason, nothing moves
        mav.mav.command_long_send(1, 191, P.CMD_WALK, 0, 0.42, 0, 3, 0, 0, 0, 0)
        assert pump(5, until=lambda: (P.CMD_WALK, 2) in acks), acks
        assert any("canter_assisted refused" in t for t in texts), texts[-5:]
        assert not state["armed"]
        mav.mav.command_long_send(1, 191, P.CMD_ROTOR_ASSIST, 0, 0.4, 1, 0, 0, 0, 0, 0)
        assert pump(5, until=lambda: (P.CMD_ROTOR_ASSIST, 0) in acks), acks
        assert not state["armed"]                     # set, not spun up: nothing until the walk
        walk("paper", 1, P.PLAN_AS_ASKED)             # canter, the paper's zig-zag plan
        n_texts = len(texts)
        walk("straight", 1, P.PLAN_AUTO)              # canter with assist: the straight-body plan
    finally:
        stop_all(procs)
    # what the companion said it walks (STATUSTEXT, 50 characters)
    assert any(t.startswith("walk canter 0.42 m") for t in texts[:n_texts]), texts[:n_texts]
    assert not any(t.startswith("walk canter_assisted 0.42 m") for t in texts[:n_texts])
    assert any(t.startswith("walk canter_assisted 0.42 m") for t in texts[n_texts:]), texts[n_texts:]
    for phase in ("paper", "straight"):
        during = [s for s in samples if s[1] == phase]
        assert any(s[2] and s[3] == 20 for s in during), f"{phase}: never armed in GUIDED_NOGPS during the walk"
        # rotors carrying about 0.4 of the weight: the battery model draws 1 + 33 x 0.4^1.5 = 9.3 A
        # (hover, the whole weight, would be 34 A)
        peak_a = max(s[4] for s in during) / 100.0
        assert 6.0 < peak_a < 20.0, (phase, peak_a)
        assert len(walks[phase]["track"]) > 30, (phase, len(walks[phase]["track"]))
    assert not samples[-1][2] and samples[-1][4] <= 2 * IDLE_CA   # disarmed, rotors off
    off = {k: _lateral_m(w["track"], w["yaw0"]) for k, w in walks.items()}
    zz = {k: _zigzag_m(w["track"]) for k, w in walks.items()}
    print("FC LOCAL_POSITION_NED, max / RMS cm: off the line along the start heading: "
          + ", ".join(f"{k} {v[0] * 100:.1f} / {v[1] * 100:.1f}" for k, v in off.items())
          + "; about the best-fit line: " + ", ".join(f"{k} {v[0] * 100:.1f} / {v[1] * 100:.1f}" for k, v in zz.items()))
    # the paper's plan zig-zags by up to 10 cm by design; the straight plan does not
    assert off["paper"][0] > 0.04 and zz["paper"][1] > 0.02
    # (seven runs: straight 2.3-4.0 cm against paper 7.6-10.6 cm off the line; about the
    # best-fit line RMS 0.7-1.0 against 2.7-3.2 cm in three; the FC's position has GPS-like noise)
    assert off["straight"][0] < 0.75 * off["paper"][0]
    assert zz["straight"][1] < zz["paper"][1] / 2
