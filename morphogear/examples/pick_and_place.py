"""Pick and carry: go beside an object, grasp it with leg 1, fly it, land, put it down, walk away.

    python -m morphogear.examples.pick_and_place --connection udpin://0.0.0.0:14540 \\
        --object-ne 3.3 0.4 --carry-ne 0 5

against ``morphogear sim --scene pick_and_place`` + ``morphogear companion`` (``morphogear demo
--mission pick_and_place`` starts both and runs this). The object's place is told, not seen
(the robot has no camera): ``--object-ne`` is where its centre stands, m north and east in the FC's local frame (whose
origin is where the robot started), ``--object-height`` its height.

The steps:

1. from where the robot stands, the spot from which leg 1 reaches the object (its grasp point
   beside the body, ``morphogear.mission.grasp_point_body``); farther than
   ``morphogear.mission.PICK_WALK_MAX_M``: take off, fly there and land (the landing gear
   pre-shapes the legs and levels the body); nearer: walk;
2. walk the last centimetres (a body-frame WALK) until the object is within ``PICK_PLACE_M`` of
   the grasp point, by the FC's position and heading averaged over a second;
3. grasp (LIMB_MOVE with the object's declared mass: ``MorphoGearClient.grasp_object``): the
   leg comes down on the object from above and closes; the command ends only once the gripper's
   servo shows it holds (steps 1-3 are the mission step ``pick``: ``MissionContext.pick``);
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

from morphogear.client import mavsdk_connection
from morphogear.mission import MissionContext, Step, still_pose

ALTITUDE_M = 2.0


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)


async def mission(args) -> int:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(args.connection)
    drone = await mavsdk.first_autopilot(timeout_s=30.0)
    if drone is None:
        say(f"no autopilot on {args.connection}")
        return 1
    ctx = MissionContext(drone, log=lambda text, flush=True: print(text, flush=flush))
    async with ctx.mg as legs:
        say("waiting for a healthy vehicle")
        await ctx.run_step(Step("wait_healthy", {"timeout_s": 60.0}))
        origin, _ = await still_pose(ctx.telemetry)
        n, e = args.object_ne
        say(f"pick up the {args.kg:g} kg object at ({n:g}, {e:g}) m north, east with leg 1")
        # beside it (flying there if it is far), the last centimetres walked, then the grasp
        await ctx.pick(1, (n, e), args.object_height, args.kg)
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
        here, _ = await still_pose(ctx.telemetry, 0.5)
        say(f"done: the robot stands at ({here[0] - origin[0]:.2f}, {here[1] - origin[1]:.2f}) m "
            f"north, east of where it began ({math.dist(here, origin):.2f} m away)")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connection", default="udpin://0.0.0.0:14540", type=mavsdk_connection,
                    help="MAVSDK connection, udpin:HOST:PORT or udpin://HOST:PORT, tcp:HOST:PORT or "
                         "tcpout://HOST:PORT (default %(default)s)")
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
