"""SIM_SRV_* fault injection applied to a real emulator on a pty, read by the real driver."""

from __future__ import annotations

import pytest

from companion.servo.driver import DynamixelBus
from companion.servo.faults import ServoFault, ServoHardwareError, ServoTimeout
from foundation.params import load_robot
from mav_sim_stub.dynamixel.emulator import DynamixelBusEmulator
from mav_sim_stub.fault_injection import ServoFaultInjector
from mav_sim_stub.fc.params_store import ParamRejected


@pytest.fixture
def bus_and_injector():
    robot = load_robot()
    emu = DynamixelBusEmulator.from_robot(robot, wire_time=False)
    path = emu.start()
    notes = []
    inj = ServoFaultInjector(emu, seed=3, say=notes.append)
    bus = DynamixelBus(robot, path, latency_timer_ms=1, retries=1)
    bus.open()
    try:
        yield robot, emu, bus, inj, notes
    finally:
        bus.close()
        emu.stop()


def test_fail_id_silences_the_servo_and_clearing_brings_it_back(bus_and_injector):
    robot, emu, bus, inj, notes = bus_and_injector
    sid = robot.servo(robot.leg_names[1], "knee").id
    inj("SIM_SRV_FAIL_ID", sid)
    with pytest.raises(ServoTimeout) as e:
        bus.read_feedback()
    assert e.value.servo_id == sid
    inj("SIM_SRV_FAIL_ID", 0)
    bus.read_feedback()
    assert notes == [f"fault injection: servo {sid} stops answering", f"fault injection: servo {sid} answers again"]


def test_hwerr_bits_are_named_by_the_driver(bus_and_injector):
    robot, emu, bus, inj, notes = bus_and_injector
    inj("SIM_SRV_HWERR", 4)            # bits first, id second: nothing until a servo is named
    assert bus.read_health()
    inj("SIM_SRV_HWERR_ID", 3)
    (health,) = bus.read_health([3])
    assert health.servo_id == 3 and health.hardware_error == 4
    with pytest.raises(ServoHardwareError) as e:       # the alert flag in the feedback read
        bus.read_feedback()
    assert e.value.servo_id == 3 and "overheating" in str(e.value)
    assert "servo 3 hardware error 0x04 (overheating)" in notes[-1]


def test_unknown_servo_ids_are_refused(bus_and_injector):
    robot, emu, bus, inj, notes = bus_and_injector
    with pytest.raises(ParamRejected, match="no servo 99"):
        inj("SIM_SRV_FAIL_ID", 99)
    with pytest.raises(ParamRejected, match="no servo 40"):
        inj("SIM_SRV_HWERR_ID", 40)
    assert inj.fail_id == 0 and inj.hwerr_id == 0 and not notes


def test_byte_noise_hits_bytes_at_the_rate_and_the_driver_only_raises_typed_faults(bus_and_injector):
    robot, emu, bus, inj, notes = bus_and_injector
    inj("SIM_SRV_NOISE", 0.002)             # a 16-servo read cycle is ~260 bytes: ~40 % hit
    errors = 0
    for _ in range(200):
        try:
            bus.read_feedback()
        except ServoFault:
            errors += 1
    hits = emu.stats["noise_rx_bytes"] + emu.stats["noise_tx_bytes"]
    assert hits > 0
    assert errors < 100                  # the retry gets most of them through
    assert bus.stats["retries"] > 0
    inj("SIM_SRV_NOISE", 0.0)
    try:
        bus.read_feedback()              # may still meet a partial packet the noise left behind
    except ServoFault:
        pass
    before = emu.stats["noise_rx_bytes"] + emu.stats["noise_tx_bytes"]
    for _ in range(20):
        bus.read_feedback()
    assert emu.stats["noise_rx_bytes"] + emu.stats["noise_tx_bytes"] == before
