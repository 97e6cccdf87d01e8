"""Options several commands share, spelled and documented once."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

PARAMS_HELP = ("params folder to read (default: $MORPHOGEAR_PARAMS if set, else the params bundled "
               "with the package; 'morphogear params show' prints which folder it read)")


def add_params_option(parser, *aliases: str) -> None:
    """``--params DIR`` (``aliases``: older spellings that still work, e.g. ``--dir``)."""
    parser.add_argument("--params", *aliases, dest="params", metavar="DIR", default=None, help=PARAMS_HELP)


def params_dir_of(args) -> Path:
    """The params folder a command reads: its ``--params``, else ``$MORPHOGEAR_PARAMS``, else
    the bundled one.

    Raises:
        ParamsError: the folder named does not exist.
    """
    from foundation.params import params_dir

    return params_dir(getattr(args, "params", None))


def require_modules(*names: str) -> None:
    """Check up front that modules an extra brings are installed (the CLI turns the error into
    one line naming the extra: ``morphogear.cli.missing_extra``).

    Raises:
        ModuleNotFoundError: the first of ``names`` that is not installed (``.name`` is set).
    """
    from importlib.util import find_spec

    for name in names:
        if find_spec(name) is None:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)


# ExperimentConfig.walk_axis's readings (mav_sim_stub.experiments.config.WALK_AXES; spelled out
# here so that building the command line imports no simulator)
WALK_AXIS_CHOICES = ("paper", "between-legs")


def add_walk_axis_option(parser) -> None:
    """``--walk-axis``: which way each gait walks in an experiment (docs/simulation.md)."""
    parser.add_argument("--walk-axis", choices=WALK_AXIS_CHOICES, default=WALK_AXIS_CHOICES[0],
                        help="which way each gait walks: paper, the trot and the gallop along a leg's axis (across "
                             "their support pair, as eq. 1's sweep carries the body; the robot placed turned 45 deg "
                             "left) and the canter between the legs; between-legs, every gait forward between the "
                             "legs (default: %(default)s)")


def add_json_option(parser, what: str) -> None:
    """``--json``: ``what`` as one JSON document on stdout; progress and notes go to stderr."""
    parser.add_argument("--json", action="store_true",
                        help=f"print {what} as one JSON document on stdout and nothing else there "
                             "(progress and notes go to stderr)")


def print_json(data) -> None:
    """One JSON document on stdout, flushed (``allow_nan=False``: NaN is not JSON)."""
    sys.stdout.write(json.dumps(data, indent=2, allow_nan=False) + "\n")
    sys.stdout.flush()


def note(args, *parts, **kwargs) -> None:
    """Human-readable progress: stdout normally, stderr under ``--json`` (stdout holds the JSON)."""
    kwargs.setdefault("flush", True)
    print(*parts, file=sys.stderr if getattr(args, "json", False) else sys.stdout, **kwargs)


def _bounded(text: str, kind, lo: float, hi: float, refusal: str):
    """``text`` as ``kind`` (int or float) within lo..hi, for argparse; ``refusal`` is formatted
    with the value when it is outside."""
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a {'whole number' if kind is int else 'number'}: {text!r}") from None
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(refusal.format(value))
    return value


def servo_firmware(text: str) -> int:
    """argparse type: a Dynamixel firmware version (one byte)."""
    return _bounded(text, int, 0, 255, "a firmware version is one byte (0-255), got {}")


def adapter_latency_ms(text: str) -> float:
    """argparse type: an FTDI adapter's latency timer (:mod:`foundation.usb_serial`)."""
    from foundation.usb_serial import latency_timer_refusal
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    refused = latency_timer_refusal(value)
    if refused is not None:
        raise argparse.ArgumentTypeError(refused)
    return value
