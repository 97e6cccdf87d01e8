"""``morphogear params show``: print the effective, validated parameters."""

from __future__ import annotations

import dataclasses
import json
import math


def register(sub) -> None:
    p = sub.add_parser("params", help="inspect the robot's parameters",
                       description="Load params/ (or --dir), validate every file and print the effective values.")
    psub = p.add_subparsers(dest="params_command", metavar="ACTION", required=True)
    show = psub.add_parser("show", help="print the effective values (angles in degrees)")
    show.add_argument("--dir", help="params folder (default: $MORPHOGEAR_PARAMS or the repo's params/)")
    show.add_argument("--json", action="store_true", help="print JSON instead of a listing")
    show.set_defaults(func=run_show)


def _plain(value):
    if dataclasses.is_dataclass(value):
        out = {}
        for f in dataclasses.fields(value):
            if f.name == "servo_models":
                out[f.name] = {k: _plain(v) for k, v in getattr(value, f.name).items()}
                continue
            v = getattr(value, f.name)
            name = f.name
            if name.endswith("_rad"):
                name = name[:-4] + "_deg"
                v = tuple(math.degrees(x) for x in v) if isinstance(v, tuple) else math.degrees(v)
                v = tuple(round(x, 6) for x in v) if isinstance(v, tuple) else round(v, 6)
            out[name] = _plain(v)
        return out
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def _print(prefix: str, value) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _print(f"{prefix}.{k}" if prefix else k, v)
    elif isinstance(value, list) and value and isinstance(value[0], dict):
        for i, v in enumerate(value):
            _print(f"{prefix}[{i}]", v)
    else:
        print(f"{prefix} = {value}")


def run_show(args) -> int:
    from pathlib import Path

    from foundation.assist_params import load_assist
    from foundation.params import default_params_dir, load_gait, load_robot

    d = Path(args.dir) if args.dir else default_params_dir()
    robot = load_robot(d / "robot.toml")
    gait = load_gait(d / "gait.toml")
    assist = load_assist(d / "assist.toml")
    data = {"robot": _plain(robot), "gait": _plain(gait),
            "assist": {**_plain(assist), "fc": assist.fc_params},
            "derived": {"frame_mass_kg": round(robot.frame_mass_kg, 4),
                        "legs_mass_kg": round(robot.legs_mass_kg, 4)}}
    from foundation.estimator_params import load_estimator
    from foundation.params import load_calibration

    data["estimator"] = _plain(load_estimator(d / "estimator.toml"))
    if (d / "calibration.toml").exists():
        cal = load_calibration(d / "calibration.toml", robot.leg_names)
        data["calibration"] = {
            "source": cal.source, "created_utc": cal.created_utc, "method": cal.method,
            "hip_yaw_sigma_deg": round(math.degrees(cal.hip_yaw_sigma_rad), 6),
            "joint_zero_offset_deg": {n: [round(math.degrees(float(v)), 6) for v in row]
                                      for n, row in zip(robot.leg_names, cal.offsets_rad, strict=True)}}
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        _print("", data)
    return 0
