"""The MAVLink dialect: morphogear.xml, the library mavgen makes from it, and what the Python side
(foundation.protocol) says about the same ids, enums and fields."""

from __future__ import annotations

import inspect
import math
import os
import re
import subprocess
import sys
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from foundation import dialect
from foundation import protocol as P
from foundation.protocol import CompanionStatus, Faults, GripperState, GroundPose, SupervisorState

ROOT = Path(__file__).resolve().parents[2]


def _xml():
    return ET.parse(dialect.XML_PATH).getroot()


def _entries(root, enum_name):
    return {int(e.get("value")): e for enum in root.iter("enum") if enum.get("name") == enum_name
            for e in enum.iter("entry")}


def test_the_library_is_generated_with_every_command_and_the_status_message():
    mod = dialect.module()
    assert mod.__name__ == dialect.MODULE_NAME and sys.modules[dialect.MODULE_NAME] is mod
    assert Path(mod.__file__).parent == dialect.cache_dir()
    assert mod.MAVLINK_MSG_ID_MORPHOGEAR_STATUS == 61000
    # the whole of ardupilotmega comes along: one library decodes the FC and the companion
    from pymavlink.dialects.v20 import ardupilotmega
    assert set(ardupilotmega.mavlink_map) < set(mod.mavlink_map)
    for cmd in P.DIALECT_COMMANDS:
        entry = mod.enums["MAV_CMD"][cmd]
        assert entry.name == f"MAV_CMD_MORPHOGEAR_{P.COMMAND_NAMES[cmd]}"
        assert entry.param[1] and entry.param[7].startswith(("A whole number", "Request id"))


def test_the_xml_validates_against_mavlinks_schema(tmp_path):
    pytest.importorskip("lxml", reason="mavgen validates with lxml (the [mavproxy] extra brings it)")
    out = dialect.generate(tmp_path / "checked.py", validate=True)
    assert "MORPHOGEAR_STATUS" in out.read_text()


def test_every_command_documents_its_params_and_the_python_side_names_the_same_ids():
    entries = _entries(_xml(), "MAV_CMD")
    assert sorted(entries) == sorted(P.DIALECT_COMMANDS)
    for e in entries.values():
        assert e.findtext("description").strip()
        params = {int(p.get("index")): p for p in e.iter("param")}
        assert 7 in params and all(p.text and p.text.strip() and p.get("label") for p in params.values())
    # the deprecated ids map one to one onto the new ones, in the same order
    assert list(P.LEGACY_COMMANDS) == list(range(31010, 31018))
    assert list(P.LEGACY_COMMANDS.values()) == list(P.DIALECT_COMMANDS)


@pytest.mark.parametrize("enum_name,values", [
    ("MORPHOGEAR_STATE", {int(s): s.name for s in SupervisorState}),
    ("MORPHOGEAR_GRIPPER_STATE", {int(s): s.name for s in GripperState}),
    ("MORPHOGEAR_FAULT", {int(f): f.name for f in Faults if f}),
    ("MORPHOGEAR_GAIT", {i: g.upper() for i, g in enumerate(P.GAITS)}),
    ("MORPHOGEAR_MOTION", {i: m.upper() for i, m in enumerate(P.MOTIONS)}),
])
def test_the_enums_are_the_python_enums(enum_name, values):
    got = {v: e.get("name").removeprefix(enum_name + "_") for v, e in _entries(_xml(), enum_name).items()}
    assert got == values


def test_no_definition_pymavlink_ships_uses_an_id_of_the_dialects_range():
    """The range is the dialect's as long as nothing in mavlink/mavlink (pymavlink ships its
    definitions) takes an id in it; a new release that did would fail here."""
    defs = dialect._pymavlink_definitions()
    taken = []
    for xml in sorted(defs.glob("*.xml")):
        if xml.name == "morphogear.xml":            # a copy install_for_pymavlink left there
            continue
        root = ET.parse(xml).getroot()
        taken += [(xml.name, "message", int(m.get("id"))) for m in root.iter("message")]
        taken += [(xml.name, "command", v) for v in _entries(root, "MAV_CMD")]
    assert len(taken) > 500                          # the files were read
    assert [t for t in taken if t[2] in dialect.ID_RANGE] == []
    ours = [int(m.get("id")) for m in _xml().iter("message")] + list(_entries(_xml(), "MAV_CMD"))
    assert ours and all(i in dialect.ID_RANGE for i in ours)


