"""Benchmark: the companion under floods and load while the robot walks a 1 m trot.

For each case a fresh ``morphogear sim`` and ``morphogear companion`` (real processes, default
options; the companion's scripts and ground-station endpoints send to two UDP ports this
script binds) stand up; a WALK of ``--distance`` (trot) is sent and, one second into the walk,
the disturbance starts:

* ``0`` none: the walk alone, the baseline for the others in the same conditions;
* ``a`` 5,000 malformed datagrams in 1 s at the ground-station port (bad CRC, truncated,
  random bytes, unknown message ids, oversized length, in equal shares, shuffled);
* ``b`` 20,000 valid frames/s for 30 s at the ground-station port (HEARTBEAT, SYSTEM_TIME and
  NAMED_VALUE_FLOAT broadcasts from system 200, one frame per datagram: everything the router
  accepts of them goes to the FC and the other endpoint, and to the local component);
* ``c`` the same at the scripts port;
* ``d`` a busy loop on each core (two processes at normal priority) until the walk ends;
* ``e`` 1e-3 byte noise on the servo bus (the sim's ``SIM_SRV_NOISE``, set over MAVLink
  through the companion) until the walk ends.

The flood comes from the peer bound to that endpoint's port (it learns the companion's
address from the companion's own heartbeats there); the figures are taken on the other
endpoint (the scripts one for a, b, d and e; the ground-station one for c), which sends the
WALK and, ``--probe-hz`` times a second, one REQUEST_MESSAGE to the companion (1/191) and one
to the FC (1/1), each only once the last one to that target was answered or timed out
(``--ack-timeout-s``, counted lost). Printed per case, during the disturbance (from the last
loop report before it to the first after the disturbance and the walk ended) and after it
(``--after-s`` more):

* the 200 Hz loop's rate, p99 and max tick lateness, and deadline misses, from the
  companion's loop report (``loop: ticks ...``, one line each 10 s: cumulative ticks and misses,
  lateness over the last 2,000 ticks);
* command-ack latency p50 / p99 (and lost) of the REQUEST_MESSAGEs to 1/191 and to 1/1;
* FC telemetry (frames from 1/1) delivered to the measuring endpoint per second, before,
  during and after, and the flood's frames that reached it through the companion;
* the walk's final result and how long it took; the flood's achieved send rate.

    .venv/bin/python bench/flood.py [--cases a,b,c,d,e] [--distance 1.0] [--flood-hz 20000]
        [--flood-s 30] [--malformed 5000] [--probe-hz 5] [--after-s 10]
        [--loop-slice-us US|kernel] [--rt-priority N] [--servo-rt-priority N] [--sim-nice N]
        [--adapter-latency-ms MS]
        [--servo-io tick|thread] [--servo-fast-read auto|on|off] [--spin-us US] [--quiet-us US] [--switch-us US] [--leg-loop-cpu N]

The leg loop without the I/O thread, the 100 us slice, the sleep to the deadline and the quiet
window that it has by default (docs/decisions.md, "Keeping time under a busy computer"):
``--servo-io tick --loop-slice-us kernel --spin-us 500 --quiet-us 0 --switch-us 500``.

Nothing is asserted. The leg loop runs in its own process (the companion's default), so its
figures show what a flood on the router's process costs it through the shared cores on this
machine; the flooder and the simulator run on the same cores (on the robot they would not: the
flooder's CPU share is printed), and the load average is printed with each case.
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavparse import FrameScanner  # noqa: E402
from companion.servo.driver import FAST_SYNC_READ_CHOICES  # noqa: E402
from foundation.protocol import CMD_WALK, GAITS  # noqa: E402
from mav_sim_stub.disturbances import FLOOD_SYSID, CpuHogs, Flood, malformed_burst, valid_flood  # noqa: E402
from morphogear.commands.demo_cmd import free_port, stop_all, wait_line  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

LOOP_RE = re.compile(r"loop: ticks (\d+), deadline misses (\d+), servo errors (\d+), bus retries (\d+), "
                     r"lateness p99 ([\d.]+) ms max ([\d.]+) ms[^\n]*?(?:goals to the bus p99 ([\d.]+) ms)?$", re.M)
REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE
CASES = {"0": "the walk alone (a baseline in the same conditions)", "a": "5,000 malformed in 1 s at gcs",
         "b": "valid flood at gcs", "c": "valid flood at scripts", "d": "CPU hog on both cores",
         "e": "servo bus noise 1e-3"}


# ---------------------------------------------------------------------------------------------
# The measuring peer


@dataclass
class Probe:
    sent_s: float
    acked_s: float | None = None


@dataclass
class Peer:
    """A UDP peer bound where one of the companion's endpoints sends (the measuring side):
    counts what arrives by sender, keeps COMMAND_ACKs and PARAM_VALUEs, sends commands back."""

    port: int
    sysid: int
    compid: int = 190
    sock: socket.socket = field(init=False)
    companion: tuple[str, int] | None = None
    fc_frames: list[float] = field(default_factory=list)        # arrival times of 1/1 frames
    flood_frames: list[float] = field(default_factory=list)     # frames of FLOOD_SYSID through the companion
    acks: list[tuple[float, int, int, int]] = field(default_factory=list)   # (t, compid, command, result)
    params: dict[str, float] = field(default_factory=dict)
    texts: list[tuple[float, str]] = field(default_factory=list)   # the companion's STATUSTEXTs
    probes: dict[int, list[Probe]] = field(default_factory=lambda: {191: [], 1: []})

    def __post_init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", self.port))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self.decoder = mavlink.MAVLink(None)
        self.scanner = FrameScanner()
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._read, daemon=True)]
        self._threads[0].start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            self.companion = addr
            for f in self.scanner.frames(data, datagram=True):
                if (f.sysid, f.compid) == (1, 1):
                    self.fc_frames.append(now)
                elif f.sysid == FLOOD_SYSID:
                    self.flood_frames.append(now)
                if f.msgid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK and f.sysid == 1:
                    m = self.decoder.decode(bytearray(f.raw))
                    if m.target_system in (0, self.sysid):
                        self._on_ack(now, f.compid, m.command, m.result)
                elif f.msgid == mavlink.MAVLINK_MSG_ID_PARAM_VALUE and f.sysid == 1:
                    m = self.decoder.decode(bytearray(f.raw))
                    self.params[m.param_id] = m.param_value
                elif f.msgid == mavlink.MAVLINK_MSG_ID_STATUSTEXT and (f.sysid, f.compid) == (1, 191):
                    m = self.decoder.decode(bytearray(f.raw))
                    self.texts.append((now, m.text))

    def _on_ack(self, now: float, compid: int, command: int, result: int) -> None:
        with self.lock:
            self.acks.append((now, compid, command, result))
            if command == REQUEST_MESSAGE and compid in self.probes:
                pending = self.probes[compid]
                if pending and pending[-1].acked_s is None:
                    pending[-1].acked_s = now

    def wait_companion(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.companion is None and time.monotonic() < deadline:
            time.sleep(0.05)
        if self.companion is None:
            raise SystemExit(f"nothing from the companion on port {self.port} in {timeout_s:g} s")

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.companion)

    def command(self, target_comp: int, command: int, *params: float) -> float:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(1, target_comp, command, 0, *p))
        return time.monotonic()

    def set_param(self, name: str, value: float, timeout_s: float = 10.0) -> float:
        self.params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(self.mav.param_set_encode(1, 1, name.encode(), float(value),
                                                mavlink.MAV_PARAM_TYPE_REAL32))
            t = time.monotonic()
            while time.monotonic() - t < 1.0:
                if name in self.params:
                    return self.params[name]
                time.sleep(0.02)
        raise SystemExit(f"no PARAM_VALUE for {name} in {timeout_s:g} s")

    def start_probing(self, rate_hz: float, timeout_s: float) -> None:
        """REQUEST_MESSAGE (AUTOPILOT_VERSION) to 1/191 and to 1/1, each sent when the last one
        to that target was answered or timed out."""
        def run():
            period = 1.0 / rate_hz
            while not self._stop.is_set():
                now = time.monotonic()
                for comp, pending in self.probes.items():
                    with self.lock:
                        last = pending[-1] if pending else None
                        due = last is None or last.acked_s is not None or now - last.sent_s > timeout_s
                        if due:
                            pending.append(Probe(now))
                    if due:
                        self.command(comp, REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                self._stop.wait(period)
        t = threading.Thread(target=run, daemon=True)
        t.start()
        self._threads.append(t)

    def walk_result(self, since: float) -> tuple[float, int] | None:
        with self.lock:
            for t, comp, cmd, res in self.acks:
                if t >= since and comp == 191 and cmd == CMD_WALK and res != mavlink.MAV_RESULT_IN_PROGRESS:
                    return t, res
        return None

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        self.sock.close()


def ack_figures(probes: list[Probe], t0: float, t1: float, timeout_s: float) -> str:
    sent = [p for p in probes if t0 <= p.sent_s < t1]
    lat = sorted((p.acked_s - p.sent_s) * 1e3 for p in sent if p.acked_s is not None)
    lost = sum(1 for p in sent if p.acked_s is None and p.sent_s + timeout_s < time.monotonic())
    if not lat:
        return f"no acks ({len(sent)} sent, {lost} lost)"
    p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
    return f"{lat[len(lat) // 2]:6.1f} / {p99:6.1f} ms ({len(lat)} acked, {lost} lost)"


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rate_in(times: list[float], t0: float, t1: float) -> float:
    return sum(1 for t in times if t0 <= t < t1) / max(t1 - t0, 1e-9)


# ---------------------------------------------------------------------------------------------
# Disturbances (each in its own process: the bench's own interpreter stays out of their way)










# ---------------------------------------------------------------------------------------------
# The stack and its loop report


class LoopLog:
    """Follows the companion's log and timestamps each loop report line as it appears."""

    def __init__(self, path: Path):
        self.path = path
        self.lines: list[tuple[float, tuple]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._follow, daemon=True)
        self._thread.start()

    def _follow(self) -> None:
        pos = 0
        while not self._stop.is_set():
            try:
                with self.path.open() as fh:
                    fh.seek(pos)
                    text = fh.read()
                    pos = fh.tell()
            except FileNotFoundError:
                text = ""
            now = time.monotonic()
            for m in LOOP_RE.finditer(text):
                ticks, misses, errors, retries = map(int, m.groups()[:4])
                lag = float(m.group(7)) if m.group(7) else None
                self.lines.append((now, (ticks, misses, errors, retries, float(m.group(5)), float(m.group(6)), lag)))
            self._stop.wait(0.1)

    def last_before(self, t: float):
        before = [x for x in self.lines if x[0] <= t]
        return before[-1] if before else None

    def wait_after(self, t: float, timeout_s: float = 25.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            after = [x for x in self.lines if x[0] > t]
            if after:
                return after[0]
            time.sleep(0.1)
        return None

    def window(self, a, b) -> str:
        """The loop between report lines ``a`` and ``b``."""
        if a is None or b is None:
            return "no loop report"
        (ta, (ticks_a, miss_a, err_a, *_)), (tb, (ticks_b, miss_b, err_b, *_)) = a, b
        covered = [x for x in self.lines if ta < x[0] <= tb]
        p99 = max(x[1][4] for x in covered)
        mx = max(x[1][5] for x in covered)
        ticks = ticks_b - ticks_a
        misses = miss_b - miss_a
        lags = [x[1][6] for x in covered if x[1][6] is not None]
        return (f"{ticks / (tb - ta):6.1f} Hz, lateness p99 {p99:5.2f} ms max {mx:6.2f} ms, misses {misses} "
                f"({misses / max(ticks, 1):.2%}) over {tb - ta:4.1f} s, servo errors {err_b - err_a}"
                + (f", goals to the bus p99 {max(lags):.2f} ms" if lags else ""))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def start_stack(out: Path, tag: str, gcs_port: int, scripts_port: int,
                companion_args: tuple[str, ...] = (), sim_args: tuple[str, ...] = (),
                sim_nice: int | None = None) -> tuple[list, Path]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    py = [sys.executable, "-m", "morphogear.cli"]
    fc_port = free_port()
    sim_log, comp_log = out / f"sim-{tag}.log", out / f"companion-{tag}.log"
    procs = []
    try:
        nice = ["--nice", str(sim_nice)] if sim_nice is not None else []
        sim = subprocess.Popen(py + ["sim", "--master", f"tcp:127.0.0.1:{fc_port}", *nice, *sim_args],
                               stdout=sim_log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=REPO)
        procs.append(sim)
        servos = wait_line(sim, sim_log, r"servo bus: (\S+)", 60.0).group(1)
        comp = subprocess.Popen(py + ["companion", "--fc", f"tcp:127.0.0.1:{fc_port}", "--servos", servos,
                                      "--scripts", f"udpout:127.0.0.1:{scripts_port}",
                                      "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--log-dir", "none",
                                      *companion_args],
                                stdout=comp_log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=REPO)
        procs.append(comp)
        wait_line(comp, comp_log, r"companion 1/191 up", 60.0)
        return procs, comp_log
    except BaseException:
        stop_all(procs)
        raise


# ---------------------------------------------------------------------------------------------


def run_case(case: str, args, out: Path) -> dict:
    gcs_port, scripts_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    flood_at = {"a": "gcs", "b": "gcs", "c": "scripts"}.get(case)
    measure_at = "gcs" if flood_at == "scripts" else "scripts"
    flood = None
    if case == "a":
        flood = Flood(gcs_port, malformed_burst(args.malformed), args.malformed / 1.0, 1.0)
    elif case in ("b", "c"):
        flood = Flood(gcs_port if case == "b" else scripts_port, valid_flood(), args.flood_hz, args.flood_s)
    extra = ("--loop-slice-us", args.loop_slice_us) if args.loop_slice_us else ()
    if args.rt_priority:
        extra += ("--rt-priority", str(args.rt_priority))
    if args.servo_io is not None:
        extra += ("--servo-io", args.servo_io)
    if args.servo_fast_read is not None:
        extra += ("--servo-fast-read", args.servo_fast_read)
    if args.spin_us is not None:
        extra += ("--spin-us", f"{args.spin_us:g}")
    if args.quiet_us is not None:
        extra += ("--loop-quiet-us", f"{args.quiet_us:g}")
    if args.switch_us is not None:
        extra += ("--loop-switch-us", f"{args.switch_us:g}")
    if args.leg_loop_cpu is not None:
        extra += ("--leg-loop-cpu", str(args.leg_loop_cpu))
    sim_extra = ("--servo-rt-priority", str(args.servo_rt_priority)) if args.servo_rt_priority else ()
    if args.adapter_latency_ms is not None:
        sim_extra += ("--servo-adapter-latency-ms", f"{args.adapter_latency_ms:g}")
    procs, comp_log = start_stack(out, case, gcs_port, scripts_port, extra, sim_extra, args.sim_nice)
    loop = LoopLog(comp_log)
    peer = Peer(scripts_port if measure_at == "scripts" else gcs_port, sysid=245 if measure_at == "scripts" else 255)
    hogs = CpuHogs()
    try:
        peer.wait_companion(20.0)
        time.sleep(3.0)                             # the body settles into its stance
        peer.start_probing(args.probe_hz, args.ack_timeout_s)
        # start right after a loop report, so the case's windows hold little else
        first = loop.wait_after(time.monotonic(), 15.0)
        if case == "e":
            value = peer.set_param("SIM_SRV_NOISE", 1e-3)
            print(f"  SIM_SRV_NOISE set to {value:g}", flush=True)
        t_walk = peer.command(191, CMD_WALK, args.distance, 0.0, float(GAITS.index("trot")), 1.0, 0, 0, 0)
        time.sleep(1.0)
        t_dist = time.monotonic()
        cpu0 = {name: cpu_s(p.pid) for name, p in zip(("sim", "companion"), procs, strict=True)}
        if flood is not None:
            flood.start()
        if case == "d":
            hogs.start()
        walk_deadline = t_walk + 30.0 + args.distance / 0.03
        dist_s = {"a": 1.0, "b": args.flood_s, "c": args.flood_s}.get(case, 0.0)
        result = None
        while time.monotonic() < max(walk_deadline, t_dist + dist_s):
            result = result or peer.walk_result(t_walk)
            if result is not None and time.monotonic() >= t_dist + dist_s:
                break
            time.sleep(0.1)
        hogs.stop()
        sent = took = flood_cpu = None
        if flood is not None:
            sent, took, flood_cpu = flood.join(30.0)
        t_end = time.monotonic()
        cpu = {name: (cpu_s(p.pid) - cpu0[name]) / (t_end - t_dist)
               for name, p in zip(("sim", "companion"), procs, strict=True)}
        if case == "e":
            peer.set_param("SIM_SRV_NOISE", 0.0)
        time.sleep(args.after_s)
        t_after = time.monotonic()
        a0 = loop.last_before(t_dist) or first
        a1 = loop.wait_after(t_end)
        a2 = loop.wait_after(max(t_after, a1[0] + 1.0) if a1 else t_after)
        row = {
            "case": case, "what": CASES[case], "load": os.getloadavg()[0], "measured at": measure_at,
            "loop during": loop.window(a0, a1), "loop after": loop.window(a1, a2),
            "ack 1/191 during": ack_figures(peer.probes[191], t_dist, t_end, args.ack_timeout_s),
            "ack 1/191 after": ack_figures(peer.probes[191], t_end, t_after, args.ack_timeout_s),
            "ack 1/1 during": ack_figures(peer.probes[1], t_dist, t_end, args.ack_timeout_s),
            "ack 1/1 after": ack_figures(peer.probes[1], t_end, t_after, args.ack_timeout_s),
            "FC telemetry": (f"{rate_in(peer.fc_frames, t_dist - 5.0, t_dist):.0f} frames/s before, "
                             f"{rate_in(peer.fc_frames, t_dist, t_end):.0f} during, "
                             f"{rate_in(peer.fc_frames, t_end, t_after):.0f} after"),
            "CPU during": f"companion {cpu['companion']:.0%} of a core, sim {cpu['sim']:.0%}",
            "walk": ("no final ack" if result is None else
                     f"{mavlink.enums['MAV_RESULT'][result[1]].name} after {result[0] - t_walk:.1f} s"),
        }
        if result is None or result[1] != mavlink.MAV_RESULT_ACCEPTED:
            said = [x for t, x in peer.texts if t >= t_walk]
            row["companion said"] = "; ".join(said[-4:]) or "nothing"
        if flood is not None:
            row["flood"] = (f"{sent} datagrams in {took:.1f} s ({sent / took:.0f}/s) at {flood_at}, the flooder "
                            f"using {flood_cpu / took:.0%} of a core here; {rate_in(peer.flood_frames, t_dist, t_end):.0f} "
                            f"frames/s of it reached {measure_at}")
        return row
    finally:
        hogs.stop()
        peer.close()
        loop.close()
        stop_all(procs)
        if flood is not None and flood.proc.is_alive():
            flood.proc.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="0,a,b,c,d,e", help="which cases, comma-separated (default 0,a,b,c,d,e)")
    ap.add_argument("--distance", type=float, default=1.0, help="trot length, m (default 1)")
    ap.add_argument("--malformed", type=int, default=5000, help="case a: malformed datagrams in 1 s (default 5000)")
    ap.add_argument("--flood-hz", type=float, default=20000.0, help="cases b, c: valid frames/s (default 20000)")
    ap.add_argument("--flood-s", type=float, default=30.0, help="cases b, c: flood length, s (default 30)")
    ap.add_argument("--probe-hz", type=float, default=5.0, help="REQUEST_MESSAGEs per second to each target (default 5)")
    ap.add_argument("--ack-timeout-s", type=float, default=2.0, help="a probe unanswered this long is lost (default 2)")
    ap.add_argument("--after-s", type=float, default=10.0, help="measured after the disturbance, s (default 10)")
    ap.add_argument("--loop-slice-us", default=None, metavar="US|kernel",
                    help="run the companion with --loop-slice-us (the leg loop's EEVDF slice at normal "
                         "priority; default: the companion's, 100 us where the kernel takes it)")
    ap.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="run the companion with --rt-priority N (the leg loop under SCHED_FIFO; needs "
                         "CAP_SYS_NICE; default: normal priority, the figures the targets are about)")
    ap.add_argument("--servo-io", choices=("tick", "thread"), default=None,
                    help="run the companion with --servo-io (the servo bus's calls on an I/O thread, or on "
                         "the loop's thread; default: the companion's, thread)")
    ap.add_argument("--servo-fast-read", choices=FAST_SYNC_READ_CHOICES, default=None,
                    help="run the companion with --servo-fast-read (off: the servos read with SyncRead, one "
                         "status packet each, instead of one Fast Sync Read packet for all; default: the "
                         "companion's, auto)")
    ap.add_argument("--spin-us", type=float, default=None, metavar="US",
                    help="run the companion with --spin-us US (the leg loop wakes that early and spins to "
                         "each deadline; 0: it sleeps to the deadline; default: the companion's)")
    ap.add_argument("--quiet-us", type=float, default=None, metavar="US",
                    help="run the companion with --loop-quiet-us US (the leg loop's other threads keep out "
                         "of the interpreter that long before each deadline; 0: no window; default: the "
                         "companion's)")
    ap.add_argument("--switch-us", type=float, default=None, metavar="US",
                    help="run the companion with --loop-switch-us US (the leg loop process's interpreter "
                         "switch interval; default: the companion's)")
    ap.add_argument("--leg-loop-cpu", type=int, default=None, metavar="N",
                    help="run the companion with --leg-loop-cpu N (the leg loop's process pinned to CPU N; "
                         "default: the OS decides)")
    ap.add_argument("--servo-rt-priority", type=int, default=None, metavar="N",
                    help="serve the sim's emulated servos from a SCHED_FIFO thread at priority N, as real "
                         "servos answer from their own chips whatever the computer's load (needs "
                         "CAP_SYS_NICE; default: normal scheduling, so a hog slows the servos too)")
    ap.add_argument("--adapter-latency-ms", type=float, default=None, metavar="MS",
                    help="the sim's emulated servos behind a USB adapter with this latency timer, as "
                         "`morphogear sim --servo-adapter-latency-ms` (default: none)")
    ap.add_argument("--sim-nice", type=int, default=None, metavar="N",
                    help="run the simulator at nice N (its --nice): with N < 0 (needs CAP_SYS_NICE) the emulated "
                         "servos and the FC, which on the robot have chips of their own, keep up while the "
                         "companion, at normal priority, shares the cores with the disturbance (default: "
                         "the simulator at normal priority too)")
    args = ap.parse_args()
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad:
        ap.error(f"unknown case(s) {bad}: use {','.join(CASES)}")
    out = Path(tempfile.mkdtemp(prefix="flood-"))
    slice_note = f"leg loop slice {args.loop_slice_us}" if args.loop_slice_us else "the companion's defaults"
    if args.rt_priority:
        slice_note += f", leg loop at SCHED_FIFO {args.rt_priority}"
    if args.servo_io is not None:
        slice_note += f", --servo-io {args.servo_io}"
    if args.servo_fast_read is not None:
        slice_note += f", --servo-fast-read {args.servo_fast_read}"
    if args.spin_us is not None:
        slice_note += f", spin {args.spin_us:g} us"
    if args.quiet_us is not None:
        slice_note += f", quiet window {args.quiet_us:g} us"
    if args.switch_us is not None:
        slice_note += f", switch interval {args.switch_us:g} us"
    if args.leg_loop_cpu is not None:
        slice_note += f", leg loop on CPU {args.leg_loop_cpu}"
    if args.sim_nice is not None:
        slice_note += f", the simulator at nice {args.sim_nice}"
    if args.servo_rt_priority:
        slice_note += f", emulated servos at SCHED_FIFO {args.servo_rt_priority}"
    if args.adapter_latency_ms is not None:
        slice_note += f", the servos behind a USB adapter with a {args.adapter_latency_ms:g} ms latency timer"
    print(f"flood bench: {args.distance:g} m trot per case, cases {','.join(cases)} ({os.cpu_count()} CPUs; "
          f"{slice_note}; logs in {out})", flush=True)
    for case in cases:
        print(f"\ncase {case}: {CASES[case]} (starting)", flush=True)
        row = run_case(case, args, out)
        print(f"case {row['case']}: {row['what']} (load average {row['load']:.2f}, measured at {row['measured at']})")
        for key, value in row.items():
            if key not in ("case", "what", "load", "measured at"):
                print(f"  {key:<17} {value}", flush=True)


if __name__ == "__main__":
    main()
