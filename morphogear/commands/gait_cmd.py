"""``morphogear gait plot``: draw a gait's foot trajectories (the paper's Fig. 5) to a PNG."""

from __future__ import annotations

import math

from foundation.protocol import GAITS
from morphogear.commands.common import add_params_option, params_dir_of


def register(sub) -> None:
    p = sub.add_parser("gait", help="inspect the gait engine",
                       description="Tools for the gait engine (trot, canter, gallop).")
    gsub = p.add_subparsers(dest="gait_command", metavar="ACTION", required=True)
    plot = gsub.add_parser(
        "plot", help="plot foot trajectories to a PNG",
        description="Run one gait cycle and draw each foot's path in its leg plane (side view: "
        "distance along the walking direction vs height, as the paper's Fig. 5) and all four "
        "feet in the body frame seen from above. Prints the step length the gait achieves.")
    plot.add_argument("--gait", choices=GAITS, default="canter",
                      help="canter_assisted: the straight-body canter, planned as if the rotors carried "
                      "assist.toml's straight_canter_min_weight_fraction (it walks only with assist)")
    plot.add_argument("--direction-deg", type=float, default=0.0,
                      help="walking direction in the body frame, 0 = forward, 90 = right (default 0)")
    plot.add_argument("--theta1-init-deg", type=float, default=None,
                      help="standing femur angle below horizontal (default: theta1_init_deg of the params' gait.toml; the paper's experiments use 30)")
    plot.add_argument("--out", default="gait_<gait>.png", help="output PNG path (default gait_<gait>.png)")
    add_params_option(plot)
    plot.set_defaults(func=run_plot)


def run_plot(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from foundation.params import load_gait, load_robot, with_overrides
    from modes.walk.engine import GaitEngine, WalkCommand

    d = params_dir_of(args)
    robot, gait = load_robot(d / "robot.toml"), load_gait(d / "gait.toml")
    if args.theta1_init_deg is not None:
        gait = with_overrides(gait, common=with_overrides(gait.common, theta1_init_rad=math.radians(args.theta1_init_deg)))
    from foundation.assist_params import load_assist
    from modes.walk.schedule import GAITS

    need = load_assist(d / "assist.toml").straight_canter_min_weight_fraction
    eng = GaitEngine(robot, gait, min_assist_fraction=need)
    step = gait.common.step_length_m
    declared = need if GAITS[args.gait].needs_rotor_assist else 0.0     # a plot only: nothing moves
    summary = eng.command(WalkCommand(args.gait, math.radians(args.direction_deg), 2 * step, rotor_assist=declared))
    outs = []
    while True:
        o = eng.tick()
        outs.append(o)
        if o.state == "standing":
            break
    walk = [o for o in outs if o.state == "walking" and o.cycle == 0]
    feet = np.array([eng.kin.fk(o.joints_rad) for o in walk])
    contacts = np.array([o.contacts for o in walk])
    u = np.array([math.cos(math.radians(args.direction_deg)), math.sin(math.radians(args.direction_deg))])

    fig = plt.figure(figsize=(13, 6.2))
    grid = fig.add_gridspec(2, 3)
    ax_top = fig.add_subplot(grid[:, 2])
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for i, name in enumerate(eng.kin.names):
        ax = fig.add_subplot(grid[i // 2, i % 2])
        rel = feet[:, i, :2] - eng.standing_feet()[i, :2]
        # the leg plane: the principal horizontal direction of this foot's motion
        axis = np.linalg.svd(rel - rel.mean(axis=0))[2][0] if np.ptp(rel) > 1e-6 else u
        if axis @ u < 0:
            axis = -axis
        along = rel @ axis * 1000
        height = (eng.standing_feet()[i, 2] - feet[:, i, 2]) * 1000
        ax.plot(along, height, color=colors[i])
        ax.plot(along[contacts[:, i]], height[contacts[:, i]], ".", ms=2, color="k")
        k = len(along) // 8
        for j in range(0, len(along) - k, k):   # arrows show the direction of travel
            ax.annotate("", xy=(along[j + 1], height[j + 1]), xytext=(along[j], height[j]),
                        arrowprops={"arrowstyle": "->", "color": colors[i]})
        ang = math.degrees(math.atan2(axis[1], axis[0]))
        ax.set_title(f"{name}: leg plane at {ang:.0f} deg (dots = stance)", fontsize=9)
        ax.set_xlabel("travel, mm (from standing)", fontsize=8)
        ax.set_ylabel("height, mm", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.set_aspect("equal", adjustable="datalim")
        ax_top.plot(feet[:, i, 1] * 1000, feet[:, i, 0] * 1000, color=colors[i], label=name)
        hip = eng.kin.hip_body_m[i]
        ax_top.plot([hip[1] * 1000], [hip[0] * 1000], "k+")
    ax_top.set_xlabel("body y (right), mm")
    ax_top.set_ylabel("body x (forward), mm")
    ax_top.set_title("top view, body frame (+ = hip-yaw axes)")
    ax_top.arrow(0, 0, 80 * u[1], 80 * u[0], head_width=12, color="k")
    ax_top.set_aspect("equal")
    ax_top.grid(True, alpha=0.3)
    ax_top.legend(fontsize=8, loc="center")
    fig.suptitle(f"MorphoGear {args.gait}, direction {args.direction_deg:.0f} deg, "
                 f"theta1_init {math.degrees(gait.common.theta1_init_rad):.0f} deg, "
                 f"step {summary['step_m'] * 1000:.0f} mm, cycle {summary['cycle_s']:.2f} s")
    fig.tight_layout()
    out = args.out.replace("<gait>", args.gait)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    body = outs[-1].body_displacement_m
    print(f"{args.gait}: step {summary['step_m'] * 1000:.1f} mm per cycle, cycle {summary['cycle_s']:.2f} s, "
          f"speed {summary['step_m'] / summary['cycle_s'] * 100:.1f} cm/s; "
          f"2 cycles moved the body {np.linalg.norm(body) * 1000:.1f} mm")
    print(f"wrote {out}")
    return 0
