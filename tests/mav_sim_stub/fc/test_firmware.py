"""The firmware in-process: commands in (framed and parsed as on the wire), acks and state out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.ardupilot import FORCE_ARM_MAGIC as FORCE_MAGIC
from mav_sim_stub.fc.firmware import Mode
from mav_sim_stub.fc.runner import run_lockstep

_gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
_parser = mavlink.MAVLink(None)


def wire(msg, sender=None):
    """Pack as a GCS (or ``sender``, a pymavlink MAVLink) would and parse back: the FC sees a
    message with a real header."""
    sender = sender or _gcs
    buf = msg.pack(sender)
    sender.seq = (sender.seq + 1) % 256
    out = _parser.parse_buffer(buf)
    assert out and len(out) == 1
    return out[0]


def cmd(fc, command, *params, confirmation=0):
    p = list(params) + [0.0] * (7 - len(params))
    replies = fc.handle(wire(_gcs.command_long_encode(1, 1, command, confirmation, *p)))
    acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == command
    return acks[0], replies


def texts(fc):
    return [m.text for m, _ in fc.outgoing() if m.get_type() == "STATUSTEXT"]


def settle(loop, s=0.5):
    run_lockstep(loop, s)


def test_heartbeat_is_arducopter_hexa_with_mode_and_armed_bits(make_fc):
    fc, veh, loop = make_fc()
    settle(loop, 1.0)
    hb = [m for m, _ in fc.outgoing() if m.get_type() == "HEARTBEAT"][-1]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    ack, _ = cmd(fc, mavlink.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    ack, _ = cmd(fc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    settle(loop, 1.0)
    hb = [m for m, _ in fc.outgoing() if m.get_type() == "HEARTBEAT"][-1]
    assert hb.custom_mode == 4 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE


def test_low_battery_prearm_refusal_says_why_and_force_arm_overrides(make_fc):
    fc, veh, loop = make_fc(BATT_ARM_VOLT=30.0)
    settle(loop)
    fc.outgoing()
    ack, _ = cmd(fc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert "PreArm: Battery 1 below minimum arming voltage" in texts(fc)
    assert not fc.armed
    settle(loop)
    ss = [m for m, _ in fc.outgoing() if m.get_type() == "SYS_STATUS"][-1]
    assert not ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    ack, _ = cmd(fc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_MAGIC)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and fc.armed


def test_mode_refusals_and_unknown_commands(make_fc):
    fc, veh, loop = make_fc(SIM_GPS_NUMSATS=4)
    settle(loop)
    fc.outgoing()
    ack, _ = cmd(fc, mavlink.MAV_CMD_DO_SET_MODE, 1, Mode.LOITER)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert any("requires position" in t for t in texts(fc))
    ack, _ = cmd(fc, mavlink.MAV_CMD_DO_SET_MODE, 1, 42)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    ack, _ = cmd(fc, mavlink.MAV_CMD_DO_SET_MODE, 0, Mode.ALT_HOLD)      # no custom-mode flag
    assert ack.result == mavlink.MAV_RESULT_DENIED and fc.mode == Mode.STABILIZE
    ack, _ = cmd(fc, 31000)                                               # MAV_CMD_USER_1: not ours
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert any("Unsupported command 31000" in t for t in texts(fc))
    ack, _ = cmd(fc, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)  # not armed, not GUIDED
    assert ack.result == mavlink.MAV_RESULT_FAILED


def test_takeoff_rules_and_duplicate_retry_is_harmless(make_fc):
    fc, veh, loop = make_fc()
    settle(loop)
    cmd(fc, mavlink.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED)
    ack, _ = cmd(fc, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
    assert ack.result == mavlink.MAV_RESULT_FAILED            # not armed
    cmd(fc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ack, _ = cmd(fc, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -1.0)
    assert ack.result == mavlink.MAV_RESULT_FAILED            # target below the vehicle
    ack, _ = cmd(fc, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    run_lockstep(loop, 1.0)
    # the client's retry (ack lost): same answer, no second takeoff
    ack, _ = cmd(fc, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0, confirmation=1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    run_lockstep(loop, 7.0)
    assert abs(fc.relative_alt_m() - 3.0) < 0.3
    # now it really is flying: a fresh takeoff is refused
    ack, _ = cmd(fc, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
    assert ack.result == mavlink.MAV_RESULT_FAILED
    assert any("already flying" in t for t in texts(fc))
    ack, _ = cmd(fc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)   # no disarm in the air
    assert ack.result == mavlink.MAV_RESULT_DENIED and fc.armed


def _airborne(make_fc, **kw):
    fc, veh, loop = make_fc(**kw)
    settle(loop)
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    run_lockstep(loop, 7.0)
    fc.outgoing()
    return fc, veh, loop


def _local_target(fc, mask, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, frame=mavlink.MAV_FRAME_LOCAL_NED):
    return fc.handle(wire(_gcs.set_position_target_local_ned_encode(0, 1, 1, frame, mask, x, y, z, vx, vy, vz,
                                                                     0, 0, 0, 0, 0)))


def test_position_and_velocity_targets_follow_ardupilot_rules(make_fc):
    fc, veh, loop = _airborne(make_fc)
    start = veh.pos.copy()
    _local_target(fc, 0xDF8, start[0] + 4.0, start[1], start[2])          # position only
    run_lockstep(loop, 6.0)
    assert np.linalg.norm(veh.pos - (start + [4, 0, 0])) < 0.3
    _local_target(fc, 0xDC7, vx=0.0, vy=1.0, vz=0.0)                       # velocity only
    run_lockstep(loop, 2.0)
    assert abs(veh.vel[1] - 1.0) < 0.2
    # velocity target lapses after GUID_TIMEOUT (3 s): the vehicle stops
    run_lockstep(loop, 4.0)
    assert np.linalg.norm(veh.vel) < 0.2
    # NaN stops
    _local_target(fc, 0xDC7, vx=1.5)
    run_lockstep(loop, 1.5)
    assert veh.vel[0] > 0.8
    _local_target(fc, 0xDC7, vx=float("nan"))
    run_lockstep(loop, 2.0)
    assert np.linalg.norm(veh.vel) < 0.2
    assert any("NaN" in t for t in texts(fc))
    # partial masks are not supported: ignored with a reason, counted
    before = dict(fc.dropped)
    _local_target(fc, 0xDFE, 10.0)           # only x set
    assert fc.dropped.get("ignored:SET_POS_TARGET", 0) == before.get("ignored:SET_POS_TARGET", 0) + 1


def test_targets_outside_guided_are_ignored_and_counted(make_fc):
    fc, veh, loop = _airborne(make_fc)
    fc.set_mode(Mode.LOITER)
    here = veh.pos.copy()
    _local_target(fc, 0xDF8, here[0] + 5, here[1], here[2])
    run_lockstep(loop, 3.0)
    assert np.linalg.norm(veh.pos - here) < 0.3
    assert fc.dropped["ignored:SET_POS_TARGET"] >= 1
    assert any("not in GUIDED" in t for t in texts(fc))


def test_global_int_target_and_reposition_convert_geodesy(make_fc):
    fc, veh, loop = _airborne(make_fc)
    lat, lon, _ = fc.origin.to_global(veh.pos[0] - 3.0, veh.pos[1] + 4.0, 0.0)
    fc.handle(wire(_gcs.set_position_target_global_int_encode(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0xDF8, int(lat * 1e7), int(lon * 1e7), 4.0,
        0, 0, 0, 0, 0, 0, 0, 0)))
    run_lockstep(loop, 7.0)
    assert abs(fc.relative_alt_m() - 4.0) < 0.3
    assert abs(veh.pos[0] - (-3.0)) < 0.3 and abs(veh.pos[1] - 4.0) < 0.3
    # DO_REPOSITION as COMMAND_INT, from LOITER: switches to GUIDED (as ArduPilot)
    fc.set_mode(Mode.LOITER)
    lat, lon, _ = fc.origin.to_global(6.0, 0.0, 0.0)
    r = fc.handle(wire(_gcs.command_int_encode(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                               mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, float("nan"),
                                               int(lat * 1e7), int(lon * 1e7), 3.0)))
    assert r[0].result == mavlink.MAV_RESULT_ACCEPTED and fc.mode == Mode.GUIDED
    run_lockstep(loop, 8.0)
    assert abs(veh.pos[0] - 6.0) < 0.5 and abs(veh.pos[1]) < 0.5


def test_attitude_target_thrust_semantics_in_guided_nogps(make_fc):
    fc, veh, loop = _airborne(make_fc)
    fc.set_mode(Mode.GUIDED_NOGPS)
    z0 = fc.relative_alt_m()
    q = [1.0, 0.0, 0.0, 0.0]

    def att(thrust):
        fc.handle(wire(_gcs.set_attitude_target_encode(0, 1, 1, 0b111, q, 0, 0, 0, thrust)))

    for _ in range(20):              # climb-rate semantics: 0.75 = half the pilot climb speed up
        att(0.75)
        run_lockstep(loop, 0.1)
    climb = fc.relative_alt_m() - z0
    assert 0.7 * 0.75 * 2 * 0.5 < climb < 1.3 * 1.5     # ~0.75 m/s for 2 s
    for _ in range(20):
        att(0.5)                     # 0.5 = hold altitude
        run_lockstep(loop, 0.1)
    z1 = fc.relative_alt_m()
    run_lockstep(loop, 1.0)          # still within GUID_TIMEOUT
    assert abs(fc.relative_alt_m() - z1) < 0.2
    # non-unit quaternion refused with a reason
    fc.outgoing()
    fc.handle(wire(_gcs.set_attitude_target_encode(0, 1, 1, 0b111, [0.5, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)))
    assert any("quaternion" in t for t in texts(fc))


def test_attitude_thrust_is_thrust_with_guid_options_bit3(make_fc):
    fc, veh, loop = _airborne(make_fc, GUID_OPTIONS=8)
    fc.set_mode(Mode.GUIDED_NOGPS)
    hover = fc.airframe.hover_throttle
    for _ in range(10):
        fc.handle(wire(_gcs.set_attitude_target_encode(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, hover * 0.7)))
        run_lockstep(loop, 0.1)
    assert veh.vel[2] > 0.5           # 70 % of hover thrust: it sinks (NED z down)
    assert abs(float(np.mean(fc.throttle)) - 0.7 * hover) < 0.03


def test_params_float_cast_types_and_refusals(make_fc):
    fc, veh, loop = make_fc()
    r = fc.handle(wire(_gcs.param_request_read_encode(1, 1, b"BATT_CAPACITY", -1)))
    assert r[0].param_id == "BATT_CAPACITY" and r[0].param_value == 8000.0
    assert r[0].param_type == mavlink.MAV_PARAM_TYPE_INT32
    fc.handle(wire(_gcs.param_set_encode(1, 1, b"RTL_ALT", 1234.0, mavlink.MAV_PARAM_TYPE_REAL32)))
    pv = [m for m, _ in fc.outgoing() if m.get_type() == "PARAM_VALUE"]
    assert pv[-1].param_id == "RTL_ALT" and pv[-1].param_value == 1234.0 and fc.params["RTL_ALT"] == 1234.0
    fc.handle(wire(_gcs.param_set_encode(1, 1, b"DISARM_DELAY", 2.5, mavlink.MAV_PARAM_TYPE_INT32)))
    out = fc.outgoing()
    assert fc.params["DISARM_DELAY"] == 10.0
    assert [m.param_value for m, _ in out if m.get_type() == "PARAM_VALUE"] == [10.0]
    assert any("integer" in m.text for m, _ in out if m.get_type() == "STATUSTEXT")
    r = fc.handle(wire(_gcs.param_request_list_encode(1, 1)))
    assert len(r) == len(fc.params) and {m.param_index for m in r} == set(range(len(fc.params)))
    assert fc.handle(wire(_gcs.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))) == []
    assert fc.dropped["unknown_param"] == 1


def test_request_message_and_message_interval(make_fc):
    fc, veh, loop = make_fc()
    ack, replies = cmd(fc, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    av = [m for m in replies if m.get_type() == "AUTOPILOT_VERSION"][0]
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert av.flight_sw_version >> 24 == 4
    ack, replies = cmd(fc, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert [m.get_type() for m in replies] == ["COMMAND_ACK", "HOME_POSITION"]
    ack, _ = cmd(fc, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    # ATTITUDE at 50 Hz instead of 20, GPS_RAW_INT off
    cmd(fc, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000)
    cmd(fc, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, -1)
    fc.outgoing()
    run_lockstep(loop, 2.0)
    kinds = [m.get_type() for m, _ in fc.outgoing()]
    assert 98 <= kinds.count("ATTITUDE") <= 102 and kinds.count("GPS_RAW_INT") == 0
    assert kinds.count("GLOBAL_POSITION_INT") == 20
    ack, _ = cmd(fc, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1000)
    assert ack.result == mavlink.MAV_RESULT_DENIED                # faster than the 400 Hz loop


def test_telemetry_rates_must_divide_the_loop(robot):
    from mav_sim_stub.fc.firmware import FlightController
    from mav_sim_stub.fc.runner import SimLoop
    from mav_sim_stub.rigid_body import RigidBodyVehicle

    veh = RigidBodyVehicle(robot)
    with pytest.raises(ValueError, match="does not divide"):
        FlightController(veh, robot=robot, telemetry_hz={"ATTITUDE": 30.0})
    fc = FlightController(veh, robot=robot)
    with pytest.raises(ValueError, match="does not divide"):
        SimLoop(fc, veh, physics_hz=1000.0)
    with pytest.raises(ValueError):
        fc.step(0.001)


def _item(seq, command, x=0, y=0, z=0.0, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, p1=0.0):
    return _gcs.mission_item_int_encode(1, 1, seq, frame, command, 0, 1, p1, 0, 0, float("nan"), x, y, z, 0)


def test_mission_upload_with_retries_download_and_auto_flight(make_fc):
    fc, veh, loop = make_fc()
    settle(loop)
    lat, lon, _ = fc.origin.to_global(8.0, 0.0, 0.0)
    items = [_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, int(fc.origin.lat_deg * 1e7), int(fc.origin.lon_deg * 1e7)),
             _item(1, mavlink.MAV_CMD_NAV_TAKEOFF, z=3.0),
             _item(2, mavlink.MAV_CMD_NAV_WAYPOINT, int(lat * 1e7), int(lon * 1e7), 3.0),
             _item(3, mavlink.MAV_CMD_NAV_LAND)]
    r = fc.handle(wire(_gcs.mission_count_encode(1, 1, 4, 0)))
    assert r[0].get_type() == "MISSION_REQUEST_INT" and r[0].seq == 0
    for i, it in enumerate(items):
        r = fc.handle(wire(it))
        if i == 1:   # the client retries item 1: the FC asks for 2 again, nothing is stored twice
            r = fc.handle(wire(it))
            assert r[0].get_type() == "MISSION_REQUEST_INT" and r[0].seq == 2
    assert r[0].get_type() == "MISSION_ACK" and r[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert [it.command for it in fc.mission.items] == [16, 22, 16, 21]
    # download
    r = fc.handle(wire(_gcs.mission_request_list_encode(1, 1, 0)))
    assert r[0].count == 4
    r = fc.handle(wire(_gcs.mission_request_int_encode(1, 1, 2, 0)))
    assert r[0].x == int(lat * 1e7) and r[0].z == 3.0
    # fly it: arm in GUIDED, MISSION_START
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    ack, _ = cmd(fc, mavlink.MAV_CMD_MISSION_START)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and fc.mode == Mode.AUTO
    reached, max_alt = [], [0.0]

    def watch(lp):
        max_alt[0] = max(max_alt[0], fc.relative_alt_m())
        reached.extend(m.seq for m, _ in fc.outgoing() if m.get_type() == "MISSION_ITEM_REACHED")
        return not fc.armed

    run_lockstep(loop, 40.0, watch)
    assert reached == [1, 2, 3]
    assert not fc.armed and fc.land_complete
    assert abs(veh.pos[0] - 8.0) < 0.5 and abs(max_alt[0] - 3.0) < 0.4


def test_mission_refuses_unflyable_items_and_other_types(make_fc):
    fc, veh, loop = make_fc()
    r = fc.handle(wire(_gcs.mission_count_encode(1, 1, 2, mavlink.MAV_MISSION_TYPE_FENCE)))
    assert r[0].type == mavlink.MAV_MISSION_UNSUPPORTED
    fc.handle(wire(_gcs.mission_count_encode(1, 1, 2, 0)))
    fc.handle(wire(_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 1, 1)))
    r = fc.handle(wire(_item(1, mavlink.MAV_CMD_NAV_LOITER_TURNS, 1, 1)))
    assert r[0].get_type() == "MISSION_ACK" and r[0].type == mavlink.MAV_MISSION_UNSUPPORTED
    assert any("unsupported command" in t for t in texts(fc))
    assert fc.mission.items == []
    r = fc.handle(wire(_gcs.mission_clear_all_encode(1, 1, 0)))
    assert r[0].type == mavlink.MAV_MISSION_ACCEPTED


def test_gcs_heartbeat_loss_triggers_rtl(make_fc):
    fc, veh, loop = make_fc(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2)
    settle(loop)
    hb = _gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    fc.handle(wire(hb))
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    for _ in range(6):               # heartbeats while climbing
        fc.handle(wire(hb))
        run_lockstep(loop, 1.0)
    assert fc.mode == Mode.GUIDED
    run_lockstep(loop, 2.5)          # silence
    assert fc.mode == Mode.RTL and fc.failsafe_gcs
    assert "GCS Failsafe" in texts(fc)
    run_lockstep(loop, 40.0, lambda lp: not fc.armed)
    assert not fc.armed and np.linalg.norm(veh.pos[:2]) < 1.0


def _climb_with_heartbeats(fc, loop, hb, seconds=6):
    fc.handle(wire(hb))
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    for _ in range(seconds):
        fc.handle(wire(hb))
        run_lockstep(loop, 1.0)


def test_gcs_failsafe_counts_any_heartbeat_of_sysid_mygcs_and_only_that_sysid(make_fc):
    """ArduPilot's handle_heartbeat feeds the GCS failsafe from every heartbeat whose sender
    is SYSID_MYGCS, whatever its MAV_TYPE (the stub used to demand MAV_TYPE_GCS); a heartbeat
    of another system never does."""
    fc, veh, loop = make_fc(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2)
    settle(loop)
    onboard = _gcs.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    _climb_with_heartbeats(fc, loop, onboard)
    other = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)       # a MAVSDK script's id
    assert fc.mode == Mode.GUIDED and not fc.failsafe_gcs
    for _ in range(5):          # only the other system talks now: that is silence from 255
        hb = other.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        fc.handle(wire(hb, other))
        run_lockstep(loop, 0.5)
    assert fc.failsafe_gcs and fc.mode == Mode.RTL


def test_gcs_failsafe_land_holds_4_s_then_descends_and_disarms(make_fc):
    fc, veh, loop = make_fc(FS_GCS_ENABLE=5, FS_GCS_TIMEOUT=2)
    settle(loop)
    hb = _gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    _climb_with_heartbeats(fc, loop, hb)
    alt0 = fc.relative_alt_m()
    run_lockstep(loop, 2.2, lambda lp: fc.failsafe_gcs)
    assert fc.failsafe_gcs and fc.mode == Mode.LAND
    assert "GCS Failsafe" in texts(fc)
    run_lockstep(loop, 3.5)                       # within the land pause: holding
    assert abs(fc.relative_alt_m() - alt0) < 0.3
    run_lockstep(loop, 30.0, lambda lp: not fc.armed)
    assert not fc.armed and fc.land_complete and fc.mode == Mode.LAND


def test_gcs_failsafe_while_disarmed_is_announced_only_and_clears(make_fc):
    fc, veh, loop = make_fc(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2)
    settle(loop)
    hb = _gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    fc.handle(wire(hb))
    mode = fc.mode
    run_lockstep(loop, 2.5)
    assert fc.failsafe_gcs and fc.mode == mode and not fc.armed
    assert "GCS Failsafe" in texts(fc)
    fc.handle(wire(hb))
    run_lockstep(loop, 0.1)
    assert not fc.failsafe_gcs and "GCS Failsafe Cleared" in texts(fc)


def test_gcs_failsafe_armed_on_the_ground_disarms(make_fc):
    fc, veh, loop = make_fc(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2)
    settle(loop)
    fc.handle(wire(_gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)))
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    run_lockstep(loop, 2.5)
    assert not fc.armed and "GCS Failsafe - Disarming" in texts(fc)


def test_manual_control_from_sysid_mygcs_feeds_the_gcs_failsafe(make_fc):
    fc, veh, loop = make_fc(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2)
    settle(loop)
    hb = _gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    _climb_with_heartbeats(fc, loop, hb)
    for _ in range(8):          # sticks only, no heartbeat: still the GCS talking
        fc.handle(wire(_gcs.manual_control_encode(1, 0, 0, 500, 0, 0)))
        run_lockstep(loop, 0.5)
    assert not fc.failsafe_gcs


def test_battery_drains_with_thrust_and_low_battery_lands(make_fc):
    fc, veh, loop = make_fc(SIM_BATT_START=16.0, BATT_LOW_MAH=0, BATT_CRT_MAH=0, BATT_LOW_TIMER=1,
                            BATT_FS_LOW_ACT=1, BATT_ARM_VOLT=0)
    settle(loop)
    idle = fc.battery.reading()
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    run_lockstep(loop, 3.0)
    flying = fc.battery.reading()
    assert flying.current_a > 20 * idle.current_a          # hover draws ~34 A, idle 1 A
    assert 25.0 < flying.current_a < 45.0
    run_lockstep(loop, 80.0, lambda lp: fc.failsafe_batt > 0)
    assert fc.failsafe_batt == 1 and fc.mode == Mode.LAND
    assert any("Battery 1 is low" in t for t in texts(fc))
    run_lockstep(loop, 30.0, lambda lp: not fc.armed)
    assert not fc.armed


def test_landed_idle_auto_disarms_after_disarm_delay(make_fc):
    fc, veh, loop = make_fc(DISARM_DELAY=2)
    settle(loop)
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    run_lockstep(loop, 1.5)
    assert fc.armed and math.isclose(float(fc.throttle[0]), fc.params["MOT_SPIN_ARM"])
    run_lockstep(loop, 1.0)
    assert not fc.armed


def test_messages_for_other_components_are_left_alone(make_fc):
    fc, veh, loop = make_fc()
    r = fc.handle(wire(_gcs.command_long_encode(1, 191, 31000, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert r == [] and fc.dropped["for_other_component"] == 1
    r = fc.handle(wire(_gcs.command_long_encode(2, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)))
    assert r == [] and not fc.armed


def test_stalled_upload_is_re_requested_then_cancelled_and_set_current(make_fc):
    fc, veh, loop = make_fc()
    r = fc.handle(wire(_gcs.mission_count_encode(1, 1, 3, 0)))
    assert r[0].seq == 0
    fc.handle(wire(_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 1, 1)))
    fc.outgoing()
    run_lockstep(loop, 1.1)
    req = [m for m, _ in fc.outgoing() if m.get_type() == "MISSION_REQUEST_INT"]
    assert [m.seq for m in req] == [1]                    # asked again for the missing item
    run_lockstep(loop, 6.0)
    acks = [m for m, _ in fc.outgoing() if m.get_type() == "MISSION_ACK"]
    assert acks and acks[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert fc.mission.items == [] and not fc.mission.uploading
    # a complete upload, then MISSION_SET_CURRENT
    fc.handle(wire(_gcs.mission_count_encode(1, 1, 3, 0)))
    for i in range(3):
        r = fc.handle(wire(_item(i, mavlink.MAV_CMD_NAV_WAYPOINT, 10 + i, 10 + i, 3.0)))
    assert r[0].type == mavlink.MAV_MISSION_ACCEPTED
    r = fc.handle(wire(_gcs.mission_set_current_encode(1, 1, 2)))
    assert r[0].get_type() == "MISSION_CURRENT" and r[0].seq == 2 and r[0].total == 3
    assert fc.handle(wire(_gcs.mission_set_current_encode(1, 1, 7))) == []
    assert any("no item 7" in t for t in texts(fc))


def test_body_offset_target_is_relative_to_heading(make_fc):
    fc, veh, loop = _airborne(make_fc)
    fc.set_mode(Mode.GUIDED)
    fc.handle(wire(_gcs.set_position_target_local_ned_encode(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8,
                                                             *veh.pos, 0, 0, 0, 0, 0, 0, math.pi / 2, 0)))
    run_lockstep(loop, 6.0)                       # turn to face east
    assert abs(fc.yaw_rad - math.pi / 2) < 0.1
    here = veh.pos.copy()
    _local_target(fc, 0xDF8, 3.0, 0.0, 0.0, frame=mavlink.MAV_FRAME_BODY_OFFSET_NED)   # 3 m ahead
    run_lockstep(loop, 6.0)
    assert np.linalg.norm(veh.pos - (here + [0.0, 3.0, 0.0])) < 0.4


def test_manual_control_sticks_climb_in_alt_hold(make_fc):
    fc, veh, loop = _airborne(make_fc)
    fc.set_mode(Mode.ALT_HOLD)
    z0 = fc.relative_alt_m()
    for _ in range(20):                           # throttle stick 90 %: climb
        fc.handle(wire(_gcs.manual_control_encode(1, 0, 0, 900, 0, 0)))
        run_lockstep(loop, 0.1)
    assert fc.relative_alt_m() - z0 > 1.0
    run_lockstep(loop, 3.0)                       # sticks lapse after 1 s: hold again
    z1 = fc.relative_alt_m()
    run_lockstep(loop, 2.0)
    assert abs(fc.relative_alt_m() - z1) < 0.15


def test_legacy_mission_request_gets_a_float_item(make_fc):
    fc, veh, loop = make_fc()
    fc.handle(wire(_gcs.mission_count_encode(1, 1, 2, 0)))
    fc.handle(wire(_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 556981000, 373593000)))
    fc.handle(wire(_item(1, mavlink.MAV_CMD_NAV_TAKEOFF, z=2.5)))
    r = fc.handle(wire(_gcs.mission_request_encode(1, 1, 0, 0)))
    assert r[0].get_type() == "MISSION_ITEM" and abs(r[0].x - 55.6981) < 1e-6


def test_partial_thrust_on_the_ground_for_rotor_assisted_walking(make_fc):
    fc, veh, loop = make_fc(GUID_OPTIONS=8, DISARM_DELAY=2)
    settle(loop)
    fc.set_mode(Mode.GUIDED_NOGPS)
    fc.arm()
    weight = fc.airframe.mass_kg * 9.80665
    frac = 0.4 * fc.airframe.hover_throttle              # 0.4 of the weight carried by the rotors
    for _ in range(30):                                   # 3 s, longer than DISARM_DELAY
        fc.handle(wire(_gcs.set_attitude_target_encode(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, frac)))
        run_lockstep(loop, 0.1)
    assert fc.armed and fc.land_complete and all(veh.state().feet_in_contact)
    assert fc.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert float(np.sum(veh.rotor_thrust_n())) == pytest.approx(0.4 * weight, rel=0.1)
    # the target lapses after GUID_TIMEOUT: rotors back to idle, then the landed auto-disarm
    run_lockstep(loop, 3.5)
    np.testing.assert_allclose(fc.throttle, fc.params["MOT_SPIN_ARM"])   # idle
    run_lockstep(loop, 2.5)
    assert not fc.armed


def test_thrust_above_half_the_hover_throttle_clears_landed_as_arducopter_does(make_fc):
    """ArduCopter's land detector clears land_complete when the throttle exceeds half the hover
    throttle (get_non_takeoff_throttle), feet or not: rotors carrying 0.6 of the weight on the
    ground read as flying; landed again once the thrust is down."""
    fc, veh, loop = make_fc(GUID_OPTIONS=8, DISARM_DELAY=10)
    settle(loop)
    fc.set_mode(Mode.GUIDED_NOGPS)
    fc.arm()
    frac = 0.6 * fc.airframe.hover_throttle
    for _ in range(15):
        fc.handle(wire(_gcs.set_attitude_target_encode(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, frac)))
        run_lockstep(loop, 0.1)
    assert not fc.land_complete and fc.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR
    assert all(veh.state().feet_in_contact)               # still standing: 0.6 g of thrust
    for _ in range(10):                                   # the assist spins down: thrust 0
        fc.handle(wire(_gcs.set_attitude_target_encode(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, 0.0)))
        run_lockstep(loop, 0.1)
    assert fc.armed and fc.land_complete and fc.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND


def _param_set(fc, name: str, value: float):
    fc.handle(wire(_gcs.param_set_encode(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)))
    out = fc.outgoing()
    pv = [m.param_value for m, _ in out if m.get_type() == "PARAM_VALUE" and m.param_id == name]
    return pv[-1], [m.text for m, _ in out if m.get_type() == "STATUSTEXT"]


def test_sim_batt_voltage_at_run_time_drops_the_pack_and_the_voltage_failsafe_lands(make_fc):
    """Fault injection as in ArduPilot SITL: SIM_BATT_VOLTAGE set while flying drops the pack's
    charge to that open-circuit voltage; BATT_LOW_VOLT + BATT_LOW_TIMER then fire the failsafe,
    while the consumed capacity (what the FC's monitor integrates) does not jump."""
    fc, veh, loop = make_fc(BATT_LOW_TIMER=1, BATT_FS_LOW_ACT=1)
    settle(loop)
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    run_lockstep(loop, 4.0)
    used = fc.battery.reading().consumed_mah
    value, said = _param_set(fc, "SIM_BATT_VOLTAGE", 21.3)   # open circuit; sags below 21 V at hover
    assert value == pytest.approx(21.3) and any("battery set to 21.30V" in t for t in said)
    run_lockstep(loop, 3.0, lambda lp: fc.failsafe_batt > 0)
    assert fc.failsafe_batt == 1 and fc.mode == Mode.LAND
    assert fc.battery.reading().voltage_v < 21.0
    assert fc.battery.reading().consumed_mah - used < 20.0
    # out of the pack's range: refused, the old value kept, a reason given
    value, said = _param_set(fc, "SIM_BATT_VOLTAGE", 30.0)
    assert value == pytest.approx(21.3) and any("outside this pack" in t for t in said)


def test_a_param_hook_may_refuse_a_value_and_the_old_one_stays(make_fc):
    from mav_sim_stub.fc.params_store import ParamRejected

    fc, veh, loop = make_fc()
    seen = []

    def hook(name, value):
        if name == "SIM_SRV_FAIL_ID" and value == 99:
            raise ParamRejected("SIM_SRV_FAIL_ID: no servo 99 on the bus")
        seen.append((name, value))

    fc.param_hooks.append(hook)
    assert _param_set(fc, "SIM_SRV_FAIL_ID", 5)[0] == 5.0
    value, said = _param_set(fc, "SIM_SRV_FAIL_ID", 99)
    assert value == 5.0 and fc.params["SIM_SRV_FAIL_ID"] == 5.0
    assert any("no servo 99" in t for t in said)
    assert seen == [("SIM_SRV_FAIL_ID", 5.0), ("SIM_SRV_FAIL_ID", 5.0)]   # applied, re-applied on revert
    # the table's own checks: an unsupported hardware error bit, a probability above 1
    value, said = _param_set(fc, "SIM_SRV_HWERR", 8)
    assert value == 0.0 and any("not supported" in t for t in said)
    value, said = _param_set(fc, "SIM_SRV_NOISE", 1.5)
    assert value == 0.0 and any("outside 0..1" in t for t in said)
