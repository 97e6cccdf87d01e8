"""The gait engine's regression scenarios: every tick's joint goals, recorded and replayed.

Each scenario drives a fresh :class:`GaitEngine` from standing through one behaviour (every
gait walking, a turn in place, per-cycle corrections, the within-cycle trim, a stop and a
queued command at a hand-over, a halt and a stand, a limb moved as a manipulator) back to
standing, and keeps what every tick produced: the joint goals (4, 3), the planned contacts,
the planned body displacement and yaw and the gait phase.

Run as a script it records them into ``data/gait_regression.npz`` (compressed)::

    .venv/bin/python tests/modes/walk/gait_regression.py

``test_gait_regression.py`` replays the same scenarios and asserts the engine reproduces the
recording bit for bit. Re-record only for a change of behaviour that is meant, and say so in
the commit.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from foundation.params import load_gait, load_robot, with_overrides  # noqa: E402
from modes.walk.engine import GaitEngine, LimbCommand, TurnCommand, WalkCommand  # noqa: E402

DATA = Path(__file__).resolve().parent / "data" / "gait_regression.npz"
MIN_ASSIST = 0.2
FIELDS = ("joints_rad", "contacts", "body_displacement_m", "body_yaw_rad", "phase")
STATES = ("standing", "starting", "walking", "stopping", "moving", "halted", "limb_moving", "limb")


def _params(theta1_deg: float = 30.0, ground_segment: str = "centred", eq4_yaw: str = "literal"):
    """The default gait params at the experiments' standing angle, with the paper's readings
    named (the canter's ground segment, eq. 4's hip yaw) rather than taken from the file."""
    gp = load_gait()
    return with_overrides(gp, common=with_overrides(gp.common, theta1_init_rad=math.radians(theta1_deg)),
                          canter=with_overrides(gp.canter, ground_segment=ground_segment),
                          trot=with_overrides(gp.trot, eq4_yaw=eq4_yaw),
                          gallop=with_overrides(gp.gallop, eq4_yaw=eq4_yaw))


def _drive(eng: GaitEngine, start: Callable[[GaitEngine], object],
           each: Callable[[GaitEngine, object, int], None] | None = None, max_ticks: int = 30000,
           min_ticks: int = 1) -> dict[str, np.ndarray]:
    """Start a behaviour, tick until the engine stands again, and stack every tick's output."""
    start(eng)
    rows = []
    for k in range(max_ticks):
        o = eng.tick()
        rows.append(o)
        if each is not None:
            each(eng, o, k)
        if o.state == "standing" and k + 1 >= min_ticks:
            break
    else:
        raise RuntimeError("scenario never returned to standing")
    return {
        "joints_rad": np.array([o.joints_rad for o in rows]),
        "contacts": np.array([o.contacts for o in rows]),
        "body_displacement_m": np.array([o.body_displacement_m for o in rows]),
        "body_yaw_rad": np.array([o.body_yaw_rad for o in rows]),
        "phase": np.array([o.phase for o in rows]),
        "state": np.array([STATES.index(o.state) for o in rows], dtype=np.int8),
    }


def _walk(gait: str, distance_m: float = 0.42, direction_deg: float = 20.0, **kw):
    if gait == "canter_assisted":
        kw.setdefault("rotor_assist", 0.3)
    return WalkCommand(gait, math.radians(direction_deg), distance_m, **kw)


def _corrections(seed: int):
    rng = np.random.default_rng(seed)
    last = [-1]

    def each(eng, o, k):
        if o.state == "walking" and o.cycle != last[0]:
            last[0] = o.cycle
            eng.correct(float(rng.uniform(-eng.max_lateral_m, eng.max_lateral_m)),
                        float(rng.uniform(-eng.max_heading_rad, eng.max_heading_rad)))
    return each


def _trims(eng, o, k):
    if o.state == "walking" and eng.trim_status.available:
        st = eng.trim_status
        lat = 0.012 * math.sin(2.0 * math.pi * k / 700.0)
        eng.trim(lat - st.handed_lateral_m, math.radians(0.5) - st.handed_yaw_rad)


def _stop_after(n: int):
    def each(eng, o, k):
        if k == n:
            eng.stop()
    return each


