"""The serial port under dynamixel-sdk, without its busy-wait.

The SDK's ``PortHandler`` reads with a zero timeout and spins until its packet timeout; on a
2-core robot computer (or with the bus emulator in the same process) that burns a core and
starves other threads. :class:`WaitingPortHandler` keeps the SDK's logic and timeout formula
but blocks in ``select`` until the bytes the SDK asked for have arrived or the packet
timeout ends. The SDK's timeout adds twice the USB adapter's latency timer (16 ms by default); it is a
parameter here (set 1 ms on a pty or an adapter whose latency timer was lowered). ``pause``, if
set, is called each time bytes come in, before the thread reads and parses them (the leg loop's
quiet window: :class:`companion.leg_loop.rate_loop.QuietWindow`).

A USB-serial adapter (an FTDI chip, as in ROBOTIS's U2D2) holds what it receives until it has
a full USB packet or its latency timer runs out: 16 ms as shipped. Linux shows the timer in
sysfs (``/sys/bus/usb-serial/devices/ttyUSB0/latency_timer``); :func:`adapter_latency_timer_ms`
reads it and :func:`check_adapter_latency` refuses a timer the leg loop cannot live with.
"""

from __future__ import annotations

import os
import select
from collections.abc import Callable
from pathlib import Path

import serial
from dynamixel_sdk import PortHandler

from companion.servo.faults import ServoPortError
from foundation.usb_serial import latency_timer_refusal

MAX_WAIT_S = 0.05
SYSFS = Path("/sys")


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

    def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.latency_timer_ms * 2.0 + 2.0

    def readPort(self, length):  # noqa: N802 (SDK name)
        # The SDK asks for exactly the bytes it still needs; wait for all of them (or the end
        # of the packet timeout) so that one reply costs one wake-up, not one per chunk.
        data = self.ser.read(length)
        fd = self.ser.fileno()
        while len(data) < length:
            remaining_ms = self.packet_timeout - self.getTimeSinceStart()
            if remaining_ms <= 0:
                break
            ready, _, _ = select.select([fd], [], [], min(remaining_ms / 1000.0, MAX_WAIT_S))
            if ready:
                if self.pause is not None:
                    self.pause()
                data += self.ser.read(length - len(data))
        return data

    def drain(self, quiet_s: float = 0.002, max_s: float = 0.1) -> int:
        """Read and discard until the line has been quiet for ``quiet_s``; returns bytes dropped."""
        import time

        dropped = 0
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


def _latency_file(path: str, sysfs: Path | None) -> Path:
    name = os.path.basename(os.path.realpath(path))      # /dev/serial/by-id/... -> ttyUSB0
    return (SYSFS if sysfs is None else sysfs) / "bus" / "usb-serial" / "devices" / name / "latency_timer"


def adapter_latency_timer_ms(path: str, sysfs: Path | None = None) -> int | None:
    """The latency timer (ms) of the USB-serial adapter behind ``path``, from sysfs; None where
    there is none to read (a pty, an on-board UART, an adapter whose driver has no such timer)."""
    try:
        return int(_latency_file(path, sysfs).read_text().strip())
    except (OSError, ValueError):
        return None


def check_adapter_latency(path: str, allowance_ms: float | None, period_ms: float,
                          sysfs: Path | None = None) -> float | None:
    """The adapter latency the servo timeouts are to allow for, checked against the adapter.

    The leg loop asks for positions at the end of a tick and takes the replies at the start of
    the next, one control period later; an adapter that holds bytes for its latency timer must
    hand them over well within that. Returns ``allowance_ms``, or the adapter's own timer where
    no allowance is given (None where neither is known: the caller's default then).

    Raises:
        ServoPortError: the adapter's timer is half a control period or more, or more than the
            allowance given (the timeouts would run out before the adapter hands the replies
            over); the message names the sysfs file and the fix.
    """
    timer = adapter_latency_timer_ms(path, sysfs)
    if timer is None:
        return allowance_ms
    where = _latency_file(path, sysfs)
    if timer >= period_ms / 2.0:
        raise ServoPortError(
            f"the servo adapter's latency timer is {timer} ms ({where}): it holds the servos' replies that "
            f"long, and the leg loop takes them one control period ({period_ms:g} ms) after asking. Set it "
            f"to 1 ms: as root, echo 1 > {where}, or at every plug-in with the udev rule in docs/install.md")
    if allowance_ms is not None and timer > allowance_ms:
        raise ServoPortError(
            f"the servo adapter's latency timer is {timer} ms ({where}), more than the {allowance_ms:g} ms "
            f"the servo timeouts allow for (--servo-latency-ms): replies would time out before the adapter "
            f"hands them over. Set the timer to {allowance_ms:g} ms or pass --servo-latency-ms {timer}")
    return float(timer) if allowance_ms is None else allowance_ms


def set_adapter_latency_timer_ms(path: str, value_ms: int, sysfs: Path | None = None) -> int:
    """Set the latency timer of the USB-serial adapter behind ``path`` (as root); returns the
    value read back. It holds until the adapter is unplugged (the udev rule in docs/install.md
    sets it at every plug-in).

    Raises:
        ServoPortError: a value outside 1-255 ms, no adapter timer there, the OS refused the
            write (the message names the privilege and the udev rule), or it did not hold.
    """
    refused = latency_timer_refusal(value_ms)
    if refused is not None:
        raise ServoPortError(refused)
    where = _latency_file(path, sysfs)
    if adapter_latency_timer_ms(path, sysfs) is None:
        raise ServoPortError(f"{path}: no USB-serial latency timer in sysfs ({where}): not an FTDI-style "
                             "adapter, or not plugged in")
    try:
        where.write_text(f"{value_ms}\n")
    except PermissionError:
        raise ServoPortError(f"cannot write {where}: it needs root (sudo); the udev rule in docs/install.md "
                             "sets it at every plug-in instead") from None
    except OSError as exc:
        raise ServoPortError(f"cannot write {where}: {exc}") from None
    back = adapter_latency_timer_ms(path, sysfs)
    if back != value_ms:
        raise ServoPortError(f"{where} reads {back} after {value_ms} was written")
    return back
