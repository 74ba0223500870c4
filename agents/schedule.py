"""The comparison's cost model: how long its training runs and evaluations take, before and while
they run.

``agents/arm_costs.json`` holds what was measured per compared arm (its name in the comparison,
e.g. ``pure-md``): training steps per second of one run alone on one core, validation left out
(``train_steps_per_s``), the seconds of one validation during training (its 5 episodes in one
batch, ``validation_s``) and the seconds one evaluation episode costs in a batch
(``eval_episode_s``); ``parallel_slowdown`` is how much slower each run goes when ``jobs`` of them
share the machine (measured two at a time on 2 cores). An arm not in the file costs the file's
``default`` figures (and :func:`expected_time` lists it as unmeasured).

:func:`expected_time` schedules the tasks as the comparison does (longest first, ``jobs`` at a
time: greedy list scheduling) and returns the wall-clock estimate; :class:`Progress` turns the
cost of the tasks done so far into an ETA, rescaled by how fast they actually went.
"""

from __future__ import annotations

import heapq
import json
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ARM_COSTS_PATH",
    "Estimate",
    "Progress",
    "costs_from_runs",
    "expected_time",
    "format_duration",
    "load_costs",
    "makespan",
]

ARM_COSTS_PATH = Path(__file__).with_name("arm_costs.json")


def costs_from_runs(
    runs: Iterable[dict[str, Any]], validations: int, parallel_slowdown: float
) -> dict[str, dict[str, float]]:
    """``train_steps_per_s`` and ``validation_s`` per arm from a comparison's recorded runs
    (``training.json``'s ``runs``: ``policy``, ``timesteps``, ``wall_clock_s``,
    ``eval_wall_clock_s``), run ``jobs`` at a time: the median over each arm's runs of the
    training steps per second (validation left out) times ``parallel_slowdown``, and of the
    seconds per validation (``validations`` of them, plus the untrained one) divided by it, so
    that :func:`expected_time` at that ``jobs`` reproduces the measured runs."""
    if validations < 0 or not parallel_slowdown > 0:
        raise ValueError(
            f"validations must be >= 0 and parallel_slowdown > 0, got {validations} and {parallel_slowdown}"
        )
    by_arm: dict[str, list[tuple[float, float]]] = {}
    for r in runs:
        train_s = float(r["wall_clock_s"]) - float(r["eval_wall_clock_s"])
        if train_s <= 0:
            raise ValueError(f"run {r.get('policy')} seed {r.get('seed')}: no training time recorded")
        by_arm.setdefault(r["policy"], []).append(
            (float(r["timesteps"]) / train_s, float(r["eval_wall_clock_s"]) / (validations + 1))
        )

    def median(xs: list[float]) -> float:
        xs = sorted(xs)
        n = len(xs)
        return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])

    return {
        "train_steps_per_s": {
            a: round(median([v[0] for v in vs]) * parallel_slowdown) for a, vs in by_arm.items()
        },
        "validation_s": {
            a: round(median([v[1] for v in vs]) / parallel_slowdown, 2) for a, vs in by_arm.items()
        },
    }


def load_costs(path: str | Path = ARM_COSTS_PATH) -> dict[str, Any]:
    """The cost table (see the module docstring). Raises ``ValueError`` naming a missing key."""
    costs = json.loads(Path(path).read_text())
    for key in ("train_steps_per_s", "validation_s", "eval_episode_s", "default", "parallel_slowdown"):
        if key not in costs:
            raise ValueError(f"{path}: the cost table lacks {key!r}")
    return costs


def _cost(costs: dict[str, Any], table: str, arm: str) -> tuple[float, bool]:
    """``costs[table][arm]`` and True, or the default figure and False."""
    measured = costs[table].get(arm)
    if measured is not None:
        return float(measured), True
    return float(costs["default"][table]), False


def slowdown(costs: dict[str, Any], jobs: int) -> float:
    """How much slower one task runs when ``jobs`` share the machine (1 for one job; the
    two-at-a-time figure for more: a cluster gives each task its own cores)."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    return 1.0 if jobs == 1 else float(costs["parallel_slowdown"])


def makespan(seconds: Iterable[float], jobs: int) -> float:
    """Wall-clock seconds of tasks of ``seconds`` each, longest first, ``jobs`` at a time (each
    task starts on the first free slot)."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    slots = [0.0] * jobs
    for s in sorted(seconds, reverse=True):
        heapq.heapreplace(slots, slots[0] + s)
    return max(slots)


