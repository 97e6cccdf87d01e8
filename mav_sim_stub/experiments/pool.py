"""Where the trials of a sweep or a fit run: a local process pool, or Ray.

Both take picklable tasks and a module-level function and hand back ``(task, outcome)`` pairs
as the trials finish, in whatever order they finish; an outcome is the function's return value
or, when it raised, a :class:`TaskFailed` with the task and the error's text (a bug in a
trial is reported, never dropped). Neither knows what a trial is.

* :class:`LocalPool`: ``concurrent.futures.ProcessPoolExecutor`` with ``workers`` processes
  (spawned, so that a MuJoCo or a Ray already in the parent is not forked).
* :class:`RayPool`: Ray tasks of one CPU each. With no address it starts a local Ray of
  ``workers`` CPUs and stops it when closed; with an address (``auto``, ``ray://host:10001``,
  ``host:6379``) it joins that cluster and only disconnects. Every node of such a cluster needs
  the same morphogear installed (a task imports it there). ``ray`` comes with the ``[ray]``
  extra.

The workers run with one BLAS/OpenMP thread each (``OPENBLAS_NUM_THREADS`` and the like, unless
set already): a trial is single-threaded, and N workers with N threads each only fight.
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from foundation.errors import MorphoGearError

# a local Ray keeps its object store small: the tasks hand back a trial's record (tens of kB)
OBJECT_STORE_BYTES = 256 * 1024 * 1024
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


class PoolError(MorphoGearError, RuntimeError):
    """The pool cannot run: Ray missing or its cluster unreachable, a bad worker count."""


@dataclass(frozen=True)
class TaskFailed:
    """A task whose function raised: the task and the error's type, message and traceback."""

    task: Any
    error: str
    traceback: str


def _call(fn: Callable, task) -> Any:
    """Run ``fn(task)``; an exception comes back as a :class:`TaskFailed` (picklable text)."""
    try:
        return fn(task)
    except Exception as exc:            # noqa: BLE001 - reported to the caller with its traceback
        return TaskFailed(task, f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _single_thread_env() -> dict[str, str]:
    return {k: os.environ.get(k, "1") for k in THREAD_ENV}


class LocalPool:
    """``workers`` local processes (spawned). A context manager; :meth:`close` ends them."""

    kind = "local"

    def __init__(self, workers: int = 2):
        """Raises: PoolError: ``workers`` below 1."""
        if not (isinstance(workers, int) and workers >= 1):
            raise PoolError(f"workers must be a whole number >= 1, got {workers!r}")
        self.workers = workers
        self._ex = None

    @property
    def description(self) -> str:
        return f"local process pool, {self.workers} worker{'s' if self.workers > 1 else ''}"

    def _executor(self):
        if self._ex is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            for k, v in _single_thread_env().items():
                os.environ.setdefault(k, v)
            self._ex = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"))
        return self._ex

    def run(self, fn: Callable, tasks: Iterable) -> Iterator[tuple[Any, Any]]:
        """``(task, outcome)`` for every task as it finishes (outcome: ``fn(task)`` or TaskFailed)."""
        from concurrent.futures import as_completed

        ex = self._executor()
        futures = {ex.submit(_call, fn, t): t for t in tasks}
        try:
            for f in as_completed(futures):
                exc = f.exception()
                yield futures[f], (f.result() if exc is None else TaskFailed(futures[f], f"{type(exc).__name__}: {exc}", ""))
        finally:
            for f in futures:
                f.cancel()

    def close(self) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)
            self._ex = None

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RayPool:
    """Ray tasks of one CPU each: a local Ray of ``workers`` CPUs (``address`` None), started
    here and stopped by :meth:`close`, or an existing cluster at ``address``."""

    kind = "ray"

    def __init__(self, address: str | None = None, workers: int = 2):
        """Raises: PoolError: Ray is not installed, ``workers`` below 1, or Ray would not start
        or connect (its message)."""
        if not (isinstance(workers, int) and workers >= 1):
            raise PoolError(f"workers must be a whole number >= 1, got {workers!r}")
        try:
            import ray
        except ModuleNotFoundError:
            raise PoolError("--ray needs Ray: pip install 'morphogear[ray]'") from None
        self._ray = ray
        self.address = address or None
        self.workers = workers
        self._started = False
        env = {"env_vars": _single_thread_env()}
        try:
            if ray.is_initialized():
                pass
            elif self.address is None:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                         object_store_memory=OBJECT_STORE_BYTES,
                         runtime_env=env, logging_level="ERROR", configure_logging=True)
                self._started = True
            else:
                ray.init(address=self.address, runtime_env=env, log_to_driver=False, logging_level="ERROR")
                self._started = True
        except Exception as exc:        # noqa: BLE001 - Ray raises many kinds; the message says which
            raise PoolError(f"Ray would not {'start' if self.address is None else 'connect to ' + self.address}: "
                            f"{type(exc).__name__}: {exc}") from None
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_call)

    @property
    def description(self) -> str:
        cpus = int(self._ray.cluster_resources().get("CPU", 0)) if self._ray.is_initialized() else 0
        where = "a local Ray started here" if self.address is None else f"the Ray cluster at {self.address}"
        return f"{where}, {cpus} CPU{'s' if cpus != 1 else ''}"

    def run(self, fn: Callable, tasks: Iterable) -> Iterator[tuple[Any, Any]]:
        """``(task, outcome)`` for every task as it finishes (outcome: ``fn(task)`` or TaskFailed)."""
        ray = self._ray
        refs = {}
        for t in tasks:
            refs[self._remote.remote(fn, t)] = t
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        out = ray.get(ref)
                    except Exception as exc:    # noqa: BLE001 - a worker died, the task was lost
                        out = TaskFailed(refs[ref], f"{type(exc).__name__}: {exc}", "")
                    yield refs[ref], out
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
        self._started = False

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_pool(workers: int = 2, ray: bool = False, address: str | None = None):
    """The pool a command asked for: ``--workers N`` locally, or ``--ray [ADDRESS]``.

    Raises:
        PoolError: see :class:`LocalPool` and :class:`RayPool`.
    """
    return RayPool(address, workers) if ray else LocalPool(workers)
