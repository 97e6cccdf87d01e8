"""``morphogear calibrate``: identify the legs' hip-yaw zero errors and write them to the params.

The robot stands on its four feet and moves its body slowly through held poses (forward, back,
sideways, turned, and combinations, each time back to standing; ``companion.calibration``
explains why this and not a trot); the ground-pose estimator fuses the external pose (mocap),
leg odometry and the IMU's yaw; the hip-yaw corrections that keep every foot in one place in
the world are fitted and written to ``calibration.toml`` (a timestamped backup of the old file
beside it). Run it again to see what is left: the second run's corrections should be inside
their standard errors.

``--robot --connect ADDR``: the running companion calibrates the robot it drives (its CALIBRATE
command, ``companion/onboard_calibration.py``): it needs the robot standing on four feet on the
ground, disarmed, a fresh external pose (mocap/vision to the companion) and room for 7 cm of
body shift; it plays the routine (about 41 s), prints the progress and the result and, unless
``--dry-run``, the companion writes its params folder's calibration.toml (backup beside it),
applied at its next start.

``--sim`` (the default): the companion's own CALIBRATE, on the lockstep MuJoCo robot of
``--seed`` (the same robot, joint zero errors and backlash drawn by the same model, as
``morphogear experiment --seed N``); it writes ``calibration_sim_seed<N>.toml`` in the params
folder, which ``morphogear experiment --calibrated`` reads. ``calibration.toml`` is the robot's own (the
companion applies it to the servo map at start-up). On the robot the same fit needs the same data: the routine played by
the companion and an external pose (mocap/vision) for the estimator -- leg odometry alone
cannot see a zero error, because it uses the same kinematics.
"""

from __future__ import annotations

import math
from pathlib import Path

from morphogear.commands.common import add_json_option, note, print_json


def sim_calibration_name(seed: int) -> str:
    """The simulated robot's calibration file (never the robot's calibration.toml, which the
    companion applies to the servo map: the real-time sim's robot has no zero errors)."""
    return f"calibration_sim_seed{seed}.toml"


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="identify the hip-yaw zero errors and write calibration.toml",
                       description=" ".join(__doc__.split("\n\n")[1:3]).replace("\n", " "))
    where = p.add_mutually_exclusive_group()
    where.add_argument("--sim", action="store_true", default=True,
                       help="calibrate the simulated robot of --seed in the lockstep simulator (default)")
    where.add_argument("--robot", action="store_true",
                       help="calibrate the robot the running companion drives (its CALIBRATE command; needs "
                            "four feet on the ground, disarmed, a fresh external pose and 7 cm of room)")
    p.add_argument("--connect", "--connection", dest="connect", default="udpin://0.0.0.0:14540",
                   help="--robot: the companion's scripts endpoint, in either address form (udpin:HOST:PORT or "
                        "udpin://HOST:PORT, tcp:HOST:PORT or tcpout://HOST:PORT), as morphogear mission run "
                        "(default udpin://0.0.0.0:14540)")
    p.add_argument("--hold-s", type=float, default=0.8, help="hold time per pose, s (default 0.8)")
    p.add_argument("--move-s", type=float, default=1.2, help="move time per pose, s (default 1.2)")
    p.add_argument("--timeout-s", type=float, default=30.0, help="--robot: time to find the vehicle (default 30 s)")
    p.add_argument("--seed", type=int, default=0, help="which simulated robot (as morphogear experiment --seed)")
    p.add_argument("--params", "--dir", dest="dir", metavar="DIR", help="params folder to read and write (default: $MORPHOGEAR_PARAMS if set, else the params bundled with the package)")
    p.add_argument("--file", help="calibration file to update (default: DIR/calibration_sim_seed<N>.toml with "
                   "--sim; DIR/calibration.toml, the one the companion applies, is the robot's)")
    p.add_argument("--from-zero", action="store_true",
                   help="start from no calibration (needed when the file is for another robot)")
    p.add_argument("--max-sigma-deg", type=float, default=0.5,
                   help="refuse a correction whose standard error is larger (default 0.5 deg)")
    p.add_argument("--retries", type=int, default=0, metavar="N",
                   help="--robot: when the companion refuses the fit because the data was too noisy (a "
                        "standard error above --max-sigma-deg, too few still holds), play the routine again, "
                        "up to N more times (0..5, default 0); aborts and other refusals are never retried, "
                        "as ArduPilot's compass calibration retries only a failed fit")
    p.add_argument("--dry-run", action="store_true", help="fit and print, write nothing (--robot: the companion "
                   "fits and reports, writes nothing)")
    add_json_option(p, "the result (per leg: current, correction, standard error, new; what was written)")
    p.set_defaults(func=run)


