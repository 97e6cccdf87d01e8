"""The gait engine reproduces its recorded behaviour bit for bit (``gait_regression.py``).

The recording in ``data/gait_regression.npz`` holds, for each scenario, every tick's joint
goals, contacts, planned body motion and phase. A refactoring of the engine must leave every
one of them unchanged; a change of behaviour that is meant re-records them (and says why).

Bit for bit holds where the recording was made (x86-64, NumPy 2.4): a NumPy or libm that rounds
a transcendental function differently in the last bit fails every scenario at once; re-record
there and compare the two recordings (they should agree to about 1e-12) before trusting either.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location("gait_regression", Path(__file__).with_name("gait_regression.py"))
reg = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(reg)

RECORDED = np.load(reg.DATA)
NAMES = sorted({k.split("/")[0] for k in RECORDED.files})


def test_the_recording_covers_every_scenario():
    assert NAMES == sorted(reg.scenarios())
    # not vacuous: every gait walks, and the limb, halt and hand-over scenarios reach their states
    states = {n: set(RECORDED[f"{n}/state"].tolist()) for n in NAMES}
    walking = reg.STATES.index("walking")
    assert all(walking in states[f"walk_{g}"] for g in ("trot", "canter", "gallop", "canter_assisted"))
    assert reg.STATES.index("limb") in states["limb"]
    assert reg.STATES.index("halted") in states["halt_stand"]


@pytest.mark.parametrize("name", NAMES)
def test_engine_reproduces_the_recording_bit_for_bit(robot, name):
    got = reg.scenarios(robot)[name]()
    for key in ("state", *reg.FIELDS):
        want = RECORDED[f"{name}/{key}"]
        assert got[key].shape == want.shape, (key, got[key].shape, want.shape)
        if not np.array_equal(got[key], want):
            diff = np.abs(got[key].astype(float) - want.astype(float))
            tick = int(np.argwhere(diff > 0)[0][0])
            pytest.fail(f"{name}: {key} differs first at tick {tick} (largest difference {diff.max():.3g})")
