"""The serial port under dynamixel-sdk, without its busy-wait.

The SDK's ``PortHandler`` reads with a zero timeout and spins until its packet timeout; on a
2-core robot computer (or with the bus emulator in the same process) that burns a core and
starves other threads. :class:`WaitingPortHandler` keeps the SDK's logic and timeout formula
but blocks in ``select`` until the bytes the SDK asked for have arrived or the packet
timeout ends. The SDK's timeout adds twice the USB adapter's latency timer (16 ms by default); it is a
parameter here (set 1 ms on a pty or an adapter whose latency timer was lowered). ``pause``, if
set, is called each time bytes come in, before the thread reads and parses them (the leg loop's
quiet window: :class:`companion.leg_loop.rate_loop.QuietWindow`).

One wake-up per reply train, not one per status packet. A SyncRead of 12 servos brings 12
status packets, one after another, and the SDK asks for them a few bytes at a time (a header,
then the rest of each packet). Woken by ``select`` whenever any byte had come, the reading thread
woke about 15 times per read, each time for Python code that found a packet still coming. The
driver tells the port what the exchange brings in all (:meth:`WaitingPortHandler.expect`), so
the port waits for all of it at once: it sets the tty's ``VMIN`` to the
bytes still expected (at most 255) for the wait, so that ``select`` (Linux's n_tty ``poll``
with ``VTIME`` 0) reports the port readable only once that many have come or the timeout ends,
reads everything there into a buffer, and serves the SDK's small reads from it. ``VMIN`` goes
back to 0 (pyserial's setting for a zero timeout) after each wait, so the port's other readers
see every byte as before. A reply that never comes costs the same packet timeout as before.
"""

from __future__ import annotations

import os
import select
import termios
from collections.abc import Callable

import serial
from dynamixel_sdk import PortHandler

from companion.servo.faults import ServoPortError

MAX_WAIT_S = 0.05
_VMIN_MAX = 255             # termios VMIN is one byte


class WaitingPortHandler(PortHandler):
    """``dynamixel_sdk.PortHandler`` that waits in ``select`` instead of spinning.

    Args:
        port_name: a path (``/dev/ttyUSB0``, a pty slave such as ``/dev/pts/5``).
        latency_timer_ms: the adapter latency the packet timeout allows for (SDK: 16 ms).
    """

    def __init__(self, port_name: str, latency_timer_ms: float = 16.0):
        if not 0.0 <= latency_timer_ms <= 100.0:
            raise ValueError(f"latency_timer_ms must be in 0..100, got {latency_timer_ms!r}")
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms
        self.pause: Callable[[], None] | None = None    # called when bytes come in, before they are read
        self._buf = bytearray()         # bytes read from the port, not yet handed to the SDK
        self._expected = 0              # bytes the exchange still brings (expect)
        self._vmin = 0                  # the tty's VMIN as last set here (pyserial's: 0)

    def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.latency_timer_ms * 2.0 + 2.0

    def expect(self, n_bytes: int) -> None:
        """The exchange just sent brings exactly ``n_bytes`` of replies in all (a SyncRead's or
        bulk read's status packets, counted by the caller: the SDK's own packet lengths are
        timeouts, some with a margin): reads wait for all of them at once (module doc). Until
        the next transmission; without it, each read waits for what it asks."""
        self._expected = max(0, int(n_bytes) - len(self._buf))

    def clearPort(self):  # noqa: N802 (SDK name: before each transmission)
        self._buf = bytearray()
        self._expected = 0
        super().clearPort()

    def getBytesAvailable(self):  # noqa: N802 (SDK name)
        return len(self._buf) + super().getBytesAvailable()

    def readPort(self, length):  # noqa: N802 (SDK name)
        # The SDK asks for exactly the bytes it still needs; serve them from what was read, and
        # otherwise wait for the rest of the exchange's bytes at once (module doc).
        if len(self._buf) < length:
            self._fill()
        fd = self.ser.fileno()
        while len(self._buf) < length:
            remaining_ms = self.packet_timeout - self.getTimeSinceStart()
            if remaining_ms <= 0:
                break
            want = min(_VMIN_MAX, max(length - len(self._buf), self._expected))
            self._set_vmin(fd, want)
            try:
                ready, _, _ = select.select([fd], [], [], min(remaining_ms / 1000.0, MAX_WAIT_S))
            finally:
                self._set_vmin(fd, 0)
            if ready:
                if self.pause is not None:
                    self.pause()
                self._fill()
        if len(self._buf) < length:
            self._fill()                        # the timeout: whatever came, for the SDK to judge
        data = bytes(self._buf[:length])
        del self._buf[:length]
        return data

    def _fill(self) -> None:
        """Read what the port has into the buffer, without waiting."""
        fd = self.ser.fileno()
        while True:
            try:
                chunk = os.read(fd, 4096)
            except BlockingIOError:
                return
            except OSError as exc:
                raise ServoPortError(f"cannot read {self.port_name}: {exc}") from exc
            if not chunk:
                return
            self._buf += chunk
            self._expected = max(0, self._expected - len(chunk))
            if len(chunk) < 4096:
                return

    def _set_vmin(self, fd: int, n: int) -> None:
        if n == self._vmin:
            return
        try:
            attrs = termios.tcgetattr(fd)
            attrs[6][termios.VMIN] = n
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error:
            return                              # not a tty (a test's pipe): select wakes per byte
        self._vmin = n

    def drain(self, quiet_s: float = 0.002, max_s: float = 0.1) -> int:
        """Read and discard until the line has been quiet for ``quiet_s``; returns bytes dropped."""
        import time

        dropped, self._buf, self._expected = len(self._buf), bytearray(), 0
        end = time.monotonic() + max_s
        while time.monotonic() < end:
            ready, _, _ = select.select([self.ser.fileno()], [], [], quiet_s)
            if not ready:
                break
            dropped += len(self.ser.read(4096))
        return dropped


def open_port(path: str, baud: int, latency_timer_ms: float = 16.0) -> WaitingPortHandler:
    """Open ``path`` at ``baud`` for the SDK.

    Raises:
        ServoPortError: if the port cannot be opened or the SDK refuses the rate.
    """
    port = WaitingPortHandler(path, latency_timer_ms)
    port.baudrate = baud
    if port.getCFlagBaud(baud) <= 0:
        raise ServoPortError(f"dynamixel-sdk cannot set {baud} bit/s on {path}")
    try:
        ok = port.setBaudRate(baud)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise ServoPortError(f"cannot open {path}: {exc}") from exc
    if not ok:
        raise ServoPortError(f"cannot open {path} at {baud} bit/s")
    return port
