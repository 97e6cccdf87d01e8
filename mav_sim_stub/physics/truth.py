"""The world's truth on a UDP socket, for tests and tools: where the body, its feet and every
object are, straight from the physics (``morphogear sim --truth udpout:HOST:PORT``).

Nothing on the robot sees this: it is the referee's view. Each datagram is one JSON object,
sampled between physics steps (never torn) every ``1 / rate_hz`` of simulated time::

    {"t": 12.345,                          # simulated time, s
     "body": [n, e, d, qw, qx, qy, qz],     # body origin (NED, m) and attitude (FRD -> NED)
     "tilt_deg": 0.4,                      # body's down axis from the vertical
     "feet_n": [25.1, 26.0, 24.8, 25.5],   # normal force of the ground on each foot (N)
     "objects": {"box": [n, e, d, qw, qx, qy, qz]},
     "held": [["box"], [], [], []]}        # the objects each leg's fingers touch
"""

from __future__ import annotations

import json
import math
import socket

from companion.links import parse_address


class TruthStream:
    """Physics hook ``(time_s, dt_s)`` sending the world's truth to ``address`` (udpout).

    Raises (on construction):
        ValueError: an address that is not udpout:HOST:PORT, a rate outside (0, 200] Hz.
    """

    def __init__(self, vehicle, address: str, *, rate_hz: float = 20.0):
        addr = parse_address(address)
        if addr.kind != "udpout":
            raise ValueError(f"--truth needs udpout:HOST:PORT, got {address!r}")
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 200):
            raise ValueError(f"truth rate must be in (0, 200] Hz, got {rate_hz!r}")
        self.vehicle = vehicle
        self.period_s = 1.0 / rate_hz
        self._next_s = 0.0
        self._dest = (addr.host, addr.port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.sent = 0

    def sample(self) -> dict:
        """The truth now, as the datagram carries it."""
        v = self.vehicle
        pos, quat = v.pose_ned()
        return {"t": round(v.time_s, 4),
                "body": [round(float(x), 5) for x in (*pos, *quat)],
                "tilt_deg": round(math.degrees(v.tilt_rad()), 3),
                "feet_n": [round(float(f), 2) for f in v.foot_forces_n()],
                "objects": {name: [round(float(x), 5) for x in (*p, *q)]
                            for name, (p, q) in v.object_poses_ned().items()},
                "held": [sorted(h) for h in v.gripper_contacts()]}

    def __call__(self, time_s: float, dt_s: float) -> None:
        if time_s + 1e-9 < self._next_s:
            return
        self._next_s = max(self._next_s + self.period_s, time_s)
        try:
            self._sock.sendto(json.dumps(self.sample()).encode(), self._dest)
            self.sent += 1
        except OSError:          # nobody listening yet: the truth is fire and forget
            pass

    def close(self) -> None:
        self._sock.close()
