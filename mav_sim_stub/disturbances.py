"""Disturbances for drills and benches: what a misbehaving peer puts on a MAVLink link.

* :func:`malformed_inputs`: datagrams of each kind of bad input a flood may carry (bad CRC,
  truncated, unknown message ids, an oversized length, random bytes) beside the valid frames
  they were made from;
* :func:`malformed_burst`: a shuffled mix of the bad kinds in equal shares;
* :func:`valid_flood`: well-formed broadcasts (HEARTBEAT, SYSTEM_TIME, NAMED_VALUE_FLOAT) from
  system :data:`FLOOD_SYSID`, one frame per datagram;
* :class:`Flood`: a process of its own (so the caller's interpreter stays out of its way) bound
  to the peer's side of a UDP endpoint, which learns the companion's address from the first
  datagram the companion sends there and then sends datagrams cyclically at a rate;
* :class:`CpuHogs`: busy processes at normal priority, one per core by default: a computer
  whose cores all have other work.

``bench/flood.py``, ``bench/router_throughput.py``, ``bench/companion_loop.py`` and
``bench/pty_latency.py`` measure with them and
``tests/e2e/test_flood_during_walk.py`` asserts the walk survives them.
"""

from __future__ import annotations

import multiprocessing
import os
import random
import socket
import subprocess
import sys
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

FLOOD_SYSID = 200
UP_COMMAND = 31999           # a COMMAND_LONG id nobody acts on, routed like any command to 1/1


def malformed_inputs(n: int, seed: int = 1) -> dict[str, list[bytes]]:
    """``n`` datagrams of each kind: valid frames (the baseline) and the five kinds of bad input
    a flood may carry."""
    rng = random.Random(seed)
    g = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    valid = []
    for i in range(n):
        msg = (g.command_long_encode(1, 1, UP_COMMAND, 0, i, 0, 0, 0, 0, 0, 0) if i % 3 == 0 else
               g.heartbeat_encode(6, 8, 0, 0, 4) if i % 3 == 1 else
               g.named_value_float_encode(i, b"flood", 1.5))
        valid.append(msg.pack(g))

    def bad_crc(f):
        b = bytearray(f)
        b[-1] ^= 0xA5
        return bytes(b)

    def unknown(f):
        b = bytearray(f)
        b[7:10] = rng.randrange(20000, 2 ** 24).to_bytes(3, "little")   # ids ardupilotmega lacks
        return bytes(b)

    def oversized(f):
        b = bytearray(f)
        b[1] = 255                       # claims more payload than its message has
        return bytes(b) + rng.randbytes(rng.randrange(0, 40))

    return {
        "valid frames": valid,
        "bad CRC": [bad_crc(f) for f in valid],
        "truncated": [f[:rng.randrange(3, len(f) - 1)] for f in valid],
        "unknown ids": [unknown(f) for f in valid],
        "oversized length": [oversized(f) for f in valid],
        "random bytes": [rng.randbytes(rng.randrange(10, 60)) for _ in valid],
    }


def malformed_burst(n: int, seed: int = 7) -> list[bytes]:
    """``n`` bad datagrams, the five kinds in equal shares, shuffled."""
    kinds = malformed_inputs(n // 5 + 1, seed=seed)
    mix = [d for k, v in kinds.items() if k != "valid frames" for d in v[:n // 5]]
    random.Random(seed).shuffle(mix)
    return mix[:n]


def valid_flood(n: int = 3000) -> list[bytes]:
    """``n`` well-formed broadcast frames from system :data:`FLOOD_SYSID`, one per datagram."""
    mav = mavlink.MAVLink(None, srcSystem=FLOOD_SYSID, srcComponent=190)
    out = []
    for i in range(n):
        msg = (mav.heartbeat_encode(6, 8, 0, 0, 4) if i % 3 == 0 else
               mav.system_time_encode(i, i) if i % 3 == 1 else
               mav.named_value_float_encode(i, b"flood", float(i)))
        out.append(msg.pack(mav))
    return out


def _flood_main(port: int, datagrams: list[bytes], rate_hz: float, seconds: float, go, result) -> None:
    """Bind ``port`` (the peer's side of an endpoint), learn the companion's address from its
    first datagram, wait for ``go``, then send ``datagrams`` cyclically at ``rate_hz``."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(10.0)
    try:
        _, companion = sock.recvfrom(65536)
    except TimeoutError:
        result.put(None)
        return
    sock.setblocking(False)
    go.wait()
    t0 = time.monotonic()
    sent = i = 0
    n = len(datagrams)
    while True:
        now = time.monotonic()
        if now - t0 >= seconds:
            break
        due = int((now - t0) * rate_hz) + 1
        while sent < due:
            try:
                sock.sendto(datagrams[i % n], companion)
            except BlockingIOError:
                pass
            sent += 1
            i += 1
        while True:                       # what the companion sends back: not read
            try:
                sock.recv(65536)
            except (BlockingIOError, OSError):
                break
        time.sleep(0.0005)
    result.put((sent, time.monotonic() - t0, time.process_time()))
    sock.close()


class Flood:
    """A flooder process bound to ``port``; :meth:`start` lets it go, :meth:`join` waits for it."""

    def __init__(self, port: int, datagrams: list[bytes], rate_hz: float, seconds: float):
        ctx = multiprocessing.get_context("spawn")
        self.go = ctx.Event()
        self.result = ctx.Queue()
        self.proc = ctx.Process(target=_flood_main, args=(port, datagrams, rate_hz, seconds, self.go,
                                                          self.result), daemon=True)
        self.proc.start()

    def start(self) -> None:
        self.go.set()

    def join(self, timeout_s: float) -> tuple[int, float, float]:
        """(datagrams sent, seconds, the flooder's CPU seconds).

        Raises:
            RuntimeError: the companion never sent a datagram to the flooder's port (10 s).
        """
        got = self.result.get(timeout=timeout_s)
        self.proc.join(5)
        if got is None:
            raise RuntimeError("the flooder heard nothing from the companion at its port in 10 s")
        return got

    def stop(self) -> None:
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5)


# a busy loop, named "cpu-hog" for the OS (ps, perf sched) where prctl is there to do it
_HOG = ("import ctypes, sys\n"
        "if sys.platform == 'linux':\n"
        "    ctypes.CDLL(None).prctl(15, b'cpu-hog', 0, 0, 0)\n"
        "while True:\n"
        "    pass\n")


class CpuHogs:
    """``n`` busy Python processes at normal priority (default: one per core), each named
    ``cpu-hog`` for the OS.

    :meth:`start` starts them, :meth:`stop` kills and reaps them (again a no-op); as a context
    manager, both.
    """

    def __init__(self, n: int | None = None):
        self.n = (os.cpu_count() or 2) if n is None else n
        self.procs: list[subprocess.Popen] = []

    def start(self) -> CpuHogs:
        self.procs = [subprocess.Popen([sys.executable, "-c", _HOG]) for _ in range(self.n)]
        return self

    def stop(self) -> None:
        for p in self.procs:
            p.kill()
            p.wait()
        self.procs = []

    def __enter__(self) -> CpuHogs:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
