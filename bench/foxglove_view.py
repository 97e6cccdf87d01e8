"""Benchmark: what the Foxglove view costs the supervisor side, per second of its rate.

The view (companion/foxglove_view.py) runs on the router's thread of the supervisor side; the
200 Hz leg loop is another process and does nothing for it. This prints the CPU time (process
time: the SDK's own threads, which serve the WebSocket and write the MCAP file, included) of one
second of frames at the view's rate, as a share of one core, for a recording alone, a server with
one subscribed client, and both; beside it, the same for the component's own MORPHOGEAR_STATUS at
its rate (the baseline: what the supervisor side already pays for its telemetry). The body is a
stand-in that holds a leg loop tick's state (engine, fresh feedback, servo loads), so the frames
carry every channel.

Run: ``python bench/foxglove_view.py [--seconds S] [--rate-hz HZ]`` (needs the [foxglove] extra;
the client needs ``websockets``). Figures taken while other processes load the machine are noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from companion import foxglove_view as fv
from companion.component import CompanionComponent
from companion.router import Router
from companion.servo.interfaces import JointFeedback, ServoHealth
from companion.supervisor import Supervisor
from foundation import protocol as P
from foundation.params import load_robot


class FakeBody:
    """What the component reads of the leg loop's BodyProxy, as one tick leaves it."""

    def __init__(self):
        self.robot = load_robot()
        self.engine = SimpleNamespace(status=SimpleNamespace(
            state="walking", gait="trot", phase=0.4, cycle=2, cycles_total=5,
            contacts=np.array([True, False, True, False]), joints_rad=np.full((4, 3), -0.4)))
        self.feedback = JointFeedback(time_s=0.0, legs_rad=np.full((4, 3), -0.4), grippers_rad=np.zeros(4))
        self.health = {s.id: ServoHealth(s.id, 12.0, 40.0, 0.1, 0) for s in self.robot.servos}

    def execute(self, action):
        pass


def _cpu_per_second(fn, calls: int, rate_hz: float) -> float:
    """Process CPU seconds per second of calls at ``rate_hz`` (calls made back to back; the SDK's
    threads finish their share during a settle time counted with them)."""
    t0 = time.process_time()
    for _ in range(calls):
        fn()
    time.sleep(0.2)
    return (time.process_time() - t0) / (calls / rate_hz)


def _idle_cpu(seconds: float) -> float:
    t0 = time.process_time()
    time.sleep(seconds)
    return (time.process_time() - t0) / seconds


def _client(port: int, stop: threading.Event, got: list) -> None:
    import websockets

    async def run():
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            while not stop.is_set():
                try:
                    m = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(m, str) and json.loads(m)["op"] == "advertise":
                    ids = [c["id"] for c in json.loads(m)["channels"]]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": i, "channelId": i} for i in ids]}))
                elif not isinstance(m, str):
                    got.append(len(m))
    asyncio.run(run())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of frames per case (default 10)")
    ap.add_argument("--rate-hz", type=float, default=fv.VIEW_RATE_HZ, help="view rate (default 20)")
    args = ap.parse_args()
    calls = int(args.seconds * args.rate_hz)
    body = FakeBody()
    comp = CompanionComponent(Supervisor(), body)
    comp.ground_pose = lambda: (P.GroundPose(1.0, 2.0, 0.3, 0.02), None)
    status_calls = int(args.seconds * P.STATUS_RATE_HZ)
    base = _cpu_per_second(comp._send_status, status_calls, P.STATUS_RATE_HZ)
    print(f"baseline: MORPHOGEAR_STATUS at {P.STATUS_RATE_HZ:g} Hz costs {100 * base:.2f} % of a core")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, port, mcap in (("recording (--mcap)", None, Path(tmp) / "a.mcap"),
                                 ("server, 1 client (--foxglove)", 0, None),
                                 ("server, 1 client, and recording", 0, Path(tmp) / "b.mcap")):
            view = fv.FoxgloveView(comp, Router(), body.robot, port=port, mcap_path=mcap, rate_hz=args.rate_hz)
            stop, got, th = threading.Event(), [], None
            if port is not None:
                th = threading.Thread(target=_client, args=(view.port, stop, got), daemon=True)
                th.start()
                deadline = time.monotonic() + 5.0
                while not got and time.monotonic() < deadline:
                    view.tick()
                    time.sleep(0.05)
            idle = _idle_cpu(1.0)            # the client thread's own polling, taken off below
            cost = _cpu_per_second(view.tick, calls, args.rate_hz) - idle
            stop.set()
            if th is not None:
                th.join(2.0)
            view.close()
            size = mcap.stat().st_size if mcap is not None else 0
            rows.append((name, cost, len(got), size))
    print(f"Foxglove view at {args.rate_hz:g} Hz, {calls} frames a case, CPU per second of view "
          "(process time, the SDK's threads included):")
    for name, cost, msgs, size in rows:
        extra = f", client got {msgs} messages" if msgs else ""
        extra += f", MCAP {size / args.seconds / 1024:.0f} KiB/s" if size else ""
        print(f"  {name:<34} {100 * cost:6.2f} % of a core ({cost / base if base else float('nan'):5.1f} x the "
              f"status message's){extra}")


if __name__ == "__main__":
    main()
