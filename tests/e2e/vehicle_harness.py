"""A real vehicle for end-to-end drills: ``morphogear sim`` + ``morphogear companion`` as
processes (``morphogear.commands.demo_cmd.start_vehicle``) and a pymavlink script on the
companion's scripts endpoint (UDP), which is how a mission script or a test talks to the robot.

:class:`VehicleLink` runs a reader thread that keeps what the vehicle said, each with the
monotonic time it arrived: the companion's STATUSTEXTs, acks and NAMED_VALUE_FLOATs, the FC's
heartbeat (armed, mode), landed state, position, attitude, battery and PARAM_VALUEs. A test
sends commands, sets SIM_* params on the FC through the companion's router, and waits for what
it expects with generous timeouts (a loaded 2-core machine runs these).

Nothing here is a mock: every byte goes through the companion's router, the FC stub and the
servo emulator on its pty.
"""

from __future__ import annotations

import json
import math
import re
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil

from foundation import protocol as P
from foundation.protocol import MavResult
from morphogear.commands.demo_cmd import free_port, stop_all
from tests.e2e.vehicle_priority import start_vehicle


class TextJoiner:
    """STATUSTEXTs longer than 50 characters arrive in chunks (MAVLink 2 ``id``/``chunk_seq``):
    whole texts out, as MAVSDK and MAVProxy show them."""

    def __init__(self):
        self._parts: dict[tuple[int, int], list[str]] = {}

    def take(self, m) -> str | None:
        text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
        text = text.rstrip("\x00")
        tid = getattr(m, "id", 0)
        if not tid:
            return text
        key = (m.get_srcComponent(), tid)
        parts = self._parts.setdefault(key, [])
        parts.append(text)
        if len(text) < 50:
            del self._parts[key]
            return "".join(parts)
        return None


MAV_CMD_ARM = 400
MAV_CMD_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
COPTER_GUIDED, COPTER_LAND, COPTER_RTL = 4, 9, 6


@dataclass
class Seen:
    texts: list[tuple[float, int, str]] = field(default_factory=list)       # (t, compid, text)
    acks: list[tuple[float, int, int, int, int]] = field(default_factory=list)  # t, src comp, cmd, result, progress
    values: dict[str, tuple[float, float]] = field(default_factory=dict)   # name -> (t, value)
    params: dict[str, tuple[float, float]] = field(default_factory=dict)
    states: list[tuple[float, int]] = field(default_factory=list)          # mg_state changes
    fc_armed: bool = False
    fc_mode: int = -1
    landed_state: int = 0
    position_ned: tuple[float, float, float] | None = None
    attitude_rad: tuple[float, float] | None = None                        # roll, pitch
    battery_charge_state: int = 0
    battery_v: float = 0.0
    positions: list[tuple[float, float, float, float]] = field(default_factory=list)   # t, n, e, d


