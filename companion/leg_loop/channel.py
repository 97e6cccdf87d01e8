"""How the two sides' messages travel: a pipe between processes, or queues in one process.

Both ends offer ``send(msg)`` (never blocks the caller for long) and ``receive(timeout_s)``
(the next message, or None). :class:`PipeEnd` wraps a ``multiprocessing`` connection (the
robot: the leg loop in its own process); :func:`local_pair` gives two ends joined by deques
(the lockstep runner, one thread: nothing waits, ``receive(0)`` takes what is there).

Over the pipe a message is pickled by :func:`dumps`: the standard pickler, with small numeric
numpy arrays (a tick's joints, feet, contacts) written as their raw bytes, dtype and shape
and read back as a copy. numpy's own reduction of an array costs about 7 us (a (4, 3) array on
a desktop core) against well under one for its bytes, and a tick's report carries six of
them, pickled in the leg loop's process at 200 Hz. The values come back bit for bit.
"""

from __future__ import annotations

import collections
import copyreg
import io
import pickle
import threading

import numpy as np

_RAW_KINDS = "biuf"          # bool, signed and unsigned integers, floats: plain bytes
_RAW_MAX_BYTES = 4096


def _array(data: bytes, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    """An array written by :func:`_reduce_array` (a writable copy, as unpickling gives)."""
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def _reduce_array(a: np.ndarray):
    dt = a.dtype
    if dt.kind in _RAW_KINDS and not dt.fields and a.nbytes <= _RAW_MAX_BYTES:
        return _array, (a.tobytes(), dt.str, a.shape)
    return a.__reduce_ex__(pickle.HIGHEST_PROTOCOL)


class _Pickler(pickle.Pickler):
    dispatch_table = {**copyreg.dispatch_table, np.ndarray: _reduce_array}


def dumps(msg) -> bytes:
    """``msg`` pickled for the pipe (module doc); ``pickle.loads`` reads it back."""
    buf = io.BytesIO()
    _Pickler(buf, pickle.HIGHEST_PROTOCOL).dump(msg)
    return buf.getvalue()


class ChannelClosed(Exception):
    """The other side is gone (its process ended, or it closed the channel)."""


class PipeEnd:
    """One end of a ``multiprocessing.Pipe``; sends from any thread (a lock keeps frames whole)."""

    def __init__(self, conn):
        self._conn = conn
        self._lock = threading.Lock()

    def send(self, msg) -> None:
        # pickled here (:func:`dumps`), not by ``Connection.send``, whose ForkingPickler copies
        # copyreg's dispatch table for every message; ``recv`` reads either
        data = dumps(msg)
        try:
            with self._lock:
                self._conn.send_bytes(data)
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
