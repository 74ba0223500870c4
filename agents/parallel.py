"""Independent trials (training runs, evaluations, hyperparameter trials), one after another or
as Ray tasks.

:func:`run_trials` maps a function over items and returns the results in the items' order:

- ``serial=True``: in this process, one after another (no Ray needed);
- otherwise as Ray remote tasks of ``cpus_per_task`` CPUs each, at most ``jobs`` of them at a
  time: on a local Ray started on this machine's cores (``ray.init(address="local",
  num_cpus=os.cpu_count())``, a fresh instance even if another one runs here), or, with
  ``ray_address``, on the cluster at that address (``"auto"``: the one ``ray start`` runs on
  this machine; ``"ray://host:10001"``: a remote one). Ray is started once per process and left
  running for the next call (it shuts down when the process exits).

The function and the items travel by pickle (cloudpickle: module-level functions and
dataclasses are fine); the workers import the same packages, which a local Ray's workers do
(same interpreter, working directory and ``sys.path``); on a cluster, every node needs this
package installed and the paths in the items must exist there.

Determinism: a task's result depends only on its item (every training run seeds torch, numpy and
its envs from its config), so Ray and serial runs of the same items give the same results
(``tests/test_tune.py`` checks it on training runs, number for number).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

__all__ = ["init_ray", "ray_available", "run_trials"]

T = TypeVar("T")
R = TypeVar("R")

_RAY_MISSING = (
    "parallel trials need Ray, which is not installed: pip install 'hermies[tune]', "
    "or run them one after another (--serial, or --jobs 1 in experiments.compare)"
)


def ray_available() -> bool:
    """True when ``ray`` can be imported."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _ray() -> Any:
    try:
        import ray
    except ImportError as e:
        raise ImportError(_RAY_MISSING) from e
    return ray


def init_ray(ray_address: str | None = None, num_cpus: int | None = None) -> None:
    """Start (``ray_address=None``: a local Ray on ``num_cpus`` cores, default all) or join
    (``ray_address``) Ray, unless this process is already connected to one.

    Raises ``ValueError`` if ``num_cpus`` is given with ``ray_address`` (a cluster's CPUs are its
    own) or is < 1, and ``ImportError`` if Ray is not installed.
    """
    ray = _ray()
    if num_cpus is not None and num_cpus < 1:
        raise ValueError(f"num_cpus must be >= 1, got {num_cpus}")
    if ray_address is not None and num_cpus is not None:
        raise ValueError("num_cpus applies to a local Ray only; a cluster at ray_address has its own CPUs")
    if ray.is_initialized():
        return
    quiet = {"include_dashboard": False, "logging_level": logging.WARNING, "log_to_driver": True}
    if ray_address is None:
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, **quiet)
    else:
        ray.init(address=ray_address, logging_level=logging.WARNING, log_to_driver=True)


def task_env_vars(cpus_per_task: float) -> dict[str, str]:
    """The environment of a Ray task that reserves ``cpus_per_task`` CPUs: its native vector
    envs step on that many threads (``HERMIES_NUM_THREADS``, at least 1), so that tasks run side
    by side do not each start a thread per core; a ``HERMIES_NUM_THREADS`` set here is kept."""
    threads = os.environ.get("HERMIES_NUM_THREADS") or str(max(1, int(cpus_per_task)))
    return {"HERMIES_NUM_THREADS": threads}


def run_trials(
    fn: Callable[[T], R],
    items: Iterable[T],
    *,
    jobs: int | None = None,
    serial: bool = False,
    ray_address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_task: float = 1.0,
    on_result: Callable[[int, R], None] | None = None,
) -> list[R]:
    """``[fn(item) for item in items]``, serially or as Ray tasks (see the module docstring).

    Parameters
    ----------
    jobs
        Tasks in flight at once (Ray only); default: as many as the Ray cluster has CPUs for.
        Must be >= 1.
    serial
        Run in this process, one after another (Ray is neither needed nor started).
    ray_address, num_cpus
        Join the Ray cluster at ``ray_address``, or start a local Ray on ``num_cpus`` cores
        (default all; :func:`init_ray`).
    cpus_per_task
        CPUs Ray reserves for each task (a training run: 1, its envs step in one process).
    on_result
        Called as ``on_result(index, result)`` when a task finishes (in completion order).

    An exception in ``fn`` propagates (through Ray: after the tasks still in flight are cancelled).
    """
    items = list(items)
    if jobs is not None and jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if cpus_per_task <= 0:
        raise ValueError(f"cpus_per_task must be > 0, got {cpus_per_task}")
    if serial:
        results = []
        for i, item in enumerate(items):
            results.append(fn(item))
            if on_result is not None:
                on_result(i, results[-1])
        return results
    if not items:
        return []
    ray = _ray()
    init_ray(ray_address, num_cpus)
    task = ray.remote(num_cpus=cpus_per_task, runtime_env={"env_vars": task_env_vars(cpus_per_task)})(fn)
    window = jobs or max(1, int(ray.cluster_resources().get("CPU", 1) // cpus_per_task))
    done: dict[int, R] = {}
    in_flight: dict[Any, int] = {}
    queue = iter(enumerate(items))
    try:
        for i, item in queue:
            in_flight[task.remote(item)] = i
            while len(in_flight) >= window:
                _collect(ray, in_flight, done, on_result)
        while in_flight:
            _collect(ray, in_flight, done, on_result)
    except BaseException:
        for ref in in_flight:
            ray.cancel(ref)
        raise
    return [done[i] for i in range(len(items))]


def _collect(ray: Any, in_flight: dict[Any, int], done: dict[int, Any], on_result: Callable | None) -> None:
    """Wait for one task in flight and move its result into ``done``."""
    (ref,), _ = ray.wait(list(in_flight), num_returns=1)
    i = in_flight.pop(ref)
    done[i] = ray.get(ref)
    if on_result is not None:
        on_result(i, done[i])
