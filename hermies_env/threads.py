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
CHUNKS_PER_THREAD = 16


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


class _Board:
    """What the threads share: the step's job, who took part in it, their results, two semaphores.

    A helper that wakes takes part in the step's job only if the calling thread has not
    finished it yet (``closed``): one that the operating system schedules late (the
    other cores busy) is not waited for; the calling thread then steps what it left.
    """

    def __init__(self, counter: np.ndarray) -> None:
        self.lock = threading.Lock()
        self.go = threading.Semaphore(0)
        self.done = threading.Semaphore(0)
        self.counter = counter
        self.job: tuple | None = None  # (entry point, arguments)
        self.closed = True
        self.stop = False
        self.entered = 0
        self.failed: list[BaseException | bool] = []  # a helper's exception, or False if its kernel was


def _serve(board: _Board) -> None:
    while True:
        board.go.acquire()
        with board.lock:
            if board.stop:
                return
            if board.closed:
                continue
            board.entered += 1
            entry, args = board.job
        try:
            if not entry(*args):
                board.failed.append(False)
        except BaseException as e:  # handed to the calling thread
            board.failed.append(e)
        board.done.release()


def _stop(board: _Board, helpers: int) -> None:
    with board.lock:
        board.stop = True
        board.job = None
    for _ in range(helpers):
        board.go.release()


class VehicleThreads:
    """``num_threads`` threads running one compiled function that claims vehicles from a counter.

    The helper threads (``num_threads - 1``; the caller is the last one) start at the first
    :meth:`run` and again in a forked child, and stop when this object is collected. It
    pickles (and copies) as its thread count alone.
    """

    def __init__(self, num_threads: int) -> None:
        self.num_threads = resolve_num_threads(num_threads)
        self.counter = np.zeros(1, dtype=np.int64)
        self._board: _Board | None = None
        self._pid: int | None = None

    def __getstate__(self) -> dict:
        return {"num_threads": self.num_threads}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["num_threads"])

    def _start(self) -> None:
        board = _Board(self.counter)
        for _ in range(self.num_threads - 1):
            threading.Thread(target=_serve, args=(board,), name="hermies-vehicles", daemon=True).start()
        weakref.finalize(self, _stop, board, self.num_threads - 1)
        self._board, self._pid = board, os.getpid()

    def run(self, entry: Any, args: tuple, num_vehicles: int) -> bool:
        """``entry(*args, counter, chunk)`` on every thread at once (``entry``: the compiled entry
        point of :func:`hermies_env.core.control_chunks`); returns whether every call returned
        True, and raises what any raised."""
        if self._pid != os.getpid():
            self._start()
        board = self._board
        self.counter[0] = 0
        chunk = max(1, num_vehicles // (CHUNKS_PER_THREAD * self.num_threads))
        job_args = (*args, self.counter, chunk)
        with board.lock:
            board.job, board.closed, board.entered = (entry, job_args), False, 0
        for _ in range(self.num_threads - 1):
            board.go.release()
        try:
            ok = bool(entry(*job_args))
        finally:  # the helpers that took part are done with the arrays before anything else touches them
            with board.lock:
                board.closed, board.job = True, None
                entered = board.entered
            for _ in range(entered):
                board.done.acquire()
        failed, board.failed = board.failed, []
        for f in failed:
            if isinstance(f, BaseException):
                raise f
        return ok and not failed