def run(args) -> int:
    from companion.calibration import CalibrationError
    from foundation.estimator_params import load_estimator
    from foundation.params import (
        check_params_writable,
        load_calibration,
        load_gait,
        load_robot,
        params_dir,
    )

    if args.robot:
        if not 0 <= args.retries <= 5:
            raise CalibrationError(f"--retries must be 0..5, got {args.retries}")
        return run_robot(args)
    if not (math.isfinite(args.max_sigma_deg) and args.max_sigma_deg > 0):
        raise CalibrationError(f"--max-sigma-deg must be positive, got {args.max_sigma_deg}")
    d = params_dir(args.dir)
    robot = load_robot(d / "robot.toml")
    gait = load_gait(d / "gait.toml")
    est_params = load_estimator(d / "estimator.toml")
    path = Path(args.file) if args.file else d / sim_calibration_name(args.seed)
    if not args.dry_run:
        check_params_writable(path.parent)
    source = f"sim seed {args.seed}"
    names = robot.leg_names
    current = None
    if path.exists():
        current = load_calibration(path, names)          # a corrupt file stops here (ParamsError)
        if args.from_zero:
            current = None
        elif current.source not in ("none", source):
            raise CalibrationError(f"{path} is a calibration of {current.source!r}, not {source!r}; "
                                   "pass --from-zero to start again for this robot")

    from foundation.sim_robot_params import load_sim_robot
    from mav_sim_stub.experiments.calibration import hip_yaw_error_deg, run_calibration

    note(args, f"morphogear calibrate: {source}: the companion's CALIBRATE on the lockstep robot, starting from "
               f"{path if current is not None else 'no calibration'}")
    res = run_calibration(args.seed, current, save_to=None if args.dry_run else path, source=source, robot=robot,
                          gait_params=gait, estimator_params=est_params, hold_s=args.hold_s, move_s=args.move_s,
                          max_sigma_deg=args.max_sigma_deg, sim_robot=load_sim_robot(d / "sim_robot.toml"))
    for line in res.lines:
        note(args, f"  companion: {line}")
    if not res.ok:
        if args.json:
            print_json({"mode": "sim", "seed": args.seed, "ok": False, "reason": res.reason, "lines": list(res.lines)})
        raise CalibrationError(f"the companion's calibration did not succeed: {res.reason}")
    r = res.result
    c = res.estimator_counters
    if c:
        note(args, f"estimator fused {c['mocap'].accepted} mocap poses, {c['odometry'].accepted} odometry increments "
                   f"({res.sim_time_s:.0f} s simulated)")
    truth = res.true_offsets_rad[:, 0]
    note(args, "hip yaw, deg       current  correction +- sigma      new   | sim truth  error before  after")
    legs = {}
    for i, name in enumerate(names):
        corr, sig = r["correction_deg"][i], r["sigma_deg"][i]
        cur, new = r["current_hip_yaw_deg"][i], r["new_hip_yaw_deg"][i]
        legs[name] = {"current_deg": float(cur), "correction_deg": float(corr), "sigma_deg": float(sig),
                      "new_deg": float(new), "sim_truth_deg": float(math.degrees(truth[i]))}
        note(args, f"  {name:<14} {cur:+8.3f}  {corr:+8.3f} +- {sig:.3f} ({abs(corr) / sig:3.1f} sigma) {new:+8.3f}   | "
                   f"{math.degrees(truth[i]):+7.3f}  {math.degrees(truth[i]) - cur:+7.3f}  {math.degrees(truth[i]) - new:+7.3f}")
    before = hip_yaw_error_deg(res.true_offsets_rad, r["current_hip_yaw_deg"])
    after = hip_yaw_error_deg(res.true_offsets_rad, r["new_hip_yaw_deg"])
    note(args, f"hip-yaw zero error (sim truth, RMS over the legs): {before:.3f} deg before, {after:.3f} deg after")
    significant = [n for n, corr, sig in zip(names, r["correction_deg"], r["sigma_deg"], strict=True) if abs(corr) > 3.0 * sig]
    note(args, "corrections larger than 3 sigma: " + (", ".join(significant)
                                                      or "none (converged: what is left is inside the noise)"))
    saved = None if args.dry_run else r.get("saved")
    if args.dry_run:
        note(args, "dry run: nothing written")
    elif saved:
        note(args, f"wrote {saved}")
    if args.json:
        print_json({"mode": "sim", "seed": args.seed, "ok": True, "source": source, "file": str(path),
                    "dry_run": bool(args.dry_run), "saved": str(saved) if saved else None, "legs": legs,
                    "hip_yaw_error_rms_deg": {"before": float(before), "after": float(after)},
                    "significant": significant, "lines": list(res.lines)})
    return 0


