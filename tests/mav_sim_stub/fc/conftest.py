"""Fixtures for the FC stub tests: an in-process FC on the rigid body, a served stub, and a
small MAVLink 2 client over a real TCP socket (pymavlink framing, GCS ids 255/190)."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.params import load_robot
from mav_sim_stub.fc.firmware import FlightController
from mav_sim_stub.fc.params_store import FcParams
from mav_sim_stub.fc.runner import SimLoop
from mav_sim_stub.fc.server import RealTimeServer
from mav_sim_stub.rigid_body import RigidBodyVehicle


@pytest.fixture(scope="session")
def robot():
    return load_robot()


def build(robot, **overrides):
    """(fc, vehicle, loop) on a fresh rigid body, FC params = defaults + overrides."""
    veh = RigidBodyVehicle(robot)
    fc = FlightController(veh, FcParams.load(**overrides), robot=robot)
    return fc, veh, SimLoop(fc, veh)


@pytest.fixture
def make_fc(robot):
    def _make(**overrides):
        return build(robot, **overrides)
    return _make


class Stub:
    def __init__(self, server: RealTimeServer):
        self.server = server
        self.fc = server.fc
        self.port = server.endpoints[0].port


@pytest.fixture
def stub(robot, request):
    """The stub served on TCP, at the test module's ``STUB_SPEED`` times real time (default 1)."""
    fc, veh, loop = build(robot)
    server = RealTimeServer(loop, ["tcp:127.0.0.1:0"], speed=getattr(request.module, "STUB_SPEED", 1.0))
    server.start()
    try:
        yield Stub(server)
    finally:
        server.stop()


class WireClient:
    """A GCS on a TCP socket: sends pymavlink messages, collects what arrives."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.received: list = []
        self.raw = bytearray()

    def write(self, data: bytes) -> None:      # pymavlink file interface
        self.sock.sendall(data)

    def send(self, msg) -> None:
        self.mav.send(msg)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def pump(self) -> None:
        try:
            data = self.sock.recv(65536)
        except (TimeoutError, BlockingIOError):
            return
        if not data:
            raise ConnectionError("stub closed the connection")
        self.raw += data
        for m in self.mav.parse_buffer(data) or []:
            self.received.append(m)

    def recv_match(self, mtype: str, timeout: float = 3.0, cond=None, since: int = 0):
        """First message of that type (after index ``since``) satisfying cond, else None."""
        deadline = time.monotonic() + timeout
        i = since
        while True:
            while i < len(self.received):
                m = self.received[i]
                i += 1
                if m.get_type() == mtype and (cond is None or cond(m)):
                    return m
            if time.monotonic() > deadline:
                return None
            self.pump()

    def mark(self) -> int:
        self.pump()
        return len(self.received)

    def command_long(self, command: int, *params: float, confirmation: int = 0, timeout: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        since = self.mark()
        self.send(self.mav.command_long_encode(1, 1, command, confirmation, *p))
        return self.recv_match("COMMAND_ACK", timeout, lambda m: m.command == command, since)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def client_factory():
    made = []

    def _make(port: int, sysid: int = 255, compid: int = 190) -> WireClient:
        c = WireClient(port, sysid, compid)
        made.append(c)
        return c
    try:
        yield _make
    finally:
        for c in made:
            c.close()


@pytest.fixture
def client(stub):
    c = WireClient(stub.port)
    try:
        yield c
    finally:
        c.close()
