"""The simulated robot's identified constants reach the physics: the servos' stiffness and
damping, the frame's mass split (the total stays the robot's), the centre-of-mass offset."""

from __future__ import annotations

import math
import re

import mujoco
import numpy as np
import pytest

from foundation.params import load_robot
from mav_sim_stub.physics.model import FRAME_MASS_SHARE, build_mjcf
from mav_sim_stub.physics.servo import ErrorModel, servo_gains


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_a_stiffer_servo_saturates_at_a_smaller_error(robot):
    nominal = servo_gains(robot)
    stiff = servo_gains(robot, ErrorModel(saturation_error_rad=math.radians(2.0), damping_ratio=0.7).draw(0))
    assert np.allclose(stiff.kp_nm_rad, 2.0 * nominal.kp_nm_rad)
    assert np.allclose(stiff.stall_nm, nominal.stall_nm)           # the same servos, a higher gain
    damped = servo_gains(robot, ErrorModel(damping_ratio=1.4).draw(0))
    assert np.all(damped.kv_nm_s_rad > nominal.kv_nm_s_rad)
    with pytest.raises(ValueError, match="saturation_error_rad"):
        ErrorModel(saturation_error_rad=0.0)


def test_the_mass_split_moves_mass_and_keeps_the_total(robot):
    def masses(share):
        errs = ErrorModel(frame_mass_share=share).draw(1) if share else None
        xml = build_mjcf(robot, timestep_s=1 / 1200, errors=errs).xml
        m = mujoco.MjModel.from_xml_string(xml)
        battery = float(re.search(r'<geom name="battery"[^>]* mass="([0-9.e-]+)"', xml).group(1))
        return float(m.body_subtreemass[m.body("base").id]), battery

    total0, battery0 = masses(None)
    total1, battery1 = masses((0.25, 0.07, 0.25))
    assert total0 == pytest.approx(robot.body.mass_kg) and total1 == pytest.approx(robot.body.mass_kg)
    assert battery0 == pytest.approx(robot.frame_mass_kg * FRAME_MASS_SHARE["battery"])
    assert battery1 == pytest.approx(robot.frame_mass_kg * 0.25)
    with pytest.raises(ValueError, match="summing below 1"):
        ErrorModel(frame_mass_share=(0.5, 0.3, 0.3))


def test_the_com_offset_moves_the_robots_centre_of_mass_by_the_battery(robot):
    def com_flu(offset):
        errs = ErrorModel(com_offset_m=offset).draw(1) if offset else None
        m = mujoco.MjModel.from_xml_string(build_mjcf(robot, timestep_s=1 / 1200, errors=errs).xml)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        base = m.body("base").id
        return d.subtree_com[base] - d.xpos[base], float(m.body_subtreemass[base])

    com0, mass0 = com_flu(None)
    com1, mass1 = com_flu((0.02, -0.015))            # 20 mm forward, 15 mm left (FRD right = -15 mm)
    assert mass1 == pytest.approx(mass0)
    # MuJoCo's base frame is FLU: forward is +x, right is -y; height is untouched
    assert com1 - com0 == pytest.approx(np.array([0.02, 0.015, 0.0]), abs=1e-9)
    for bad in ((0.01,), (float("nan"), 0.0), "ab"):
        with pytest.raises(ValueError, match="com_offset_m"):
            ErrorModel(com_offset_m=bad)
    no_battery = ErrorModel(frame_mass_share=(0.25, 0.07, 0.0), com_offset_m=(0.01, 0.0)).draw(0)
    with pytest.raises(ValueError, match="needs a battery"):
        build_mjcf(robot, timestep_s=1 / 1200, errors=no_battery)
