"""``morphogear``: the command-line entry point.

Each subcommand lives in its own module with a ``register(subparsers)`` function that adds its
parser and sets ``func``; this file only lists them, so adding a command is a one-line change.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = (
    "companion.commands.params_cmd",
    "companion.commands.gait_cmd",
    "companion.commands.companion_cmd",
    "companion.commands.mission_cmd",
    "companion.commands.demo_cmd",
    "companion.commands.experiment_cmd",
    "companion.commands.servos_cmd",
    "companion.commands.sim_cmd",
    "companion.commands.calibrate_cmd",
)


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
        from companion.errors import user_facing_errors

        if isinstance(exc, user_facing_errors()):
            print(f"morphogear {args.command}: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
