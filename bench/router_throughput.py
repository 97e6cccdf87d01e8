"""Benchmark: MAVLink routing throughput and added latency, the companion vs MAVProxy.

The same stream goes through each router: a fake FC (TCP server, as SITL's 5760) sends
SYSTEM_TIME frames stamped with the monotonic clock; the router under test connects to it and
forwards to a UDP sink (as to 14540/14550, on free ports here). The sink measures

* latency FC -> GCS: frames sent at a fixed rate, time from write to arrival (median, p99, max);
* latency GCS -> FC: the sink sends stamped COMMAND_LONGs (to 1/1, an id nobody acts on) back
  through the router to the fake FC, which timestamps their arrival (the companion looks at
  every command on this path: gripper interception, arm/takeoff guard);
* throughput: frames written as fast as TCP takes them, frames/s arriving, and frames lost.

Each router runs in its own process: ours is ``companion.router.Router`` with the
``CompanionComponent`` attached (as the companion runs it: heartbeat, telemetry, FC monitor);
MAVProxy is ``mavproxy.py --master tcp:... --out udp:...`` (``pip install mavproxy``).

    /tmp/venv/bin/python bench/router_throughput.py [--frames 20000] [--latency-frames 1000] [--rounds 3]

Prints one row per run and the median over rounds; nothing is asserted. Figures depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import selectors
import shutil
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

ROOT = Path(__file__).resolve().parent.parent
UP_COMMAND = 31999           # a COMMAND_LONG id nobody acts on, routed like any command to 1/1


def free_port(kind=socket.SOCK_STREAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _sink_main(conn) -> None:
    """The sink process: receive datagrams, keep (stamp, arrival) of SYSTEM_TIME frames from
    system 1; answer "reset", "get" and "stop" on the pipe."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    conn.send(sock.getsockname()[1])
    stamps, arrivals = [], []
    peer = None
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    unpack = struct.Struct("<Q").unpack_from
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ, "sock")
    sel.register(conn, selectors.EVENT_READ, "ctrl")
    while True:
        for key, _ in sel.select(1.0):
            if key.data == "ctrl":
                cmd = conn.recv()
                if cmd == "reset":
                    stamps, arrivals = [], []
                    conn.send("ok")
                elif cmd == "get":
                    conn.send((stamps, arrivals))
                elif isinstance(cmd, tuple) and cmd[0] == "up":
                    # the GCS direction: COMMAND_LONGs to the FC, stamped (monotonic us mod 1e9)
                    _, n, rate_hz = cmd
                    t_next = time.monotonic()
                    for _ in range(n):
                        us = time.monotonic_ns() // 1000
                        msg = gcs.command_long_encode(1, 1, UP_COMMAND, 0, (us // 1_000_000) % 1000,
                                                      us % 1_000_000, 0, 0, 0, 0, 0)
                        sock.sendto(msg.pack(gcs), peer)
                        t_next += 1.0 / rate_hz
                        time.sleep(max(0.0, t_next - time.monotonic()))
                    conn.send("sent")
                else:
                    conn.send("bye")
                    return
                continue
            while True:
                try:
                    data, peer = sock.recvfrom(65536)
                except BlockingIOError:
                    break
                now_us = time.monotonic_ns() // 1000
                # MAVLink 2 SYSTEM_TIME (id 2) from system 1: time_unix_usec is payload[0:8]
                if len(data) >= 18 and data[0] == 0xFD and data[5] == 1 and data[7:10] == b"\x02\x00\x00":
                    stamps.append(unpack(data, 10)[0])
                    arrivals.append(now_us)


class Sink:
    """A UDP sink in its own process (so it keeps up with the router), on a free port."""

    def __init__(self):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_sink_main, args=(child,), daemon=True)
        self._proc.start()
        self.port = self._conn.recv()

    def arrivals(self) -> list[tuple[int, int]]:
        self._conn.send("get")
        stamps, arrivals = self._conn.recv()
        return list(zip(stamps, arrivals, strict=True))

    def send_up(self, n: int, rate_hz: float) -> None:
        """Send ``n`` stamped COMMAND_LONGs towards the FC through the router; returns when sent."""
        self._conn.send(("up", n, rate_hz))
        self._conn.recv()

    def reset(self) -> None:
        self._conn.send("reset")
        self._conn.recv()

    def close(self) -> None:
        try:
            self._conn.send("stop")
            self._conn.recv()
        except (OSError, EOFError):
            pass
        self._proc.join(3)
        if self._proc.is_alive():
            self._proc.kill()


