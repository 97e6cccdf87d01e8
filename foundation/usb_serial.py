"""What a USB-serial adapter's latency timer can be (an FTDI chip, as in ROBOTIS's U2D2).

The adapter holds the bytes it receives until it has a full USB packet or its latency timer runs
out. FTDI gives the timer a range of 1 to 255 ms (Linux shows it in sysfs); the chip
ships at 16 ms. The bus emulator's adapter model, the companion's sysfs setter and the command
line's options all check a timer against this one range.
"""

from __future__ import annotations

LATENCY_TIMER_MIN_MS = 1
LATENCY_TIMER_MAX_MS = 255


def latency_timer_refusal(value_ms: float) -> str | None:
    """Why ``value_ms`` cannot be an FTDI latency timer, or None if it can."""
    if LATENCY_TIMER_MIN_MS <= value_ms <= LATENCY_TIMER_MAX_MS:
        return None
    return f"an FTDI latency timer is {LATENCY_TIMER_MIN_MS}-{LATENCY_TIMER_MAX_MS} ms, got {value_ms:g}"
