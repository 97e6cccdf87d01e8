"""Bounded fuzzing of the MAVLink byte paths (the long run is ``bench/fuzz.py``): the
companion's router read path (real router + companion component; datagram and stream
endpoints, a signed one, one that forwards unknown message ids) and the FC stub server's
datagram path (parse + firmware). Properties in :mod:`tests.fuzz.targets`: no exception
escapes, garbage neither commands nor moves anything, the next valid frames are understood.
Inputs: the committed seed corpus, mutations of it, and plain random bytes."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.targets import FcServerTarget, RouterTarget, corpus, mutate

pytestmark = pytest.mark.timeout(120)

SEEDS = corpus("mavlink")
FUZZ = settings(max_examples=400, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
inputs = st.one_of(
    st.binary(max_size=600),
    st.tuples(st.sampled_from(SEEDS), st.randoms(use_true_random=False)).map(
        lambda t: mutate(t[0], t[1], SEEDS)),
    st.lists(st.sampled_from(SEEDS), min_size=1, max_size=4).map(b"".join),
)


@pytest.fixture(scope="module")
def router_target():
    t = RouterTarget()
    yield t
    t.close()


@pytest.fixture(scope="module")
def fc_target():
    t = FcServerTarget()
    yield t
    t.close()


def test_seed_corpus_is_committed():
    names = {p.stem for p in (corpus.__globals__["CORPUS_DIR"] / "mavlink").glob("*.bin")}
    assert {"heartbeat", "arm", "signed_walk", "truncated_arm", "bitflip_arm", "garbage"} <= names


def test_router_on_every_seed(router_target):
    rounds = len(router_target.ROTATION)
    assert math.gcd(len(SEEDS), rounds) == 1     # so every seed meets every endpoint
    for _ in range(rounds):
        for seed in SEEDS:
            router_target.run(seed)
    gcs = router_target.eps["gcs"]
    assert gcs.signing.rejected["unsigned"] > 0         # the unsigned seeds were refused there
    # the valid walk command did reach the companion (refused: no FC telemetry in this rig)
    assert any(t.startswith("WALK DENIED") for t in router_target.component.sent_statustexts)
    assert gcs.signing.rejected["stale_stream"] > 0     # the signed seed's timestamp is from 2015
    # the unknown-id seed: dropped and counted by default, forwarded where asked for
    assert router_target.eps["scripts"].stats.unknown_id > 0
    assert router_target.eps["legacy"].stats.unknown_forwarded > 0


@FUZZ
@given(data=inputs)
def test_router_read_path_survives_bad_bytes(router_target, data):
    router_target.run(data)


def test_fc_server_on_every_seed(fc_target):
    for seed in SEEDS:
        fc_target.run(seed)
    assert fc_target.link.bad_frames > 0 and fc_target.link.unknown_ids > 0


@FUZZ
@given(data=inputs)
def test_fc_server_byte_path_survives_bad_bytes(fc_target, data):
    fc_target.run(data)
