"""Shared harness of the end-to-end fault drills (``test_fault_drills_*.py``): real processes,
real sockets, and faults put on the wire between them.

* :func:`start_sim` / :func:`start_companion`: ``morphogear sim`` and ``morphogear companion``
  as processes, each started on free loopback ports, with FC parameters and companion options
  chosen per drill.
* :class:`TcpRelay`: a byte relay between the companion's ``--fc`` and the sim's MAVLink TCP
  port that can be cut two ways: :meth:`TcpRelay.blackhole` drops every byte both ways while the
  connections stay up (a radio or serial cable cut: nothing closes, only heartbeats tell), and
  :meth:`TcpRelay.disconnect` closes the connections and refuses new ones (a TCP drop);
  :meth:`TcpRelay.restore` forwards again.
* :class:`LossyUdpRelay`: a datagram relay between a script client and the companion's script
  endpoint that drops a fraction of the datagrams each way and delays the rest.
* :class:`MavPeer`: a pymavlink peer on a socket that records every message with its arrival
  time in a background thread (optionally sending GCS heartbeats): the script client, or an
  observer connected straight to the sim's TCP port (the FC's own account, also while the
  companion's link is cut).
* :func:`tlog_messages` and :func:`joint_rows`: the companion's session logs.

Nothing here is a mock: every byte crosses a real socket between real processes.
"""

from __future__ import annotations

import csv
import heapq
import os
import random
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil

from companion.tlog import read_tlog
from morphogear.commands.demo_cmd import wait_line
from tests.e2e.vehicle_priority import vehicle_args

REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))
PY = [sys.executable, "-m", "morphogear.cli"]


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_sim(out: Path, fc_port: int, params: dict[str, float] | None = None,
              extra_args: tuple[str, ...] = ()) -> tuple[subprocess.Popen, str]:
    """``morphogear sim`` serving MAVLink on ``tcp:127.0.0.1:fc_port`` (and ``extra_args``, e.g.
    a world truth's ``--truth``); returns (process, servo pty)."""
    log_path = out / "sim.log"
    args = PY + ["sim", "--master", f"tcp:127.0.0.1:{fc_port}", *vehicle_args(), *extra_args]
    for name, value in (params or {}).items():
        args += ["--param", f"{name}={value:g}"]
    sim = subprocess.Popen(args, stdout=log_path.open("w"), stderr=subprocess.STDOUT, env=ENV, cwd=REPO)
    try:
        servos = wait_line(sim, log_path, r"servo bus: (\S+)", 90.0).group(1)
        wait_line(sim, log_path, r"ready", 60.0)
    except BaseException:
        stop(sim)
        raise
    return sim, servos


def start_companion(out: Path, fc_address: str, servos: str, scripts_port: int, *, log_name: str = "companion",
                    extra: tuple[str, ...] = ()) -> subprocess.Popen:
    """``morphogear companion`` on ``fc_address`` and the servo pty, scripts to udp ``scripts_port``,
    logs in ``out/logs-<log_name>``; returns once it printed "companion 1/191 up"."""
    log_path = out / f"{log_name}.log"
    comp = subprocess.Popen(PY + ["companion", "--fc", fc_address, "--servos", servos,
                                  "--scripts", f"udpout:127.0.0.1:{scripts_port}", "--gcs", "none",
                                  "--log-dir", str(out / f"logs-{log_name}"), *extra],
                            stdout=log_path.open("w"), stderr=subprocess.STDOUT, env=ENV, cwd=REPO)
    try:
        wait_line(comp, log_path, r"companion 1/191 up", 90.0)
    except BaseException:
        stop(comp)
        raise
    return comp


def stop(*procs: subprocess.Popen) -> None:
    """Terminate (then kill) the processes this harness started, last first."""
    for p in reversed(procs):
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in reversed(procs):
        if p is None:
            continue
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


# ---------------------------------------------------------------------------------------------
# Logs


def tlog_messages(log_dir: Path) -> list[tuple[float, object]]:
    """(wall time s, message) of every frame in the companion's session tlog."""
    path = next(Path(log_dir).glob("session-*.tlog"))
    return list(read_tlog(path))


