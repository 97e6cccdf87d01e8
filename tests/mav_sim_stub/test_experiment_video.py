"""``morphogear experiment --video``: a GIF where OSMesa is installed, a clear message where not."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(tmp_path, env_extra):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    env.update(env_extra)
    env["PYTHONPATH"] = str(ROOT)
    return subprocess.run([sys.executable, "-m", "morphogear.cli", "experiment", "--gait", "canter",
                           "--trials", "1", "--distance", "0.21", "--seed", "2", "--video",
                           "--out", str(tmp_path)], env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is None, reason="libosmesa6 not installed")
def test_video_is_written_with_osmesa(tmp_path):
    from PIL import Image

    p = _run(tmp_path, {})
    assert p.returncode == 0, p.stderr
    gif = tmp_path / "video_straight_canter.gif"
    assert gif.exists(), p.stdout + p.stderr
    with Image.open(gif) as im:
        assert im.n_frames > 30            # ~6 s of walking at 15 frames/s
        assert im.size == (400, 300)


def test_video_degrades_with_a_reason_without_offscreen_gl(tmp_path):
    p = _run(tmp_path, {"MUJOCO_GL": "glfw"})
    assert p.returncode == 0, p.stderr
    assert "--video unavailable" in p.stderr and "MUJOCO_GL=osmesa" in p.stderr
    assert (tmp_path / "results.json").exists()
    assert not list(tmp_path.glob("*.gif"))
