"""Real-time factor of the lockstep runner: the companion's own program walking the MuJoCo robot.

Runs one straight-line trial per case with the experiment's robot (joint zero errors and
backlash on, as in the experiments): the trot, the canter and the gallop with line keeping
(the companion's default), the open-loop trot, and the rotor-assisted canter (ROTOR_ASSIST 0.4:
the FC stub armed in GUIDED_NOGPS, SET_ATTITUDE_TARGET at 20 Hz). Each trial is the whole
program on the simulated clock: the supervisor, the body and gait engine on the in-process
servo bus, the router with its MAVLink pipes, the estimator and line keeping, rotor assist, the
FC stub at 400 Hz, the world. The imports a process pays once (and the dialect's library) come
first and are not timed. Prints per case: simulated time, wall time, the trial's set-up (the
world's model, the companion's objects, the gait's plans: wall time to the end of the first
control period), the real-time factor (simulated over wall time, set-up included) and the same
against the process's CPU time (which the machine's other load does not inflate); then where one control period's wall time goes (the body's tick, the
router's pass, the FC stub's steps, the physics, the FC link's pipe, the client and mocap),
best of ``--repeat`` runs.

    python bench/sim_rtf.py [--distance 1.0] [--repeat 1] [--physics-hz 1200] [--cases trot,assisted]

Target (issue 15): 20x real time or more for every case.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from foundation import rates  # noqa: E402

CASES = {
    "trot": dict(gait="trot", closed_loop=True, assist=None),
    "canter": dict(gait="canter", closed_loop=True, assist=None),
    "gallop": dict(gait="gallop", closed_loop=True, assist=None),
    "trot-open": dict(gait="trot", closed_loop=False, assist=None),
    "assisted": dict(gait="canter_assisted", closed_loop=True, assist=0.4),
}
PARTS = ("leg loop", "proxy", "router", "fc", "physics", "fc link", "client + mocap", "observers")


class _Timed:
    """Wraps a callable and accumulates its wall time under ``part``."""

    def __init__(self, fn, totals: dict, part: str):
        self.fn, self.totals, self.part = fn, totals, part

    def __call__(self, *a, **kw):
        t = time.perf_counter()
        try:
            return self.fn(*a, **kw)
        finally:
            self.totals[self.part] += time.perf_counter() - t


def _instrument(totals: dict):
    """An observer that, on its first call, wraps the sim's parts with timers (and notes when
    the first control period ended: what came before it is the trial's set-up)."""
    done = []

    def tap(sim):
        if done:
            return
        done.append(sim)
        totals["first period at"] = time.perf_counter()
        sim.legs.host.step = _Timed(sim.legs.host.step, totals, "leg loop")
        sim.legs.proxy.pump = _Timed(sim.legs.proxy.pump, totals, "proxy")
        sim.router.run_once = _Timed(sim.router.run_once, totals, "router")
        sim.fc.step = _Timed(sim.fc.step, totals, "fc")
        sim.vehicle.step = _Timed(sim.vehicle.step, totals, "physics")
        sim.fc_pipe.pump = _Timed(sim.fc_pipe.pump, totals, "fc link")
        sim.client.tick = _Timed(sim.client.tick, totals, "client + mocap")
        sim._send_mocap = _Timed(sim._send_mocap, totals, "client + mocap")
        sim._mocap = _Timed(sim._mocap, totals, "client + mocap")
        obs = list(sim.observers)
        sim.observers[:] = [_Timed(o, totals, "observers") if o is not tap else o for o in obs]

    return tap


def run_case(name: str, distance_m: float, physics_hz: float | None) -> dict:
    from mav_sim_stub.experiments import ExperimentConfig, run_trial

    c = CASES[name]
    cfg = ExperimentConfig(gaits=(c["gait"] if c["gait"] != "canter_assisted" else "canter",), trials=1,
                           distance_m=distance_m, closed_loop=c["closed_loop"], physics_hz=physics_hz)
    totals = dict.fromkeys(PARTS, 0.0)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    r = run_trial(cfg, c["gait"], 1, assist=c["assist"], observe=[_instrument(totals)])
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    periods = r.sim_time_s / (1.0 / rates.CONTROL_HZ)
    setup = totals.pop("first period at", wall0) - wall0
    return {"case": name, "status": r.status, "reason": r.reason, "sim_s": r.sim_time_s, "wall_s": wall,
            "cpu_s": cpu, "setup_s": setup, "rtf": r.sim_time_s / wall, "rtf_cpu": r.sim_time_s / cpu,
            "per_period_us": {k: 1e6 * v / periods for k, v in totals.items()},
            "period_us": 1e6 * wall / periods}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--distance", type=float, default=1.0, help="straight line, m (default 1)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per case, the best kept (default 1)")
    ap.add_argument("--physics-hz", type=float, default=None,
                    help=f"the world's physics rate (default {rates.PHYSICS_HZ:g})")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated from {', '.join(CASES)}")
    args = ap.parse_args(argv)
    hz = args.physics_hz or rates.PHYSICS_HZ
    print(f"physics {hz:g} Hz, FC loop {rates.FC_LOOP_HZ:g} Hz, control {rates.CONTROL_HZ:g} Hz, "
          f"mocap {rates.MOCAP_HZ:g} Hz; {args.distance:g} m straight, best of {args.repeat}")
    # what any first trial of a process pays once (imports, the dialect's library), not timed
    t = time.perf_counter()
    import mav_sim_stub.experiments  # noqa: F401
    from foundation import dialect
    dialect.module()
    print(f"(imports, not in the figures: {time.perf_counter() - t:.2f} s)")
    print(f"{'case':<10} {'status':<10} {'simulated s':>11} {'wall s':>8} {'set-up s':>9} {'RTF':>6} "
          f"{'RTF (CPU)':>10}")
    rows = []
    for name in args.cases.split(","):
        best = None
        for _ in range(args.repeat):
            r = run_case(name, args.distance, args.physics_hz)
            if best is None or r["wall_s"] < best["wall_s"]:
                best = r
        rows.append(best)
        print(f"{name:<10} {best['status']:<10} {best['sim_s']:11.2f} {best['wall_s']:8.2f} {best['setup_s']:9.2f} "
              f"{best['rtf']:6.1f} "
              f"{best['rtf_cpu']:10.1f}" + (f"  ({best['reason'][:60]})" if best["status"] != "completed" else ""),
              flush=True)
    print("\nper control period (5000 us simulated), wall us:")
    print(f"{'case':<10} " + " ".join(f"{p:>14}" for p in PARTS) + f" {'total':>8}")
    for r in rows:
        print(f"{r['case']:<10} " + " ".join(f"{r['per_period_us'][p]:14.0f}" for p in PARTS)
              + f" {r['period_us']:8.0f}")
    print(f"\n20x real time is {1e6 / rates.CONTROL_HZ / 20:.0f} us per control period")
    return rows


if __name__ == "__main__":
    main()
