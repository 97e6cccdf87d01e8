"""Flight quality in lockstep, on the rigid body and on the MuJoCo world: the issue's numbers
(takeoff to 3 m settles within 0.3 m, a 10 m reposition arrives within 0.5 m, touchdown under
0.5 m/s) plus the hold modes."""

from __future__ import annotations

import numpy as np
import pytest

from mav_sim_stub.fc.firmware import FlightController, Mode
from mav_sim_stub.fc.mode_guided import GuidedTarget
from mav_sim_stub.fc.runner import SimLoop, run_lockstep


def _fly_profile(fc, loop, state):
    """Takeoff 3 m, reposition 10 m north, land; returns the measured figures."""
    run_lockstep(loop, 0.5)
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    alts = []
    run_lockstep(loop, 8.0, lambda lp: alts.append(fc.relative_alt_m()))
    settled = np.array(alts[-int(2.0 * loop.fc_hz):])             # last 2 s
    start = state().position_ned_m.copy()
    target = start + np.array([10.0, 0.0, 0.0])
    fc.flightmode.set_target(GuidedTarget(kind="pos", pos=target, yaw_rad=fc.yaw_rad))
    run_lockstep(loop, 9.0)
    arrive_err = float(np.linalg.norm(state().position_ned_m - target))
    fc.set_mode(Mode.LAND)
    run_lockstep(loop, 20.0, lambda lp: not fc.armed)
    return settled, arrive_err


def test_rigid_body_takeoff_reposition_land(make_fc):
    fc, veh, loop = make_fc()
    settled, arrive_err = _fly_profile(fc, loop, veh.state)
    assert np.max(np.abs(settled - 3.0)) < 0.3
    assert arrive_err < 0.5
    assert not fc.armed and fc.land_complete
    assert 0.05 < fc.touchdown_speed_m_s < 0.5
    assert all(veh.state().feet_in_contact)


def test_mujoco_world_takeoff_reposition_land(robot):
    pytest.importorskip("mujoco")
    from mav_sim_stub.physics.world import MujocoVehicle, StartPose

    veh = MujocoVehicle(robot, StartPose.landing_gear(robot))
    fc = FlightController(veh, robot=robot)
    loop = SimLoop(fc, veh, physics_hz=veh.rates.physics_hz)
    settled, arrive_err = _fly_profile(fc, loop, veh.state)
    assert np.max(np.abs(settled - 3.0)) < 0.3
    assert arrive_err < 0.5
    assert not fc.armed and fc.land_complete
    assert fc.touchdown_speed_m_s is not None and 0.1 < fc.touchdown_speed_m_s < 0.5
    assert sum(veh.state().feet_in_contact) >= 3


def _hover(make_fc):
    fc, veh, loop = make_fc()
    run_lockstep(loop, 0.5)
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    run_lockstep(loop, 7.0)
    return fc, veh, loop


def test_loiter_and_alt_hold_hold_and_brake_stops(make_fc):
    fc, veh, loop = _hover(make_fc)
    fc.set_mode(Mode.LOITER)
    here = veh.pos.copy()
    veh.vel[:] = [1.0, -0.5, 0.0]                    # a gust
    run_lockstep(loop, 5.0)
    assert np.linalg.norm(veh.pos - here) < 0.8 and np.linalg.norm(veh.vel) < 0.1
    fc.set_mode(Mode.ALT_HOLD)
    z = fc.relative_alt_m()
    run_lockstep(loop, 3.0)
    assert abs(fc.relative_alt_m() - z) < 0.15
    fc.set_mode(Mode.GUIDED)
    fc.flightmode.set_target(GuidedTarget(kind="vel", vel=np.array([3.0, 0.0, 0.0])))
    run_lockstep(loop, 3.0)
    assert veh.vel[0] > 2.5
    fc.set_mode(Mode.BRAKE)
    run_lockstep(loop, 4.0)
    assert np.linalg.norm(veh.vel) < 0.1
    assert fc.armed and not fc.land_complete


def test_rtl_climbs_returns_and_lands_at_home(make_fc):
    fc, veh, loop = _hover(make_fc)
    fc.flightmode.set_target(GuidedTarget(kind="pos", pos=veh.pos + np.array([6.0, 6.0, 0.0])))
    run_lockstep(loop, 8.0)
    fc.set_mode(Mode.RTL)
    top = [0.0]
    run_lockstep(loop, 40.0, lambda lp: top.__setitem__(0, max(top[0], fc.relative_alt_m())) or not fc.armed)
    assert abs(top[0] - fc.params["RTL_ALT"] / 100.0) < 0.4
    assert not fc.armed and np.linalg.norm(veh.pos[:2] - fc.home_ned[:2]) < 0.5