def companion_texts(log_dir: Path) -> list[tuple[float, str]]:
    """The companion's (1/191) STATUSTEXTs in its tlog, with wall times; chunked ones (MAVLink 2
    ``id``/``chunk_seq``, over 50 characters) reassembled, at the time of their last chunk."""
    out, parts = [], {}
    for t, m in tlog_messages(log_dir):
        if m.get_type() != "STATUSTEXT" or (m.get_srcSystem(), m.get_srcComponent()) != (1, 191):
            continue
        if m.id == 0:
            out.append((t, m.text))
            continue
        parts.setdefault(m.id, []).append(m.text)
        if len(m.text.encode()) < 50:
            out.append((t, "".join(parts.pop(m.id))))
    return out


def joint_rows(log_dir: Path) -> list[dict[str, str]]:
    path = next(Path(log_dir).glob("joints-*.csv"))
    with path.open() as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------------------------------------
# A recording MAVLink peer


@dataclass
class Received:
    t: float           # time.time() at arrival
    msg: object


class MavPeer:
    """A pymavlink connection whose messages are recorded (with wall arrival times) by a thread.

    ``heartbeat_sysid``: send a GCS heartbeat from this sysid (compid 190) once a second, as a
    ground station or MAVSDK script does; None sends nothing (a silent observer).
    """

    def __init__(self, address: str, source_system: int = 255, heartbeat: bool = True):
        self.conn = mavutil.mavlink_connection(address, source_system=source_system, source_component=190,
                                               autoreconnect=False)
        self.heartbeat = heartbeat
        self.received: list[Received] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"peer {address}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeat and now >= next_hb:
                try:
                    self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, 0)
                except OSError:
                    pass       # udpin before the first datagram arrived: nobody to send to yet
                next_hb = now + 1.0
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ConnectionError):
                time.sleep(0.05)
                continue
            if m is None or m.get_type() == "BAD_DATA":
                continue
            with self._lock:
                self.received.append(Received(time.time(), m))

    def send(self, fn_name: str, *args) -> None:
        getattr(self.conn.mav, fn_name)(*args)

    def command_long(self, target: tuple[int, int], command: int, *params: float) -> float:
        """Send a COMMAND_LONG; returns the send time (time.time())."""
        p = list(params) + [0.0] * (7 - len(params))
        t = time.time()
        self.conn.mav.command_long_send(target[0], target[1], command, 0, *p)
        return t

    def messages(self, since: float = 0.0) -> list[Received]:
        with self._lock:
            return [r for r in self.received if r.t >= since]

    def wait(self, pred, timeout_s: float, since: float = 0.0) -> Received | None:
        """The first recorded message (arrived at or after ``since``) for which ``pred(msg)``."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            with self._lock:
                new = self.received[seen:]
                seen = len(self.received)
            for r in new:
                if r.t >= since and pred(r.msg):
                    return r
            if time.monotonic() > deadline:
                return None
            time.sleep(0.02)

    def texts(self, src: tuple[int, int] = (1, 191), since: float = 0.0) -> list[tuple[float, str]]:
        return [(r.t, r.msg.text) for r in self.messages(since)
                if r.msg.get_type() == "STATUSTEXT" and (r.msg.get_srcSystem(), r.msg.get_srcComponent()) == src]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


def is_from(msg, sysid: int, compid: int, mtype: str | None = None) -> bool:
    return (msg.get_srcSystem(), msg.get_srcComponent()) == (sysid, compid) and (mtype is None or msg.get_type() == mtype)


def final_ack(command: int):
    """Predicate: the companion's final (not IN_PROGRESS) COMMAND_ACK for ``command``."""
    return lambda m: is_from(m, 1, 191, "COMMAND_ACK") and m.command == command and m.result != 5


def text_is(prefix: str, src: tuple[int, int] = (1, 191)):
    return lambda m: m.get_type() == "STATUSTEXT" and (m.get_srcSystem(), m.get_srcComponent()) == src \
        and m.text.startswith(prefix)


# ---------------------------------------------------------------------------------------------
# TCP relay that can be cut


