"""``morphogear params``: print the effective, validated parameters; start a folder of one's own.

* ``params show [--params DIR] [--json]``: load every file of the params folder, validate it and
  print the values the programs will use (angles in degrees), and which folder that was;
* ``params init DIR``: write a copy of the bundled params to DIR, to edit and use with
  ``--params DIR`` or ``MORPHOGEAR_PARAMS=DIR`` (a robot's calibration is written there too).
"""

from __future__ import annotations

import dataclasses
import math

from morphogear.commands.common import add_json_option, add_params_option, params_dir_of, print_json


def register(sub) -> None:
    p = sub.add_parser("params", help="inspect the robot's parameters or copy them to edit",
                       description="The robot's parameters: geometry and servo map (robot.toml, "
                       "servo_models.toml), gait defaults (gait.toml), rotor assist (assist.toml), the "
                       "ground estimator (estimator.toml), joint calibration (calibration.toml) and the "
                       "simulated FC's defaults (fc_defaults.parm). They are read from --params DIR, else "
                       "$MORPHOGEAR_PARAMS, else the copy bundled with the package.")
    psub = p.add_subparsers(dest="params_command", metavar="ACTION", required=True)
    show = psub.add_parser("show", help="validate every file and print the effective values (angles in degrees)",
                           description="Load and validate every params file and print the values the "
                           "companion and the simulator use, angles in degrees, with the folder they came "
                           "from. A bad file ends with one line naming the file and the key (exit 2).")
    add_params_option(show, "--dir")
    add_json_option(show, "the values")
    show.set_defaults(func=run_show)
    init = psub.add_parser("init", help="write a copy of the bundled params to a folder, to edit",
                           description="Copy every bundled params file into DIR (created if missing), "
                           "refusing to overwrite a file already there. Then point the programs at it with "
                           "--params DIR or MORPHOGEAR_PARAMS=DIR: on an installed robot this is where its own "
                           "values and its calibration live.")
    init.add_argument("dir", metavar="DIR", help="the folder to write (created if missing)")
    init.set_defaults(func=run_init)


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
    from foundation.assist_params import load_assist
    from foundation.params import load_gait, load_robot

    d = params_dir_of(args)
    robot = load_robot(d / "robot.toml")
    gait = load_gait(d / "gait.toml")
    assist = load_assist(d / "assist.toml")
    data = {"params_dir": str(d.resolve()), "robot": _plain(robot), "gait": _plain(gait),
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
        print_json(data)
    else:
        _print("", data)
    return 0


def run_init(args) -> int:
    """Copy the bundled params into ``args.dir``.

    Raises:
        FileExistsError: a file of that name is already in the folder (nothing is written then).
    """
    import shutil
    from pathlib import Path

    from foundation.params import bundled_params_dir

    dest = Path(args.dir).expanduser()
    files = sorted(p for p in bundled_params_dir().iterdir() if p.suffix in (".toml", ".parm"))
    taken = [p.name for p in files if (dest / p.name).exists()]
    if taken:
        raise FileExistsError(f"{dest}: already holds {', '.join(taken)}; nothing was written "
                              "(move them away or pick another folder)")
    dest.mkdir(parents=True, exist_ok=True)
    for p in files:
        shutil.copyfile(p, dest / p.name)
    print(f"wrote {len(files)} params files to {dest}/; use them with --params {dest} "
          f"or MORPHOGEAR_PARAMS={dest}")
    return 0
