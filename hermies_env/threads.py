"""The vehicles of one control step shared among threads: the setting and the threads.

Each vehicle has its own Chipmunk space and its own row of every array, so the
vehicles of a step are independent: :func:`hermies_env.core.control_chunks`, a
compiled function that runs without the GIL, steps the vehicles it claims from a
shared counter, and :class:`VehicleThreads` runs it on ``num_threads`` threads at
once (the calling thread and ``num_threads - 1`` of its own). Which thread steps which
vehicle changes nothing in the numbers: each vehicle's step is the same operations
on the same data on any thread, so the results are bit for bit those of the serial
loop, whatever the thread count.

Plain Python threads rather than a Numba threading layer: they need no OpenMP or TBB,
they may be used from several threads of the caller at once, and a forked child (a
``multiprocessing`` worker) starts threads of its own (GNU OpenMP, Numba's default
layer where it is present, aborts a process that forks after using it).
"""

from __future__ import annotations

import os
import threading
import weakref
from typing import Any

import numpy as np

__all__ = ["ENV_VAR", "VehicleThreads", "available_cores", "resolve_num_threads"]

#: The environment variable that sets the thread count when ``num_threads`` is None.
ENV_VAR = "HERMIES_NUM_THREADS"
#: Ranges claimed per thread and step, on average: small enough that a thread slowed by another
#: process leaves its share to the others, large enough that the claims cost nothing.
CHUNKS_PER_THREAD = 4


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity; else ``os.cpu_count()``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def resolve_num_threads(num_threads: Any) -> int:
    """The thread count of ``num_threads``: an integer >= 1 as it is; None: the environment
    variable :data:`ENV_VAR` if set, else every core (:func:`available_cores`). ``ValueError``
    naming the value for anything else."""
    if num_threads is None:
        raw = os.environ.get(ENV_VAR, "").strip()
        if not raw:
            return available_cores()
        try:
            value = int(raw)
        except ValueError:
            value = 0
        if value < 1:
            raise ValueError(f"{ENV_VAR} must be an integer >= 1 (or unset: every core), got {raw!r}")
        return value
    if isinstance(num_threads, bool) or not isinstance(num_threads, int | np.integer) or num_threads < 1:
        raise ValueError(
            f"num_threads must be None ({ENV_VAR}, or every core) or an integer >= 1 (1: one thread), "
            f"got {num_threads!r}"
        )
    return int(num_threads)


class _Worker:
    """One helper thread's mailbox: the job to run, its result, and the two semaphores."""

    def __init__(self) -> None:
        self.go = threading.Semaphore(0)
        self.done = threading.Semaphore(0)
        self.job: tuple | None = None  # (entry point, arguments), or None: stop
        self.ok = True
        self.error: BaseException | None = None


def _serve(worker: _Worker) -> None:
    while True:
        worker.go.acquire()
        job = worker.job
        if job is None:
            return
        try:
            worker.ok = bool(job[0](*job[1]))
        except BaseException as e:  # handed to the calling thread
            worker.error = e
        worker.job = None
        worker.done.release()


def _stop(workers: list[_Worker]) -> None:
    for w in workers:
        w.job = None
        w.go.release()


class VehicleThreads:
    """``num_threads`` threads running one compiled function that claims vehicles from a counter.

    The helper threads (``num_threads - 1``; the caller is the last one) start at the first
    :meth:`run` and again in a forked child, and stop when this object is collected. It
    pickles (and copies) as its thread count alone.
    """

    def __init__(self, num_threads: int) -> None:
        self.num_threads = resolve_num_threads(num_threads)
        self.counter = np.zeros(1, dtype=np.int64)
        self._workers: list[_Worker] = []
        self._pid: int | None = None

    def __getstate__(self) -> dict:
        return {"num_threads": self.num_threads}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["num_threads"])

    def _start(self) -> None:
        self._workers = [_Worker() for _ in range(self.num_threads - 1)]
        for w in self._workers:
            threading.Thread(target=_serve, args=(w,), name="hermies-vehicles", daemon=True).start()
        weakref.finalize(self, _stop, self._workers)
        self._pid = os.getpid()

    def run(self, entry: Any, args: tuple, num_vehicles: int) -> bool:
        """``entry(*args, counter, chunk)`` on every thread at once (``entry``: the compiled entry
        point of :func:`hermies_env.core.control_chunks`); returns whether all returned True,
        and raises what any raised."""
        if self._pid != os.getpid():
            self._start()
        self.counter[0] = 0
        chunk = max(1, num_vehicles // (CHUNKS_PER_THREAD * self.num_threads))
        job = (entry, (*args, self.counter, chunk))
        for w in self._workers:
            w.job = job
            w.go.release()
        try:
            ok = bool(entry(*job[1]))
        finally:  # the helpers are done with the arrays before anything else touches them
            for w in self._workers:
                w.done.acquire()
        error = next((w.error for w in self._workers if w.error is not None), None)
        for w in self._workers:
            ok, w.error = ok and w.ok, None
        if error is not None:
            raise error
        return ok
