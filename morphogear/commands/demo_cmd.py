"""``morphogear demo``: the simulated vehicle, the companion and the land-and-walk mission.

Starts ``morphogear sim`` (FC stub + MuJoCo world + Dynamixel bus on a pty) and
``morphogear companion`` as real processes on free loopback ports, runs the land-and-walk
mission (``land_and_walk.toml`` of the shipped examples) through MAVSDK in real time with
progress output, and ends with a summary (each step, pass/fail, time, where the robot ended)
and a PNG of the path: the flight from the side, the walk from above. Beside the companion's
tlog and joint CSV (``logs/``) it records the Foxglove view (``logs/session-TIME.mcap``:
docs/foxglove.md) when the ``[foxglove]`` extra is installed.

It needs the ``[sim]`` extra (MuJoCo for the world, matplotlib for the plot).
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

from morphogear.commands.common import add_params_option, params_dir_of


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the land-and-walk mission on the simulated vehicle",
                       description="Start 'morphogear sim' (FC stub, MuJoCo world, Dynamixel bus on a pty) "
                       "and 'morphogear companion' as real processes on free loopback ports, run the "
                       "land-and-walk mission through MAVSDK in real time with progress, then print a "
                       "summary (each step, pass/fail, time, where the robot ended) and write a PNG of the "
                       "path. Needs the [sim] extra.")
    p.add_argument("--mission", default=None,
                   help="mission file, or the name of a shipped one (land_and_walk, pick_and_place; "
                        "default: land_and_walk; 'morphogear examples' prints their paths)")
    p.add_argument("--scene", default=None, metavar="NAME|FILE",
                   help="the sim's scene ('morphogear sim --scene'; default: the shipped scene named as "
                        "a shipped mission, e.g. pick_and_place, else flat ground)")
    p.add_argument("--out", default=None,
                   help="output folder for the logs, the tlog and the plot (default runs/demo-<time> "
                        "under the current folder)")
    add_params_option(p)
    p.set_defaults(func=run)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_line(proc: subprocess.Popen, log_path: Path, pattern: str, timeout_s: float,
              start: int = 0) -> re.Match:
    """Wait until the process's log (from byte ``start``) shows a line matching pattern.

    Raises:
        RuntimeError: the process exited first (its log's tail in the message), or the time ran out.
    """
    deadline = time.monotonic() + timeout_s
    rx = re.compile(pattern)
    while time.monotonic() < deadline:
        text = log_path.read_text(errors="replace")[start:] if log_path.exists() else ""
        m = rx.search(text)
        if m:
            return m
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args[3]} exited with {proc.returncode}:\n{text[-3000:]}")
        time.sleep(0.1)
    raise RuntimeError(f"{proc.args[3]} did not print {pattern!r} within {timeout_s} s (see {log_path})")


def start_vehicle(out: Path, fc_port: int, scripts_port: int, sim_args: tuple[str, ...] = (),
                  params: Path | None = None, companion_args: tuple[str, ...] = ()) -> tuple[list, str]:
    """Start sim + companion; return the processes and the MAVSDK connection string.
    ``sim_args``: more arguments for ``morphogear sim`` (e.g. ``--param NAME=VALUE``);
    ``companion_args``: more for ``morphogear companion`` (a later option wins, e.g. ``--gcs``;
    or ``--mcap FILE``);
    ``params``: the params folder both read (None: their default). Both run in ``out``, so
    nothing of the caller's current folder shadows the installed packages."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    out = Path(out).resolve()
    py = [sys.executable, "-m", "morphogear.cli"]
    with_params = ["--params", str(Path(params).resolve())] if params is not None else []
    sim_log = out / "sim.log"
    sim = subprocess.Popen(py + ["sim", "--master", f"tcp:127.0.0.1:{fc_port}", *with_params, *sim_args],
                           stdout=sim_log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=out)
    procs = [sim]
    m = wait_line(sim, sim_log, r"servo bus: (\S+)", 60.0)
    servos = m.group(1)
    comp_log = out / "companion.log"
    comp = subprocess.Popen(py + ["companion", "--fc", f"tcp:127.0.0.1:{fc_port}", "--servos", servos,
                                  "--scripts", f"udpout:127.0.0.1:{scripts_port}", "--gcs", "none",
                                  "--log-dir", str(out / "logs"), *with_params, *companion_args],
                            stdout=comp_log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=out)
    procs.append(comp)
    wait_line(comp, comp_log, r"companion 1/191 up", 60.0)
    return procs, f"udpin://127.0.0.1:{scripts_port}"


def stop_all(procs) -> None:
    """Stop the processes last-started first, each gone before the next is told: the
    companion must not see its vehicle vanish while it shuts down (a spurious "FC link lost")."""
    for p in reversed(procs):
        if p.poll() is None:
            p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def plot_path(report, path: Path, title: str = "land and walk") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tr = np.array(report.track_ned_m) if report.track_ned_m else np.zeros((0, 4))
    fig, (side, top) = plt.subplots(1, 2, figsize=(12, 5))
    if len(tr):
        side.plot(tr[:, 1], -tr[:, 3], color="tab:blue")
        side.set_xlabel("north, m")
        side.set_ylabel("height, m")
        side.set_title("flight, side view")
        side.grid(True, alpha=0.3)
        walks = [r.step for r in report.results if r.step.kind in ("walk", "walk_path")]
        origin = None
        for k, (a, b) in enumerate(report.walk_segments):
            seg = tr[a:b]
            if not len(seg):
                continue
            if origin is None:          # every walk from where the first began: one ground track
                origin = seg[0, 1:3].copy()
                top.plot([0], [0], "ko")
            step = walks[k] if k < len(walks) else None
            label = step.kind if step is not None else "walk"
            top.plot((seg[:, 2] - origin[1]) * 100, (seg[:, 1] - origin[0]) * 100, label=label,
                     color=("tab:green", "tab:purple", "tab:orange", "tab:brown")[k % 4])
            if step is not None and step.kind == "walk_path":
                start = seg[0, 1:3] - origin
                pts = np.array([start, *(start + np.array(p) for p in step.args["waypoints"])])
                top.plot(pts[:, 1] * 100, pts[:, 0] * 100, "k--", lw=0.8, label="waypoints (from where the step began)")
        top.axvline(0, color="0.6", lw=0.8)
        if report.walk_segments:
            top.legend(loc="best", fontsize=8)
        top.set_xlabel("east from the first walk's start, cm (FC position)")
        top.set_ylabel("north from the first walk's start, cm")
        top.set_title("walk, top view")
        top.set_aspect("equal", adjustable="datalim")
        top.grid(True, alpha=0.3)
    fig.suptitle(f"MorphoGear demo: {title}" + ("" if report.ok else " (FAILED)"))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(args) -> int:
    import asyncio

    from morphogear.commands.common import require_modules
    from morphogear.commands.mission_cmd import print_summary
    from morphogear.examples import example_path
    from morphogear.mission import load_mission, run_mission

    require_modules("mujoco", "matplotlib")     # the [sim] extra, before anything starts
    from morphogear.commands.sim_cmd import shipped_scene_names

    mission = args.mission or "land_and_walk"
    scene = args.scene
    if not Path(mission).suffix and not Path(mission).exists():     # a shipped mission's name
        if scene is None and mission in shipped_scene_names():
            scene = mission
        mission = str(example_path(mission + ".toml"))
    params = params_dir_of(args) if args.params else None
    steps = load_mission(mission)
    out = Path(args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    print(f"morphogear demo: starting the simulated vehicle and the companion (logs in {out}/)", flush=True)
    from importlib.util import find_spec

    # named by the start time as the tlog is, so a second demo into the same --out keeps the first's
    mcap = out / "logs" / time.strftime("session-%Y%m%d-%H%M%S.mcap") if find_spec("foxglove") is not None else None
    if mcap is None:
        print("  (no Foxglove recording: pip install 'morphogear[foxglove]' adds logs/session-TIME.mcap)", flush=True)
    procs = []
    try:
        sim_args = ("--scene", scene) if scene is not None else ()
        procs, connection = start_vehicle(out, free_port(), free_port(socket.SOCK_DGRAM), params=params,
                                          sim_args=sim_args,
                                          companion_args=("--mcap", str(mcap)) if mcap else ())
        print(f"running {len(steps)} steps of {mission}" + (f" in scene {scene}" if scene else ""), flush=True)
        report = asyncio.run(run_mission(steps, connection))
    finally:
        stop_all(procs)
    print_summary(report)
    png = out / "path.png"
    plot_path(report, png, Path(mission).stem.replace("_", " "))
    print(f"path plot: {png}")
    if mcap is not None and mcap.exists():
        from companion.foxglove_view import LAYOUT_PATH

        print(f"Foxglove recording: {mcap} (open it with the layout {LAYOUT_PATH})")
    print("demo " + ("PASSED" if report.ok else "FAILED"))
    return 0 if report.ok else 1
