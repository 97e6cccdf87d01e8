"""Fuzz targets shared by the CI property tests (``tests/fuzz/test_fuzz_*.py``) and the long
run (``bench/fuzz.py``). Each target is built once around the real parts (router + companion
component on real sockets, the FC stub's server on a real UDP socket, the Dynamixel emulator
on a real pty, the companion's driver against it) and its :meth:`run` feeds one input and
checks the properties:

* no exception escapes (a firmware exception the FC server catches counts as one);
* nothing moves because of garbage: unless an independent oracle finds a valid (CRC-checked,
  and where required signed) command frame / write packet in the input, no command reaches
  the FC or the companion's executor, the FC does not arm, and no servo's goal, torque, id or
  baud register changes;
* the next valid frame after the input is still understood.

A failed property raises AssertionError naming it.
"""

from __future__ import annotations

import random
import socket
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.signing import EndpointSigning, key_from_passphrase, now_timestamp_10us

CORPUS_DIR = Path(__file__).resolve().parent / "corpus"
KEY = key_from_passphrase("morphogear-fuzz")
COMMAND_IDS = frozenset({mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT,
                         mavlink.MAVLINK_MSG_ID_SET_MODE})
PROBE_FRAMES = 15      # 15 x 21-byte heartbeats: more than one maximal MAVLink frame (280 bytes)


def corpus(kind: str) -> list[bytes]:
    """The committed seed inputs of one kind (``mavlink``, ``dxl_p1``, ``dxl_p2``, ``dxl_reply``)."""
    return [p.read_bytes() for p in sorted((CORPUS_DIR / kind).glob("*.bin"))]


def mutate(data: bytes, rng: random.Random, pool: list[bytes]) -> bytes:
    """One to four random edits: bit flips, byte sets, truncation, insertions, splices."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(6)
        if op == 0 and buf:
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1 and buf:
            buf[rng.randrange(len(buf))] = rng.choice((0x00, 0xFF, 0xFD, 0xFE, rng.randrange(256)))
        elif op == 2 and buf:
            del buf[rng.randrange(len(buf)):]
        elif op == 3:
            i = rng.randrange(len(buf) + 1)
            buf[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 4 and pool:
            buf += rng.choice(pool)
        elif op == 5 and buf:
            i = rng.randrange(len(buf))
            del buf[i:i + rng.randint(1, 8)]
    return bytes(buf[:4096])


# ---------------------------------------------------------------------------------------------
# MAVLink oracles: independent of the parsers under test (every offset is tried)


def valid_frames_anywhere(data: bytes) -> list:
    """Every CRC-valid frame of a known id that starts at any offset of ``data``."""
    out = []
    for i, b in enumerate(data):
        if b not in (0xFD, 0xFE):
            continue
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        try:
            m = p.parse_char(data[i:i + 280])
        except Exception:  # noqa: BLE001 - oracle: unparsable means "no frame here"
            continue
        if m is not None and m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN_") \
                and m.get_msgbuf()[1] <= type(m).unpacker.size:     # MAVLink C's length rule
            out.append(m)
    return out


def _signed_ok(raw: bytes) -> bool:
    return EndpointSigning(KEY, require_inbound=True).verify(bytes(raw)) is None


class _Sink:
    """A UDP socket the router's udpout endpoints send to (drained, never read for asserts)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]

    def drain(self) -> None:
        while True:
            try:
                self.sock.recv(65536)
            except BlockingIOError:
                return

    def close(self) -> None:
        self.sock.close()


class _RecordingExecutor:
    def __init__(self):
        self.actions = []

    def execute(self, action) -> None:
        self.actions.append(action)