def router_command(kind: str, fc_port: int, sink_port: int, workdir: str) -> list[str]:
    if kind == "companion":
        return [sys.executable, str(Path(__file__).resolve()), "--run-companion",
                f"tcp:127.0.0.1:{fc_port}", f"udpout:127.0.0.1:{sink_port}"]
    exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
    if exe is None:
        raise SystemExit("mavproxy.py not found: pip install mavproxy")
    return [sys.executable, exe, f"--master=tcp:127.0.0.1:{fc_port}", f"--out=udp:127.0.0.1:{sink_port}",
            "--daemon", "--non-interactive", "--no-state", "--nowait",
            f"--state-basedir={workdir}"]


def run_one(kind: str, frames: int, latency_frames: int, rate_hz: float, up_frames: int = 200) -> dict:
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    fc_port = server.getsockname()[1]
    sink = Sink()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    workdir = tempfile.mkdtemp(prefix=f"bench-{kind}-")
    proc = subprocess.Popen(router_command(kind, fc_port, sink.port, workdir), cwd=workdir,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    conn = None
    try:
        server.settimeout(30)
        conn, _ = server.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        def stamp():
            msg = mav.system_time_encode(time.monotonic_ns() // 1000, 1)
            return msg.pack(mav)

        # warm up: heartbeats until the sink hears the router forward them
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not sink.arrivals():
            conn.sendall(mav.heartbeat_encode(13, 3, 1, 4, 4).pack(mav) + stamp())
            time.sleep(0.1)
        if not sink.arrivals():
            raise RuntimeError(f"{kind}: nothing came through in 30 s")
        time.sleep(1.0)
        sink.reset()

        # latency at a fixed rate
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        for i in range(latency_frames):
            if i % int(rate_hz) == 0:
                conn.sendall(mav.heartbeat_encode(13, 3, 1, 4, 4).pack(mav))
            conn.sendall(stamp())
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(0.5)
        lat = sorted(a - s for s, a in sink.arrivals())
        lat_received = len(lat)
        sink.reset()

        # the other way: a GCS's commands to the FC (the companion inspects every one)
        up = []
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        conn.settimeout(0.05)
        stop = threading.Event()

        def read_fc():
            while not stop.is_set():
                try:
                    data = conn.recv(65536)
                except TimeoutError:
                    continue
                now_us = time.monotonic_ns() // 1000
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "COMMAND_LONG" and m.command == UP_COMMAND:
                        sent = int(m.param1) * 1_000_000 + int(m.param2)
                        up.append((now_us - sent) % 1_000_000_000)

        reader = threading.Thread(target=read_fc, daemon=True)
        reader.start()
        sink.send_up(up_frames, rate_hz)
        time.sleep(0.5)
        stop.set()
        reader.join(2)
        conn.settimeout(None)
        up.sort()

        # throughput: as fast as the TCP socket takes them, 100 frames per write
        t0_us = time.monotonic_ns() // 1000
        batch = 100
        for _ in range(frames // batch):
            conn.sendall(b"".join(stamp() for _ in range(batch)))
        t_sent_us = time.monotonic_ns() // 1000
        quiet_since = time.monotonic()
        last_n = -1
        while time.monotonic() - quiet_since < 1.0:
            arr = sink.arrivals()
            if len(arr) != last_n:
                last_n, quiet_since = len(arr), time.monotonic()
            time.sleep(0.1)
        sent = (frames // batch) * batch
        t_last_us = max(a for _, a in arr) if arr else t_sent_us
        duration_s = (t_last_us - t0_us) / 1e6
        return {
            "router": kind,
            "lat_n": lat_received, "lat_sent": latency_frames,
            "lat_median_ms": statistics.median(lat) / 1000 if lat else float("nan"),
            "lat_p99_ms": lat[int(0.99 * (len(lat) - 1))] / 1000 if lat else float("nan"),
            "lat_max_ms": lat[-1] / 1000 if lat else float("nan"),
            "up_n": len(up), "up_sent": up_frames,
            "up_median_ms": statistics.median(up) / 1000 if up else float("nan"),
            "up_p99_ms": up[int(0.99 * (len(up) - 1))] / 1000 if up else float("nan"),
            "tp_sent": sent, "tp_received": len(arr),
            "tp_fps": len(arr) / duration_s if duration_s > 0 else float("nan"),
        }
    finally:
        if conn:
            conn.close()
        server.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        sink.close()
        shutil.rmtree(workdir, ignore_errors=True)


def run_companion(fc: str, out: str) -> None:
    """The router under test: Router + CompanionComponent until SIGTERM."""
    from companion.component import CompanionComponent
    from companion.router import Router

    router = Router()
    router.add_endpoint("fc", fc)
    router.add_endpoint("gcs", out)
    CompanionComponent().attach(router)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    router.start()
    try:
        stop.wait()
    finally:
        router.stop()


def _print_row(r: dict) -> None:
    print(f"{r['router']:<10} {r['lat_median_ms']:>17.3f} {r['lat_p99_ms']:>7.3f} {r['lat_max_ms']:>7.3f} "
          f"{r['lat_n']:>4}/{r['lat_sent']:<4} {r['up_median_ms']:>17.3f} {r['up_p99_ms']:>7.3f} "
          f"{r['up_n']:>3}/{r['up_sent']:<3} {r['tp_fps']:>9.0f} {r['tp_received']:>9} "
          f"{r['tp_sent'] - r['tp_received']:>5}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20000, help="throughput phase frames")
    ap.add_argument("--latency-frames", type=int, default=1000, help="latency phase frames")
    ap.add_argument("--rate-hz", type=float, default=200.0, help="latency phase send rate")
    ap.add_argument("--up-frames", type=int, default=200, help="GCS->FC latency phase commands")
    ap.add_argument("--only", choices=("companion", "mavproxy"))
    ap.add_argument("--rounds", type=int, default=3, help="interleaved runs of each router")
    ap.add_argument("--run-companion", nargs=2, metavar=("FC", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.run_companion:
        run_companion(*args.run_companion)
        return 0
    kinds = [args.only] if args.only else ["companion", "mavproxy"]
    rows = [run_one(k, args.frames, args.latency_frames, args.rate_hz, args.up_frames)
            for _ in range(args.rounds) for k in kinds]          # interleaved rounds
    print(f"MAVLink routing, TCP FC -> UDP sink, SYSTEM_TIME frames ({os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f})")
    print(f"latency: {args.latency_frames} SYSTEM_TIME FC->GCS and {args.up_frames} COMMAND_LONG GCS->FC "
          f"at {args.rate_hz:g} Hz; throughput (FC->GCS): {args.frames} frames as fast as TCP takes them; "
          f"{args.rounds} rounds")
    header = (f"{'router':<10} {'FC->GCS median ms':>17} {'p99 ms':>7} {'max ms':>7} {'recv':>9} "
              f"{'GCS->FC median ms':>17} {'p99 ms':>7} {'recv':>7} {'frames/s':>9} {'received':>9} {'lost':>5}")
    print(header)
    for r in rows:
        _print_row(r)
    if args.rounds > 1:
        print("median over rounds:")
        print(header)
        for k in kinds:
            mine = [r for r in rows if r["router"] == k]
            med = {key: statistics.median(r[key] for r in mine) for key in mine[0] if key != "router"}
            _print_row({"router": k, **{key: (int(v) if key in ("lat_n", "lat_sent", "up_n", "up_sent",
                                                                 "tp_sent", "tp_received")
                                               else v) for key, v in med.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
