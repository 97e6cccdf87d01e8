"""The lockstep runner: the companion's program on the simulated clock, through an in-process
servo bus and MAVLink socket pairs, against the FC stub and the MuJoCo world."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from companion.program import CompanionParams, ProgramConfig
from companion.servo.faults import ServoLimitError, ServoPortError
from foundation import protocol as P
from foundation.params import Calibration, apply_calibration, default_params_dir, load_robot
from mav_sim_stub.fc.params_store import FcParams
from mav_sim_stub.lockstep import InProcessServoBus, LockstepCommandError, LockstepSim, MocapConfig
from mav_sim_stub.physics import MujocoVehicle, StartPose

ROBOT = load_robot()


def _vehicle(**kw):
    params = CompanionParams.load(default_params_dir())
    stand = StartPose.standing(ROBOT, params.gait.common.theta1_init_rad)
    return MujocoVehicle(ROBOT, StartPose(legs_rad=stand.legs_rad, grippers_rad=np.full(4, ROBOT.gripper.open_rad)),
                         **kw)


def _bus(cal_deg: float = 0.0):
    v = _vehicle()
    c = np.zeros((4, 3))
    c[1, 0] = math.radians(cal_deg)
    companion = apply_calibration(ROBOT, Calibration(path="", source="test", created_utc="", method="", hip_yaw_sigma_rad=0.01,
                                                         offsets_rad=c))
    return v, InProcessServoBus(companion, ROBOT, v, clock=lambda: v.time_s)


def test_goals_go_through_both_servo_maps_as_whole_ticks():
    v, bus = _bus(cal_deg=0.7)
    legs, grips = v.joint_positions()
    legs = legs.copy()
    legs[1, 0] = 0.1
    bus.write_goals(legs, grips)
    target = v.data.ctrl[v._ix.servo_act[1, 0]] - v._offset[1, 0]
    # the companion's joint 0.1 rad is the servo's 0.1 - c (true = reported + c), to a tick
    assert target == pytest.approx(0.1 - math.radians(0.7), abs=2 * math.pi / 4096)
    assert target != pytest.approx(0.1 - math.radians(0.7), abs=1e-9)          # quantized to ticks
    fb = bus.read_feedback()
    assert fb.legs_rad.shape == (4, 3) and fb.time_s == v.time_s
    # what the encoder reports comes back through the calibrated map: a whole tick
    world = v.joint_positions()[0][1, 0]
    assert fb.legs_rad[1, 0] == pytest.approx(world + math.radians(0.7), abs=2 * math.pi / 4096)


def test_out_of_limit_goals_are_refused_and_nothing_moves():
    v, bus = _bus()
    legs, grips = v.joint_positions()
    before = v.data.ctrl.copy()
    bad = legs.copy()
    bad[2, 0] = math.radians(45.0)
    with pytest.raises(ServoLimitError, match="left_hind.hip_yaw"):
        bus.write_goals(bad, grips)
    np.testing.assert_array_equal(v.data.ctrl, before)
    with pytest.raises(ValueError, match="finite"):
        bus.write_goals(np.full((4, 3), np.nan), grips)


def test_split_reads_are_stamped_with_the_request_and_kept_in_order():
    v, bus = _bus()
    with pytest.raises(ServoPortError, match="no positions read is pending"):
        bus.collect_feedback()
    t_req = v.time_s
    at_request = v.joint_positions()[0].copy()
    bus.request_feedback(include_grippers=False)
    with pytest.raises(ServoPortError, match="already pending"):
        bus.request_health([3])
    legs, grips = v.joint_positions()
    bus.write_goals(legs + 0.05 * (np.arange(12).reshape(4, 3) % 2), grips)    # a write drops the pending read
    with pytest.raises(ServoPortError):
        bus.collect_feedback()
    bus.request_feedback()
    for _ in range(20):
        v.step(1 / 400)
    fb = bus.collect_feedback()
    assert fb.time_s == t_req and not np.allclose(v.joint_positions()[0], at_request, atol=1e-3)
    np.testing.assert_allclose(fb.legs_rad, at_request, atol=2 * math.pi / 4096)


def test_health_reads_report_the_load_the_knees_carry():
    v, bus = _bus()
    for _ in range(200):
        v.step(1 / 400)
    health = {h.servo_id: h for h in bus.read_health()}
    knees = [ROBOT.servo(leg, "knee").id for leg in ROBOT.leg_names]
    yaws = [ROBOT.servo(leg, "hip_yaw").id for leg in ROBOT.leg_names]
    assert all(abs(health[k].load_fraction) > 0.08 for k in knees)      # standing: the knees carry the body
    assert all(abs(health[y].load_fraction) < 0.05 for y in yaws)
    assert all(h.hardware_error == 0 and h.voltage_v > 11 for h in health.values())


@pytest.fixture(scope="module")
def sim():
    params = CompanionParams.load(default_params_dir())
    s = LockstepSim(params, ProgramConfig(body_trim_hz=0.0), _vehicle(live_grippers=False), world_robot=ROBOT,
                    fc_params=FcParams.load(), mocap=MocapConfig(rate_hz=100, send_rate_hz=50))
    s.client.wait_for_fc()
    yield s
    s.close()


def test_the_companion_hears_the_fc_and_the_mocap_through_its_router(sim):
    sim.run_for(1.0)
    assert {"HEARTBEAT", "ATTITUDE", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"} <= sim.client.fc_heard
    assert sim.client.values.get(P.NV_STATE) == float(P.SupervisorState.ON_GROUND)
    nav = sim.program.nav
    assert nav.on_ground and nav.external_seen >= 40          # 50 Hz mocap for a second
    assert nav.forwarded > 0                                   # its estimate went to the FC as ExternalNav
    assert sim.router.stats()["fc"].rx_frames > 100
    assert len(sim.mocap_samples) >= 2 * nav.external_seen - 2   # recorded at 100 Hz, sent at 50 Hz


def test_a_refused_command_comes_back_with_the_companions_reason(sim):
    with pytest.raises(LockstepCommandError, match="DENIED") as exc:
        sim.client.send(P.WalkRequest(80.0, 0.0, "trot", 1.0))
    assert exc.value.result == P.MavResult.DENIED and "distance" in exc.value.reason


def test_a_turn_runs_to_its_final_ack_on_the_simulated_clock(sim):
    t0 = sim.time_s
    ack = sim.client.send(P.TurnRequest(math.radians(10.0), 1.0), timeout_s=30.0)
    assert ack.result == P.MavResult.ACCEPTED and ack.time_s > t0 + 0.5
    from foundation.quat import euler_frd

    assert math.degrees(euler_frd(sim.vehicle.pose_ned()[1])[2]) == pytest.approx(10.0, abs=3.0)


_RUN = textwrap.dedent("""
    import numpy as np, sys
    from mav_sim_stub.experiments import ExperimentConfig, run_trial
    r = run_trial(ExperimentConfig(gaits=("trot",), trials=1, seed=2, distance_m=0.21, closed_loop=True), "trot", 1)
    np.save(sys.argv[1], np.array(r.trajectory_ne_m))
    print(r.status)
""")


def test_same_seed_same_numbers_bit_for_bit_across_processes(tmp_path):
    """Two processes with different string-hash seeds walk the same trial: the mocap tracks are
    identical to the last bit (nothing depends on the wall clock or on set order)."""
    out = []
    for k, seed in enumerate(("1", "2")):
        f = tmp_path / f"track{k}.npy"
        env = {**os.environ, "PYTHONHASHSEED": seed}
        p = subprocess.run([sys.executable, "-c", _RUN, str(f)], capture_output=True, text=True, env=env,
                           timeout=300, cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(__file__)))))
        assert p.returncode == 0 and "completed" in p.stdout, p.stderr[-2000:]
        out.append(np.load(f))
    assert out[0].shape == out[1].shape and len(out[0]) > 50
    np.testing.assert_array_equal(out[0], out[1])