class RouterTarget:
    """The companion's read path: ``Router.feed`` on real endpoints with the real companion
    component attached: ``scripts``, ``gcs`` (requires signing with :data:`KEY`) and ``fc`` on
    udpout sockets (datagrams), ``stream`` on one end of a socketpair (a byte stream: a partial
    frame waits for the next bytes), ``legacy`` forwarding unknown message ids
    (``forward_unknown``)."""

    name = "router"
    ROTATION = ("scripts", "gcs", "fc", "stream", "legacy")

    def __init__(self):
        from companion.component import CompanionComponent
        from companion.links import SocketLink
        from companion.router import Router

        self.sinks = {n: _Sink() for n in ("fc", "scripts", "gcs", "legacy")}
        self.router = Router()
        self.executor = _RecordingExecutor()
        self.component = CompanionComponent(executor=self.executor, fc_timeout_s=1e9, gcs_timeout_s=1e9)
        self.component.attach(self.router)   # not started: the caller is the loop thread
        self.eps = {n: self.router.add_endpoint(n, f"udpout:127.0.0.1:{self.sinks[n].port}",
                                                signing=EndpointSigning(KEY) if n == "gcs" else None,
                                                forward_unknown=n == "legacy")
                    for n in ("fc", "scripts", "gcs", "legacy")}
        self._pair = socket.socketpair()
        self._pair[1].setblocking(False)
        self.eps["stream"] = self.router.add_endpoint("stream", SocketLink(self._pair[0], "fuzz"))
        self.probe_mav = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
        self.signer = mavlink.MAVLink(None, srcSystem=78, srcComponent=1)
        self.signer.signing.secret_key = KEY
        self.signer.signing.sign_outgoing = True
        self.signer.signing.timestamp = now_timestamp_10us()
        self.inputs = 0

    def _probe(self, signed: bool) -> bytes:
        mav = self.signer if signed else self.probe_mav
        return b"".join(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav) for _ in range(PROBE_FRAMES))

    def run(self, data: bytes) -> None:
        self.inputs += 1
        name = self.ROTATION[self.inputs % len(self.ROTATION)]
        ep = self.eps[name]
        fc_tx0, local0 = self.eps["fc"].stats.tx_frames, self.router.local_tx_frames
        acts0 = len(self.executor.actions)
        rx0, fwd0 = ep.stats.rx_frames, ep.stats.unknown_forwarded
        seen0 = set(ep.seen)
        self.router.feed(ep, data)
        self.router.run_once(0.0)            # queued sends and due timers, as the loop would
        valid = valid_frames_anywhere(data)
        if name == "gcs":
            valid = [m for m in valid if _signed_ok(m.get_msgbuf())]
        # frames accepted can only be valid ones found by the oracle, or (on the endpoint that
        # asks for them) frames of ids this build does not know, forwarded unchecked
        unknown = ep.stats.unknown_forwarded - fwd0
        if name != "legacy":
            assert unknown == 0, "an unknown-id frame was forwarded from an endpoint that drops them"
        assert ep.stats.rx_frames - rx0 - unknown <= len(valid), "a frame that is not valid was accepted"
        learned = ep.seen - seen0
        assert learned <= {(m.get_srcSystem(), m.get_srcComponent()) for m in valid}, \
            f"learned {learned} from frames that were not valid"
        if not any(m.get_msgId() in COMMAND_IDS for m in valid):
            assert len(self.executor.actions) == acts0, "garbage made the companion act"
            if name != "fc":
                forwarded = (self.eps["fc"].stats.tx_frames - fc_tx0) - (self.router.local_tx_frames - local0)
                assert forwarded <= len(valid) + unknown, "garbage forwarded to the FC"
        # the next valid frames are understood (the parser resyncs after the garbage; on the
        # stream a partial frame at the input's end takes the probe's first bytes, and the
        # bytes after its start are rescanned once it fails)
        rx1 = ep.stats.rx_frames
        self.router.feed(ep, self._probe(signed=name == "gcs"))
        assert ep.stats.rx_frames - rx1 >= PROBE_FRAMES, \
            f"only {ep.stats.rx_frames - rx1} of {PROBE_FRAMES} valid frames understood after the input"
        assert ep.scanner.pending_bytes == 0, "the probe's frames left a partial frame behind"
        for s in self.sinks.values():
            s.drain()
        while True:
            try:
                self._pair[1].recv(65536)
            except BlockingIOError:
                break

    def close(self) -> None:
        self.router.stop()
        for s in self.sinks.values():
            s.close()
        self._pair[1].close()


