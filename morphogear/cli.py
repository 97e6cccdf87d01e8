"""``morphogear``: the command-line entry point.

Each subcommand lives in its own module with a ``register(subparsers)`` function that adds its
parser and sets ``func``; this file only lists them, so adding a command is a one-line change.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = (
    "morphogear.commands.params_cmd",
    "morphogear.commands.gait_cmd",
    "morphogear.commands.companion_cmd",
    "morphogear.commands.mission_cmd",
    "morphogear.commands.demo_cmd",
    "morphogear.commands.experiment_cmd",
    "morphogear.commands.servos_cmd",
    "morphogear.commands.sim_cmd",
    "morphogear.commands.calibrate_cmd",
    "morphogear.commands.examples_cmd",
)


def user_facing_errors() -> tuple[type[BaseException], ...]:
    """Errors the CLI reports as one clear line (exit 2) instead of a traceback."""
    from foundation.errors import MorphoGearError
    from foundation.params import ParamsError
    from modes.walk.kinematics import KinematicsError

    return (MorphoGearError, ParamsError, KinematicsError, OSError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="morphogear",
        description="Companion autopilot for the MorphoGear fly-walk-grasp hexacopter, "
        "and its simulated vehicle. Run 'morphogear COMMAND --help' for each command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # typed errors from params/kinematics/links: one clear line, exit 2
        if isinstance(exc, user_facing_errors()):
            print(f"morphogear {args.command}: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
