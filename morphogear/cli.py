"""``morphogear``: the command-line entry point.

Each subcommand lives in its own module with a ``register(subparsers)`` function that adds its
parser and sets ``func``; this file only lists them, so adding a command is a one-line change.

Conventions every command shares (``docs/install.md``, tests/morphogear/test_cli.py):

* ``morphogear --version`` prints the installed package's version (its metadata);
* every ``--help`` shows each option's default (:class:`DefaultsHelpFormatter`);
* a typed error (bad params, an unreachable target, a port that does not open) ends the
  command with one line on stderr and exit 2, never a traceback; so does a simulation command
  on a robot install without the ``[sim]`` extra (:func:`missing_extra`);
* ``--json`` (``params show``, ``servos scan``, ``mission run``, ``calibrate``, ``log export``) prints one JSON document on
  stdout and nothing else there; progress goes to stderr.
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
    "morphogear.commands.results_cmd",
    "morphogear.commands.sweep_cmd",
    "morphogear.commands.identify_cmd",
    "morphogear.commands.log_cmd",
    "morphogear.commands.dialect_cmd",
)

# Modules that only an extra installs: [sim] the MuJoCo world, the plots, the GIF writer, the sweeps'
# progress bar and the identification's optimiser; [ray] the sweeps on Ray; [foxglove] the view.
EXTRA_OF_MODULE = {"mujoco": "sim", "matplotlib": "sim", "PIL": "sim", "tqdm": "sim", "optuna": "sim", "ray": "ray",
                   "foxglove": "foxglove"}


def package_version() -> str:
    """The installed distribution's version, from its metadata (pyproject.toml's ``version``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("morphogear")
    except PackageNotFoundError:
        return "unknown (not installed: pip install . or pip install -e .)"


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Adds ``(default: X)`` to an option's help unless the help already says its default.

    Left alone: flags (a flag's default is off), required options, positionals, and options
    whose default is None (their help must say in words what happens without them; the test
    of every parser checks that it does). An empty list default reads ``(default: none)``.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (action.help is argparse.SUPPRESS or "default" in text.lower() or not action.option_strings
                or action.required or action.nargs == 0
                or action.default is None or action.default is argparse.SUPPRESS):
            return text
        if isinstance(action.default, (list, tuple)) and not action.default:
            return text + " (default: none)"
        return text + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with :class:`DefaultsHelpFormatter`; sub-commands inherit it
    (``add_subparsers`` makes each sub-parser of its parent's class)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)


def user_facing_errors() -> tuple[type[BaseException], ...]:
    """Errors the CLI reports as one clear line (exit 2) instead of a traceback."""
    from foundation.errors import MorphoGearError
    from foundation.params import ParamsError
    from modes.walk.kinematics import KinematicsError

    return (MorphoGearError, ParamsError, KinematicsError, OSError)


def missing_extra(exc: BaseException) -> str | None:
    """The one-line reason when ``exc`` is a module of an extra that is not installed, else None.

    A robot install has no MuJoCo or matplotlib; ``morphogear sim`` there should say which extra
    to install rather than print an ImportError's traceback.
    """
    if not isinstance(exc, ModuleNotFoundError) or not exc.name:
        return None
    extra = EXTRA_OF_MODULE.get(exc.name.split(".")[0])
    if extra is None:
        return None
    return (f"this command needs the [{extra}] extra (module {exc.name!r} is not installed): "
            f"pip install 'morphogear[{extra}]'")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="morphogear",
        description="Companion autopilot for the MorphoGear fly-walk-grasp hexacopter, "
        "and its simulated vehicle. On the robot: 'morphogear companion' (and 'servos' to set "
        "up the bus). Without hardware: 'morphogear demo', or 'morphogear sim' + 'morphogear "
        "companion' by hand. Run 'morphogear COMMAND --help' for each command.",
        epilog="Params: commands that read them take --params DIR; without it they read "
        "$MORPHOGEAR_PARAMS, else the params bundled with the package ('morphogear params init DIR' "
        "writes a copy to edit).",
    )
    parser.add_argument("--version", action="version", version=f"morphogear {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def run_command(args: argparse.Namespace, name: str) -> int:
    """Run a parsed command: its exit code, or 2 with one line on stderr for a user-facing error
    (``name`` is how the line names the command); 130 on Ctrl-C. A command whose tools refuse
    bad input with other exception types lists them in ``set_defaults(user_errors=(...))``.

    Raises:
        Exception: anything else (a bug: its traceback is worth seeing).
    """
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:     # stdout went away (| head): no traceback, no error line
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except Exception as exc:  # typed errors from params/kinematics/links: one clear line, exit 2
        reason = missing_extra(exc)
        if reason is None and isinstance(exc, (*user_facing_errors(), *getattr(args, "user_errors", ()))):
            reason = str(exc)
        if reason is None:
            raise
        print(f"morphogear {name}: error: {reason}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_command(args, args.command)


if __name__ == "__main__":
    sys.exit(main())