class FcServerTarget:
    """The FC stub's byte path: a datagram on its real UDP endpoint, read by
    ``RealTimeServer._read`` (parse, ``fc.handle``, replies); the server is not started, this
    thread is its loop."""

    name = "fc_server"

    def __init__(self):
        from foundation.params import load_robot
        from mav_sim_stub.fc.firmware import FlightController
        from mav_sim_stub.fc.runner import SimLoop, run_lockstep
        from mav_sim_stub.fc.server import RealTimeServer
        from mav_sim_stub.rigid_body import RigidBodyVehicle

        robot = load_robot()
        veh = RigidBodyVehicle(robot)
        self.fc = FlightController(veh, robot=robot)
        self.loop = SimLoop(self.fc, veh)
        run_lockstep(self.loop, 0.2)
        self.server = RealTimeServer(self.loop, ["udpin:127.0.0.1:0"])
        self.link = self.server.links[0]
        self.port = self.server.endpoints[0].port
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.bind(("127.0.0.1", 0))
        self.client.setblocking(False)
        self.probe_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.inputs = 0

    def _deliver(self, data: bytes) -> None:
        import select

        self.client.sendto(data, ("127.0.0.1", self.port))
        assert select.select([self.link.sock], [], [], 2.0)[0], "datagram not delivered"
        self.server._read(self.link)
        while True:                   # the FC's replies to the client: discard
            try:
                self.client.recv(65536)
            except BlockingIOError:
                break

    def run(self, data: bytes) -> None:
        self.inputs += 1
        if not data:
            return
        armed0, mode0 = self.fc.armed, self.fc.mode
        rx0 = self.link.rx_messages
        self._deliver(data[:65000])
        errors = {k: v for k, v in self.fc.dropped.items() if k.startswith("handler_error")}
        assert not errors, f"firmware raised on parsed input: {errors}"
        valid = valid_frames_anywhere(data)
        assert self.link.rx_messages - rx0 <= len(valid), "a frame that is not valid was accepted"
        if not any(m.get_msgId() in COMMAND_IDS for m in valid):
            assert (self.fc.armed, self.fc.mode) == (armed0, mode0), "garbage changed arming or mode"
        rx1 = self.link.rx_messages
        probe = b"".join(self.probe_mav.heartbeat_encode(6, 8, 0, 0, 4).pack(self.probe_mav)
                         for _ in range(PROBE_FRAMES))
        self._deliver(probe)
        assert self.link.rx_messages - rx1 >= PROBE_FRAMES, \
            f"only {self.link.rx_messages - rx1} of {PROBE_FRAMES} valid frames understood after the input"
        self.link.out.clear()
        self.fc.outgoing()
        if self.fc.armed:
            self.fc.disarm("fuzz", forced=True)

    def close(self) -> None:
        self.server.stop()
        self.client.close()


# ---------------------------------------------------------------------------------------------
# Dynamixel

WATCHED_REGISTERS = ("goal_position", "torque_enable", "id", "baud_rate")
WRITE_INSTRUCTIONS = frozenset({0x03, 0x04, 0x05, 0x06, 0x08, 0x83, 0x93})


def valid_dxl_packets_anywhere(data: bytes, protocol: int) -> list[tuple[int, int]]:
    """(id, instruction) of every checksum/CRC-valid instruction packet at any offset."""
    from mav_sim_stub.dynamixel import wire

    out = []
    for i in range(len(data) - 1):
        if data[i] != 0xFF or data[i + 1] != 0xFF:
            continue
        if protocol == 1:
            if i + 4 > len(data):
                continue
            n = data[i + 3]
            raw = data[i:i + 4 + n]
            if n >= 2 and len(raw) == 4 + n and wire.checksum_p1(raw[2:-1]) == raw[-1]:
                out.append((raw[2], raw[4]))
        else:
            if data[i + 2:i + 4] != b"\xfd\x00" or i + 7 > len(data):
                continue
            n = data[i + 5] | (data[i + 6] << 8)
            raw = data[i:i + 7 + n]
            if n >= 3 and len(raw) == 7 + n and wire.crc16(raw[:-2]) == (raw[-2] | raw[-1] << 8):
                out.append((raw[4], wire.unstuff(raw[7:-2])[0]))
    return out


