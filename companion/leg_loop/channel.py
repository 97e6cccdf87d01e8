"""How the two sides' messages travel: a pipe between processes, or queues in one process.

Both ends offer ``send(msg)`` (never blocks the caller for long) and ``receive(timeout_s)``
(the next message, or None). :class:`PipeEnd` wraps a ``multiprocessing`` connection (the
robot: the leg loop in its own process); :func:`local_pair` gives two ends joined by deques
(the lockstep runner, one thread: nothing waits, ``receive(0)`` takes what is there).
"""

from __future__ import annotations

import collections
import threading


class ChannelClosed(Exception):
    """The other side is gone (its process ended, or it closed the channel)."""


class PipeEnd:
    """One end of a ``multiprocessing.Pipe``; sends from any thread (a lock keeps frames whole)."""

    def __init__(self, conn):
        self._conn = conn
        self._lock = threading.Lock()

    def send(self, msg) -> None:
        try:
            with self._lock:
                self._conn.send(msg)
        except (BrokenPipeError, EOFError, OSError) as exc:
            raise ChannelClosed(str(exc)) from exc

    def receive(self, timeout_s: float | None = None):
        try:
            if timeout_s is not None and not self._conn.poll(timeout_s):
                return None
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            raise ChannelClosed(str(exc)) from exc

    def fileno(self) -> int:
        return self._conn.fileno()

    def close(self) -> None:
        self._conn.close()


class LocalEnd:
    """One end of an in-process pair."""

    def __init__(self, inbox: collections.deque, outbox: collections.deque):
        self._in, self._out = inbox, outbox
        self.closed = False

    def send(self, msg) -> None:
        if self.closed:
            raise ChannelClosed("closed")
        self._out.append(msg)

    def receive(self, timeout_s: float | None = None):
        try:
            return self._in.popleft()
        except IndexError:
            return None

    def close(self) -> None:
        self.closed = True


def local_pair() -> tuple[LocalEnd, LocalEnd]:
    a, b = collections.deque(), collections.deque()
    return LocalEnd(a, b), LocalEnd(b, a)