class TcpRelay:
    """Forward TCP connections from ``127.0.0.1:<port>`` to ``127.0.0.1:<upstream_port>``.

    One thread, one selector. :meth:`blackhole` drops every byte both ways (connections stay
    open, as a cut serial line or radio); :meth:`disconnect` closes every connection and the
    listening socket, so reconnects are refused; :meth:`restore` forwards again (re-listening
    on the same port after a disconnect). ``cut_at`` / ``restored_at`` are the wall times.
    """

    def __init__(self, upstream_port: int):
        self.upstream = ("127.0.0.1", upstream_port)
        self.port = free_port()
        self.mode = "forward"
        self.cut_at: float | None = None          # wall clock (time.time(): the tlog's clock)
        self.cut_mono: float | None = None        # monotonic (the joint CSV's clock)
        self.restored_at: float | None = None
        self.dropped_bytes = 0
        self.connections = 0
        self._sel = selectors.DefaultSelector()
        self._pairs: dict[socket.socket, socket.socket] = {}
        self._listener: socket.socket | None = None
        self._calls: list = []
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = socket.socketpair()
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._listen()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tcp relay", daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    def _listen(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(4)
        s.setblocking(False)
        self._listener = s
        self._sel.register(s, selectors.EVENT_READ, "listen")

    def _call(self, fn) -> None:
        with self._lock:
            self._calls.append(fn)
        self._wake_w.send(b"x")

    def blackhole(self) -> float:
        """Drop all bytes both ways from now on; returns the wall time of the cut."""
        done = threading.Event()

        def cut():
            self.mode = "blackhole"
            self.cut_at, self.cut_mono = time.time(), time.monotonic()
            done.set()
        self._call(cut)
        done.wait(2.0)
        return self.cut_at

    def disconnect(self) -> float:
        """Close every relayed connection and stop listening; returns the wall time."""
        done = threading.Event()

        def cut():
            self.mode = "disconnected"
            self.cut_at, self.cut_mono = time.time(), time.monotonic()
            for a in list(self._pairs):
                self._close(a)
            if self._listener is not None:
                self._sel.unregister(self._listener)
                self._listener.close()
                self._listener = None
            done.set()
        self._call(cut)
        done.wait(2.0)
        return self.cut_at

    def restore(self) -> float:
        done = threading.Event()

        def up():
            if self._listener is None:
                self._listen()
            self.mode = "forward"
            self.restored_at = time.time()
            done.set()
        self._call(up)
        done.wait(2.0)
        return self.restored_at

    def _close(self, a: socket.socket) -> None:
        b = self._pairs.pop(a, None)
        for s in (a, b):
            if s is None:
                continue
            self._pairs.pop(s, None)
            try:
                self._sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._sel.select(0.2):
                tag = key.data
                if tag == "wake":
                    self._wake_r.recv(4096)
                    with self._lock:
                        calls, self._calls = self._calls, []
                    for fn in calls:
                        fn()
                elif tag == "listen":
                    self._accept()
                else:
                    self._pump(key.fileobj)

    def _accept(self) -> None:
        try:
            conn, _ = self._listener.accept()
        except OSError:
            return
        try:
            up = socket.create_connection(self.upstream, timeout=2.0)
        except OSError:
            conn.close()
            return
        for s in (conn, up):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(True)   # small frames; a blocking sendall on loopback is immediate
            s.settimeout(1.0)
        self._pairs[conn], self._pairs[up] = up, conn
        self._sel.register(conn, selectors.EVENT_READ, "pipe")
        self._sel.register(up, selectors.EVENT_READ, "pipe")
        self.connections += 1

    def _pump(self, s: socket.socket) -> None:
        other = self._pairs.get(s)
        if other is None:
            return
        try:
            data = s.recv(65536)
        except OSError:
            data = b""
        if not data:
            self._close(s)
            return
        if self.mode != "forward":
            self.dropped_bytes += len(data)
            return
        try:
            other.sendall(data)
        except OSError:
            self._close(s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for a in list(self._pairs):
            self._close(a)
        if self._listener is not None:
            self._listener.close()
        self._wake_r.close()
        self._wake_w.close()
        self._sel.close()


# ---------------------------------------------------------------------------------------------
# Lossy, delaying UDP relay


@dataclass(order=True)
class _Datagram:
    due: float
    seq: int
    data: bytes = field(compare=False)
    to_client: bool = field(compare=False)


class LossyUdpRelay:
    """UDP between a script client and the companion's ``udpout`` script endpoint.

    The companion sends to ``companion_port`` (this relay's socket A); the relay forwards to
    ``127.0.0.1:client_port`` from socket B, and what the client sends to B goes out of A to the
    companion (so the companion's reply peer stays A). Each datagram is dropped with
    probability ``loss`` (seeded), the rest are delivered ``delay_s`` later, in order.
    Counters: ``sent``/``dropped`` per direction.
    """

    def __init__(self, companion_port: int, client_port: int, loss: float = 0.3, delay_s: float = 0.2,
                 seed: int = 9):
        self.loss, self.delay_s = loss, delay_s
        self.rng = random.Random(seed)
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", companion_port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.client = ("127.0.0.1", client_port)
        self.companion: tuple[str, int] | None = None
        self.counts = {"to_client": [0, 0], "to_companion": [0, 0]}     # [delivered, dropped]
        self._queue: list[_Datagram] = []
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy udp relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.a, selectors.EVENT_READ, True)
        sel.register(self.b, selectors.EVENT_READ, False)
        while not self._stop.is_set():
            timeout = 0.05
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0].due - time.monotonic()))
            for key, _ in sel.select(timeout):
                to_client = key.data
                try:
                    data, addr = key.fileobj.recvfrom(65536)
                except OSError:
                    continue
                if to_client:
                    self.companion = addr
                name = "to_client" if to_client else "to_companion"
                if self.rng.random() < self.loss:
                    self.counts[name][1] += 1
                    continue
                self._seq += 1
                heapq.heappush(self._queue, _Datagram(time.monotonic() + self.delay_s, self._seq, data, to_client))
            now = time.monotonic()
            while self._queue and self._queue[0].due <= now:
                d = heapq.heappop(self._queue)
                try:
                    if d.to_client:
                        self.b.sendto(d.data, self.client)
                    elif self.companion is not None:
                        self.a.sendto(d.data, self.companion)
                    else:
                        continue
                except OSError:
                    continue
                self.counts["to_client" if d.to_client else "to_companion"][0] += 1
        sel.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.a.close()
        self.b.close()