@dataclass(frozen=True)
class Estimate:
    """The expected wall-clock seconds of a comparison."""

    train_s: float
    eval_s: float
    per_arm: dict[str, dict[str, float]] = field(default_factory=dict)
    """Per arm: ``runs``, ``steps`` (all its runs), ``steps_per_s`` (end to end, validation
    included, as one run goes beside the others), ``train_s`` and ``eval_s`` (summed over its runs, before the jobs share them out)."""
    unmeasured: tuple[str, ...] = ()
    """The arms that cost the default figures."""

    @property
    def total_s(self) -> float:
        return self.train_s + self.eval_s


def expected_time(
    train: Iterable[tuple[str, int, int]],
    evaluations: Iterable[tuple[str, int]],
    jobs: int,
    costs: dict[str, Any],
) -> Estimate:
    """The expected wall-clock time of training runs ``(arm, timesteps, validations)`` and
    evaluation tasks ``(arm, episodes)``, ``jobs`` at a time, from the cost table ``costs``
    (:func:`load_costs`)."""
    factor = slowdown(costs, jobs)
    per_arm: dict[str, dict[str, float]] = {}
    unmeasured: set[str] = set()
    train_tasks, eval_tasks = [], []
    for arm, steps, validations in train:
        rate, known = _cost(costs, "train_steps_per_s", arm)
        seconds = (steps / rate + validations * _cost(costs, "validation_s", arm)[0]) * factor
        row = per_arm.setdefault(arm, {"runs": 0, "steps": 0, "train_s": 0.0, "eval_s": 0.0})
        row["runs"] += 1
        row["steps"] += steps
        row["train_s"] += seconds
        row["steps_per_s"] = row["steps"] / row["train_s"] if row["train_s"] else rate / factor
        train_tasks.append(seconds)
        if not known:
            unmeasured.add(arm)
    for arm, episodes in evaluations:
        per_episode, _ = _cost(costs, "eval_episode_s", arm)
        seconds = (episodes * per_episode + float(costs.get("eval_task_overhead_s", 0.0))) * factor
        per_arm.setdefault(arm, {"runs": 0, "steps": 0, "train_s": 0.0, "eval_s": 0.0})["eval_s"] += seconds
        eval_tasks.append(seconds)
    return Estimate(
        makespan(train_tasks, jobs), makespan(eval_tasks, jobs), per_arm, tuple(sorted(unmeasured))
    )


def format_duration(seconds: float) -> str:
    """``seconds`` as ``1h02m``, ``4m05s`` or ``12s``."""
    if seconds < 0:
        raise ValueError(f"seconds must be >= 0, got {seconds}")
    s = round(seconds)
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def estimate_lines(est: Estimate, jobs: int) -> list[str]:
    """The estimate as printed before a comparison starts: one line per arm and the totals."""
    lines = [f"expected time at --jobs {jobs}: {format_duration(est.total_s)} "
             f"(training {format_duration(est.train_s)}, evaluation {format_duration(est.eval_s)})"]  # fmt: skip
    for arm, row in est.per_arm.items():
        if row["runs"]:
            lines.append(
                f"  {arm}: {row['runs']} runs x {row['steps'] / row['runs']:,.0f} steps at "
                f"{row['steps_per_s']:,.0f} steps/s = {format_duration(row['train_s'])} of training, "
                f"{format_duration(row['eval_s'])} of evaluation"
            )
    if est.unmeasured:
        lines.append(f"  (no measured cost for {', '.join(est.unmeasured)}: the default figures)")
    return lines


class Progress:
    """Progress of a batch of tasks of known expected cost: ``line(k)`` after task ``k`` ends
    gives runs done / total, elapsed and the ETA (the remaining expected cost, scaled by the
    ratio of the elapsed time to the expected cost of the tasks done)."""

    def __init__(self, phase: str, expected_s: list[float], jobs: int = 1, clock=time.perf_counter) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        self.phase = phase
        self.expected_s = list(expected_s)
        self.jobs = jobs
        self.clock = clock
        self.start = clock()
        self.done: set[int] = set()

    def eta_s(self, elapsed: float) -> float:
        """Seconds left: the remaining expected cost shared by the jobs, at the pace so far."""
        total = sum(self.expected_s)
        done = sum(self.expected_s[i] for i in self.done)
        remaining = (total - done) / self.jobs
        if done <= 0 or elapsed <= 0:
            return remaining
        return remaining * elapsed / (done / self.jobs)

    def line(self, index: int, label: str = "") -> str:
        self.done.add(index)
        elapsed = self.clock() - self.start
        return (
            f"[{self.phase}] {len(self.done)}/{len(self.expected_s)} done"
            f"{' (' + label + ')' if label else ''}, elapsed {format_duration(elapsed)}, "
            f"ETA {format_duration(max(self.eta_s(elapsed), 0.0))}"
        )
