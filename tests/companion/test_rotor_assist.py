"""The companion's rotor-assist controller against the FC stub in process (rigid body, lockstep):
GUIDED_NOGPS, arm, SET_ATTITUDE_TARGET ramp to the weight share, spin down, disarm, params back."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.rotor_assist import RotorAssistController
from companion.supervisor import FcTelemetry
from foundation.assist_params import load_assist
from mav_sim_stub.fc.firmware import FlightController, Mode
from mav_sim_stub.fc.params_store import FcParams
from mav_sim_stub.fc.runner import SimLoop, run_lockstep
from mav_sim_stub.rigid_body import RigidBodyVehicle
from modes.stabilise.assist import AssistError


class Rig:
    def __init__(self, robot):
        self.veh = RigidBodyVehicle(robot)
        self.fc = FlightController(self.veh, FcParams.load(), robot=robot, telemetry_hz={})
        self.loop = SimLoop(self.fc, self.veh)
        self.parser = mavlink.MAVLink(None)
        self.enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        self.sent: list = []
        self.params = load_assist()
        self.ctl = RotorAssistController(
            self.params, mass_kg=robot.body.mass_kg, rotor_count=robot.rotors.count,
            max_thrust_n=robot.rotors.max_thrust_n, send=self.send, mav=self.enc,
            telemetry=self.telemetry, clock=lambda: self.loop.time_s)
        run_lockstep(self.loop, 0.5)

    def send(self, msg):
        self.sent.append(msg.get_type())
        wire = self.parser.decode(bytearray(msg.pack(self.enc)))
        for reply in self.fc.handle(wire):
            self.ctl.on_fc_message(reply)

    def telemetry(self):
        fc = self.fc
        return FcTelemetry(armed=fc.armed, custom_mode=int(fc.mode), landed_state=fc.landed_state(),
                           battery_remaining_pct=90.0, yaw_rad=fc.yaw_rad)

    def run(self, seconds):
        """Tick the controller at 20 Hz while the FC and the body run (FC messages drained)."""
        for _ in range(int(round(seconds * 20))):
            self.ctl.tick()
            for msg, _dest in self.fc.outgoing():
                self.ctl.on_fc_message(msg)
            run_lockstep(self.loop, 0.05)

    def thrust_weight_fraction(self):
        return float(np.sum(self.veh.rotor_thrust_n())) / (self.fc.airframe.mass_kg * 9.80665)


@pytest.fixture
def rig(robot):
    return Rig(robot)


def test_spin_up_hold_spin_down_and_params_restored(rig):
    fc, ctl = rig.fc, rig.ctl
    before = {n: fc.params[n] for n in rig.params.fc_params}
    ctl.set(0.4)
    assert not ctl.ready()
    rig.run(0.6)
    assert fc.mode == Mode.GUIDED_NOGPS and fc.armed and fc.params.int("GUID_OPTIONS") & 8
    assert not ctl.ready()                                # still ramping
    rig.run(1.2)
    assert ctl.ready() and fc.land_complete
    rig.run(1.0)
    assert rig.thrust_weight_fraction() == pytest.approx(0.4, abs=0.06)
    assert rig.sent.count("SET_ATTITUDE_TARGET") >= 30
    ctl.set(0.0)
    rig.run(0.5)
    assert fc.armed and 0.05 < rig.thrust_weight_fraction() < 0.35   # ramping down
    rig.run(1.5)
    assert not fc.armed and ctl.state == "off" and ctl.last_thrust == 0.0
    after = {n: fc.params[n] for n in rig.params.fc_params}
    assert after == pytest.approx(before, rel=1e-6)      # flight gains back (float32 on the wire)


def test_cut_drops_thrust_and_disarms_at_once(rig):
    rig.ctl.set(0.4)
    rig.run(2.5)
    assert rig.ctl.ready()
    rig.ctl.set(0.0, cut=True)
    assert not rig.fc.armed and rig.ctl.last_thrust == 0.0
    rig.run(0.3)
    assert rig.thrust_weight_fraction() < 0.02


def test_fraction_above_the_limit_is_refused_and_nothing_is_sent(rig):
    with pytest.raises(AssistError, match="above the limit"):
        rig.ctl.set(rig.params.max_weight_fraction + 0.05)
    rig.run(0.5)
    assert rig.sent == [] and not rig.fc.armed


def test_fc_that_will_not_arm_fails_with_a_reason(rig):
    rig.fc.params.set("BATT_ARM_VOLT", 30.0)               # prearm: battery below minimum
    rig.ctl.set(0.3)
    rig.run(5.0)
    assert "did not arm" in rig.ctl.failure and not rig.fc.armed and rig.ctl.state == "off"


def test_rotor_assist_command_nan_means_the_default_and_bad_values_are_denied():
    import math

    from foundation import protocol as P

    req = P.decode_command(P.CMD_ROTOR_ASSIST, (math.nan, 1, 0, 0, 0, 0, 0))
    assert req == P.RotorAssistRequest(None, True)
    assert P.decode_command(*P.encode_request(req)) == req
    for bad in ((1.0, 1), (-0.1, 1), (0.3, 2), (math.inf, 1)):
        with pytest.raises(P.ProtocolError) as exc:
            P.decode_command(P.CMD_ROTOR_ASSIST, (*bad, 0, 0, 0, 0, 0))
        assert exc.value.result == P.MavResult.DENIED and exc.value.reason


def test_switched_off_during_the_engagement_puts_the_params_back(rig):
    before = {n: rig.fc.params[n] for n in rig.params.fc_params}
    rig.ctl.set(0.4)
    rig.ctl.tick()
    rig.ctl.tick()                      # params read and set, now engaging
    assert rig.fc.params.int("GUID_OPTIONS") & 8
    rig.ctl.set(0.0)
    rig.run(1.0)
    assert rig.ctl.state == "off" and not rig.fc.armed
    assert {n: rig.fc.params[n] for n in rig.params.fc_params} == pytest.approx(before, rel=1e-6)
