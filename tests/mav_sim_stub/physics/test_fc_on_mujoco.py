"""The FC stub flies the MuJoCo MorphoGear through the Vehicle seam: take off, hover, land on
bumpy ground. End to end: real firmware, real physics, nothing faked."""

from __future__ import annotations

import numpy as np
import pytest

from foundation.params import load_robot
from mav_sim_stub.fc.firmware import FlightController, Mode
from mav_sim_stub.fc.params_store import FcParams
from mav_sim_stub.fc.runner import SimLoop, run_lockstep
from mav_sim_stub.physics import MujocoVehicle, StartPose, Terrain


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_takeoff_hover_and_land_on_bumps(robot):
    # bumps right under the landing gear (no flat pad): the feet stand at different heights
    terrain = Terrain(kind="bumps", seed=1, size_m=1.5, bump_count=60, clear_radius_m=0.0,
                      bump_height_m=0.05)
    veh = MujocoVehicle(robot, StartPose.landing_gear(robot), terrain=terrain)
    fc = FlightController(veh, FcParams.load(), robot=robot)
    loop = SimLoop(fc, veh)
    run_lockstep(loop, 0.5)
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    run_lockstep(loop, 7.0)
    s = veh.state()
    assert abs(fc.relative_alt_m() - 3.0) < 0.3
    assert not any(s.feet_in_contact)
    # hover thrust shares the weight of 10.4 kg over six rotors
    np.testing.assert_allclose(veh.rotor_thrust_n().sum(), robot.body.mass_kg * 9.81, rtol=0.05)
    fc.set_mode(Mode.LAND)
    run_lockstep(loop, 12.0, on_tick=lambda lp: not lp.fc.armed)
    s = veh.state()
    # rigid legs on uneven ground: it comes to rest on some of its feet (leg pre-shaping, the
    # landing mode's job, is what would put all four down), never on the frame
    assert sum(s.feet_in_contact) >= 2 and not s.body_in_contact
    assert np.linalg.norm(s.velocity_ned_m_s) < 0.05
    feet_up = -veh.foot_positions_ned()[:, 2]
    assert np.ptp(feet_up) > 0.01, f"feet at {feet_up} m: not uneven ground"
    assert not fc.armed                       # LAND ends in an automatic disarm
    assert veh.tilt_rad() < 0.2
