"""Bounded fuzzing of the Dynamixel packet paths (the long run is ``bench/fuzz.py``): the
emulator's instruction parser and servo execution (P1 and P2, the robot's 16 servos on a real
pty) and the companion driver's reply handling (a real DynamixelBus whose next feedback read is
answered with the fuzz input). Properties in :mod:`tests.fuzz.targets`: no exception escapes
(the driver raises only typed ServoFaults), no servo's goal/torque/id/baud changes without a
valid write, no goal is written, the next valid packet is understood."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.targets import DriverTarget, EmulatorTarget, corpus, mutate

pytestmark = pytest.mark.timeout(120)

SETTINGS = dict(deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def inputs(kind: str):
    seeds = corpus(kind)
    return st.one_of(
        st.binary(max_size=300),
        st.tuples(st.sampled_from(seeds), st.randoms(use_true_random=False)).map(
            lambda t: mutate(t[0], t[1], seeds)),
        st.lists(st.sampled_from(seeds), min_size=1, max_size=3).map(b"".join),
    )


@pytest.fixture(scope="module")
def emulators():
    ts = {2: EmulatorTarget(2), 1: EmulatorTarget(1)}
    yield ts
    for t in ts.values():
        t.close()


@pytest.fixture(scope="module")
def driver_target():
    t = DriverTarget()
    yield t
    t.close()


@pytest.mark.parametrize("protocol", [1, 2])
def test_emulator_on_every_seed(emulators, protocol):
    t = emulators[protocol]
    for seed in corpus(f"dxl_p{protocol}"):
        t.run(seed)
    # the valid goal write among the seeds did move servo 1: the property is not vacuous
    assert t.emu.servo(1).get_raw("goal_position") == 2100


@settings(max_examples=400, **SETTINGS)
@given(data=inputs("dxl_p2"))
def test_emulator_p2_survives_bad_bytes(emulators, data):
    emulators[2].run(data)


@settings(max_examples=400, **SETTINGS)
@given(data=inputs("dxl_p1"))
def test_emulator_p1_survives_bad_bytes(emulators, data):
    emulators[1].run(data)


def test_driver_on_every_seed(driver_target):
    for seed in corpus("dxl_reply"):
        driver_target.run(seed)
    assert driver_target.faults          # garbage replies came back as typed faults


@settings(max_examples=40, **SETTINGS)
@given(data=inputs("dxl_reply"))
def test_driver_reply_handling_survives_bad_bytes(driver_target, data):
    driver_target.run(data)
