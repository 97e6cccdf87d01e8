"""The leg loop's pipe: what one side sends, the other reads back, value for value."""

import multiprocessing
import pickle

import numpy as np
import pytest

from companion.leg_loop import messages as M
from companion.leg_loop.channel import ChannelClosed, PipeEnd, dumps
from companion.servo.interfaces import JointFeedback


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    if isinstance(a, (tuple, list)):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(_same(getattr(a, k), getattr(b, k)) for k in a.__dataclass_fields__)
    return a == b


def _arrays():
    legs = np.array([[0.0, -0.52155347, -1.04924286]] * 4) + np.arange(12).reshape(4, 3) * 1e-17
    return {
        "legs": legs,
        "contacts": np.array([True, False, True, True]),
        "ints": np.arange(-3, 5, dtype=np.int16),
        "column": legs[:, 1],                          # not contiguous
        "fortran": np.asfortranarray(legs),
        "nan": np.array([np.nan, -0.0, np.inf]),
        "big": np.linspace(0.0, 1.0, 5000),           # over the raw size: numpy's own reduction
        "objects": np.array([None, "a"], dtype=object),
        "empty": np.zeros((0, 3)),
    }


def test_arrays_come_back_bit_for_bit_and_writable():
    for name, a in _arrays().items():
        b = pickle.loads(dumps(a))
        if a.dtype == object:
            assert list(b) == list(a), name
            continue
        assert _same(a, b), name
        assert b.flags.writeable, name
        b[...] = 0                                  # a copy: the message's own array is untouched
        assert not np.shares_memory(a, b), name


def test_a_tick_report_crosses_a_real_pipe_unchanged():
    legs = _arrays()["legs"]
    tick = M.Tick(time_s=1.0000000004, engine=None, trim=None, walk_direction_rad=0.25, limb_leg=None,
                  feedback=JointFeedback(time_s=0.999, legs_rad=legs, grippers_rad=np.zeros(4)),
                  joint_samples=((0.999, legs.copy(), np.array([True, True, False, True])),),
                  counters=M.LoopCounters(ticks=7, lateness_p99_ms=0.25))
    mine, theirs = multiprocessing.Pipe(duplex=True)
    a, b = PipeEnd(mine), PipeEnd(theirs)
    try:
        a.send(tick)
        got = b.receive(1.0)
        assert _same(tick, got)
        assert b.receive(0.01) is None
    finally:
        a.close()
    with pytest.raises(ChannelClosed):
        b.receive(0.5)
    b.close()
