"""The FTDI latency timer's range, shared by the emulator's adapter, the sysfs setter and the CLI."""

import math

import pytest

from foundation.usb_serial import LATENCY_TIMER_MAX_MS, LATENCY_TIMER_MIN_MS, latency_timer_refusal


@pytest.mark.parametrize("ms", [LATENCY_TIMER_MIN_MS, 16, 16.5, LATENCY_TIMER_MAX_MS])
def test_a_timer_in_range_is_taken(ms):
    assert latency_timer_refusal(ms) is None


@pytest.mark.parametrize("ms", [0, 0.5, 255.5, 256, -1, math.nan, math.inf])
def test_a_timer_out_of_range_is_refused_with_the_range_and_the_value(ms):
    refused = latency_timer_refusal(ms)
    assert refused is not None and "1-255 ms" in refused and f"{ms:g}" in refused
