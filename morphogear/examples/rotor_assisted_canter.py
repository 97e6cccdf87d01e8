#!/usr/bin/env python3
"""Rotor-assisted canter with MAVSDK: the rotors carry 40 % of the weight while the robot canters 1 m.

The paper's canter sways as the body's weight swings between the legs; its future work is to
steady it with the rotors. Here the companion does that on request: ROTOR_ASSIST sets the share
of the weight the rotors carry, and the next WALK spins them up first (the companion switches
the FC to GUIDED_NOGPS, arms it and streams SET_ATTITUDE_TARGET: level, with the thrust for the
share), walks, then spins down and disarms. With the rotors carrying at least
``straight_canter_min_weight_fraction`` (params_data/assist.toml, 0.25) the companion walks the
straight-body canter (``canter_assisted``: the canter's legs, no zig-zag); ``--plan paper`` asks
for the paper's zig-zag plan as it is (WALK param6 = 1). Run it against the simulated vehicle
(``morphogear sim`` + ``morphogear companion``) or the robot::

    python -m morphogear.examples.rotor_assisted_canter [--connection udpin://0.0.0.0:14540] [--assist 0.4]
        [--plan auto|paper]

It prints what the FC reported during the walk (armed, flight mode, battery current: the rotors'
share of the weight shows there; the body's roll and pitch; how far its own position estimate
left the straight line) and what the companion said.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from morphogear.client import CommandDenied, CommandFailed, MorphoGearClient, mavsdk_connection
from morphogear.mission import vehicle_ready, wait_for


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)


async def watch(telemetry, samples: list, stop: asyncio.Event) -> None:
    """Sample what the FC reports every 0.25 s: (armed, flight mode, battery current A)."""
    while not stop.is_set():
        try:
            battery = await telemetry.battery()
            mode = await telemetry.flight_mode()
            samples.append((await telemetry.armed(), getattr(mode, "name", str(mode)),
                            float(battery.current_battery_a)))
        except Exception as exc:      # telemetry not there yet: keep sampling
            samples.append((None, f"error: {exc}", float("nan")))
        await asyncio.sleep(0.25)


async def attitude(telemetry, legs, out: list, stop: asyncio.Event) -> None:
    """Roll and pitch (deg) from the FC's ATTITUDE stream while the legs are under way
    (the companion's walked distance above 1 cm: the spin-up and the last stand are left out)."""
    async for a in telemetry.subscribe_attitude_euler():
        if stop.is_set():
            break
        st = legs.status
        if st is not None and 0.01 < st.walked_m and st.progress_pct < 100:
            out.append((a.roll_deg, a.pitch_deg))


async def track(telemetry, legs, out: list, stop: asyncio.Event) -> None:
    """The FC's local position (north, east) and heading while the legs are under way."""
    heading = {"deg": None}

    async def hdg():
        async for h in telemetry.subscribe_heading():
            heading["deg"] = h.heading_deg
            if stop.is_set():
                break

    task = asyncio.create_task(hdg())
    try:
        async for pv in telemetry.subscribe_position_velocity_ned():
            if stop.is_set():
                break
            st = legs.status
            if st is not None and 0.01 < st.walked_m and st.progress_pct < 100 and heading["deg"] is not None:
                out.append((pv.position.north_m, pv.position.east_m, heading["deg"]))
    finally:
        task.cancel()


def off_line_cm(samples: list) -> str:
    """Largest and RMS distance of the FC's positions from the line through the first along its
    first heading (the walk is straight ahead)."""
    if len(samples) < 10:
        return "too few position samples"
    n0, e0, h0 = samples[0]
    un, ue = math.cos(math.radians(h0)), math.sin(math.radians(h0))
    d = [abs(-(n - n0) * ue + (e - e0) * un) for n, e, _ in samples]
    rms = math.sqrt(sum(v * v for v in d) / len(d))
    return f"max {100 * max(d):.1f} cm, RMS {100 * rms:.1f} cm ({len(samples)} samples)"


def sway_deg(samples: list) -> str:
    if len(samples) < 10:
        return "too few attitude samples"
    import statistics

    rms = [statistics.pstdev(axis) for axis in zip(*samples, strict=True)]
    return f"roll {rms[0]:.2f} / pitch {rms[1]:.2f} deg RMS about the mean ({len(samples)} samples)"


async def run(connection: str, assist: float, distance_m: float, plan: str = "auto") -> int:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(connection)
    drone = await mavsdk.first_autopilot(timeout_s=30.0)
    if drone is None:
        say(f"no autopilot on {connection}")
        return 1
    telemetry = TelemetryAsync(drone)
    try:
        async with MorphoGearClient(drone) as legs:
            say("waiting for a healthy vehicle")
            if not await wait_for(lambda: vehicle_ready(telemetry), 60.0):
                say(f"not healthy: {await telemetry.health()}")
                return 1
            say(f"rotor assist {assist:.2f} of the weight (spins up with the next walk)" if assist > 0
                else "rotor assist off: the legs alone (the baseline to compare with)")
            try:
                await legs.rotor_assist(assist)
            except CommandDenied as exc:
                say(f"refused: {exc.reason}")
                return 1
            samples: list = []
            stop = asyncio.Event()
            watcher = asyncio.create_task(watch(telemetry, samples, stop))
            angles: list = []
            leveller = asyncio.create_task(attitude(telemetry, legs, angles, stop))
            positions: list = []
            tracker = asyncio.create_task(track(telemetry, legs, positions, stop))
            say(f"canter {distance_m:g} m forward"
                + (" (the paper's zig-zag plan, as asked)" if plan == "paper" else ""))
            t0 = time.monotonic()
            try:
                await legs.walk(distance_m, direction_deg=0.0, gait="canter", as_asked=plan == "paper")
                ok = True
            except (CommandDenied, CommandFailed) as exc:
                say(f"walk did not complete: {exc.reason}")
                ok = False
            walk_s = time.monotonic() - t0
            say("rotor assist off")
            await legs.rotor_assist(0.0, enabled=False)
            disarmed = await wait_for(lambda: _not(telemetry.armed), 15.0)
            stop.set()
            await watcher
            leveller.cancel()
            tracker.cancel()
            armed = [s for s in samples if s[0]]
            peak_a = max((s[2] for s in samples if s[2] == s[2]), default=float("nan"))
            modes = sorted({s[1] for s in armed})
            say(f"walk {'completed' if ok else 'FAILED'} in {walk_s:.1f} s; walked "
                f"{legs.status.walked_m if legs.status else float('nan'):.2f} m (companion's count)")
            say(f"FC armed in {len(armed)} of {len(samples)} samples, flight modes while armed: {modes} "
                "(MAVSDK has no name for ArduPilot's GUIDED_NOGPS); "
                f"peak battery current {peak_a:.1f} A (idle 1 A, hover 34 A)")
            said = [t for t in legs.texts if t.startswith("walk canter")]
            say(f"plan walked: {said[-1].split(' ')[1] if said else 'unknown'}")
            say(f"body sway while walking (FC ATTITUDE): {sway_deg(angles)}")
            say(f"off the straight line (FC LOCAL_POSITION_NED): {off_line_cm(positions)}")
            say("disarmed after the walk" if disarmed else "STILL ARMED after the walk")
            say("companion said: " + " | ".join(t for t in legs.texts if "rotor" in t or "walk" in t)[-400:])
            return 0 if ok and disarmed else 1
    finally:
        mavsdk.destroy()


async def _not(pred) -> bool:
    return not await pred()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connection", default="udpin://0.0.0.0:14540", type=mavsdk_connection,
                    help="the companion's script endpoint for MAVSDK, udpin:HOST:PORT or udpin://HOST:PORT, "
                         "tcp:HOST:PORT or tcpout://HOST:PORT (default udpin://0.0.0.0:14540)")
    ap.add_argument("--assist", type=float, default=0.4, help="weight fraction the rotors carry (default 0.4)")
    ap.add_argument("--distance", type=float, default=1.0, help="canter distance, m (default 1)")
    ap.add_argument("--plan", choices=("auto", "paper"), default="auto",
                    help="auto: the companion picks the straight-body canter when the assist allows it; "
                    "paper: the paper's zig-zag canter plan as it is")
    args = ap.parse_args()
    return asyncio.run(run(args.connection, args.assist, args.distance, args.plan))


if __name__ == "__main__":
    sys.exit(main())