# ---------------------------------------------------------------------------------------------
# Joint CSV checks


JOINTS = ("hip_yaw", "hip_pitch", "knee")


def csv_array(rows: list[dict[str, str]], leg_names, suffix: str = "rad"):
    """(n, 4, 3) array of the measured joints (``suffix="rad"``) or goals (``"goal_rad"``);
    rows with an empty goal give NaN."""
    import numpy as np

    out = np.full((len(rows), 4, 3), np.nan)
    for i, r in enumerate(rows):
        for leg_i, leg in enumerate(leg_names):
            for j, joint in enumerate(JOINTS):
                v = r.get(f"{leg}_{joint}_{suffix}", "")
                if v:
                    out[i, leg_i, j] = float(v)
    return out


def max_goal_speed_ratio(rows: list[dict[str, str]], robot, row_ticks: int = 4,
                         period_s: float = 0.005) -> tuple[float, int]:
    """Largest |goal change per control tick| / (servo no-load speed x tick period) over
    consecutive CSV rows (the body logs every ``row_ticks`` ticks), and the row where it
    happened. Above 1: a goal moved faster than the servo can follow. Per tick, not per
    wall second: the engine steps its plan once per tick, whenever the tick runs."""
    import numpy as np

    if len(rows) < 2:
        return 0.0, -1
    goals = csv_array(rows, robot.leg_names, "goal_rad")
    speed = np.array(robot.joint_max_speed_rad_s())          # (4, 3) rad/s
    dq = np.abs(np.diff(goals, axis=0)) / row_ticks            # (n-1, 4, 3) rad per tick
    ratio = np.nan_to_num(dq / (speed * period_s), nan=0.0)
    per_row = ratio.reshape(len(ratio), -1).max(axis=1)
    i = int(np.argmax(per_row))
    return float(per_row[i]), i + 1
