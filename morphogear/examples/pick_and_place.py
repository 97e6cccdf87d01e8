"""Pick and carry: go beside an object, grasp it with leg 1, fly it, land, put it down, walk away.

    python -m morphogear.examples.pick_and_place --connection udpin://0.0.0.0:14540 \\
        --object-ne 3.3 0.4 --carry-ne 0 5

against ``morphogear sim --scene pick_and_place`` + ``morphogear companion`` (``morphogear demo
--mission pick_and_place`` starts both and runs this). The object's place is told, not seen
(the robot has no camera): ``--object-ne`` is where its centre stands, m north and east of
where the robot stands at the start, ``--object-height`` its height.

The steps:

1. from where the robot stands, the spot from which leg 1 reaches the object (its grasp point
   :data:`GRASP_POINT_BODY_M` beside the body); farther than :data:`WALK_MAX_M`: take off, fly
   there and land (the landing gear pre-shapes the legs and levels the body); nearer: walk;
2. walk the last centimetres (WALK_TO) until the object is within :data:`PLACE_TOLERANCE_M` of
   the grasp point, by the FC's position and heading averaged over a second;
3. grasp (LIMB_MOVE with the object's declared mass: ``MorphoGearClient.grasp_object``): the
   leg comes down on the object from above and closes; the command ends only once the gripper's
   servo shows it holds;
4. take off with it (allowed: the other grippers are open, the declared mass is within the
   payload limits), fly ``--carry-ne``, land on the three other legs;
5. release, bring leg 1 back to the stance, walk ``--walk-away-m`` backwards.

Each step prints what it does; the exit status is 0 only if every step worked. MAVSDK's action,
telemetry and gripper plugins do the flight and the release; the companion client the rest.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

from foundation.params import load_gait, load_robot
from modes.walk.engine import GaitEngine
from morphogear.mission import MissionContext, Step

GRASP_POINT_BODY_M = (0.36, 0.36)   # leg 1 (right front) grasps here: x forward, y right of the body (m)
WALK_MAX_M = 1.5                    # the object nearer than this: walk to it, else fly
PLACE_TOLERANCE_M = 0.03            # how near the grasp point the object must be before the grasp
PLACE_TRIES = 4
ALTITUDE_M = 2.0


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)


def stand_at(object_ne, yaw_rad: float) -> tuple[float, float]:
    """Where the body must stand (NE, m) for the object at ``object_ne`` to be at leg 1's grasp
    point with the body heading ``yaw_rad``."""
    x, y = GRASP_POINT_BODY_M
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return object_ne[0] - (c * x - s * y), object_ne[1] - (s * x + c * y)


def in_body(point_ne, body_ne, yaw_rad: float) -> tuple[float, float]:
    """A ground point (NE, m) in the body frame (x forward, y right) of a body at ``body_ne``."""
    dn, de = point_ne[0] - body_ne[0], point_ne[1] - body_ne[1]
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * dn + s * de, -s * dn + c * de


async def still_pose(telemetry, seconds: float = 1.0) -> tuple[tuple[float, float], float]:
    """The FC's position (NE, m) and heading (rad) averaged over ``seconds`` (its 1 cm noise)."""
    ns, es, ss, cs = [], [], [], []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end or len(ns) < 5:
        pv = await telemetry.position_velocity_ned()
        hdg = math.radians((await telemetry.heading()).heading_deg)
        ns.append(pv.position.north_m)
        es.append(pv.position.east_m)
        ss.append(math.sin(hdg))
        cs.append(math.cos(hdg))
        await asyncio.sleep(0.05)
    return (sum(ns) / len(ns), sum(es) / len(es)), math.atan2(sum(ss), sum(cs))


