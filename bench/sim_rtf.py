"""Real-time factor of the lockstep runner walking: physics at its declared rate + 200 Hz control.

Runs the simulated MorphoGear (calibration errors and backlash on, as in the experiments)
through one straight-line walk per gait with the real gait engine, and prints, per gait, the
simulated time, the wall time and their ratio; then the split of one control period between
the gait engine's tick and the physics, so the bottleneck is visible. Best of ``--repeat`` runs.

    /tmp/venv/bin/python bench/sim_rtf.py [--distance 1.0] [--repeat 2] [--protocol]

``--protocol`` also times the whole 28-trial protocol (3 gaits x 7 straight + 7 right-angle
trials, result files and plots included) instead of estimating it.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from foundation import rates  # noqa: E402
from foundation.params import load_robot  # noqa: E402
from mav_sim_stub.experiment import ExperimentConfig, experiment_gait_params, run_trial  # noqa: E402
from mav_sim_stub.physics import MujocoVehicle, StartPose  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--distance", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--protocol", action="store_true", help="time the full 28-trial protocol too")
    args = ap.parse_args()
    robot = load_robot()
    print(f"physics {rates.PHYSICS_HZ:g} Hz, control {rates.CONTROL_HZ:g} Hz, mocap {rates.MOCAP_HZ:g} Hz")
    print(f"{'gait':8s} {'simulated s':>12s} {'wall s':>8s} {'RTF':>6s}")
    tot_sim = tot_wall = 0.0
    for gait in ("trot", "canter", "gallop"):
        cfg = ExperimentConfig(gaits=(gait,), trials=1, seed=0, distance_m=args.distance)
        best = None
        for _ in range(args.repeat):
            r = run_trial(cfg, gait, 1, robot=robot)
            if best is None or r.wall_time_s < best.wall_time_s:
                best = r
        tot_sim += best.sim_time_s
        tot_wall += best.wall_time_s
        print(f"{gait:8s} {best.sim_time_s:12.2f} {best.wall_time_s:8.3f} {best.real_time_factor:6.1f}  ({best.status})")
    print(f"{'all':8s} {tot_sim:12.2f} {tot_wall:8.3f} {tot_sim / tot_wall:6.1f}")

    # Split of one control period.
    from modes.walk.engine import GaitEngine, WalkCommand

    gp = experiment_gait_params(30.0)
    eng = GaitEngine(robot, gp)
    eng.command(WalkCommand(gait="trot", distance_m=args.distance))
    n = 0
    t0 = time.perf_counter()
    while n < 1000:
        eng.tick()
        n += 1
    tick_us = (time.perf_counter() - t0) / n * 1e6
    steps = rates.Rates().steps_per(rates.CONTROL_HZ)
    period_us = 1e6 / rates.CONTROL_HZ
    for live in (False, True):
        v = MujocoVehicle(robot, StartPose.standing(robot, math.radians(30)),
                          errors=ExperimentConfig().error_model().draw(0), live_grippers=live)
        q = v.kin.standing_joints(math.radians(30))
        t0 = time.perf_counter()
        for k in range(1000):
            q2 = q.copy()
            q2[:, 0] = 0.2 * math.sin(k * 0.02)
            v.set_joint_targets(q2, np.full(4, robot.gripper.closed_rad))
            mujoco.mj_step(v.model, v.data, steps)
        phys_us = (time.perf_counter() - t0) / 1000 * 1e6
        what = "live grippers (FC / emulator worlds)" if live else "welded grippers (experiments)"
        print(f"per control period ({period_us:.0f} us simulated), {what}: gait engine tick {tick_us:.0f} us, "
              f"physics {steps} steps {phys_us:.0f} us ({phys_us / steps:.1f} us/step, nv {v.model.nv}); "
              f"ceiling without the engine {period_us / phys_us:.1f}x, with it {period_us / (phys_us + tick_us):.1f}x")
    print(f"28-trial protocol estimate: {28 * tot_wall / 3:.0f} s wall")
    if args.protocol:
        import tempfile

        from mav_sim_stub.experiment import run_experiment

        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            a = run_experiment(ExperimentConfig(path="straight", seed=0), Path(tmp) / "s", log=lambda s: None)
            b = run_experiment(ExperimentConfig(gaits=("trot",), path="right-angle", seed=0), Path(tmp) / "r",
                               log=lambda s: None)
            wall = time.perf_counter() - t0
        sim = a["timing"]["simulated_s"] + b["timing"]["simulated_s"]
        print(f"28-trial protocol measured: {sim:.0f} s simulated in {wall:.1f} s wall "
              f"({sim / wall:.1f}x, result files and plots included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
