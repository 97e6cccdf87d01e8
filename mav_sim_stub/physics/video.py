"""Offscreen rendering of a run to a GIF (Pillow) or an MP4 (imageio-ffmpeg, if installed).

Needs an OpenGL backend without a display: OSMesa (Debian: ``apt-get install libosmesa6``)
selected with ``MUJOCO_GL=osmesa`` (and ``PYOPENGL_PLATFORM=osmesa``) before MuJoCo is imported;
``morphogear experiment --video`` sets both itself. :func:`video_unavailable_reason`
says, in one line, why a video cannot be made here, so ``--video`` degrades with a clear
message instead of a traceback.
"""

from __future__ import annotations

import ctypes.util
import os
from pathlib import Path

import numpy as np

FPS = 15


def video_unavailable_reason() -> str:
    """Empty string when offscreen rendering can work here, else the reason it cannot."""
    backend = os.environ.get("MUJOCO_GL", "")
    if backend == "osmesa" and ctypes.util.find_library("OSMesa") is None:
        return "OSMesa is not installed (Debian: apt-get install -y libosmesa6)"
    if backend not in ("osmesa", "egl") and not os.environ.get("DISPLAY"):
        return ("no offscreen GL backend selected and no display; run with MUJOCO_GL=osmesa "
                "(and apt-get install -y libosmesa6)")
    return ""


class VideoRecorder:
    """Collects frames from a MujocoVehicle and writes them at the end.

    Raises (on construction):
        RuntimeError: the renderer cannot be created (with the reason).
    """

    def __init__(self, vehicle, path: str | Path, *, fps: int = FPS, width: int = 400, height: int = 300,
                 control_hz: float = 200.0):
        import mujoco

        why = video_unavailable_reason()
        if why:
            raise RuntimeError(why)
        try:
            self._renderer = mujoco.Renderer(vehicle.model, height, width)
        except Exception as exc:  # GL errors come in many types
            raise RuntimeError(f"cannot create an offscreen renderer: {exc}") from exc
        self.path = Path(path)
        self.fps = fps
        self._every = max(1, round(control_hz / fps))
        self._frames: list[np.ndarray] = []

    def on_tick(self, k: int, vehicle) -> None:
        if k % self._every:
            return
        self._renderer.update_scene(vehicle.data, camera="track")
        self._frames.append(self._renderer.render().copy())

    def close(self) -> Path:
        """Write the file (MP4 with imageio if available and asked for, else GIF); return its path."""
        self._renderer.close()
        if not self._frames:
            raise RuntimeError("no frames were rendered")
        if self.path.suffix == ".mp4":
            try:
                import imageio.v2 as imageio  # optional

                imageio.mimwrite(self.path, self._frames, fps=self.fps)
                return self.path
            except Exception:
                self.path = self.path.with_suffix(".gif")
        from PIL import Image

        imgs = [Image.fromarray(f).convert("P", palette=Image.Palette.ADAPTIVE, colors=64) for f in self._frames]
        imgs[0].save(self.path, save_all=True, append_images=imgs[1:], duration=int(1000 / self.fps), loop=0)
        return self.path
