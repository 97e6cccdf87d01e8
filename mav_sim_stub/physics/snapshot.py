"""A picture of a scene: MuJoCo's offscreen render, or a top-down drawing where that cannot run.

``morphogear sim --scene NAME --snapshot FILE.png`` builds the world (robot, ground, blocks,
objects) and writes one picture of it without serving anything:

* rendered by MuJoCo offscreen when an OpenGL backend is there without a display (OSMesa,
  Debian's ``libosmesa6``, selected with ``MUJOCO_GL=osmesa`` before MuJoCo is imported, which
  ``morphogear sim --snapshot`` does itself): a camera above and behind the robot looking at
  the middle of the scene;
* otherwise drawn from above with matplotlib from the model's geoms (the body, the feet, the
  blocks, the objects, north up), and the reason the render could not be made is said.

:func:`render_unavailable_reason` tells which will happen.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .video import video_unavailable_reason


def render_unavailable_reason() -> str:
    """Empty when MuJoCo can render offscreen here, else why not (one line)."""
    return video_unavailable_reason()


def _look_at(vehicle) -> tuple[np.ndarray, float]:
    """(centre in the MuJoCo world, span in m) of the robot and the scene's objects and blocks."""
    pts = [vehicle.data.qpos[0:3].copy()]
    for p, _ in vehicle.object_poses_ned().values():
        pts.append(np.array([p[0], -p[1], -p[2]]))
    for b in vehicle.terrain.blocks:
        pts.append(b.top_centre_nwu())
    pts = np.array(pts)
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    span = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
    return centre, max(span, 1.2)


def render_png(vehicle, path: str | Path, width: int = 960, height: int = 720) -> str:
    """Write ``path``: the rendered scene (MuJoCo) or its top-down drawing. Returns what was
    made ("rendered" or "drawn from above: <why not rendered>").

    Raises:
        OSError: the file cannot be written.
    """
    why = render_unavailable_reason()
    if not why:
        try:
            _render_mujoco(vehicle, Path(path), width, height)
            return "rendered"
        except Exception as exc:    # GL errors come in many types
            why = f"offscreen render failed: {exc}"
    draw_top_down(vehicle, Path(path))
    return f"drawn from above: {why}"


def _render_mujoco(vehicle, path: Path, width: int, height: int) -> None:
    import mujoco
    from PIL import Image

    m = vehicle.model
    width = min(width, int(m.vis.global_.offwidth))
    height = min(height, int(m.vis.global_.offheight))
    renderer = mujoco.Renderer(m, height, width)
    try:
        cam = mujoco.MjvCamera()
        centre, span = _look_at(vehicle)
        cam.lookat[:] = centre
        cam.distance = 1.6 * span + 1.0
        cam.azimuth = 0.0             # from south of the scene, looking north (east to the right)
        cam.elevation = -35.0
        renderer.update_scene(vehicle.data, camera=cam)
        Image.fromarray(renderer.render()).save(path)
    finally:
        renderer.close()


def draw_top_down(vehicle, path: Path) -> None:
    """The scene from above (north up, east right), from the compiled model's geoms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mujoco
    from matplotlib.patches import Circle, Polygon

    m, d = vehicle.model, vehicle.data
    fig, ax = plt.subplots(figsize=(7, 7))
    ground = set(int(i) for i in vehicle._ix.ground_geoms)
    for g in range(m.ngeom):
        if g == vehicle._ix.ground_geom:
            continue
        kind = int(m.geom_type[g])
        pos = d.geom_xpos[g]
        rot = d.geom_xmat[g].reshape(3, 3)
        size = m.geom_size[g]
        rgba = m.geom_rgba[g].copy()
        mat = m.geom_matid[g]
        if mat >= 0:
            rgba = m.mat_rgba[mat].copy()
        if rgba[3] < 0.3 and g not in ground:
            continue
        color = tuple(rgba[:3])
        east, north = -pos[1], pos[0]
        if kind == int(mujoco.mjtGeom.mjGEOM_BOX):
            corners = np.array([[sx, sy, 0.0] for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]) * [size[0], size[1], 0]
            if g in ground:             # a block: its top face
                corners[:, 2] = size[2]
            world = corners @ rot.T + pos
            ax.add_patch(Polygon(np.c_[-world[:, 1], world[:, 0]], closed=True, color=color,
                                 alpha=0.35 if g in ground else 0.9, zorder=1 if g in ground else 3))
        elif kind in (int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
            ax.add_patch(Circle((east, north), size[0], color=color, zorder=2 if size[0] > 0.1 else 3))
        elif kind == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
            half = rot[:, 2] * size[1]
            a, b = pos - half, pos + half
            ax.plot([-a[1], -b[1]], [a[0], b[0]], color=color, lw=3, solid_capstyle="round", zorder=2)
    for name, (p, _) in vehicle.object_poses_ned().items():
        ax.annotate(name, (p[1], p[0]), xytext=(4, 4), textcoords="offset points", fontsize=8, zorder=4)
    for b in vehicle.terrain.blocks:
        slope = f", {math.degrees(b.slope_rad):.0f} deg" if b.slope_rad else ""
        ax.annotate(f"{b.name} ({b.height_m * 100:.0f} cm{slope})", (b.east_m, b.north_m), fontsize=8,
                    ha="center", zorder=4)
    centre, span = _look_at(vehicle)
    half = 0.6 * span + 0.4
    ax.set_xlim(-centre[1] - half, -centre[1] + half)
    ax.set_ylim(centre[0] - half, centre[0] + half)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.set_title(f"scene {vehicle.scene.name} from above")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
