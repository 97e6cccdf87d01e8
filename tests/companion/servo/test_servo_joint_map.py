"""Joint angle <-> tick conversion and limits from params (pure, no bus)."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.servo.joint_map import build_joint_map
from foundation.params import with_overrides


def test_map_follows_params_order_and_models(robot):
    jm = build_joint_map(robot, 2)
    assert [j.servo_id for j in jm] == list(range(1, 17))
    assert [j.joint for j in jm[:4]] == ["hip_yaw", "hip_pitch", "knee", "gripper"]
    assert jm[1].model == "MX-106" and jm[1].expected_model_number == 321
    assert build_joint_map(robot, 1)[1].expected_model_number == 320


def test_ticks_formula_with_direction_and_offset(robot):
    spec = robot.servos[2]            # right_front knee
    flipped = with_overrides(spec, direction=-1, zero_offset_rad=math.radians(10.0))
    r2 = with_overrides(robot, servos=(robot.servos[:2] + (flipped,) + robot.servos[3:]))
    knee = build_joint_map(r2, 2)[2]
    # servo_rad = -1 * 0.5 + 10 deg; ticks = 2048 + servo_rad * 4096 / 2pi
    expected = 2048 + (-0.5 + math.radians(10.0)) * 4096 / (2 * math.pi)
    assert knee.to_ticks(0.5) == round(expected)
    assert knee.to_joint_rad(knee.to_ticks(0.5)) == pytest.approx(0.5, abs=2 * math.pi / 4096)
    plain = build_joint_map(robot, 2)[2]
    assert plain.to_ticks(0.0) == 2048


def test_limits_round_outward(robot):
    yaw = build_joint_map(robot, 2)[0]
    lo, hi = yaw.tick_limits()
    # +-30 deg = +-341.33 ticks around 2048
    assert (lo, hi) == (1706, 2390)
    assert lo <= yaw.to_ticks(yaw.lower_rad) and yaw.to_ticks(yaw.upper_rad) <= hi


def test_offset_pushing_limits_off_the_dial_is_refused(robot):
    spec = with_overrides(robot.servos[2], zero_offset_rad=math.radians(170.0))
    r2 = with_overrides(robot, servos=(robot.servos[:2] + (spec,) + robot.servos[3:]))
    with pytest.raises(ValueError, match="servo 3"):
        build_joint_map(r2, 2)


@given(st.sampled_from([1, -1]), st.floats(-20.0, 20.0), st.integers(0, 15), st.floats(0.0, 1.0))
def test_round_trip_within_one_tick_and_limits_contain_goals(robot, direction, offset_deg, k, frac):
    spec = with_overrides(robot.servos[k], direction=direction, zero_offset_rad=math.radians(offset_deg))
    r2 = with_overrides(robot, servos=robot.servos[:k] + (spec,) + robot.servos[k + 1:])
    js = build_joint_map(r2, 2)[k]
    q = js.lower_rad + frac * (js.upper_rad - js.lower_rad)
    assert abs(js.to_joint_rad(js.to_ticks(q)) - q) <= math.pi / 4096 + 1e-12
    lo, hi = js.tick_limits()
    assert lo <= js.to_ticks(q) <= hi
