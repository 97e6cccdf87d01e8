"""The CLI's shared conventions: --version, defaults in every --help, one-line errors, --json."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from importlib.metadata import version

import pytest

from foundation.params import PARAMS_ENV, bundled_params_dir
from morphogear.cli import DefaultsHelpFormatter, build_parser, main, missing_extra


def _parsers(parser: argparse.ArgumentParser, path: str = "morphogear"):
    """Every parser under ``parser`` (itself included), with its command path."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{path} {name}")


def _expanded_help(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    fmt = parser._get_formatter()
    return fmt._expand_help(action) if action.help else ""


def test_the_walk_sees_every_command():
    paths = [p for p, _ in _parsers(build_parser())]
    for want in ("morphogear servos scan", "morphogear servos emulate", "morphogear mission run",
                 "morphogear params show", "morphogear params init", "morphogear sim", "morphogear companion",
                 "morphogear demo", "morphogear experiment", "morphogear calibrate", "morphogear gait plot",
                 "morphogear examples"):
        assert want in paths
    assert len(paths) >= 17


def test_every_option_with_a_default_says_it_in_its_help():
    """Each option a user may leave out (not a flag, not required) tells its default: the formatter
    adds it from the parser, or the help says it in words (what None means is only in words)."""
    missing = []
    for path, parser in _parsers(build_parser()):
        assert parser.formatter_class is DefaultsHelpFormatter, path
        for action in parser._actions:
            if (not action.option_strings or action.nargs == 0 or action.required
                    or action.help is argparse.SUPPRESS):
                continue
            if "default" not in _expanded_help(parser, action).lower():
                missing.append(f"{path} {'/'.join(action.option_strings)}")
    assert not missing, "options whose --help does not say the default:\n" + "\n".join(missing)


def test_the_formatter_adds_the_default_and_leaves_worded_ones_alone():
    p = argparse.ArgumentParser(formatter_class=DefaultsHelpFormatter)
    p.add_argument("--rate-hz", type=float, default=50.0, help="how often")
    p.add_argument("--said", default=3, help="already worded (default three)")
    p.add_argument("--maybe", default=None, help="absent means off")
    p.add_argument("--many", action="append", default=[], help="repeatable")
    p.add_argument("--flag", action="store_true", help="a flag")
    text = " ".join(p.format_help().split())
    assert "how often (default: 50.0)" in text
    assert "(default three)" in text and "(default: 3)" not in text
    assert "absent means off" in text and "(default: None)" not in text
    assert "repeatable (default: none)" in text
    assert "a flag" in text and "(default: False)" not in text


def test_version_is_the_package_metadata(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"morphogear {version('morphogear')}"


def test_a_missing_extra_names_the_extra():
    assert "pip install 'morphogear[sim]'" in missing_extra(ModuleNotFoundError("x", name="mujoco"))
    assert "[sim]" in missing_extra(ModuleNotFoundError("x", name="matplotlib.pyplot"))
    assert missing_extra(ModuleNotFoundError("x", name="numpy")) is None
    assert missing_extra(ImportError("x")) is None


def test_params_option_and_env_pick_the_folder(tmp_path, monkeypatch, capsys):
    assert main(["params", "init", str(tmp_path / "mine")]) == 0
    (tmp_path / "mine" / "gait.toml").write_text(
        (tmp_path / "mine" / "gait.toml").read_text().replace("step_length_m = 0.21", "step_length_m = 0.2", 1))
    capsys.readouterr()
    assert main(["params", "show", "--json", "--params", str(tmp_path / "mine")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["params_dir"] == str((tmp_path / "mine").resolve())
    assert data["gait"]["common"]["step_length_m"] == 0.2
    monkeypatch.setenv(PARAMS_ENV, str(tmp_path / "mine"))
    assert main(["params", "show", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["gait"]["common"]["step_length_m"] == 0.2
    monkeypatch.delenv(PARAMS_ENV)
    assert main(["params", "show", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["params_dir"] == str(bundled_params_dir()) and data["gait"]["common"]["step_length_m"] == 0.21


def test_a_params_folder_that_is_not_there_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    assert main(["params", "show", "--params", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"morphogear params: error: {tmp_path / 'nowhere'}: no such params folder"
    monkeypatch.setenv(PARAMS_ENV, str(tmp_path / "nowhere"))
    assert main(["params", "show"]) == 2
    assert "MORPHOGEAR_PARAMS" in capsys.readouterr().err


def test_params_init_refuses_to_overwrite(tmp_path, capsys):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "robot.toml").write_text("# mine\n")
    assert main(["params", "init", str(d)]) == 2
    assert "robot.toml" in capsys.readouterr().err
    assert (d / "robot.toml").read_text() == "# mine\n" and sorted(p.name for p in d.iterdir()) == ["robot.toml"]


def test_examples_lists_and_copies(tmp_path, capsys):
    assert main(["examples"]) == 0
    out = capsys.readouterr().out
    assert "python -m morphogear.examples.land_and_walk" in out and "land_and_walk.toml" in out
    assert main(["examples", "--copy", str(tmp_path)]) == 0
    assert {"land_and_walk.py", "land_and_walk.toml", "rotor_assisted_canter.py"} <= {p.name for p in tmp_path.iterdir()}
    assert main(["examples", "--copy", str(tmp_path)]) == 2


def test_mission_check_json_is_one_document():
    out = subprocess.run([sys.executable, "-m", "morphogear.cli", "mission", "run", "--check", "--json",
                          str(__import__("morphogear.examples").examples.example_path("land_and_walk.toml"))],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["ok"] is True and data["steps"][0]["kind"] == "wait_healthy"
    assert any(s["kind"] == "walk" and math.isclose(s["args"]["distance_m"], 1.0) for s in data["steps"])


def test_mission_report_json_marks_failed_and_not_run():
    from morphogear.commands.mission_cmd import report_json
    from morphogear.mission import MissionReport, Step, StepResult

    steps = [Step("arm"), Step("takeoff", {"altitude_m": 3.0}), Step("land")]
    report = MissionReport(results=[StepResult(steps[0], True, 1.25), StepResult(steps[1], False, 0.5, "ActionError: no")],
                           final_ned_m=(1.0, 2.0, -0.5), final_armed=True)
    data = report_json("m.toml", steps, report)
    json.dumps(data, allow_nan=False)
    assert data["ok"] is False
    assert [s["result"] for s in data["steps"]] == ["ok", "failed", "not run"]
    assert data["steps"][1]["error"] == "ActionError: no" and data["steps"][0]["error"] is None
    assert data["final_ned_m"] == {"north_m": 1.0, "east_m": 2.0, "down_m": -0.5}


def test_the_leg_loop_slice_option_defaults_to_the_companions_and_kernel_keeps_the_kernels():
    from companion.app import LOOP_SLICE_US
    from morphogear.commands.companion_cmd import _slice_of, _slice_us
    assert _slice_of(None) == LOOP_SLICE_US == 100.0
    assert _slice_of(_slice_us("kernel")) is None and _slice_of(_slice_us("250")) == 250.0
    with pytest.raises(argparse.ArgumentTypeError, match="'kernel'"):
        _slice_us("short")


def test_the_companions_fast_read_choices_are_the_drivers():
    # the command line spells them out so that --help imports no driver; they must not drift
    from companion.servo.driver import FAST_SYNC_READ_CHOICES
    parsers = dict(_parsers(build_parser()))
    option = next(a for a in parsers["morphogear companion"]._actions if "--servo-fast-read" in a.option_strings)
    assert tuple(option.choices) == FAST_SYNC_READ_CHOICES


def test_the_servo_io_thread_with_blocking_reads_is_refused_before_anything_opens(capsys):
    assert main(["companion", "--servos", "/dev/does-not-exist", "--servo-io", "thread", "--blocking-reads"]) == 2
    err = capsys.readouterr().err
    assert "--servo-io thread needs split reads" in err and "does-not-exist" not in err


def test_the_service_unit_in_the_install_guide_starts_a_companion_the_cli_accepts():
    """docs/install.md's systemd unit and udev rule: its command line parses, asks for the real
    time its LimitRTPRIO allows, and allows for the latency timer the rule sets."""
    import re
    import shlex
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "install.md").read_text()
    unit = re.search(r"```ini\n(.*?)```", text, re.S).group(1)
    fields = dict(line.split("=", 1) for line in unit.splitlines() if "=" in line and not line.startswith("#"))
    argv = shlex.split(fields["ExecStart"])
    assert argv[0].endswith("/bin/morphogear") and argv[1] == "companion"
    args = build_parser().parse_args(argv[1:])
    assert args.func.__module__ == "morphogear.commands.companion_cmd"
    assert args.fc.startswith("serial:") and args.servos.startswith("/dev/ttyUSB")
    assert args.rt_priority is not None and args.rt_priority <= int(fields["LimitRTPRIO"])
    rule = re.search(r'ATTR\{latency_timer\}="(\d+)"', text)
    assert rule is not None and args.servo_latency_ms == float(rule.group(1))
    assert fields["Environment"].startswith(f"{PARAMS_ENV}=")
    assert fields["KillMode"] == "mixed"       # SIGTERM to the companion alone: it stops the leg loop in order


def _usb_adapter(tmp_path, timer_ms: int):
    """A servo port named ttyUSB0 and a sysfs tree that gives its adapter's latency timer."""
    dev = tmp_path / "sys" / "bus" / "usb-serial" / "devices" / "ttyUSB0"
    dev.mkdir(parents=True)
    (dev / "latency_timer").write_text(f"{timer_ms}\n")
    (tmp_path / "ttyUSB0").touch()
    return tmp_path / "sys", str(tmp_path / "ttyUSB0")


def test_the_companion_takes_the_servo_timeouts_from_the_adapters_latency_timer(tmp_path, monkeypatch):
    import companion.app
    from companion.servo import port

    sysfs, servos = _usb_adapter(tmp_path, 1)
    monkeypatch.setattr(port, "SYSFS", sysfs)
    seen = []

    class Captured(Exception):
        pass

    def capture(cfg):
        seen.append(cfg)
        raise Captured

    monkeypatch.setattr(companion.app, "CompanionApp", capture)
    with pytest.raises(Captured):
        main(["companion", "--servos", servos])
    with pytest.raises(Captured):
        main(["companion", "--servos", servos, "--servo-latency-ms", "4"])
    assert [c.servo_latency_ms for c in seen] == [1.0, 4.0]


def test_a_servo_adapter_at_its_factory_latency_timer_stops_the_companion_naming_the_fix(tmp_path, monkeypatch, capsys):
    import socket

    from companion.servo import port

    sysfs, servos = _usb_adapter(tmp_path, 16)
    monkeypatch.setattr(port, "SYSFS", sysfs)
    with socket.socket() as fc:                      # an FC link that connects; nothing more is needed
        fc.bind(("127.0.0.1", 0))
        fc.listen(1)
        rc = main(["companion", "--servos", servos, "--fc", f"tcp:127.0.0.1:{fc.getsockname()[1]}",
                   "--leg-loop", "thread", "--gcs", "none", "--scripts", "none"])
    err = capsys.readouterr().err
    assert rc == 2, err[-800:]
    assert "the servo adapter's latency timer is 16 ms" in err and f"echo 1 > {sysfs}" in err, err[-800:]