def _queue_after(n: int, cmd):
    def each(eng, o, k):
        if k == n:
            eng.command(cmd)
    return each


def _halt_stand(eng, o, k):
    if k == 700:
        eng.halt()
    if k == 710:
        eng.stand()


def _limb_back_after_hold(hold_ticks: int):
    """Once the limb holds its target, wait ``hold_ticks`` and send it back to stance."""
    held = []

    def each(eng, o, k):
        if o.state == "limb":
            held.append(k)
            if len(held) == hold_ticks:
                eng.limb(LimbCommand(0, None))
    return each


def scenarios(robot=None):
    """name -> () -> recorded arrays; each builds its own engine."""
    robot = robot or load_robot()
    gp = _params()

    def fresh(p=gp):
        return GaitEngine(robot, p, min_assist_fraction=MIN_ASSIST)

    out = {}
    for g in ("trot", "canter", "gallop", "canter_assisted"):
        out[f"walk_{g}"] = (lambda g=g: _drive(fresh(), lambda e: e.command(_walk(g))))
    out["walk_trot_theta25"] = lambda: _drive(fresh(_params(25.0)), lambda e: e.command(_walk("trot", 0.42, 0.0)))
    out["walk_canter_sideways"] = lambda: _drive(fresh(), lambda e: e.command(_walk("canter", 0.42, 90.0)))
    paper, support = _params(ground_segment="paper"), _params(eq4_yaw="support_leg")
    out["walk_canter_paper"] = lambda: _drive(fresh(paper), lambda e: e.command(_walk("canter", 1.0, 0.0)))
    out["walk_canter_paper_sideways"] = lambda: _drive(fresh(paper), lambda e: e.command(_walk("canter", 0.5, 110.0)))
    out["walk_trot_support_leg"] = lambda: _drive(fresh(support), lambda e: e.command(_walk("trot", 0.42)))
    out["walk_gallop_support_leg"] = lambda: _drive(fresh(support), lambda e: e.command(_walk("gallop", 0.42)))
    out["walk_trot_partial_step"] = lambda: _drive(fresh(), lambda e: e.command(_walk("trot", 1.0, 0.0)))
    out["turn"] = lambda: _drive(fresh(), lambda e: e.command(TurnCommand(math.radians(-40.0))))
    out["corrected_trot"] = lambda: _drive(fresh(), lambda e: e.command(_walk("trot", 0.63)), _corrections(3))
    out["corrected_canter"] = lambda: _drive(fresh(), lambda e: e.command(_walk("canter", 0.63)), _corrections(4))
    out["trimmed_gallop"] = lambda: _drive(fresh(), lambda e: e.command(_walk("gallop", 0.63)), _trims)
    out["trimmed_trot"] = lambda: _drive(fresh(), lambda e: e.command(_walk("trot", 0.63)), _trims)
    out["stop_handover"] = lambda: _drive(fresh(), lambda e: e.command(_walk("gallop", 5.0, 0.0)), _stop_after(500))
    out["queued"] = lambda: _drive(fresh(), lambda e: e.command(_walk("trot", 2.0, 0.0)),
                                   _queue_after(700, _walk("canter", 0.21, 90.0)), min_ticks=800)
    out["halt_stand"] = lambda: _drive(fresh(), lambda e: e.command(_walk("trot", 1.05)), _halt_stand, min_ticks=720)
    out["limb"] = lambda: _drive(fresh(), lambda e: e.limb(LimbCommand(0, (0.36, 0.36, 0.28))), _limb_back_after_hold(20), min_ticks=5)
    return out


def record(path: Path = DATA) -> dict[str, int]:
    """Run every scenario and write them to ``path``; returns ticks per scenario."""
    arrays, ticks = {}, {}
    for name, run in scenarios().items():
        rec = run()
        ticks[name] = len(rec["joints_rad"])
        for key, val in rec.items():
            arrays[f"{name}/{key}"] = val
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return ticks


if __name__ == "__main__":
    for name, n in record().items():
        print(f"{name:24s} {n:6d} ticks")
    print(f"written {DATA} ({DATA.stat().st_size / 1024:.0f} KiB)")