async def mission(args) -> int:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(args.connection)
    drone = await mavsdk.first_autopilot(timeout_s=30.0)
    if drone is None:
        say(f"no autopilot on {args.connection}")
        return 1
    ctx = MissionContext(drone, log=lambda text, flush=True: print(text, flush=flush))
    t, legs = ctx.telemetry, ctx.mg
    ground_z = float(GaitEngine(load_robot(), load_gait()).standing_feet()[:, 2].mean())
    obj = tuple(args.object_ne)
    async with legs:
        say("waiting for a healthy vehicle")
        await ctx.run_step(Step("wait_healthy", {"timeout_s": 60.0}))
        here, yaw = await still_pose(t)
        origin = here
        obj = (origin[0] + obj[0], origin[1] + obj[1])
        spot = stand_at(obj, yaw)
        far = math.dist(here, spot)
        if far > WALK_MAX_M:
            say(f"the object is {far:.1f} m away (over {WALK_MAX_M} m): fly beside it")
            await ctx.run_step(Step("arm"))
            await ctx.run_step(Step("takeoff", {"altitude_m": ALTITUDE_M}))
            await ctx.run_step(Step("fly", {"north_m": spot[0] - here[0], "east_m": spot[1] - here[1]}))
            await ctx.run_step(Step("land"))
        for _ in range(PLACE_TRIES):
            here, yaw = await still_pose(t)
            x, y = in_body(obj, here, yaw)
            off = (x - GRASP_POINT_BODY_M[0], y - GRASP_POINT_BODY_M[1])
            if math.hypot(*off) <= PLACE_TOLERANCE_M:
                break
            goal = stand_at(obj, yaw)
            say(f"the object is {math.hypot(*off) * 100:.1f} cm from leg 1's grasp point: walk "
                f"({goal[0] - here[0]:+.3f}, {goal[1] - here[1]:+.3f}) m north, east")
            await legs.walk_to(goal[0], goal[1], accept_m=PLACE_TOLERANCE_M / 2)
        else:
            say(f"could not place the object within {PLACE_TOLERANCE_M * 100:.1f} cm of the grasp point")
            return 1
        top = (x, y, ground_z - args.object_height)
        say(f"grasp the {args.kg:g} kg object with leg 1 at ({top[0]:.3f}, {top[1]:.3f}, {top[2]:.3f}) m body")
        await legs.grasp_object(1, *top, mass_kg=args.kg)
        say("holding: take off with it")
        await ctx.run_step(Step("arm"))
        await ctx.run_step(Step("takeoff", {"altitude_m": ALTITUDE_M}))
        say(f"carry it {args.carry_ne[0]:g} m north, {args.carry_ne[1]:g} m east")
        await ctx.run_step(Step("fly", {"north_m": args.carry_ne[0], "east_m": args.carry_ne[1]}))
        await ctx.run_step(Step("land"))
        say("put it down: release, leg 1 back to the stance, walk away")
        await ctx.run_step(Step("release", {"leg": 1}))
        await legs.limb_return(1)
        await legs.walk(args.walk_away_m, direction_deg=180.0, gait="trot")
        here, _ = await still_pose(t, 0.5)
        say(f"done: the robot stands at ({here[0] - origin[0]:.2f}, {here[1] - origin[1]:.2f}) m "
            "north, east of its start")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connection", default="udpin://0.0.0.0:14540", help="MAVSDK connection (default %(default)s)")
    ap.add_argument("--object-ne", type=float, nargs=2, default=(3.3, 0.4), metavar=("N", "E"),
                    help="the object's centre, m north and east of where the robot starts (default 3.3 0.4: "
                         "the pick_and_place scene's box)")
    ap.add_argument("--object-height", type=float, default=0.05, help="the object's height (m, default 0.05)")
    ap.add_argument("--kg", type=float, default=0.3, help="the object's declared mass (kg, default 0.3)")
    ap.add_argument("--carry-ne", type=float, nargs=2, default=(0.0, 5.0), metavar=("N", "E"),
                    help="how far to carry it, m north and east (default 0 5)")
    ap.add_argument("--walk-away-m", type=float, default=0.42, help="walk this far back after the release (m)")
    args = ap.parse_args(argv)
    try:
        return asyncio.run(mission(args))
    except Exception as exc:        # a step that failed: its reason, and a failed exit
        say(f"FAILED: {type(exc).__name__}: {exc}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