class VehicleLink:
    """A pymavlink script on the companion's scripts endpoint, with a reader thread."""

    def __init__(self, port: int):
        self.mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                              source_component=190)
        self.seen = Seen()
        self._joiner = TextJoiner()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="vehicle-link", daemon=True)
        self._thread.start()

    # ---- reader ----------------------------------------------------------------------------
    def _read(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                with self._send_lock:
                    self.mav.mav.heartbeat_send(6, 8, 0, 0, 0)       # a GCS: the router learns us
                next_hb = now + 1.0
            try:
                m = self.mav.recv_match(blocking=True, timeout=0.1)
            except OSError:
                return
            if m is not None:
                self._take(m, time.monotonic())

    def _take(self, m, t: float) -> None:
        src = (m.get_srcSystem(), m.get_srcComponent())
        typ = m.get_type()
        s = self.seen
        with self._lock:
            if typ == "STATUSTEXT":
                text = self._joiner.take(m)
                if text is not None:
                    s.texts.append((t, src[1], text))
            elif typ == "COMMAND_ACK":
                s.acks.append((t, src[1], m.command, m.result, m.progress))
            elif src == (1, 191) and typ == "NAMED_VALUE_FLOAT":
                s.values[m.name] = (t, m.value)
                if m.name == P.NV_STATE and (not s.states or s.states[-1][1] != int(m.value)):
                    s.states.append((t, int(m.value)))
            elif src == (1, 1) and typ == "HEARTBEAT":
                s.fc_armed, s.fc_mode = bool(m.base_mode & 128), m.custom_mode
            elif src == (1, 1) and typ == "EXTENDED_SYS_STATE":
                s.landed_state = m.landed_state
            elif src == (1, 1) and typ == "LOCAL_POSITION_NED":
                s.position_ned = (m.x, m.y, m.z)
                s.positions.append((t, m.x, m.y, m.z))
            elif src == (1, 1) and typ == "ATTITUDE":
                s.attitude_rad = (m.roll, m.pitch)
            elif src == (1, 1) and typ == "BATTERY_STATUS":
                s.battery_charge_state = m.charge_state
                s.battery_v = m.voltages[0] * 6 / 1000.0
            elif src == (1, 1) and typ == "PARAM_VALUE":
                s.params[m.param_id] = (t, m.param_value)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.mav.close()

    # ---- waiting ---------------------------------------------------------------------------
    def wait(self, pred, timeout_s: float, what: str = "condition"):
        """Poll ``pred()`` (under the lock) until it is truthy; return its value. AssertionError
        with ``what`` and the last companion texts on timeout."""
        end = time.monotonic() + timeout_s
        while True:
            with self._lock:
                v = pred()
            if v:
                return v
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}; "
                                     f"last companion texts: {self.companion_texts()[-8:]}")
            time.sleep(0.05)

    def companion_texts(self, since: float = 0.0) -> list[str]:
        return [x for t, c, x in list(self.seen.texts) if c == 191 and t >= since]

    def fc_texts(self, since: float = 0.0) -> list[str]:
        return [x for t, c, x in list(self.seen.texts) if c == 1 and t >= since]

    def wait_text(self, pattern: str, since: float, timeout_s: float, comp: int = 191) -> tuple[float, str]:
        """The first STATUSTEXT of ``comp`` matching ``pattern`` after ``since``: (time, text)."""
        rx = re.compile(pattern)

        def find():
            for t, c, x in self.seen.texts:
                if c == comp and t >= since and rx.search(x):
                    return t, x
            return None
        return self.wait(find, timeout_s, f"STATUSTEXT /{pattern}/ from component {comp}")

    def wait_state(self, state: P.SupervisorState, since: float, timeout_s: float) -> float:
        """When the companion first reported ``state`` at or after ``since``: its STATUSTEXT
        ``state NAME`` or the 4 Hz mg_state value (which can miss a short state)."""
        def find():
            for t, c, x in self.seen.texts:
                if c == 191 and t >= since and x == f"state {state.name}":
                    return t
            for t, v in self.seen.states:
                if t >= since and v == int(state):
                    return t
            cur = self.seen.values.get(P.NV_STATE)
            return cur[0] if cur and cur[0] >= since and int(cur[1]) == int(state) else None
        return self.wait(find, timeout_s, f"companion state {state.name}")

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """FC heartbeats and companion telemetry flowing through the router."""
        self.wait(lambda: self.seen.fc_mode >= 0 and P.NV_STATE in self.seen.values
                  and self.seen.position_ned is not None, timeout_s, "FC and companion telemetry")

    # ---- sending ---------------------------------------------------------------------------
    def command(self, command: int, *params: float, target: tuple[int, int] = (1, 191)) -> float:
        """Send a COMMAND_LONG; returns the time it was sent."""
        p = list(params) + [0.0] * (7 - len(params))
        t = time.monotonic()
        with self._send_lock:
            self.mav.mav.command_long_send(target[0], target[1], command, 0, *p)
        return t

    def wait_ack(self, command: int, since: float, timeout_s: float, final: bool = True,
                 comp: int | None = None) -> tuple[float, MavResult]:
        """The first (final, unless ``final`` is False) ack of ``command`` after ``since``."""
        def find():
            for t, c, cmd, res, _ in self.seen.acks:
                if t >= since and cmd == command and (comp is None or c == comp) \
                        and (not final or res != MavResult.IN_PROGRESS):
                    return t, MavResult(res)
            return None
        return self.wait(find, timeout_s, f"{'final ' if final else ''}ack of command {command}")

    def walk(self, distance_m: float, direction_deg: float = 0.0, gait: int = 0) -> float:
        return self.command(P.CMD_WALK, distance_m, direction_deg, gait, 1, 0)

    def set_param(self, name: str, value: float, timeout_s: float = 10.0) -> tuple[float, float]:
        """PARAM_SET to the FC (1/1) through the companion; returns (time sent, value the FC
        answered with): a refused value comes back as the old one."""
        t = time.monotonic()
        for _ in range(3):           # PARAM_SET has no ack but the PARAM_VALUE: retry if lost
            with self._send_lock:
                self.mav.mav.param_set_send(1, 1, name.encode(), float(value),
                                            mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            try:
                got = self.wait(lambda: self.seen.params.get(name) if self.seen.params.get(name, (0,))[0] >= t
                                else None, timeout_s / 3, f"PARAM_VALUE {name}")
                return t, got[1]
            except AssertionError:
                continue
        raise AssertionError(f"no PARAM_VALUE for {name} within {timeout_s} s")

    def set_mode(self, mode: int) -> None:
        self.command(MAV_CMD_DO_SET_MODE, 1, mode, target=(1, 1))
        self.wait(lambda: self.seen.fc_mode == mode, 10.0, f"FC mode {mode}")

    # ---- what the FC's physics says ---------------------------------------------------------
    def body_level_and_still(self, ref_down_m: float, tol_m: float = 0.03, tilt_deg: float = 5.0) -> bool:
        """Standing: the body at its standing height (FC position, NED z) and level."""
        p, a = self.seen.position_ned, self.seen.attitude_rad
        if p is None or a is None:
            return False
        return abs(p[2] - ref_down_m) < tol_m and max(abs(a[0]), abs(a[1])) < math.radians(tilt_deg)


class Vehicle:
    """Context manager: the two processes and a :class:`VehicleLink`, logs under ``out``."""

    def __init__(self, out: Path, truth: bool = False, companion_args: tuple[str, ...] = ()):
        self.out = Path(out)
        self.companion_args = tuple(companion_args)
        self.procs: list = []
        self.link: VehicleLink | None = None
        self.standing_down_m = 0.0
        self.truth: MocapTruth | None = None
        self._want_truth = truth

    def __enter__(self) -> Vehicle:
        port = free_port(socket.SOCK_DGRAM)
        self.fc_port = free_port()
        sim_args: tuple[str, ...] = ()
        if self._want_truth:
            self.truth = MocapTruth()
            sim_args = ("--mocap", f"udpout:127.0.0.1:{self.truth.port}", "--mocap-hz", "50")
        try:
            self.procs, _ = start_vehicle(self.out, self.fc_port, port, sim_args=sim_args,
                                          companion_args=self.companion_args)
            self.link = VehicleLink(port)
            self.link.wait_ready()
            time.sleep(1.0)                   # the companion has taken its stance
            self.standing_down_m = self.link.seen.position_ned[2]
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self.link is not None:
            self.link.close()
        stop_all(self.procs)
        if self.truth is not None:
            self.truth.close()

    @property
    def companion(self):
        """The companion's process (its main: router, component, supervisor, estimator)."""
        return self.procs[-1]

    def leg_loop_pids(self) -> list[int]:
        """The leg loop processes the companion reported, in order (a restart adds one)."""
        text = self.companion_log()
        return [int(x) for x in re.findall(r"leg loop: process (\d+)", text)] + \
            [int(x) for x in re.findall(r"leg loop process \d+ ended .* new one \(process (\d+)\)", text)]

    def fc_truth(self) -> FcTruth:
        """A link straight to the FC stub (its TCP server takes any number of clients), not
        through the companion: what the vehicle does while the companion cannot say."""
        return FcTruth(self.fc_port)

    def sim_log(self) -> str:
        return (self.out / "sim.log").read_text(errors="replace")

    def companion_log(self) -> str:
        return (self.out / "companion.log").read_text(errors="replace")

    def tlog_texts(self) -> list[str]:
        """The companion's own STATUSTEXTs as its session tlog recorded them."""
        path = next((self.out / "logs").glob("session-*.tlog"))
        mlog = mavutil.mavlink_connection(str(path), robust_parsing=True)
        joiner = TextJoiner()
        out = []
        while True:
            m = mlog.recv_match(type="STATUSTEXT")
            if m is None:
                return out
            if m.get_srcComponent() == 191:
                text = joiner.take(m)
                if text is not None:
                    out.append(text)


class MocapTruth:
    """The sim's truth pose (``morphogear sim --mocap``, 0.3 mm noise) on a UDP port of the
    test's own: where the body is, whatever the companion and the FC's estimate say."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self._mav = mavutil.mavlink.MAVLink(None)
        self.samples: list[tuple[float, float, float]] = []      # t, north, east
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="mocap-truth", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, OSError):
                continue
            for m in self._mav.parse_buffer(data) or []:
                if m.get_type() == "ATT_POS_MOCAP":
                    self.samples.append((time.monotonic(), m.x, m.y))

    def moved_m(self, t0: float, t1: float) -> float:
        """How far the body went between t0 and t1 (first to last sample)."""
        s = [x for x in list(self.samples) if t0 <= x[0] <= t1]
        if len(s) < 5:
            raise AssertionError(f"only {len(s)} truth samples between {t0:.1f} and {t1:.1f}")
        return math.hypot(s[-1][1] - s[0][1], s[-1][2] - s[0][2])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class WorldTruth:
    """The sim's world truth (``morphogear sim --truth udpout:...``, JSON datagrams of
    :mod:`mav_sim_stub.physics.truth`) on a UDP port of the test's own: the body, the feet's
    loads, every object's pose and what each gripper's fingers touch, straight from the physics."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.samples: list[tuple[float, dict]] = []       # (monotonic time, the datagram)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="world-truth", daemon=True)
        self._thread.start()

    @property
    def sim_args(self) -> tuple[str, ...]:
        return ("--truth", f"udpout:127.0.0.1:{self.port}")

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, OSError):
                continue
            self.samples.append((time.monotonic(), json.loads(data)))

    def latest(self, timeout_s: float = 10.0) -> dict:
        """The newest sample. AssertionError if none came within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not self.samples and time.monotonic() < deadline:
            time.sleep(0.05)
        if not self.samples:
            raise AssertionError("no world truth from the sim (--truth)")
        return self.samples[-1][1]

    def object_track(self, name: str) -> list[tuple[float, float, float, float]]:
        """(sim time s, north, east, down) of object ``name`` in every sample."""
        return [(d["t"], *d["objects"][name][:3]) for _, d in list(self.samples) if name in d["objects"]]

    def held_by(self, name: str) -> list[tuple[float, tuple[int, ...]]]:
        """(sim time s, the legs (1..4) whose fingers touch object ``name``) in every sample."""
        return [(d["t"], tuple(i + 1 for i, h in enumerate(d["held"]) if name in h)) for _, d in list(self.samples)]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def fly_scene_mission(scene: str, steps: list, out: Path, timeout_s: float):
    """Start ``morphogear sim --scene SCENE`` with its world truth and ``morphogear companion``,
    fly the mission ``steps`` (:class:`morphogear.mission.Step`) with MAVSDK, stop both.

    Returns (the mission report, its log lines (monotonic time, text), the truth received).
    """
    import asyncio

    from morphogear.mission import run_mission

    truth = WorldTruth()
    stamped: list[tuple[float, str]] = []
    procs, report = [], None
    try:
        procs, connection = start_vehicle(out, free_port(), free_port(socket.SOCK_DGRAM),
                                          sim_args=("--scene", scene, *truth.sim_args))
        report = asyncio.run(asyncio.wait_for(run_mission(
            steps, connection, discover_timeout_s=60.0,
            log=lambda *a, **k: stamped.append((time.monotonic(), " ".join(map(str, a))))), timeout_s))
    finally:
        stop_all(procs)
        truth.close()
    return report, stamped, truth


class FcTruth:
    """The FC stub's LOCAL_POSITION_NED and ATTITUDE, read on a TCP link of its own."""

    def __init__(self, fc_port: int):
        self.mav = mavutil.mavlink_connection(f"tcp:127.0.0.1:{fc_port}", source_system=250, source_component=190)
        self.samples: list[tuple[float, float, float, float, float]] = []    # t, north, east, roll, pitch
        self._att = (0.0, 0.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="fc-truth", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.mav.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"], blocking=True, timeout=0.2)
            except OSError:
                return
            if m is None:
                continue
            if m.get_type() == "ATTITUDE":
                self._att = (m.roll, m.pitch)
            else:
                self.samples.append((time.monotonic(), m.x, m.y, *self._att))

    def between(self, t0: float, t1: float) -> list[tuple[float, float, float, float, float]]:
        return [s for s in list(self.samples) if t0 <= s[0] <= t1]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.mav.close()


def report(name: str, **figures) -> None:
    """Print a drill's figures on one line (pytest -s shows them; the soak bench reuses it)."""
    body = ", ".join(f"{k} {v:.2f} s" if isinstance(v, float) else f"{k} {v}" for k, v in figures.items())
    print(f"\n[drill] {name}: {body}", flush=True)
