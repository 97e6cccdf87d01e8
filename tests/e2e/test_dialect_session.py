"""End to end: a short session of the real processes (``morphogear sim`` + ``morphogear companion
--mcap``, a walk commanded over MAVLink, one command under a deprecated id), then what other tools
make of its logs:

* pymavlink's ``mavutil`` with the generated dialect decodes MORPHOGEAR_STATUS from the tlog;
* MAVProxy, with ``--dialect morphogear`` and the XML installed as ``morphogear dialect install``
  does (into a pymavlink of the test's own, so the environment's is not written to), decodes it
  from the tlog's frames replayed to it;
* the companion's MCAP recording holds the Foxglove view's channels, read back with the mcap reader;
* ``morphogear log export`` turns the tlog and the joint CSV into the same channels.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import queue
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from foundation import dialect
from foundation import protocol as P
from foundation.protocol import MavResult
from morphogear.commands.demo_cmd import free_port, stop_all
from tests import REPO
from tests.e2e.vehicle_harness import VehicleLink, report
from tests.e2e.vehicle_priority import start_vehicle
from tests.mavproxy_exe import MAVPROXY, needs_mavproxy

pytestmark = pytest.mark.timeout(300)
HAS_FOXGLOVE = importlib.util.find_spec("foxglove") is not None and importlib.util.find_spec("mcap_protobuf") is not None


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("dialect_session")
    mcap = out / "logs" / "session.mcap"
    port = free_port(socket.SOCK_DGRAM)
    procs, link = [], None
    try:
        procs, _ = start_vehicle(out, free_port(), port,
                                 companion_args=("--mcap", str(mcap)) if HAS_FOXGLOVE else ())
        link = VehicleLink(port)
        link.wait_ready()
        time.sleep(1.0)
        t = link.walk(0.3)
        _, result = link.wait_ack(P.CMD_WALK, t, 60.0)
        assert result == MavResult.ACCEPTED, link.companion_texts(t)
        t = link.command(31011, 0)                       # STOP_AND_STAND under its old id
        _, result = link.wait_ack(31011, t, 20.0)
        assert result == MavResult.ACCEPTED
        link.wait_text(r"command id 31011 is deprecated, send 61001", t, 10.0)
        time.sleep(1.0)
    finally:
        if link is not None:
            link.close()
        stop_all(procs)
    (tlog,) = (out / "logs").glob("session-*.tlog")
    (joints,) = (out / "logs").glob("joints-*.csv")
    return out, tlog, joints, mcap


DECODE = """
import json, os, sys
os.environ["MAVLINK20"] = "1"                  # mavutil picks a dialect's MAVLink 2 library by this
from foundation import dialect
dialect.module()                               # generated, and known to pymavlink as "morphogear"
from pymavlink import mavutil
log = mavutil.mavlink_connection(sys.argv[1], dialect="morphogear")
out = []
while (m := log.recv_match(type="MORPHOGEAR_STATUS")) is not None:
    out.append(m.to_dict())
