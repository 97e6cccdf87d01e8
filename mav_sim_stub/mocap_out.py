"""A motion-capture stand-in for the real-time sim: the MuJoCo body's truth pose, with a little
noise, sent as ``ATT_POS_MOCAP`` over UDP (``morphogear sim --mocap udpout:HOST:PORT``).

On the robot a mocap bridge (Vicon, OptiTrack) sends the companion ATT_POS_MOCAP or
VISION_POSITION_ESTIMATE on its ground-station endpoint; here the sim does it, from the physics
thread (a physics hook: the pose is sampled between steps, never torn), at ``rate_hz``. The
noise is :class:`mav_sim_stub.physics.mocap.MocapSource`'s (0.3 mm, 0.05 deg by default).
"""

from __future__ import annotations

import math
import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.links import parse_address
from mav_sim_stub.physics.mocap import MocapSource, vehicle_pose_fn

MOCAP_SYSID = 245            # a ground computer, not the vehicle (the companion takes any sender)
MOCAP_COMPID = 197           # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY


class MocapStream:
    """Physics hook that sends the vehicle's pose as ATT_POS_MOCAP to ``address`` (udpout)."""

    def __init__(self, vehicle, address: str, *, rate_hz: float = 50.0, position_sigma_m: float = 0.0003,
                 seed: int = 0):
        addr = parse_address(address)
        if addr.kind != "udpout":
            raise ValueError(f"--mocap needs udpout:HOST:PORT, got {address!r}")
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 200):
            raise ValueError(f"mocap rate must be in (0, 200] Hz, got {rate_hz!r}")
        self.source = MocapSource(vehicle_pose_fn(vehicle), rate_hz=rate_hz, position_sigma_m=position_sigma_m,
                                  seed=seed)
        self.period_s = 1.0 / rate_hz
        self._next_s = 0.0
        self._dest = (addr.host, addr.port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._mav = mavlink.MAVLink(None, srcSystem=MOCAP_SYSID, srcComponent=MOCAP_COMPID)
        self.sent = 0

    def __call__(self, time_s: float, dt_s: float) -> None:
        if time_s + 1e-9 < self._next_s:
            return
        self._next_s = max(self._next_s + self.period_s, time_s)
        p = self.source.sample()
        msg = self._mav.att_pos_mocap_encode(int(p.time_s * 1e6), [float(v) for v in p.quaternion_wxyz],
                                             float(p.position_ned_m[0]), float(p.position_ned_m[1]),
                                             float(p.position_ned_m[2]))
        try:
            self._sock.sendto(msg.pack(self._mav), self._dest)
            self.sent += 1
        except OSError:          # nobody listening yet: mocap is fire and forget
            pass

    def close(self) -> None:
        self._sock.close()
