"""Live against lockstep: the same command sequences on the same robot, in real processes and in
the lockstep runner, side by side.

Each scenario is a short mission a client sends the companion:

* ``trot``: a 1 m trot (WALK), line keeping on (the companion's default, per-cycle corrections);
* ``right-angle``: the paper's right angle (0.84 m forward, 0.84 m right) as two WALK_TOs to the
  corner and the end, computed from the companion's own estimate as the run starts;
* ``assisted``: ROTOR_ASSIST 0.4, then a 1 m canter (the companion walks it as the straight-body
  canter with the rotors carrying 0.4 of the weight), spin-down and disarm.

Live: ``morphogear sim`` (the robot with the joint-zero errors of ``--seed``, its truth sent as
ATT_POS_MOCAP at 50 Hz, relayed to the companion's ground-station endpoint and recorded) and
``morphogear companion`` with its default options, a pymavlink client on the scripts endpoint,
in real time. Lockstep: :class:`mav_sim_stub.lockstep.LockstepSim` with the same world (the
real-time sim's vehicle, the same errors), the same companion options and params, a 50 Hz mocap
with its noise seeded per run, the same client script on the simulated clock. Both measure the
truth's distance across the path (from the start pose along its heading; the experiments'
measure), its RMSE and max, the distance walked and where the walk ended.

    python bench/live_vs_lockstep.py [--runs 3] [--scenarios trot,right-angle,assisted] [--seed 0]

Each live run starts its own sim and companion (30-50 s a run); run it on a quiet machine: the
live side's timing is what differs.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from line_keeping_live import start_stack  # noqa: E402
from walk_to_live import run_command, wait_pose  # noqa: E402

from foundation import protocol as P  # noqa: E402
from modes.walk.path import Polyline  # noqa: E402
from morphogear.commands.demo_cmd import stop_all  # noqa: E402

LEG_M = 0.84
SCENARIOS = ("trot", "right-angle", "assisted")


def requests(scenario: str, n0: float, e0: float, yaw: float) -> tuple[list, Polyline]:
    """The scenario's companion requests from the start pose, and the path they should walk."""
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    right = np.array([-math.sin(yaw), math.cos(yaw)])
    p0 = np.array([n0, e0])
    if scenario == "right-angle":
        corner, end = p0 + LEG_M * fwd, p0 + LEG_M * fwd + LEG_M * right
        return ([P.WalkToRequest(float(corner[0]), float(corner[1]), "trot", 1.0),
                 P.WalkToRequest(float(end[0]), float(end[1]), "trot", 1.0)], Polyline([p0, corner, end]))
    gait = "canter" if scenario == "assisted" else "trot"
    reqs = [P.WalkRequest(1.0, 0.0, gait, 1.0)]
    if scenario == "assisted":
        reqs.insert(0, P.RotorAssistRequest(0.4, True))
    return reqs, Polyline([p0, p0 + 1.0 * fwd])


def measure(track_ne: np.ndarray, path: Polyline) -> dict:
    err = path.cross_track_m(track_ne)
    end = track_ne[-1]
    return {"rmse_cm": 100 * float(np.sqrt(np.mean(err ** 2))), "max_cm": 100 * float(err.max()),
            "walked_m": path.along_m(float(end[0]), float(end[1])),
            "end_off_cm": 100 * float(np.linalg.norm(end - path.points[-1]))}


class _Args:
    """What bench/line_keeping_live.py's start_stack reads."""

    def __init__(self, seed: int):
        self.seed, self.hz = seed, 50.0


def live_run(scenario: str, seed: int, out: Path, k: int) -> dict:
    procs, relay, link = start_stack("cycles", _Args(seed), out, tag=f"{scenario}-{k}")
    try:
        n0, e0, yaw = wait_pose(link)
        reqs, path = requests(scenario, n0, e0, yaw)
        texts: list[str] = []
        t0 = time.monotonic()
        walk_t0 = None
        for i, req in enumerate(reqs):
            command, params = P.encode_request(req)
            params = (*params[:6], float(100 * (k + 1) + i))      # a request id of its own
            if command in (P.CMD_WALK, P.CMD_WALK_TO) and walk_t0 is None:
                walk_t0 = time.monotonic()
            result = run_command(link, command, params, 90.0, texts)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise SystemExit(f"live {scenario}: {P.COMMAND_NAMES[command]} ended {result}: {texts[-4:]} "
                                 f"(logs in {out})")
        t1 = time.monotonic()
        time.sleep(0.3)
        s = np.array([r for r in relay.samples if walk_t0 <= r[0] <= t1])
        link.close()
        return {**measure(s[:, 1:3], path), "seconds": t1 - t0}
    finally:
        stop_all(procs)
        relay.close()


