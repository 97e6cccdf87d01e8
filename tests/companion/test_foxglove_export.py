"""``morphogear log export``'s conversion (companion/foxglove_export.py) on small logs written here:
the joint CSV's monotonic times placed on the tlog's wall clock by the companion's time_boot_ms,
the CSV thinned to the rate asked for, the FC's pose and texts carried over, and the logs it
cannot convert refused with the reason."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap_protobuf")

from companion import foxglove_view as fv  # noqa: E402
from companion.foxglove_export import export_session  # noqa: E402
from companion.leg_loop.joint_log import JointCsvLogger  # noqa: E402
from companion.tlog import TlogWriter  # noqa: E402
from foundation import dialect  # noqa: E402
from foundation import protocol as P  # noqa: E402
from foundation.params import load_robot  # noqa: E402
from foundation.protocol import CompanionStatus, GripperState, SupervisorState  # noqa: E402
from tests.mcap_reading import read_mcap  # noqa: E402

ROBOT = load_robot()
WALL_MINUS_MONO_S = 1_766_000_000.25      # the tlog's wall clock minus the companion's monotonic one
BOOT_S = 5000.0                           # the companion's monotonic clock at the first status


def _status(t_s: float) -> CompanionStatus:
    nan3 = (math.nan,) * 3
    return CompanionStatus(
        time_s=t_s, state=SupervisorState.WALKING, faults=P.Faults(0), motion="walking", gait="trot",
        phase=0.5, cycle=1, cycles_total=4, walked_m=0.1, command=P.CMD_WALK, progress_pct=10,
        joints_rad=(nan3,) * 4, joint_loads=(nan3,) * 4, grippers_rad=(math.nan,) * 4,
        grippers=(GripperState.OPEN,) * 4, feet_in_contact=(True,) * 4, feet_loaded=(False,) * 4,
        ground=None, external_pose_fresh=False)


def _knee(t_s: float) -> float:
    return -1.0 - 0.1 * (t_s - BOOT_S)        # a joint that tells the CSV's rows apart


def _session(tmp_path, *, statuses: bool = True):
    """A 2 s session: MORPHOGEAR_STATUS at 5 Hz and the FC's pose in the tlog, the CSV at 100 Hz."""
    mod = dialect.module()
    comp, fc = mod.MAVLink(None, 1, 191), mod.MAVLink(None, 1, 1)
    tlog = tmp_path / "session.tlog"
    with TlogWriter(tlog) as w:
        for k in range(11):
            t = BOOT_S + 0.2 * k
            w.write(fc.local_position_ned_encode(int(t * 1000), 0.1 * k, 0.0, -0.2, 0, 0, 0).pack(fc),
                    t + WALL_MINUS_MONO_S)
            w.write(fc.attitude_encode(int(t * 1000), 0.0, 0.0, 0.5, 0, 0, 0).pack(fc), t + WALL_MINUS_MONO_S)
            if statuses:
                msg = mod.MAVLink_morphogear_status_message(**_status(t).fields())
                w.write(msg.pack(comp), t + WALL_MINUS_MONO_S + 0.003)       # 3 ms on the way to the tlog
        w.write(comp.statustext_encode(6, b"walk done", 0, 0).pack(comp), BOOT_S + 1.9 + WALL_MINUS_MONO_S)
    csv_path = tmp_path / "joints.csv"
    with JointCsvLogger(csv_path, ROBOT.leg_names) as log:
        for k in range(201):
            t = BOOT_S + 0.01 * k
            legs = [(0.0, -0.5, _knee(t))] * 4
            log.row(t, "WALKING", legs, (0.1,) * 4, goals_rad=[(0.0, -0.5, _knee(t) + 0.01)] * 4)
    return tlog, csv_path


def test_the_csv_is_placed_on_the_tlogs_clock_and_thinned_to_the_rate(tmp_path):
    tlog, csv_path = _session(tmp_path)
    out = tmp_path / "out.mcap"
    report = export_session(tlog, out, ROBOT, joints_csv=csv_path, rate_hz=20.0)
    assert report.status_messages == 11 and report.texts == 1
    assert report.clock_offset_s == pytest.approx(WALL_MINUS_MONO_S + 0.003, abs=1e-6)
    channels, msgs = read_mcap(out)
    assert set(channels) == set(fv.TOPICS)
    joints = msgs[fv.TOPIC_JOINTS]
    assert len(joints) == report.csv_rows_used == 41                 # 2 s at 20 Hz, both ends
    for log_time, m in joints:
        mono = log_time / 1e9 - (WALL_MINUS_MONO_S + 0.003)
        knee = next(j.position for j in m.joints if j.name == "right_front_knee")
        assert knee == pytest.approx(_knee(mono), abs=1e-4)           # the row of that moment
    gaps = [b[0] - a[0] for a, b in zip(joints, joints[1:], strict=False)]
    assert min(gaps) >= 50_000_000 - 1_000_000                        # the rate's period, to the rounding
    goal = next(j.position for j in msgs[fv.TOPIC_GOALS][-1][1].joints if j.name == "left_front_knee")
    assert goal == pytest.approx(_knee(BOOT_S + 2.0) + 0.01, abs=1e-4)
    body = [t for _, m in msgs[fv.TOPIC_TF] for t in m.transforms if t.child_frame_id == fv.FRAME_BODY]
    assert body[-1].translation.x == pytest.approx(1.0) and body[-1].translation.z == pytest.approx(-0.2)
    assert [m.message for _, m in msgs[fv.TOPIC_LOG]] == ["walk done"]


def test_without_a_csv_each_status_is_a_frame(tmp_path):
    tlog, _ = _session(tmp_path)
    report = export_session(tlog, tmp_path / "out.mcap", ROBOT)
    _, msgs = read_mcap(tmp_path / "out.mcap")
    assert report.csv_rows_used == 0 and len(msgs[fv.TOPIC_STATUS]) == 11
    assert fv.TOPIC_GOALS not in msgs                                 # the status carries no goals


def test_a_csv_the_tlog_cannot_place_is_refused(tmp_path):
    tlog, csv_path = _session(tmp_path, statuses=False)
    with pytest.raises(fv.ViewError, match="cannot be placed"):
        export_session(tlog, tmp_path / "out.mcap", ROBOT, joints_csv=csv_path)
    assert not (tmp_path / "out.mcap").exists()


def test_a_csv_that_is_not_the_leg_loops_is_refused(tmp_path):
    tlog, _ = _session(tmp_path)
    other = tmp_path / "other.csv"
    other.write_text("time_s,state,x\n1.0,WALKING,2.0\n")
    with pytest.raises(fv.ViewError, match="no column right_front_hip_yaw_rad"):
        export_session(tlog, tmp_path / "out.mcap", ROBOT, joints_csv=other)


def test_a_truncated_tlog_is_refused(tmp_path):
    tlog, _ = _session(tmp_path)
    tlog.write_bytes(tlog.read_bytes()[:-5])
    with pytest.raises(fv.ViewError, match="not a whole tlog"):
        export_session(tlog, tmp_path / "out.mcap", ROBOT)
