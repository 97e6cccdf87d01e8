#!/usr/bin/env python3
"""Land-and-walk with MAVSDK: fly, land on the legs, walk, walk a corner, grasp, fly home.

Run it against the simulated vehicle (``morphogear sim`` + ``morphogear companion``, or
``morphogear demo`` which starts both and runs this same mission) or against the robot, where
the companion routes MAVLink to UDP 14540::

    python -m morphogear.examples.land_and_walk [--connection udpin://0.0.0.0:14540]

Flight uses MAVSDK's own action and telemetry plugins, the grippers MAVSDK's gripper plugin
(MAV_CMD_DO_GRIPPER, answered by the companion), and walking and the limb the small
``morphogear.client.MorphoGearClient`` (the companion's documented commands).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.gripper import GripperAsync, GripperError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from morphogear.client import MorphoGearClient, mavsdk_connection
from morphogear.mission import M_PER_DEG_LAT, arm_from_ground, vehicle_ready, wait_for


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)


async def mission(connection: str) -> int:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(connection)
    drone = await mavsdk.first_autopilot(timeout_s=30.0)
    if drone is None:
        say(f"no autopilot on {connection}")
        return 1
    action, telemetry, gripper = ActionAsync(drone), TelemetryAsync(drone), GripperAsync(drone)
    try:
        async with MorphoGearClient(drone) as legs:
            say("waiting for a healthy vehicle")
            if not await wait_for(lambda: vehicle_ready(telemetry), 60.0):
                say(f"not healthy: {await telemetry.health()}")
                return 1

            async def altitude_is(alt_m: float):
                return abs((await telemetry.position()).relative_altitude_m - alt_m) < 0.3

            async def on_ground_disarmed():
                return not await telemetry.armed() and not await telemetry.in_air()

            say("arm and take off to 3 m")
            await action.arm()
            await action.set_takeoff_altitude(3.0)
            await action.takeoff()
            await wait_for(lambda: altitude_is(3.0), 30.0)

            say("fly 5 m north")
            here = await telemetry.position()
            await action.goto_location(here.latitude_deg + 5.0 / M_PER_DEG_LAT, here.longitude_deg,
                                       here.absolute_altitude_m, 0.0)
            start = (await telemetry.position_velocity_ned()).position

            async def arrived():
                p = (await telemetry.position_velocity_ned()).position
                return math.hypot(p.north_m - start.north_m - 5.0, p.east_m - start.east_m) < 0.5
            await wait_for(arrived, 60.0)

            say("land on the legs (auto-disarm)")
            await action.land()
            if not await wait_for(on_ground_disarmed, 60.0):
                say("did not land")
                return 1

            say("walk 1 m forward with the trot")
            await legs.walk(1.0, direction_deg=0.0, gait="trot")

            say("walk a corner on the ground estimate: 0.21 m right, then 0.21 m forward (WALK_TO)")
            origin = await legs.walk_path([(0.0, 0.21), (0.21, 0.21)], gait="trot",
                                          on_waypoint=lambda i, ne: say(f"waypoint {i + 1} reached: "
                                                                        f"({ne[0]:.2f}, {ne[1]:.2f}) m NED"))
            say(f"path walked from ({origin[0]:.2f}, {origin[1]:.2f}) m NED")

            say("close gripper 1 in the air beside the robot and open it again")
            await legs.limb_move(1, 0.36, 0.36, 0.30)
            try:
                # the companion answers the grab with what the servo shows: on nothing, FAILED
                await gripper.grab(1)
                say("gripper 1 holds something")
            except GripperError as exc:
                say(f"gripper 1: {exc}")
            await gripper.release(1)
            await asyncio.sleep(1.0)
            await legs.limb_return(1)

            say("legs to the landing-gear pose, take off, return to launch")
            await legs.prepare_takeoff()
            await arm_from_ground(action, telemetry)       # from LAND: hold first, as MAVSDK does
            await action.takeoff()
            await wait_for(lambda: altitude_is(3.0), 30.0)
            await action.return_to_launch()
            if not await wait_for(on_ground_disarmed, 120.0):
                say("did not land at home")
                return 1
            say("mission complete: landed and disarmed")
            return 0
    finally:
        mavsdk.destroy()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connection", default="udpin://0.0.0.0:14540", type=mavsdk_connection,
                    help="the companion's script endpoint for MAVSDK, udpin:HOST:PORT or udpin://HOST:PORT, "
                         "tcp:HOST:PORT or tcpout://HOST:PORT (default udpin://0.0.0.0:14540)")
    args = ap.parse_args()
    return asyncio.run(mission(args.connection))


if __name__ == "__main__":
    sys.exit(main())