def lockstep_run(scenario: str, seed: int, k: int, physics_hz: float, mocap_delay_s: float = 0.0) -> dict:
    from companion.app import CompanionConfig
    from companion.program import CompanionParams
    from foundation.params import default_params_dir, load_gait, load_robot
    from mav_sim_stub.fc.params_store import FcParams
    from mav_sim_stub.lockstep import LockstepSim, MocapConfig
    from morphogear.commands.sim_cmd import build_vehicle, joint_errors

    robot, gait = load_robot(), load_gait()
    vehicle = build_vehicle("mujoco", robot, physics_hz, gait=gait, errors=joint_errors(robot, seed, None))
    mocap = MocapConfig(rate_hz=50.0, seed=1000 + k, delay_s=mocap_delay_s)
    t_wall = time.perf_counter()
    with LockstepSim(CompanionParams.load(default_params_dir()), CompanionConfig().program(), vehicle,
                     world_robot=robot, fc_params=FcParams.load(), mocap=mocap) as sim:
        sim.client.wait_for_fc()
        sim.run_for(3.0)                        # as the live stack stands with the mocap fused
        sim.run_until(lambda: all(n in sim.client.values for n in ("mg_pos_n", "mg_pos_e", "mg_pos_yaw")), 5.0)
        v = sim.client.values
        reqs, path = requests(scenario, v["mg_pos_n"], v["mg_pos_e"], v["mg_pos_yaw"])
        t0 = sim.time_s
        walk_t0 = None
        for req in reqs:
            if isinstance(req, (P.WalkRequest, P.WalkToRequest)) and walk_t0 is None:
                walk_t0 = sim.time_s
            sim.client.send(req, timeout_s=90.0)
        _, pos = sim.mocap_track(walk_t0, sim.time_s)
        return {**measure(pos[:, :2], path), "seconds": sim.time_s - t0, "wall_s": time.perf_counter() - t_wall}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--runs", type=int, default=3, help="runs per side and scenario (default 3)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma-separated from {', '.join(SCENARIOS)}")
    ap.add_argument("--seed", type=int, default=0, help="the robot's joint-zero errors (default 0)")
    ap.add_argument("--physics-hz", type=float, default=1200.0,
                    help="the lockstep world's physics rate (default 1200, the real-time sim's)")
    ap.add_argument("--sides", default="live,lockstep", help="live, lockstep or both (default both)")
    ap.add_argument("--lockstep-delays-ms", default="0",
                    help="the mocap's delay to the companion in lockstep, ms, comma-separated: run k takes the "
                         "k-th (in turn); live, the pose comes through real sockets and scheduling (default 0)")
    args = ap.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="live_vs_lockstep-"))
    sides = args.sides.split(",")
    delays_s = [float(x) / 1000.0 for x in args.lockstep_delays_ms.split(",")]
    print(f"live vs lockstep: robot errors of seed {args.seed}, {args.runs} run(s) a side, lockstep physics "
          f"{args.physics_hz:g} Hz (live logs in {out})", flush=True)
    table: dict = {}
    for sc in args.scenarios.split(","):
        for side in sides:
            for k in range(args.runs):
                delay = delays_s[k % len(delays_s)]
                r = (live_run(sc, args.seed, out, k) if side == "live"
                     else lockstep_run(sc, args.seed, k, args.physics_hz, delay))
                table.setdefault(sc, {}).setdefault(side, []).append(r)
                what = "" if side == "live" else f" (mocap delay {delay * 1000:g} ms)"
                print(f"  {sc:>11} {side:>8} run {k + 1}{what}: RMSE {r['rmse_cm']:5.2f} cm, max {r['max_cm']:5.2f} cm, "
                      f"walked {r['walked_m']:.2f} m, end {r['end_off_cm']:5.1f} cm off the path's end, "
                      f"{r['seconds']:.1f} s", flush=True)
    print("\n| scenario | side | RMSE, cm (runs) | max, cm (runs) | walked, m | end off, cm |")
    print("|---|---|---|---|---|---|")
    for sc, by_side in table.items():
        for side, runs in by_side.items():
            def col(key, digits=1, runs=runs):
                v = [r[key] for r in runs]
                return f"{np.mean(v):.{digits}f} ({', '.join(f'{x:.{digits}f}' for x in v)})"
            print(f"| {sc} | {side} | {col('rmse_cm')} | {col('max_cm')} | {col('walked_m', 2)} | {col('end_off_cm')} |")
    return table


if __name__ == "__main__":
    main()
