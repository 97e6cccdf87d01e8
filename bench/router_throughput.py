"""Benchmark: MAVLink routing, the companion's router against MAVProxy in the same run.

The same stream goes through each router: a fake FC (a TCP server, as SITL's 5760; its socket
has ``TCP_NODELAY``, or Nagle's 40 ms stalls would dominate both routers) sends SYSTEM_TIME
frames stamped with the monotonic clock; the router under test connects to it and forwards to a
UDP sink (as to 14540/14550, on free ports here). The sink measures

* latency FC -> GCS: frames written at a fixed rate (default 1,000 frames/s), time from write
  to arrival (p50, p99, max);
* latency GCS -> FC: the sink sends stamped COMMAND_LONGs (to 1/1, an id nobody acts on) back
  through the router to the fake FC, which timestamps their arrival (the companion looks at
  every command on this path: gripper interception, arm/takeoff guard);
* saturated throughput: frames written as fast as TCP takes them, frames/s arriving.

Each router runs in its own process: ours is ``companion.router.Router`` with the
``CompanionComponent`` attached (as the companion runs it: heartbeat, telemetry, FC monitor);
MAVProxy is ``mavproxy.py --master tcp:... --out udp:...`` (``pip install mavproxy``). Rounds
interleave the two. After the table come the ratios (the companion's p99 over MAVProxy's,
throughput over MAVProxy's), what the companion's process did meanwhile (garbage collections
by generation and their longest pause, selector wake-ups, frames dropped by reason, how long
each of the component's timers ran: a frame that arrives meanwhile waits), and the
cost of rejecting malformed input (:func:`parser_costs`: per byte, against valid frames).

    .venv/bin/python bench/router_throughput.py [--rounds 3] [--rate-hz 1000] [--latency-frames 5000]
        [--frames 60000] [--only companion|mavproxy] [--parser-only]

Nothing is asserted. Figures depend on the machine and its load (printed with them).
"""

from __future__ import annotations

import argparse
import gc
import json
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

from mav_sim_stub.disturbances import UP_COMMAND, malformed_inputs

ROOT = Path(__file__).resolve().parent.parent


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
                f"tcp:127.0.0.1:{fc_port}", f"udpout:127.0.0.1:{sink_port}",
                str(Path(workdir) / "companion-stats.json")]
    exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
    if exe is None:
        raise SystemExit("mavproxy.py not found: pip install mavproxy")
    return [sys.executable, exe, f"--master=tcp:127.0.0.1:{fc_port}", f"--out=udp:127.0.0.1:{sink_port}",
            "--daemon", "--non-interactive", "--no-state", "--nowait",
            f"--state-basedir={workdir}"]


