"""A corrupt or incompatible params file (or an unsafe signing key) at the start of
``morphogear companion`` / ``morphogear sim``: real processes, exit code 2, one line that names
the file and the key, and nothing opened or moved -- the servo pty gets no byte, the FC's TCP
server no connection, the UDP endpoints no datagram, and the simulator prints no endpoint."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(120)


def _params(tmp_path: Path, name: str, edit) -> Path:
    d = tmp_path / "params"
    shutil.copytree(REPO / "foundation" / "params_data", d)
    p = d / name
    edit(p)
    return d


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "morphogear.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=90)


CASES = [
    ("robot.toml", lambda p: p.write_text(p.read_text().replace("version = 1", "version = 3", 1)),
     ["robot.toml", "version", "unsupported version 3"]),
    ("gait.toml", lambda p: p.write_text(p.read_text().replace("[trot]", "[trot]\nstride_yards = 2", 1)),
     ["gait.toml", "stride_yards", "unknown key"]),
    ("robot.toml", lambda p: p.write_bytes(b"\x00\xff\xfe garbage \x81" * 20),
     ["robot.toml", "not valid TOML"]),
    # it was loaded after the servo bus had opened and the legs had taken their stance
    ("assist.toml", lambda p: p.write_text(p.read_text().replace("version = 1", "version = 1\nbogus_n = 1", 1)),
     ["assist.toml", "bogus_n", "unknown"]),
    # the calibration is folded into the servo map before the bus opens; the estimator tuning too
    ("calibration.toml", lambda p: p.write_text(p.read_text().replace("right_front = [0.0000", "right_front = [12.0", 1)),
     ["calibration.toml", "right_front[0]", "outside"]),
    ("estimator.toml", lambda p: p.write_text(p.read_text().replace("rate_hz = 10.0", "rate_hz = 1.0", 1)),
     ["estimator.toml", "forward.rate_hz", "outside"]),
]


@pytest.mark.parametrize("name, edit, expected", CASES,
                         ids=["incompatible", "unknown-key", "corrupt", "assist-unknown-key",
                              "calibration-out-of-range", "estimator-forward-rate"])
def test_companion_refuses_bad_params_before_opening_anything(tmp_path, name, edit, expected):
    params = _params(tmp_path, name, edit)
    master, slave = os.openpty()
    fc = socket.socket()
    fc.bind(("127.0.0.1", 0))
    fc.listen(1)
    fc.setblocking(False)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    try:
        r = _run("companion", "--params", str(params), "--servos", os.ttyname(slave),
                 "--fc", f"tcp:127.0.0.1:{fc.getsockname()[1]}",
                 "--gcs", f"udpout:127.0.0.1:{gcs.getsockname()[1]}", "--scripts", "none",
                 "--log-dir", str(tmp_path / "logs"))
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("morphogear companion: error: "), r.stderr
        for word in expected:
            assert word in lines[0]
        assert r.stdout == ""
        _assert_untouched(master, fc, gcs)
        assert not (tmp_path / "logs").exists()
    finally:
        os.close(master)
        os.close(slave)
        fc.close()
        gcs.close()


def test_companion_refuses_a_signing_key_others_can_read(tmp_path):
    key = tmp_path / "gcs.key"
    key.write_text("passphrase\n")
    key.chmod(0o644)
    master, slave = os.openpty()
    fc = socket.socket()
    fc.bind(("127.0.0.1", 0))
    fc.listen(1)
    fc.setblocking(False)
    try:
        r = _run("companion", "--servos", os.ttyname(slave), "--fc", f"tcp:127.0.0.1:{fc.getsockname()[1]}",
                 "--gcs-signing-key", str(key), "--log-dir", "none")
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(key) in lines[0] and "0644" in lines[0] and "chmod 600" in lines[0]
        _assert_untouched(master, fc, None)
    finally:
        os.close(master)
        os.close(slave)
        fc.close()


def _assert_untouched(master: int, fc: socket.socket, udp: socket.socket | None) -> None:
    os.set_blocking(master, False)
    try:
        got = os.read(master, 4096)
    except BlockingIOError:
        got = b""
    assert got == b"", f"the servo port got {got.hex()}"
    with pytest.raises(BlockingIOError):
        fc.accept()                                   # no connection was made to the FC
    if udp is not None:
        with pytest.raises(BlockingIOError):
            udp.recv(4096)


@pytest.mark.parametrize("name, edit, expected", [
    ("gait.toml", lambda p: p.write_text(p.read_text().replace("[trot]", "[trot]\nstride_yards = 2", 1)),
     ["gait.toml", "stride_yards", "unknown key"]),
    ("fc_defaults.parm", lambda p: p.write_text(p.read_text() + "\nANGLE_MAX forty\n"),
     ["fc_defaults.parm", "line", "ANGLE_MAX", "not a number"]),
], ids=["gait-unknown-key", "parm-bad-value"])
def test_sim_refuses_bad_params_before_serving(tmp_path, name, edit, expected):
    params = _params(tmp_path, name, edit)
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    r = _run("sim", "--dir", str(params), "--master", f"tcp:127.0.0.1:{port}", "--duration", "5")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("morphogear sim: error: "), r.stderr
    for word in expected:
        assert word in lines[0]
    assert "MAVLink endpoint" not in r.stdout and "servo bus" not in r.stdout