def _status(**over) -> CompanionStatus:
    base = dict(time_s=12.345, state=SupervisorState.WALKING, faults=Faults.SERVO_FAULT | Faults.BATTERY_LOW,
                motion="walking", gait="gallop", phase=0.25, cycle=3, cycles_total=8, walked_m=0.61,
                command=P.CMD_WALK, progress_pct=37,
                joints_rad=((0.1, -0.4, -1.1), (0.2, -0.5, -1.2), (-0.1, -0.45, -1.15), (math.nan,) * 3),
                joint_loads=((0.01, 0.2, -0.35), (math.nan, 0.0, 0.09), (0.5, -0.5, 1.0), (0.0, 0.0, -0.001)),
                grippers_rad=(0.1, 0.2, 0.3, math.nan),
                grippers=(GripperState.OPEN, GripperState.CLOSING, GripperState.HOLDING, GripperState.UNKNOWN),
                feet_in_contact=(True, False, True, False), feet_loaded=(False, True, True, False),
                ground=GroundPose(1.5, -0.25, 0.3, 0.02), external_pose_fresh=True)
    base.update(over)
    return CompanionStatus(**base)


def _round_trip(status: CompanionStatus) -> CompanionStatus:
    mod = dialect.module()
    mav = mod.MAVLink(None, srcSystem=1, srcComponent=191)
    frame = mod.MAVLink_morphogear_status_message(**status.fields()).pack(mav)
    (msg,) = mod.MAVLink(None).parse_buffer(frame)
    assert msg.get_type() == "MORPHOGEAR_STATUS"
    return CompanionStatus.from_fields(msg.to_dict())


def _same(a, b):
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, abs=1e-6)
    return a == b


def test_the_status_survives_the_wire():
    s = _status()
    back = _round_trip(s)
    for name in ("state", "faults", "motion", "gait", "cycle", "cycles_total", "command", "progress_pct",
                 "grippers", "feet_in_contact", "feet_loaded", "external_pose_fresh"):
        assert getattr(back, name) == getattr(s, name), name
    assert back.time_s == pytest.approx(12.345, abs=1e-3)
    assert _same(back.joints_rad, s.joints_rad) and _same(back.grippers_rad, s.grippers_rad)
    assert _same(back.joint_loads, s.joint_loads)               # d% on the wire: 0.001 steps
    assert back.ground.north_m == pytest.approx(1.5) and back.ground.sigma_m == pytest.approx(0.02)


def test_the_status_is_the_size_docs_dialect_md_says():
    mod = dialect.module()
    assert mod.MAVLink_morphogear_status_message.unpacker.size == 135          # payload bytes
    frame = mod.MAVLink_morphogear_status_message(**_status().fields()).pack(mod.MAVLink(None, 1, 191))
    assert len(frame) == 135 + 12      # MAVLink 2's 10-byte header and 2-byte checksum, unsigned


def test_no_estimate_no_gait_and_an_unnamed_motion_travel_as_the_dialects_invalid_values():
    back = _round_trip(_status(ground=None, gait=None, motion="cartwheel", external_pose_fresh=False))
    assert back.ground is None and back.gait is None and back.motion is None
    f = _status(ground=None, gait=None, external_pose_fresh=False).fields()
    assert f["gait"] == 255 and math.isnan(f["ground_north"]) and f["estimate_flags"] == 0
    unknown = _status(ground=GroundPose(0, 0, 0, math.inf)).fields()
    assert math.isnan(unknown["ground_sigma"]) and unknown["estimate_flags"] & P.ESTIMATE_RUNNING
    assert _round_trip(_status(ground=GroundPose(0, 0, 0, math.inf))).ground.sigma_m == math.inf


def test_a_load_the_message_cannot_carry_is_an_error_not_a_clip():
    with pytest.raises(ValueError, match="joint_load"):
        _status(joint_loads=((40.0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0))).fields()


def test_mavsdk_style_fields_with_null_for_nan_decode():
    f = _status().fields()
    f = {k: ([None if isinstance(x, float) and math.isnan(x) else x for x in v] if isinstance(v, list)
             else (None if isinstance(v, float) and math.isnan(v) else v)) for k, v in f.items()}
    back = CompanionStatus.from_fields(f)
    assert math.isnan(back.joints_rad[3][0]) and math.isnan(back.grippers_rad[3])
    with pytest.raises(P.ProtocolError, match="99 is not a valid SupervisorState"):
        CompanionStatus.from_fields({**f, "state": 99})
    with pytest.raises(P.ProtocolError, match="without field"):
        CompanionStatus.from_fields({k: v for k, v in f.items() if k != "gripper_state"})