def _guided_hover(fc, loop):
    run_lockstep(loop, 0.5)
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(3.0)
    run_lockstep(loop, 8.0)


@pytest.mark.parametrize("kind", ["rigid", "mujoco"])
def test_a_5_m_reposition_arrives_without_overshoot(robot, kind):
    """As ArduCopter's input_pos_xyz: the target never passes the destination and the vehicle
    tracks it with velocity and acceleration feed-forward (issue 18: the stub overshot 1.02 m)."""
    fc, veh, loop = _build(robot, kind)
    _guided_hover(fc, loop)
    start = veh.state().position_ned_m.copy()
    target = fc.est.position_ned_m + np.array([5.0, 0.0, 0.0])
    fc.flightmode.set_target(GuidedTarget(kind="pos", pos=target, yaw_rad=fc.yaw_rad))
    north = []
    run_lockstep(loop, 10.0, lambda lp: north.append(veh.state().position_ned_m[0] - start[0]))
    north = np.array(north)
    assert north.max() - 5.0 < 0.1, north.max()
    assert abs(north[-1] - 5.0) < 0.1
    assert np.argmax(north > 4.9) / loop.fc_hz < 5.0          # and not by creeping


@pytest.mark.parametrize("kind", ["rigid", "mujoco"])
def test_land_at_speed_lands_where_it_stops_without_swinging_back(robot, kind):
    """LAND entered at 3.5 m/s brakes and lands at its stopping point (ArduCopter's
    land_run_horizontal_control), not back where LAND began (issue 18: 4.8 m back)."""
    fc, veh, loop = _build(robot, kind)
    _guided_hover(fc, loop)
    fc.pos_control.speed_xy_m_s = 3.6
    fc.flightmode.set_target(GuidedTarget(kind="pos", pos=fc.est.position_ned_m + np.array([30.0, 0.0, 0.0])))
    run_lockstep(loop, 20.0, lambda lp: fc.est.velocity_ned_m_s[0] > 3.5)
    began = veh.state().position_ned_m.copy()
    fc.set_mode(Mode.LAND)
    stop_north = fc.hold_pos[0] - began[0]        # the stopping point LAND entered with
    north = []
    run_lockstep(loop, 40.0, lambda lp: north.append(veh.state().position_ned_m[0] - began[0]) or not fc.armed)
    north = np.array(north)
    assert not fc.armed and fc.land_complete
    assert north.max() - north[-1] < 0.1, "swung back"
    assert 0.8 * stop_north < north[-1] < stop_north + 0.1, (north[-1], stop_north)


def test_loiter_entered_at_speed_holds_its_stopping_point(robot):
    fc, veh, loop = _build(robot, "rigid")
    _guided_hover(fc, loop)
    fc.flightmode.set_target(GuidedTarget(kind="vel", vel=np.array([3.0, 0.0, 0.0])))
    run_lockstep(loop, 3.0)
    began = veh.state().position_ned_m.copy()
    fc.set_mode(Mode.LOITER)
    hold = fc.hold_pos.copy()
    assert hold[0] - began[0] > 2.0                 # ahead, where it can stop, not where it was
    north = []
    run_lockstep(loop, 8.0, lambda lp: north.append(veh.state().position_ned_m[0]))
    north = np.array(north)
    assert north.max() - north[-1] < 0.1, "swung back"
    assert abs(north[-1] - hold[0]) < 0.15


def _build(robot, kind):
    if kind == "rigid":
        from mav_sim_stub.rigid_body import RigidBodyVehicle

        veh = RigidBodyVehicle(robot)
        fc = FlightController(veh, robot=robot)
        return fc, veh, SimLoop(fc, veh)
    pytest.importorskip("mujoco")
    from mav_sim_stub.physics.world import MujocoVehicle, StartPose

    veh = MujocoVehicle(robot, StartPose.landing_gear(robot))
    fc = FlightController(veh, robot=robot)
    return fc, veh, SimLoop(fc, veh, physics_hz=veh.rates.physics_hz)