def _pct(xs: list[float], q: float) -> float:
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def run_one(kind: str, frames: int, latency_frames: int, rate_hz: float, up_frames: int,
            up_rate_hz: float) -> dict:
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
    stats = None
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

        # latency at a fixed rate, one frame per write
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
        sink.send_up(up_frames, up_rate_hz)
        time.sleep(0.5)
        stop.set()
        reader.join(2)
        conn.settimeout(None)
        up.sort()

        # saturated throughput: as fast as the TCP socket takes them, 100 frames per write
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
        result = {
            "router": kind,
            "lat_n": len(lat), "lat_sent": latency_frames,
            "lat_p50_ms": _pct(lat, 0.5) / 1000, "lat_p99_ms": _pct(lat, 0.99) / 1000,
            "lat_max_ms": lat[-1] / 1000 if lat else float("nan"),
            "up_n": len(up), "up_sent": up_frames,
            "up_p50_ms": _pct(up, 0.5) / 1000, "up_p99_ms": _pct(up, 0.99) / 1000,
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
        stats_path = Path(workdir) / "companion-stats.json"
        if stats_path.exists():
            stats = json.loads(stats_path.read_text())
        shutil.rmtree(workdir, ignore_errors=True)
    result["process"] = stats
    return result


def run_companion(fc: str, out: str, stats_path: str) -> None:
    """The router under test: Router + CompanionComponent until SIGTERM; then what the process
    did (garbage collections, wake-ups, drops) into ``stats_path``."""
    from companion.component import CompanionComponent
    from companion.router import Router

    pauses: dict[int, list[float]] = {0: [], 1: [], 2: []}
    started = [0.0]

    def on_gc(phase, info):
        if phase == "start":
            started[0] = time.perf_counter()
        else:
            pauses[info["generation"]].append(time.perf_counter() - started[0])

    gc.callbacks.append(on_gc)
    router = Router()
    router.add_endpoint("fc", fc)
    router.add_endpoint("gcs", out)
    timer_runs: dict[str, list[float]] = {}
    call_every = router.call_every

    def timed_every(period_s, fn, first_s=None):
        name = getattr(fn, "__name__", repr(fn))
        runs = timer_runs.setdefault(name, [])

        def timed():
            t = time.perf_counter()
            try:
                fn()
            finally:
                runs.append(time.perf_counter() - t)
        call_every(period_s, timed, first_s)

    router.call_every = timed_every          # the component's timers, each timed
    CompanionComponent().attach(router)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    router.start()
    try:
        stop.wait()
    finally:
        router.stop()
        drops = {f"{name}.{reason}": n for name, ep in router.endpoints.items()
                 for reason, n in ep.stats.drops().items() if n}
        Path(stats_path).write_text(json.dumps({
            "gc": {g: [len(p), max(p, default=0.0)] for g, p in pauses.items()},
            "wakeups": router.wakeups, "drops": drops,
            "timers": {name: [len(r), sorted(r)[int(0.99 * (len(r) - 1))] if r else 0.0, max(r, default=0.0)]
                       for name, r in timer_runs.items()},
            "rx_frames": {name: ep.stats.rx_frames for name, ep in router.endpoints.items()}}))


# ---------------------------------------------------------------------------------------------
# What rejecting malformed input costs




def parser_costs(n: int = 5000) -> None:
    """Print what each kind of input costs the companion's router (``Router.feed`` on a UDP
    endpoint with the companion component attached, one datagram at a time, as a flood
    arrives) and its scanner alone, against pymavlink's robust parser (what MAVProxy runs), in
    ns per byte; and the router's cost per byte of each bad kind over its cost per byte of
    valid frames."""
    from companion.component import CompanionComponent
    from companion.mavparse import FrameScanner
    from companion.router import Router

    sinks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in sinks:
        s.bind(("127.0.0.1", 0))
    router = Router()
    router.add_endpoint("fc", f"udpout:127.0.0.1:{sinks[0].getsockname()[1]}")
    gcs = router.add_endpoint("gcs", f"udpout:127.0.0.1:{sinks[1].getsockname()[1]}")
    CompanionComponent(fc_timeout_s=1e9, gcs_timeout_s=1e9).attach(router)
    fc_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    router.feed(router.endpoints["fc"], fc_mav.heartbeat_encode(13, 3, 0, 0, 3).pack(fc_mav))  # 1/1 heard
    rows = {}
    try:
        for kind, datagrams in malformed_inputs(n).items():
            nbytes = sum(map(len, datagrams))
            drops0 = sum(gcs.stats.drops().values())
            t = time.perf_counter()
            for d in datagrams:
                router.feed(gcs, d)
            t_router = time.perf_counter() - t
            dropped = sum(gcs.stats.drops().values()) - drops0
            scanner = FrameScanner()
            t = time.perf_counter()
            for d in datagrams:
                for _ in scanner.frames(d, datagram=True):
                    pass
            t_scan = time.perf_counter() - t
            p = mavlink.MAVLink(None)
            p.robust_parsing = True
            t = time.perf_counter()
            for d in datagrams:
                try:
                    p.parse_buffer(d)
                except Exception:  # noqa: BLE001 - pymavlink raises on some malformed input
                    p = mavlink.MAVLink(None)
                    p.robust_parsing = True
            t_pym = time.perf_counter() - t
            rows[kind] = (nbytes, t_router / nbytes * 1e9, t_scan / nbytes * 1e9, t_pym / nbytes * 1e9,
                          t_router / len(datagrams) * 1e6, dropped)
            router.run_once(0)
    finally:
        router.stop()
        for s in sinks:
            s.close()
    base = rows["valid frames"][1]
    print(f"\nrejecting malformed input: {n} datagrams of each kind, one at a time "
          f"(load average {os.getloadavg()[0]:.2f})")
    print(f"{'input':<18} {'bytes':>7} {'router ns/B':>11} {'scanner ns/B':>12} {'pymavlink ns/B':>14} "
          f"{'router us/datagram':>18} {'drops counted':>13} {'router per byte / valid':>23}")
    for kind, (nbytes, r, s, pm, per_dg, dropped) in rows.items():
        print(f"{kind:<18} {nbytes:>7} {r:>11.1f} {s:>12.1f} {pm:>14.1f} {per_dg:>18.2f} {dropped:>13} "
              f"{r / base:>23.2f}")


def _print_row(r: dict) -> None:
    print(f"{r['router']:<10} {r['lat_p50_ms']:>11.3f} {r['lat_p99_ms']:>7.3f} {r['lat_max_ms']:>7.3f} "
          f"{r['lat_n']:>5}/{r['lat_sent']:<5} {r['up_p50_ms']:>11.3f} {r['up_p99_ms']:>7.3f} "
          f"{r['up_n']:>3}/{r['up_sent']:<3} {r['tp_fps']:>10.0f} {r['tp_received']:>7}/{r['tp_sent']:<7}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60000, help="throughput phase frames (default 60000)")
    ap.add_argument("--latency-frames", type=int, default=5000, help="latency phase frames (default 5000)")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="latency phase rate, frames/s (default 1000)")
    ap.add_argument("--up-frames", type=int, default=200, help="GCS->FC latency phase commands (default 200)")
    ap.add_argument("--up-rate-hz", type=float, default=200.0, help="GCS->FC command rate (default 200)")
    ap.add_argument("--only", choices=("companion", "mavproxy"))
    ap.add_argument("--rounds", type=int, default=3, help="interleaved runs of each router (default 3)")
    ap.add_argument("--parser-frames", type=int, default=5000,
                    help="datagrams of each kind in the malformed-input table (default 5000; 0: skip)")
    ap.add_argument("--parser-only", action="store_true", help="print the malformed-input table only")
    ap.add_argument("--run-companion", nargs=3, metavar=("FC", "OUT", "STATS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.run_companion:
        run_companion(*args.run_companion)
        return 0
    if not args.parser_only:
        kinds = [args.only] if args.only else ["companion", "mavproxy"]
        load0 = os.getloadavg()[0]
        rows = [run_one(k, args.frames, args.latency_frames, args.rate_hz, args.up_frames, args.up_rate_hz)
                for _ in range(args.rounds) for k in kinds]          # interleaved rounds
        print(f"MAVLink routing, TCP FC -> UDP sink, SYSTEM_TIME frames ({os.cpu_count()} CPUs, "
              f"load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after)")
        print(f"added latency: {args.latency_frames} frames FC->GCS at {args.rate_hz:g} frames/s, "
              f"{args.up_frames} COMMAND_LONG GCS->FC at {args.up_rate_hz:g}/s; saturated throughput "
              f"(FC->GCS): {args.frames} frames as fast as TCP takes them; {args.rounds} round(s)")
        header = (f"{'router':<10} {'FC->GCS p50':>11} {'p99 ms':>7} {'max ms':>7} {'received':>11} "
                  f"{'GCS->FC p50':>11} {'p99 ms':>7} {'recv':>7} {'frames/s':>10} {'delivered':>15}")
        print(header)
        for r in rows:
            _print_row(r)
        med = {}
        for k in kinds:
            mine = [r for r in rows if r["router"] == k]
            med[k] = {key: statistics.median(r[key] for r in mine) for key in mine[0]
                      if key not in ("router", "process")}
        if args.rounds > 1:
            print("median over rounds:")
            print(header)
            for k in kinds:
                _print_row({"router": k, **{key: (int(v) if key.endswith(("_n", "_sent", "_received")) else v)
                                            for key, v in med[k].items()}})
        if len(kinds) == 2:
            c, m = med["companion"], med["mavproxy"]
            print(f"companion / MAVProxy (medians): FC->GCS p99 {c['lat_p99_ms'] / m['lat_p99_ms']:.2f} "
                  f"(target <= 1), p50 {c['lat_p50_ms'] / m['lat_p50_ms']:.2f}; GCS->FC p99 "
                  f"{c['up_p99_ms'] / m['up_p99_ms']:.2f}; saturated throughput "
                  f"{c['tp_fps'] / m['tp_fps']:.1f}x (target >= 3)")
        for r in rows:
            p = r.get("process")
            if p:
                gcs = ", ".join(f"gen{g} {n} (longest {t * 1e3:.2f} ms)" for g, (n, t) in p["gc"].items())
                timers = ", ".join(f"{name} {n} runs (p99 {p99 * 1e3:.2f} ms, longest {mx * 1e3:.2f} ms)"
                                   for name, (n, p99, mx) in p["timers"].items())
                print(f"companion process: garbage collections {gcs}; selector wake-ups {p['wakeups']}; "
                      f"drops {p['drops'] or 'none'}; the component's timers: {timers}")
    if args.parser_frames > 0:
        parser_costs(args.parser_frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