async def calibrate_attempts(mg, args, t0: float) -> list[str] | None:
    """CALIBRATE through ``mg`` (a :class:`morphogear.client.MorphoGearClient`), printing the
    progress every 2 s; again, up to ``args.retries`` times, while the companion refuses the fit
    as noisy data (:data:`foundation.protocol.CALIBRATION_RETRYABLE`). Returns the result lines,
    or None when it ended refused, aborted or unanswered (the reason printed)."""
    import asyncio
    import time

    from foundation.protocol import CALIBRATION_RETRYABLE
    from morphogear.client import CompanionCommandError

    args.attempts, args.refusal = 0, None
    for attempt in range(args.retries + 1):
        args.attempts = attempt + 1
        if attempt:
            note(args, f"attempt {attempt + 1} of {args.retries + 1}: the routine again")
        task = asyncio.create_task(mg.calibrate(save=not args.dry_run, hold_s=args.hold_s,
                                                move_s=args.move_s, max_sigma_deg=args.max_sigma_deg))
        last = -1
        while not task.done():
            await asyncio.wait({task}, timeout=2.0)
            pct = mg.status.progress_pct if mg.status is not None else 0
            if not task.done() and pct != last:
                note(args, f"  {time.monotonic() - t0:5.1f} s  {pct:3d} %")
                last = pct
        try:
            return task.result()
        except CompanionCommandError as exc:
            args.refusal = f"{exc.result.name if exc.result else 'no answer'}: {exc.reason}"
            note(args, f"calibration {args.refusal}")
            if CALIBRATION_RETRYABLE not in exc.reason:
                return None
    return None


def run_robot(args) -> int:
    """``--robot``: CALIBRATE to the running companion over MAVSDK; progress and result printed."""
    import asyncio
    import time

    from companion.calibration import CalibrationError
    from foundation.addresses import mavsdk_url
    from morphogear.client import MorphoGearClient
    from morphogear.mission import route_mavsdk_log

    url = mavsdk_url(args.connect)

    def result(ok: bool, lines, t0: float | None) -> None:
        if args.json:
            print_json({"mode": "robot", "connection": url, "ok": ok, "dry_run": bool(args.dry_run),
                        "attempts": getattr(args, "attempts", 0), "refusal": getattr(args, "refusal", None),
                        "duration_s": None if t0 is None else round(time.monotonic() - t0, 2),
                        "lines": list(lines or [])})

    async def go() -> int:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        route_mavsdk_log(lambda *a, **k: None)     # the result lines are printed below
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await m.add_any_connection(url)
            system = await m.first_autopilot(timeout_s=args.timeout_s)
            if system is None:
                raise CalibrationError(f"no autopilot on {url} within {args.timeout_s:g} s")
            async with MorphoGearClient(system) as mg:
                note(args, f"morphogear calibrate: robot via {url}: body-shift routine "
                           f"({'dry run' if args.dry_run else 'saving to the companion calibration.toml'})")
                t0 = time.monotonic()
                lines = await calibrate_attempts(mg, args, t0)
                result(lines is not None, lines, t0)
                if lines is None:
                    return 1
                note(args, f"done in {time.monotonic() - t0:.1f} s")
                for line in lines:
                    note(args, f"  {line}")
                return 0
        finally:
            m.destroy()

    return asyncio.run(go())