print(json.dumps(out))
"""


def test_mavutil_with_the_dialect_decodes_the_status_from_the_tlog(session):
    out, tlog, *_ = session
    r = subprocess.run([sys.executable, "-c", DECODE, str(tlog)], capture_output=True, text=True, timeout=120,
                       cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 0, r.stderr
    statuses = [P.CompanionStatus.from_fields(f) for f in json.loads(r.stdout)]
    assert len(statuses) > 20
    walking = [s for s in statuses if s.state == P.SupervisorState.WALKING]
    assert walking and any(s.motion == "walking" and s.gait == "trot" for s in walking)
    assert max(s.walked_m for s in statuses) > 0.2
    # measured joints, or all NaN for a status sent while the feedback was over 100 ms old (the
    # leg loop's process stalled: on a loaded 2-core machine it misses most deadlines), never a mix
    joints = [[q for leg in s.joints_rad for q in leg] for s in walking]
    measured = [qs for qs in joints if not all(math.isnan(q) for q in qs)]
    assert all(all(abs(q) < 3.2 for q in qs) for qs in measured)
    assert len(measured) > len(walking) / 2, f"{len(walking) - len(measured)} of {len(walking)} without feedback"
    assert any(s.command == P.CMD_WALK for s in walking)
    # the telemetry's share of the session: one status message instead of 22 NAMED_VALUE_FLOATs at 4 Hz
    from companion.tlog import read_tlog
    kinds = [m.get_type() for _, m in read_tlog(tlog, dialect=dialect.module())
             if (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)]
    total = sum(1 for _ in read_tlog(tlog))
    nvf = kinds.count("NAMED_VALUE_FLOAT")
    report("dialect session telemetry", frames=total, status=kinds.count("MORPHOGEAR_STATUS"),
           named_values=nvf, named_value_share=f"{100 * nvf / total:.0f} %")
    assert nvf / total < 0.25


def _pymavlink_of_our_own(root: Path) -> Path:
    """A pymavlink the test may write to: the real one's files linked, its generator copied (it
    finds the definitions from its own path) and its MAVLink 2 definitions folder a real folder."""
    import pymavlink

    real = Path(pymavlink.__file__).resolve().parent
    ov = root / "pymavlink"
    ov.mkdir(parents=True)
    for e in real.iterdir():
        if e.name == "__pycache__":
            continue
        if e.name == "generator":
            shutil.copytree(e, ov / e.name, ignore=shutil.ignore_patterns("__pycache__"))
        elif e.name == "dialects":
            (ov / "dialects").mkdir()
            for d in e.iterdir():
                if d.name == "v20":
                    (ov / "dialects" / "v20").mkdir()
                    for f in d.iterdir():
                        if f.name != "__pycache__":
                            os.symlink(f, ov / "dialects" / "v20" / f.name)
                elif d.name != "__pycache__":
                    os.symlink(d, ov / "dialects" / d.name)
        else:
            os.symlink(e, ov / e.name)
    return ov / "dialects" / "v20"


def _frames(tlog: Path):
    data = tlog.read_bytes()
    i = 0
    while i < len(data):
        i += 8
        n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0) if data[i] == 0xFD else 8 + data[i + 1]
        yield data[i:i + n]
        i += n


@needs_mavproxy
def test_mavproxy_with_the_dialect_decodes_the_status(session, tmp_path):
    out, tlog, *_ = session
    v20 = _pymavlink_of_our_own(tmp_path / "site")
    r = subprocess.run([sys.executable, "-m", "morphogear.cli", "dialect", "install", "--folder", str(v20)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 0 and (v20 / "morphogear.xml").is_file(), r.stderr
    port = free_port(socket.SOCK_DGRAM)
    env = dict(os.environ, PYTHONPATH=str(tmp_path / "site"))
    proc = subprocess.Popen([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--dialect=morphogear",
                             "--nowait", "--source-system=254", "--state-basedir", str(tmp_path / "state")],
                            cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    frames = list(_frames(tlog))[-600:]
    seen, line = [], None
    try:
        # MAVProxy starts and generates the dialect in its own time: replay a second of the tlog and
        # ask for the message until it answers, instead of guessing how long its start takes
        deadline = time.monotonic() + 90.0
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while line is None and time.monotonic() < deadline and proc.poll() is None:
                for frame in frames[:120]:
                    s.sendto(frame, ("127.0.0.1", port))
                    time.sleep(0.002)
                frames = frames[120:] + frames[:120]
                proc.stdin.write("status MORPHOGEAR_STATUS\n")
                proc.stdin.flush()
                end = time.monotonic() + 1.0
                while line is None and (left := end - time.monotonic()) > 0:
                    try:
                        x = lines.get(timeout=left)
                    except queue.Empty:
                        break
                    seen.append(x)
                    if "MORPHOGEAR_STATUS {" in x:
                        line = x
        if proc.poll() is None:
            proc.stdin.write("exit\n")
            proc.stdin.close()                     # and the end of its input, as a terminal's ^D
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert (v20 / "morphogear.py").is_file()           # pymavlink generated it from the installed XML
    while not lines.empty():
        seen.append(lines.get())
    assert line is not None, "".join(seen)[-3000:]
    assert "joint_position :" in line and "state :" in line and "estimate_flags :" in line


@pytest.mark.skipif(not HAS_FOXGLOVE, reason="the recording needs the [foxglove] extra and the [test] extra's mcap reader")
def test_the_sessions_mcap_holds_the_views_channels(session):
    from companion import foxglove_view as fv
    from tests.mcap_reading import read_mcap

    out, tlog, joints, mcap = session
    channels, msgs = read_mcap(mcap)
    assert set(channels) == set(fv.TOPICS)
    status = [m for _, m in msgs[fv.TOPIC_STATUS]]
    states = {m["state"] for m in status}
    assert {"ON_GROUND", "WALKING"} <= states
    # the walk's gait phase runs through its cycle, the feet lift and set down by turns, and
    # the FC's battery comes through
    walking = [m for m in status if m["state"] == "WALKING"]
    phases = [m["phase"] for m in walking]
    assert min(phases) < 0.25 and max(phases) > 0.5, phases
    patterns = {tuple(m["feet_in_contact"]) for m in walking}
    assert (True,) * 4 in patterns and any(sum(p) == 2 for p in patterns), patterns
    battery = [m["battery_pct"] for m in status if m["battery_pct"] is not None]
    assert battery and all(0.0 < b <= 100.0 for b in battery)
    (_, scene) = msgs[fv.TOPIC_LEGS][-1]
    assert len(scene.entities[0].lines) == 4 and len(scene.entities[0].spheres) == 4
    body_tf = [t for _, m in msgs[fv.TOPIC_TF] for t in m.transforms if t.child_frame_id == "body"]
    assert body_tf and abs(body_tf[-1].translation.z) < 1.0           # the body stands, NED down
    texts = [m.message for _, m in msgs[fv.TOPIC_LOG]]
    assert "state WALKING" in texts and any("deprecated" in t for t in texts)


@pytest.mark.skipif(not HAS_FOXGLOVE, reason="log export needs the [foxglove] extra and the [test] extra's mcap reader")
def test_log_export_turns_the_tlog_and_the_joint_csv_into_the_views_channels(session, tmp_path):
    from companion import foxglove_view as fv
    from tests.mcap_reading import read_mcap

    out, tlog, joints, _ = session
    dest = tmp_path / "export.mcap"
    r = subprocess.run([sys.executable, "-m", "morphogear.cli", "log", "export", str(tlog), "--joints", str(joints),
                        "--mcap", str(dest), "--json"], capture_output=True, text=True, timeout=180, cwd=REPO)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["csv_rows_used"] > summary["status_messages"] > 20      # 20 Hz from the CSV, 5 Hz statuses
    channels, msgs = read_mcap(dest)
    assert set(channels) == set(fv.TOPICS)
    first, last = msgs[fv.TOPIC_STATUS][0][0], msgs[fv.TOPIC_STATUS][-1][0]
    stamps = [struct.unpack(">Q", tlog.read_bytes()[:8])[0] * 1000]
    assert abs(first - stamps[0]) < 120e9 and last > first                 # on the tlog's wall clock
    goals = msgs[fv.TOPIC_GOALS]
    assert len(goals) == summary["csv_rows_used"] and len(goals[0][1].joints) == 12
    again = subprocess.run([sys.executable, "-m", "morphogear.cli", "log", "export", str(tlog), "--mcap", str(dest)],
                           capture_output=True, text=True, timeout=60, cwd=REPO)
    assert again.returncode == 2 and "exists" in again.stderr               # never overwritten
