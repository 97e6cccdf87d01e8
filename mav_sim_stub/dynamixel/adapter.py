"""The USB-serial adapter between the servo bus and the computer, as an FTDI chip delivers bytes.

An FTDI adapter (ROBOTIS's U2D2 has one) does not hand the computer each byte as it comes off
the bus. It collects them and sends a USB packet when it holds 62 data bytes (a 64-byte
packet less its two status bytes), or when its latency timer runs out with data waiting. The
timer runs all the time, restarted each time a full packet goes; as shipped it is 16 ms,
and Linux lets root set it through sysfs (1 ms is what a control loop wants).

So a reply of fewer than 62 bytes reaches the computer up to one latency period after its
last byte crossed the bus, and a longer one in 62-byte pieces, its tail after the timer.
:class:`UsbAdapter` cuts the bus's byte stream (each byte with the time it arrived) into those
deliveries; the emulator writes each to the pty at its time
(``DynamixelBusEmulator(adapter_latency_ms=...)``). Without it, the emulator models a UART on
the computer itself, which hands over each status packet as soon as its last byte is in.
"""

from __future__ import annotations

import math

from foundation.usb_serial import latency_timer_refusal

PACKET_DATA_BYTES = 62       # a full-speed USB bulk packet of 64 bytes, less the FTDI's 2 status bytes


class UsbAdapter:
    """Cuts a byte stream into the adapter's deliveries (see the module doc).

    Args:
        latency_ms: the latency timer (FTDI: 1-255 ms).
        packet_bytes: data bytes per USB packet.

    Raises:
        ValueError: for a timer outside 1-255 ms or a packet size below 1.
    """

    def __init__(self, latency_ms: float, packet_bytes: int = PACKET_DATA_BYTES):
        refused = latency_timer_refusal(latency_ms)
        if refused is not None:
            raise ValueError(refused)
        if packet_bytes < 1:
            raise ValueError(f"packet_bytes must be at least 1, got {packet_bytes!r}")
        self.latency_s = latency_ms / 1000.0
        self.packet_bytes = packet_bytes
        self._held = bytearray()
        self._timer_s: float | None = None       # when the timer next runs out

    def _expiry_at_or_after(self, t: float) -> float:
        """The first time the timer runs out at or after ``t`` (it runs on from its last start)."""
        if self._timer_s is None:
            self._timer_s = t + self.latency_s
        elif self._timer_s < t:
            self._timer_s += math.ceil((t - self._timer_s) / self.latency_s) * self.latency_s
        return self._timer_s

    def feed(self, data: bytes, end_s: float, byte_s: float) -> list[tuple[float, bytes]]:
        """The deliveries due from ``data``, whose last byte came off the bus at ``end_s`` (one
        byte every ``byte_s`` before it): [(time, bytes)] in order. What is left waits for more
        bytes or for :meth:`flush`."""
        out: list[tuple[float, bytes]] = []
        start = end_s - len(data) * byte_s
        held = self._held
        for i, b in enumerate(data):
            arrival = start + (i + 1) * byte_s
            if held:
                expiry = self._expiry_at_or_after(self._first_s)
                if arrival > expiry:                 # the timer ran out with these waiting
                    out.append((expiry, bytes(held)))
                    held.clear()
            if not held:
                self._first_s = arrival
            held.append(b)
            if len(held) == self.packet_bytes:
                out.append((arrival, bytes(held)))
                held.clear()
                self._timer_s = arrival + self.latency_s    # a full packet restarts the timer
        return out

    def flush(self) -> list[tuple[float, bytes]]:
        """What is still held, delivered when the timer next runs out."""
        if not self._held:
            return []
        out = [(self._expiry_at_or_after(self._first_s), bytes(self._held))]
        self._held.clear()
        return out