def test_the_status_fields_are_the_messages_fields():
    mod = dialect.module()
    assert set(_status().fields()) == set(mod.MAVLink_morphogear_status_message.fieldnames)


def test_the_foot_load_threshold_is_the_leg_loops():
    from companion.leg_loop.body import Body

    assert inspect.signature(Body).parameters["load_threshold"].default == P.FOOT_LOAD_FRACTION


def test_deprecated_ids_decode_as_the_new_ones():
    for old, new in P.LEGACY_COMMANDS.items():
        params = {P.CMD_WALK: (1.0, 90, 1, 0, 0, 0, 0), P.CMD_TURN: (45, 0, 0, 0, 0, 0, 0),
                  P.CMD_LIMB_MOVE: (2, 0.3, 0.1, 0.2, 1, 0, 0), P.CMD_WALK_TO: (1, 2, 0, 0, 0, 0, 0),
                  P.CMD_SERVO_REBOOT: (3, 0, 0, 0, 0, 0, 0)}.get(new, (0,) * 7)
        assert P.decode_command(old, params) == P.decode_command(new, params)
        assert P.COMMAND_NAMES[old] == P.COMMAND_NAMES[new] and (old in P.LONG_RUNNING) == (new in P.LONG_RUNNING)
    assert P.encode_request(P.TurnRequest(0.5))[0] == P.CMD_TURN == 61002


def test_a_changed_xml_or_pymavlink_gets_its_own_library(tmp_path, monkeypatch):
    key = dialect.library_key()
    copy = tmp_path / "morphogear.xml"
    copy.write_text(dialect.xml_text().replace("<enums>", "<!-- changed -->\n  <enums>", 1))
    monkeypatch.setattr(dialect, "XML_PATH", copy)
    assert dialect.library_key() != key
    monkeypatch.setattr(dialect, "_pymavlink_version", lambda: "0.0.0")
    assert dialect.library_key() not in (key,)


def test_a_refused_xml_says_what_mavgen_said(tmp_path, monkeypatch):
    bad = tmp_path / "morphogear.xml"
    bad.write_text(dialect.xml_text().replace('<message id="61000"', '<message id="0"', 1))  # HEARTBEAT's id
    monkeypatch.setattr(dialect, "XML_PATH", bad)
    with pytest.raises(dialect.DialectError, match="mavgen refused") as err:
        dialect.generate(tmp_path / "out.py")
    assert "Duplicate" in str(err.value) or "duplicate" in str(err.value)
    assert not list(tmp_path.glob(".*partial*"))            # no half-written file is left


def test_two_generations_at_once_leave_one_whole_library(tmp_path):
    out = tmp_path / "lib.py"
    errors = []

    def gen():
        try:
            dialect.generate(out)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)
    threads = [threading.Thread(target=gen) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    compile(out.read_text(), str(out), "exec")              # whole, not interleaved
    assert [p.name for p in tmp_path.iterdir()] == ["lib.py"]


def test_a_fresh_process_generates_into_the_cache_folder_it_is_given(tmp_path):
    env = dict(os.environ, MORPHOGEAR_CACHE_DIR=str(tmp_path / "cache"))
    code = ("from foundation import dialect; m = dialect.module(); "
            "print(m.__file__); print(m.MAVLINK_MSG_ID_MORPHOGEAR_STATUS)")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    path, msg_id = out.stdout.split()
    assert Path(path).parent == tmp_path / "cache" and msg_id == "61000"
    assert re.fullmatch(r"morphogear_[0-9a-f]{16}\.py", Path(path).name)


def test_an_unwritable_cache_folder_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv(dialect.CACHE_ENV, str(tmp_path / "file"))
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(dialect.DialectError, match="MORPHOGEAR_CACHE_DIR"):
        dialect.cache_dir()


def test_install_for_pymavlink_puts_the_xml_where_set_dialect_generates_it(tmp_path):
    target = dialect.install_for_pymavlink(tmp_path)
    assert target == tmp_path / "morphogear.xml" and target.read_text() == dialect.xml_text()
    (tmp_path / "morphogear.py").write_text("# stale\n")
    dialect.install_for_pymavlink(tmp_path)
    assert not (tmp_path / "morphogear.py").exists()           # an old library does not shadow it
    with pytest.raises(dialect.DialectError, match="cannot write"):
        dialect.install_for_pymavlink(tmp_path / "missing" / "folder")