class EmulatorTarget:
    """The emulator's instruction parser and servo execution (``_handle``: parse, execute,
    reply on the real pty), for protocol 1 or 2, on the robot's 16 servos."""

    def __init__(self, protocol: int):
        from foundation.params import load_robot
        from mav_sim_stub.dynamixel import wire
        from mav_sim_stub.dynamixel.emulator import DynamixelBusEmulator

        self.name = f"emulator_p{protocol}"
        self.protocol = protocol
        robot = load_robot()
        self.emu = DynamixelBusEmulator.from_robot(robot, protocol=protocol, wire_time=False)
        self.emu.start()
        import serial

        # a client at the bus's bit rate (servos only hear a master at their baud rate)
        self._client = serial.Serial(self.emu.path, robot.bus.baud, timeout=0)
        self.t = time.monotonic()
        sid = self.emu.servos[0].dxl_id
        addr = self.emu.servos[0].table["present_position"].address
        size = self.emu.servos[0].table["present_position"].size
        if protocol == 2:
            self.probe = wire.packet_p2(sid, 0x02, bytes([addr & 0xFF, addr >> 8, size, 0]))
        else:
            self.probe = wire.packet_p1(sid, 0x02, bytes([addr, size]))
        self.inputs = 0

    def _snapshot(self) -> dict[int, tuple[int, ...]]:
        return {i: tuple(s.get_raw(r) for r in WATCHED_REGISTERS) for i, s in enumerate(self.emu.servos)}

    def run(self, data: bytes) -> None:
        self.inputs += 1
        before = self._snapshot()
        self.t += 1.0                 # past the parser's incomplete-packet timeout
        self.emu._handle(data, self.t)
        n0 = self.emu.stats["instructions"]
        self.t += 1.0
        self.emu._handle(self.probe, self.t)
        # (a stale partial packet in the input may release valid packets behind it, too)
        rx = [raw for d, raw in self.emu.wire_log if d == "rx"]
        assert self.emu.stats["instructions"] > n0 and rx[-1] == self.probe, \
            "the next valid instruction after the input was not understood"
        last = self.emu.wire_log[-1]
        assert last[0] == "tx" and last[1][4 if self.protocol == 2 else 2] == self.probe[4 if self.protocol == 2 else 2], \
            "the probe got no reply"
        valid = valid_dxl_packets_anywhere(data, self.protocol)
        if not any(inst in WRITE_INSTRUCTIONS for _, inst in valid):
            after = self._snapshot()
            moved = [self.emu.servos[i].dxl_id for i in before if before[i] != after[i]]
            assert not moved, f"servos {moved} changed goal/torque/id/baud without a valid write"
        self._drain()

    def _drain(self) -> None:
        self._client.reset_input_buffer()

    def close(self) -> None:
        self._client.close()
        self.emu.stop()


class DriverTarget:
    """The companion driver's reply handling: a real :class:`DynamixelBus` on the emulator's pty,
    where the emulator answers the next feedback read with the fuzz input instead of its status
    packets. ``read_feedback`` must return or raise a typed ServoFault; no goal is written; the
    next read with honest replies succeeds."""

    name = "driver"

    def __init__(self):
        from companion.servo.driver import DynamixelBus
        from foundation.params import load_robot
        from mav_sim_stub.dynamixel.emulator import DynamixelBusEmulator

        robot = load_robot()

        class GarblingEmulator(DynamixelBusEmulator):
            garble: bytes | None = None
            sync_writes = 0

            def _execute(self, ev, baud):
                if getattr(ev, "params", None) is not None and ev.instruction == 0x83:
                    self.sync_writes += 1
                return super()._execute(ev, baud)

            def _maybe_corrupt_reply(self, packet: bytes) -> bytes:
                g = self.garble
                if g is None:
                    return super()._maybe_corrupt_reply(packet)
                self.garble = b""            # the rest of this reply burst: nothing
                return g

        self.emu = GarblingEmulator.from_robot(robot, wire_time=False)
        self.emu.start()
        self.bus = DynamixelBus(robot, self.emu.path, latency_timer_ms=1.0, retries=1)
        self.bus.open()
        self.inputs = 0
        self.faults: dict[str, int] = {}

    def _goals(self) -> list[int]:
        return [s.get_raw("goal_position") for s in self.emu.servos]

    def run(self, data: bytes) -> None:
        from companion.servo.faults import ServoFault

        self.inputs += 1
        goals0 = self._goals()
        writes0 = self._goal_writes()
        self.emu.garble = data
        try:
            self.bus.read_feedback()
        except ServoFault as exc:
            self.faults[type(exc).__name__] = self.faults.get(type(exc).__name__, 0) + 1
        finally:
            self.emu.garble = None
        assert self._goals() == goals0 and self._goal_writes() == writes0, "a goal was written"
        for attempt in range(3):      # honest replies again: the next read is understood
            try:
                self.bus.read_feedback()
                return
            except ServoFault:
                if attempt == 2:
                    raise AssertionError("feedback reads still fail after the garbage") from None

    def _goal_writes(self) -> int:
        return self.emu.sync_writes

    def close(self) -> None:
        self.bus.close()
        self.emu.stop()


def all_targets() -> list:
    return [RouterTarget(), FcServerTarget(), EmulatorTarget(2), EmulatorTarget(1), DriverTarget()]


TARGET_CORPUS = {"router": "mavlink", "fc_server": "mavlink", "emulator_p2": "dxl_p2",
                 "emulator_p1": "dxl_p1", "driver": "dxl_reply"}
