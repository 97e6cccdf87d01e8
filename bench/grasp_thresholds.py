"""Where the gripper servo stops and what load it reads, closing on nothing and on each of the
``objects`` scene's objects in the MuJoCo world: the figures behind grasp.toml's thresholds.

    nice -n 10 python bench/grasp_thresholds.py

For each case a leg comes down over the object (from above, its grasp centre grasp_depth_m below
the top, as the companion's grasp does), the gripper closes at the servo's speed, and the bench
prints: the largest |load| while the fingers travel freely, where the servo stopped (deg short of
closed), the load it settled at, and the verdict of the companion's own judge
(modes.grasp.detect.GripperJudge) fed the same readings (position every 10 ms, load every
20 ms), with what the fingers touch in the physics as the referee.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from foundation.grasp_params import load_grasp
from foundation.params import load_gait, load_robot
from mav_sim_stub.physics import MujocoVehicle, StartPose
from mav_sim_stub.physics.scene import Scene, load_scene
from modes.grasp.detect import GripperJudge
from modes.grasp.reach import foot_for_grasp, limb_shift_m
from modes.walk.engine import GaitEngine, LimbCommand

DT = 0.005


def close_on(robot, gait, grasp, scene, leg: int, top_ne_d) -> dict:
    q = StartPose.standing(robot, gait.common.theta1_init_rad)
    v = MujocoVehicle(robot, StartPose(legs_rad=q.legs_rad, grippers_rad=np.full(4, robot.gripper.open_rad)),
                      scene=scene)
    eng = GaitEngine(robot, gait)
    grips = np.full(4, robot.gripper.open_rad)

    def run(n, judge=None, log=None):
        for k in range(n):
            v.set_joint_targets(eng.tick().joints_rad, grips)
            v.step(DT)
            if judge is not None and k % 2 == 0:
                t = v.time_s
                pos, load = v.joint_positions()[1][leg], v.joint_loads()[1][leg]
                if k % 4 == 0:
                    c = judge.on_load(t, load)
                    if c is not None:
                        log.append(c)
                c = judge.on_position(t, pos)
                if c is not None:
                    log.append(c)
                grips[leg] = judge.goal_rad if judge.state.name == "HOLDING" else grips[leg]

    run(int(0.3 / DT))
    body = v.pose_ned()[0]
    top = np.array(top_ne_d, dtype=float) - body
    p = top.copy()
    p[2] += grasp.grasp_depth_m
    p[:2] += limb_shift_m(float(eng.kin.mount_rad[leg]), LimbCommand(leg, None).shift_m)
    foot = np.array(foot_for_grasp(eng.kin, leg, p, grasp.grasp_beyond_foot_m, eng.standing_joints()))
    for target in (foot - [0, 0, grasp.approach_m], foot):
        eng.limb(LimbCommand(leg, tuple(target)))
        while eng.state != "limb":
            run(1)
        run(40)
    g = robot.gripper
    judge = GripperJudge(leg, grasp.detect, g.open_rad, g.closed_rad, grasp.squeeze_rad)
    log: list = []
    judge.grab(v.time_s)
    step = robot.servo_models["MX-28"].max_speed_rad_s * 0.8 * DT
    free_load = 0.0
    while grips[leg] < g.closed_rad and judge.state.name == "CLOSING":
        grips[leg] = min(g.closed_rad, grips[leg] + step)
        run(1)
        if not v.gripper_contacts()[leg]:
            free_load = max(free_load, abs(v.joint_loads()[1][leg]))
        if judge.state.name == "CLOSING":
            run(1, judge, log)
    run(int(1.0 / DT), judge, log)
    pos, load = v.joint_positions()[1][leg], v.joint_loads()[1][leg]
    return {"free_load": free_load, "short_deg": math.degrees(g.closed_rad - pos), "load": abs(load),
            "touching": sorted(v.gripper_contacts()[leg]), "verdicts": [c.state.name for c in log]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.parse_args(argv)
    robot, gait, grasp = load_robot(), load_gait(), load_grasp()
    objects = load_scene("objects")
    cases = [("nothing", Scene(), 0, (0.36, 0.36, -0.05))]
    for name, leg in (("box", 0), ("cylinder", 1), ("bar", 3)):
        o = objects.object(name)
        cases.append((f"{name} ({o.kind})", Scene(objects=(o,)), leg, (o.north_m, o.east_m, -(o.lift_m + o.size_m[2]))))
    print(f"{'closing on':<20} {'leg':>3} {'free load':>9} {'stop deg short':>14} {'load':>5}  judge      fingers touch")
    for name, scene, leg, top in cases:
        r = close_on(robot, gait, grasp, scene, leg, top)
        print(f"{name:<20} {leg + 1:>3} {r['free_load']:9.2f} {r['short_deg']:14.1f} {r['load']:5.2f}  "
              f"{'>'.join(r['verdicts'][:3]) or '-':<10} {', '.join(r['touching']) or 'nothing'}")
    d = grasp.detect
    print(f"grasp.toml: closed within {math.degrees(d.closed_tolerance_rad):.1f} deg and load under "
          f"{d.empty_load_fraction:.2f} = empty; at least {math.degrees(d.min_short_rad):.1f} deg short with load "
          f"{d.hold_load_fraction:.2f} or more = holding")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
