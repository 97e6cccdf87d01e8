"""Benchmark: the running companion keeping a walk on its line, in real time, with each line keeping setting.

``morphogear sim`` (robot with the joint-zero errors of ``--joint-errors-seed``, as
``morphogear experiment --seed``) sends its truth pose as ATT_POS_MOCAP at 50 Hz; this script
relays every datagram to the companion's ground-station endpoint (so the companion's ground
estimator fuses it) and keeps a copy as the truth. ``morphogear companion`` runs with the
line keeper off, or at ``--hz`` with ``--line-keeping cycles`` (a correction of each next gait
cycle), ``ticks`` (those and the body trim within the cycle) or ``trim`` (the trim alone). A WALK command over the script endpoint walks
``--distance`` straight ahead; the cross-track error of the truth against the line from where
the walk started (along the body's heading then) is reported per run, RMSE and max, with the
ratio against the first setting.

    python bench/line_keeping_live.py [--gait trot] [--distance 1.0] [--runs 2] [--modes off,cycles,ticks]

The lockstep experiment (``morphogear experiment --closed-loop ticks``) measures the same law
over 7 seeded trials; this checks that it works in the real processes, at real time.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.protocol import CMD_WALK, GAITS
from morphogear.commands.demo_cmd import free_port, stop_all, wait_line

REPO = Path(__file__).resolve().parents[1]


class MocapRelay:
    """Receives the sim's ATT_POS_MOCAP datagrams, records them, forwards them unchanged."""

    def __init__(self, listen_port: int, forward_port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", listen_port))
        self.sock.settimeout(0.2)
        self.forward = ("127.0.0.1", forward_port)
        self.parser = mavlink.MAVLink(None)
        self.samples: list[tuple[float, float, float, float]] = []   # (t, north, east, yaw)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            if addr == self.forward:
                # the companion answers its GCS endpoint's peer (this relay): never send its own
                # messages back to it (they would come in again as if from a ground station)
                continue
            self.sock.sendto(data, self.forward)
            try:
                msgs = self.parser.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for m in msgs:
                if m.get_type() == "ATT_POS_MOCAP":
                    w, x, y, z = m.q
                    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
                    self.samples.append((time.monotonic(), m.x, m.y, yaw))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def cross_track(samples, t0: float, t1: float) -> tuple[float, float, float]:
    """RMSE and max of the cross-track error (m) between t0 and t1, and the distance along."""
    s = np.array([r for r in samples if t0 <= r[0] <= t1])
    if len(s) < 10:
        raise SystemExit(f"only {len(s)} truth samples during the walk: is the mocap stream up?")
    n0, e0, yaw0 = s[0, 1], s[0, 2], s[0, 3]
    dn, de = s[:, 1] - n0, s[:, 2] - e0
    cross = -dn * math.sin(yaw0) + de * math.cos(yaw0)
    along = dn * math.cos(yaw0) + de * math.sin(yaw0)
    return float(np.sqrt(np.mean(cross ** 2))), float(np.max(np.abs(cross))), float(along[-1])


def start_stack(mode: str, args, out: Path, tag: str | None = None):
    """``morphogear sim`` (mocap to a relay) and ``morphogear companion`` with line keeping
    ``mode`` (off, cycles, ticks, trim); returns (processes, relay, script link), standing with
    the mocap fused; logs in ``out`` named by ``tag`` (default ``mode``). The caller stops them
    (``stop_all``, ``relay.close``)."""
    tag = tag or mode
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    py = [sys.executable, "-m", "morphogear.cli"]
    fc_port = free_port()
    relay_port, gcs_port, scripts_port = (free_port(socket.SOCK_DGRAM) for _ in range(3))
    relay = MocapRelay(relay_port, gcs_port)
    procs = []
    try:
        sim_log = out / f"sim-{tag}.log"
        sim = subprocess.Popen(py + ["sim", "--master", f"tcp:127.0.0.1:{fc_port}",
                                     "--joint-errors-seed", str(args.seed),
                                     "--mocap", f"udpout:127.0.0.1:{relay_port}", "--mocap-hz", "50"],
                               stdout=sim_log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=REPO)
        procs.append(sim)
        servos = wait_line(sim, sim_log, r"servo bus: (\S+)", 60.0).group(1)
        comp_log = out / f"companion-{tag}.log"
        # "off" must say so: the companion keeps lines by default (--line-keeping cycles)
        keeping = (["--body-trim-hz", "0"] if mode == "off"
                   else ["--body-trim-hz", f"{args.hz:g}", "--line-keeping", mode])
        comp = subprocess.Popen(py + ["companion", "--fc", f"tcp:127.0.0.1:{fc_port}", "--servos", servos,
                                      "--scripts", f"udpout:127.0.0.1:{scripts_port}",
                                      "--gcs", f"udpin:127.0.0.1:{gcs_port}", "--log-dir", "none",
                                      *keeping],
                                stdout=comp_log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=REPO)
        procs.append(comp)
        wait_line(comp, comp_log, r"companion 1/191 up", 60.0)
        link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{scripts_port}", source_system=255, source_component=190)
        link.wait_heartbeat(timeout=20)
        time.sleep(3.0)                     # standing, the estimator has the mocap
        return procs, relay, link
    except BaseException:
        stop_all(procs)
        relay.close()
        raise


def one_run(mode: str, args, out: Path) -> tuple[float, float, float, float]:
    procs, relay, link = start_stack(mode, args, out)
    try:
        gait = GAITS.index(args.gait)
        t0 = time.monotonic()
        link.mav.command_long_send(1, 191, CMD_WALK, 0, args.distance, 0.0, gait, 1.0, 0, 0, 1)
        deadline = t0 + 20.0 + args.distance / 0.05
        result = None
        while time.monotonic() < deadline:
            m = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if m is not None and m.command == CMD_WALK and m.result != mavlink.MAV_RESULT_IN_PROGRESS:
                result = m.result
                break
        t1 = time.monotonic()
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise SystemExit(f"walk ended with result {result} (logs in {out})")
        time.sleep(0.5)
        rmse, mx, along = cross_track(relay.samples, t0, t1 + 0.5)
        link.close()
        return rmse, mx, along, t1 - t0
    finally:
        stop_all(procs)
        relay.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", choices=("trot", "canter", "gallop"), default="trot")
    ap.add_argument("--distance", type=float, default=1.0, help="walk length, m (default 1)")
    ap.add_argument("--runs", type=int, default=2, help="runs per setting (default 2)")
    ap.add_argument("--modes", default="off,cycles,ticks",
                    help="comma-separated line keeping settings to compare (off, or the companion's --line-keeping "
                         "cycles / ticks / trim), the first is the baseline (default off,cycles,ticks)")
    ap.add_argument("--hz", type=float, default=50.0, help="the line keeper's rate, --body-trim-hz (default 50)")
    ap.add_argument("--seed", type=int, default=0, help="the sim robot's joint-zero errors (--joint-errors-seed)")
    args = ap.parse_args()
    settings = args.modes.split(",")
    bad = [m for m in settings if m not in ("off", "cycles", "ticks", "trim")]
    if bad:
        ap.error(f"unknown line keeping setting(s) {bad}: use off, cycles, ticks, trim")
    out = Path(tempfile.mkdtemp(prefix="line_keeping-"))
    print(f"line keeping live: {args.gait}, {args.distance:g} m, {args.runs} run(s) per setting, "
          f"robot errors of seed {args.seed} (logs in {out})")
    table = {}
    for mode in settings:
        for i in range(args.runs):
            rmse, mx, along, took = one_run(mode, args, out)
            table.setdefault(mode, []).append((rmse, mx))
            print(f"  line keeping {mode:>6}, run {i + 1}: cross-track RMSE {rmse * 100:5.2f} cm, "
                  f"max {mx * 100:5.2f} cm, walked {along:.2f} m in {took:.1f} s", flush=True)
    base = np.mean([r for r, _ in table[settings[0]]])
    print("\nsetting          RMSE (mean)   max (mean)   RMSE ratio to the first")
    for mode, runs in table.items():
        r, m = np.mean([a for a, _ in runs]), np.mean([b for _, b in runs])
        print(f"  {mode:>12}     {r * 100:6.2f} cm    {m * 100:6.2f} cm   {r / base:5.2f}")


if __name__ == "__main__":
    main()
