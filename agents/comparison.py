"""The learning comparison's data: evaluation sets, rollouts of every policy on them, aggregates.

Sets (:func:`evaluation_sets`):

| name | conditions |
|---|---|
| ``table3`` | the report's Table 3: experiment 1 (120 deg about (2 m, 2 m)) and 2 (10 ft at 30 deg), each in both directions. Table 3's eight cases are these four conditions run with force control off and on; here the policy is the column, so each policy runs the four |
| ``held_out`` | ``HermiesRandom-v0`` (the training distribution), seeds 2,000,000 + k: never used in training (``1000 S + i``) nor validation (1,000,000 + k) |
| ``stress_mu`` | friction 0.25-0.45 (training 0.5-1.0) |
| ``stress_payload`` | payload 250-350 kg at 0.35-0.5 m forward (training 0-200 kg within +-0.3 m) |
| ``stress_radius`` | per-wheel rolling-radius error within +-3 % (training +-1 %) |
| ``stress_4wd`` | the four-wheel vehicle, training ranges: only policies built for 4 wheels (the classical controllers) |

Metrics (:data:`METRICS`), per episode: the absolute rotation-ratio error and the
absolute true rotation (or distance) error, in percent of the plan; the final
position error (m); the peak friction utilisation; the RMS torque (N*m). Signed
errors enter the statistics as absolute values, so lower is better for all five.

Results: :func:`comparison_rows` (the IQM and CI of every policy, set and metric, and of
the training runs), :func:`episode_rows`, :func:`winners` (a :func:`verdict` per set and
metric: the lowest IQM and whether its CI separates it from the next),
:func:`markdown_report` (``comparison.md``) and :func:`error_profile` (rliable's performance
profile of an error, :data:`PROFILE_METRICS`: the fraction of runs x conditions with an
absolute error at most ``tau``, on the thresholds of :func:`profile_thresholds`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from agents.config import HELD_OUT_SEED_BASE, STRESS_SEED_BASE, VALIDATION_SEED_BASE
from agents.evaluation import Episode
from agents.rollouts import evaluate_batch, make_eval_vec_env
from agents.stats import (
    IntervalEstimate,
    PerformanceProfile,
    finite_columns,
    nan_estimate,
    performance_profile,
    stratified_bootstrap_ci,
)
from controllers import controller_class, controller_names
from hermies_env import full_env_id
from hermies_env.randomization import Randomization
from hermies_env.vehicle import FOUR_WHEEL

__all__ = [
    "EFFORT_METRICS",
    "EFFORT_TASK_LIMIT_PCT",
    "METRICS",
    "PROFILE_METRICS",
    "EvalSet",
    "Group",
    "Metric",
    "Scores",
    "aggregate",
    "classical_validation_rewards",
    "comparison_rows",
    "episode_rows",
    "error_profile",
    "evaluate_on_set",
    "evaluation_sets",
    "format_cell",
    "markdown_report",
    "profile_thresholds",
    "verdict",
    "winners",
]


@dataclass(frozen=True)
class Metric:
    key: str
    """Key of ``info["episode_metrics"]``."""
    label: str
    unit: str
    absolute: bool
    """Take the absolute value (a signed error)."""

    def value(self, metrics: dict[str, float]) -> float:
        v = float(metrics.get(self.key, math.nan))
        return abs(v) if self.absolute else v


METRICS: tuple[Metric, ...] = (
    Metric("ratio_error_pct", "abs. rotation-ratio error", "%", True),
    Metric("rotation_error_pct", "abs. true rotation/distance error", "%", True),
    Metric("final_position_error_m", "final position error", "m", False),
    Metric("peak_friction_utilization", "peak friction utilisation", "", False),
    Metric("rms_torque", "RMS torque", "N m", False),
)


@dataclass(frozen=True)
class Group:
    """Episodes of one env configuration: ``env_id`` with ``env_kwargs``, one per seed."""

    env_id: str
    env_kwargs: dict[str, Any]
    seeds: tuple[int, ...]
    labels: tuple[str, ...]


@dataclass(frozen=True)
class EvalSet:
    name: str
    description: str
    groups: tuple[Group, ...]
    n_wheels: int = 2

    @property
    def labels(self) -> list[str]:
        return [label for g in self.groups for label in g.labels]

    @property
    def size(self) -> int:
        return sum(len(g.seeds) for g in self.groups)


#: Stress ranges, outside the training ranges of :class:`Randomization`.
STRESS_RANGES: dict[str, dict[str, Any]] = {
    "stress_mu": {"mu": (0.25, 0.45)},
    "stress_payload": {"payload_mass": (250.0, 350.0), "payload_offset_x": (0.35, 0.5)},
    "stress_radius": {"radius_error": (-0.03, 0.03)},
}


def evaluation_sets(n_held_out: int = 50, n_stress: int = 15) -> list[EvalSet]:
    """The comparison's sets (see the module docstring); ``n_held_out``, ``n_stress`` episodes each."""
    if n_held_out < 1 or n_stress < 1:
        raise ValueError(f"n_held_out and n_stress must be >= 1, got {n_held_out}, {n_stress}")
    table3 = tuple(
        Group(env_id, {"direction": d}, (0,), (f"exp{exp} {'positive' if d > 0 else 'negative'}",))
        for exp, env_id in ((1, "HermiesRotate-v0"), (2, "HermiesTranslate-v0"))
        for d in (1, -1)
    )
    held = tuple(HELD_OUT_SEED_BASE + k for k in range(n_held_out))
    sets = [
        EvalSet("table3", "Table 3 of the report (4 conditions: 2 experiments x 2 directions)", table3),
        EvalSet(
            "held_out",
            f"{n_held_out} randomised conditions of HermiesRandom-v0 from unseen seeds",
            (Group("HermiesRandom-v0", {}, held, tuple(f"seed {s}" for s in held)),),
        ),
    ]
    descriptions = {
        "stress_mu": "friction 0.25-0.45 (training 0.5-1.0)",
        "stress_payload": "payload 250-350 kg, 0.35-0.5 m forward (training 0-200 kg, +-0.3 m)",
        "stress_radius": "wheel-radius error +-3 % (training +-1 %)",
    }
    for k, (name, ranges) in enumerate(STRESS_RANGES.items()):
        seeds = tuple(STRESS_SEED_BASE + 10_000 * k + j for j in range(n_stress))
        sets.append(
            EvalSet(
                name,
                descriptions[name],
                (
                    Group(
                        "HermiesRandom-v0",
                        {"randomization": Randomization(**ranges)},
                        seeds,
                        tuple(map(str, seeds)),
                    ),
                ),
            )
        )
    seeds = tuple(STRESS_SEED_BASE + 90_000 + j for j in range(n_stress))
    sets.append(
        EvalSet(
            "stress_4wd",
            "the four-wheel vehicle (training ranges); 2-wheel policies cannot act on it",
            (Group("HermiesRandom-v0", {"vehicle": FOUR_WHEEL}, seeds, tuple(map(str, seeds))),),
            n_wheels=4,
        )
    )
    return sets


PolicyFactory = Callable[[gym.Env], Any]
"""Builds a policy for an env (e.g. ``lambda env: load_policy(path, env)``); raises ``ValueError``
when the policy cannot act on that env."""


def evaluate_on_set(
    make_policy: PolicyFactory,
    eval_set: EvalSet,
    n_envs: int = 8,
    native: bool | None = None,
    interface: dict[str, Any] | None = None,
) -> list[Episode] | None:
    """Every condition of ``eval_set`` with the policy, batched; ``None`` if the policy does not fit the env.

    ``interface``: the env kwargs of the policy's observations and actions (e.g. ``action_mode``,
    ``wheel_driver_hz``), added to every condition's."""
    episodes: list[Episode] = []
    for group in eval_set.groups:
        kwargs = {**group.env_kwargs, **(interface or {})}
        probe = gym.make(full_env_id(group.env_id), **kwargs)
        try:
            policy = make_policy(probe)
        except ValueError:
            return None
        finally:
            probe.close()
        venv = make_eval_vec_env(group.env_id, min(n_envs, len(group.seeds)), native, **kwargs)
        try:
            episodes.extend(evaluate_batch(policy, venv, group.seeds))
        finally:
            venv.close()
    return episodes


@dataclass
class Scores:
    """Per metric, a ``(n_runs, n_conditions)`` matrix of one policy on one set (empty: unsupported)."""

    policy: str
    set: str
    runs: list[int] = field(default_factory=list)
    values: dict[str, np.ndarray] = field(default_factory=dict)
    rewards: np.ndarray | None = None

    @classmethod
    def from_runs(
        cls, policy: str, set_name: str, runs: Sequence[tuple[int, list[Episode] | None]]
    ) -> Scores:
        ok = [(r, eps) for r, eps in runs if eps is not None]
        s = cls(policy, set_name, [r for r, _ in ok])
        for m in METRICS:
            s.values[m.key] = np.array([[m.value(e.metrics) for e in eps] for _, eps in ok], dtype=float)
        s.rewards = np.array([[e.total_reward for e in eps] for _, eps in ok], dtype=float)
        return s

    @property
    def supported(self) -> bool:
        return bool(self.runs)


def aggregate(scores: Scores, metric: str, reps: int = 10_000, seed: int = 0) -> IntervalEstimate:
    """IQM and 95 % stratified-bootstrap CI of one metric (conditions with a missing run dropped)."""
    if not scores.supported:
        return nan_estimate()
    s = finite_columns(scores.values[metric])
    if s.size == 0:
        return nan_estimate()
    return stratified_bootstrap_ci(s, reps=reps, task_bootstrap=True, seed=seed)


#: The errors drawn as performance profiles. The effort metrics are left out: a policy that does
#: not drive the plan uses the least friction and torque (see :data:`EFFORT_METRICS`).
PROFILE_METRICS = ("ratio_error_pct", "rotation_error_pct", "final_position_error_m")


def profile_thresholds(scores: Iterable[Scores], metric: str, n: int = 200) -> np.ndarray:
    """``n`` thresholds, evenly spaced on a log scale from the smallest positive to the largest
    finite absolute value of ``metric`` over ``scores`` (one axis for every policy and set);
    ``[0, 1]`` divided evenly when no value is positive."""
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    v = np.abs(np.concatenate([s.values[metric].ravel() for s in scores if s.supported] or [np.empty(0)]))
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return np.linspace(0.0, 1.0, n)
    return np.geomspace(v.min(), v.max(), n)


def error_profile(
    scores: Scores, metric: str, tau: np.ndarray, reps: int = 2_000, seed: int = 0
) -> PerformanceProfile | None:
    """Fraction of runs x conditions whose absolute ``metric`` is at most each ``tau``, with its 95 %
    stratified-bootstrap band (conditions resampled too, as in :func:`aggregate`; conditions with
    a missing run dropped); None for an unsupported policy or no finite score."""
    if not scores.supported:
        return None
    s = finite_columns(np.abs(scores.values[metric]))
    if s.size == 0:
        return None
    return performance_profile(s, tau, lower_is_better=True, reps=reps, task_bootstrap=True, seed=seed)


def classical_validation_rewards(
    env_id: str,
    n_episodes: int,
    env_kwargs: dict[str, Any] | None = None,
    names: Sequence[str] | None = None,
) -> dict[str, float]:
    """Mean reward of each classical controller ``names`` (default: the registry's compared ones
    without sensors, ``independent`` and ``force``) on the first ``n_episodes`` validation seeds of
    ``env_id`` with ``env_kwargs`` (a learner's training kwargs: its interface and reward
    weights), the references drawn beside that learner's curves."""
    seeds = [VALIDATION_SEED_BASE + k for k in range(n_episodes)]
    out = {}
    for name in controller_names(compared=True, sensors=False) if names is None else names:
        cls = controller_class(name)
        venv = make_eval_vec_env(env_id, len(seeds), **(env_kwargs or {}))
        try:
            out[name] = float(
                np.mean([e.total_reward for e in evaluate_batch(cls.from_env(venv), venv, seeds)])
            )
        finally:
            venv.close()
    return out


# ------------------------------------------------------------------ result rows
Row = dict[str, Any]
"""One aggregate (a line of ``comparison.json``/``.csv``): ``policy``, ``set``, ``metric``,
``iqm``, ``ci_low``, ``ci_high`` (None where not finite) and ``n`` (scores behind it, 0: unsupported)."""

#: Training statistics of :func:`comparison_rows`: the ``set`` ``"training"``, metric ``training_{key}``.
TRAINING_KEYS = ("timesteps", "wall_clock_s", "steps_per_s")


def result_row(policy: str, set_name: str, metric: str, est: IntervalEstimate) -> Row:
    def finite(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {"policy": policy, "set": set_name, "metric": metric, "iqm": finite(est.point),
            "ci_low": finite(est.low), "ci_high": finite(est.high), "n": int(est.n)}  # fmt: skip


def comparison_rows(
    policies: Sequence[str],
    scores: dict[tuple[str, str], Scores],
    sets: Sequence[EvalSet],
    runs: Sequence[dict[str, Any]],
    reps: int = 10_000,
) -> list[Row]:
    """Per policy: a row per set and metric (:func:`aggregate`), then its training statistics.

    ``scores[(policy, set_name)]`` holds every policy on every set; ``runs`` are the
    training runs (``policy``, else ``variant``, and the :data:`TRAINING_KEYS`), whose
    statistics are the IQM and interval over the runs of that policy (none for a classical
    controller).
    """
    rows = []
    for policy in policies:
        for s in sets:
            for m in METRICS:
                rows.append(
                    result_row(policy, s.name, m.key, aggregate(scores[(policy, s.name)], m.key, reps))
                )
        mine = [r for r in runs if r.get("policy", r["variant"]) == policy]
        for key in TRAINING_KEYS:
            vals = np.array([[r[key]] for r in mine], dtype=float)  # (runs, 1)
            est = (
                stratified_bootstrap_ci(vals, reps=reps, task_bootstrap=False)
                if vals.size
                else nan_estimate()
            )
            rows.append(result_row(policy, "training", f"training_{key}", est))
    return rows


def episode_rows(scores: dict[tuple[str, str], Scores], sets: Sequence[EvalSet]) -> list[dict[str, Any]]:
    """Every episode (``episodes.csv``): policy, run, set, condition, reward and each metric."""
    rows = []
    for (policy, set_name), sc in sorted(scores.items()):
        labels = next(s.labels for s in sets if s.name == set_name)
        for i, run in enumerate(sc.runs):
            for j, label in enumerate(labels):
                row = {"policy": policy, "run": run, "set": set_name, "condition": label,
                       "reward": float(sc.rewards[i, j])}  # fmt: skip
                row.update({m.key: float(sc.values[m.key][i, j]) for m in METRICS})
                rows.append(row)
    return rows


def format_value(x: float | None, metric: str) -> str:
    """``x`` with the digits its metric deserves (``-`` for None)."""
    if x is None:
        return "-"
    if metric.endswith("_m") or "utilization" in metric:
        return f"{x:.3f}"
    if metric.startswith("training_timesteps"):
        return f"{x:,.0f}"
    if abs(x) >= 100:
        return f"{x:.0f}"
    return f"{x:.2f}"


def format_cell(row: Row) -> str:
    """``IQM [low, high]``, or ``unsupported`` for a row without scores."""
    if row["n"] == 0:
        return "unsupported"
    m = row["metric"]
    return (
        f"{format_value(row['iqm'], m)} [{format_value(row['ci_low'], m)}, {format_value(row['ci_high'], m)}]"
    )


# --------------------------------------------------------------------- verdicts
#: Friction use and torque only mean something for a policy that drives the plan: a policy
#: whose IQM true rotation/distance error exceeds this (%) is left out of those two verdicts.
EFFORT_TASK_LIMIT_PCT = 25.0
EFFORT_METRICS = ("peak_friction_utilization", "rms_torque")


def moving_policies(rows: Sequence[Row], set_name: str) -> set[str]:
    """The policies whose IQM true rotation/distance error on ``set_name`` is below
    :data:`EFFORT_TASK_LIMIT_PCT`: those that drive the plan."""
    return {
        r["policy"]
        for r in rows
        if r["set"] == set_name and r["metric"] == "rotation_error_pct" and r["iqm"] is not None
        and r["iqm"] < EFFORT_TASK_LIMIT_PCT
    }  # fmt: skip


def _policy_list(policies: Sequence[str]) -> str:
    return ", ".join(f"`{p}`" for p in policies)


def verdict(rows: Sequence[Row], set_name: str, metric: Metric, moving: set[str]) -> str | None:
    """One Markdown bullet: the lowest IQM of ``metric`` on ``set_name``, and whether its CI
    separates it from the next; None if no policy has a score there.

    For the :data:`EFFORT_METRICS` only the ``moving`` policies count (the others are named).
    """
    cand = [
        r for r in rows
        if r["set"] == set_name and r["metric"] == metric.key and r["n"] > 0 and r["iqm"] is not None
    ]  # fmt: skip
    note = ""
    if metric.key in EFFORT_METRICS:
        dropped = sorted({r["policy"] for r in cand} - moving)
        cand = [r for r in cand if r["policy"] in moving]
        if dropped:
            note = (
                f" (not counted: {_policy_list(dropped)}, which miss the motion by more than "
                f"{EFFORT_TASK_LIMIT_PCT:.0f} %)"
            )
    if not cand:
        return None
    cand.sort(key=lambda r: r["iqm"])
    best, rest = cand[0], cand[1:]
    head = f"- **{set_name}**, {metric.label}:"
    if not rest:
        return f"{head} only `{best['policy']}` counts here ({format_cell(best)}){note}."
    tied = [r["policy"] for r in rest if r["ci_low"] is not None and r["ci_low"] <= best["ci_high"]]
    ranking = (
        f"tied within the 95 % CIs with {_policy_list(tied)}"
        if tied
        else f"ahead of `{rest[0]['policy']}` ({format_cell(rest[0])}) with separated CIs"
    )
    return f"{head} `{best['policy']}` lowest ({format_cell(best)}), {ranking}{note}."


def winners(rows: Sequence[Row], sets: Sequence[EvalSet]) -> list[str]:
    """Who wins where: a :func:`verdict` per set and metric."""
    lines = []
    for s in sets:
        moving = moving_policies(rows, s.name)
        for m in METRICS:
            line = verdict(rows, s.name, m, moving)
            if line is not None:
                lines.append(line)
    return lines


# --------------------------------------------------------------------- markdown
def _metric_header(m: Metric) -> str:
    return f"{m.label}{f' ({m.unit})' if m.unit else ''}"


def _set_table(policies: Sequence[str], index: dict[tuple[str, str, str], Row], s: EvalSet) -> list[str]:
    lines = [
        f"## {s.name}: {s.description} ({s.size} conditions)",
        "",
        "| policy | " + " | ".join(_metric_header(m) for m in METRICS) + " |",
        "|---" * (len(METRICS) + 1) + "|",
    ]
    for p in policies:
        lines.append(
            f"| `{p}` | " + " | ".join(format_cell(index[(p, s.name, m.key)]) for m in METRICS) + " |"
        )
    return [*lines, ""]


def _training_section(
    policies: Sequence[str],
    index: dict[tuple[str, str, str], Row],
    runs: Sequence[dict[str, Any]],
    wall_s: float,
) -> list[str]:
    lines = [
        "## Training",
        "",
        "| policy | steps per run | wall-clock per run (s) | env steps/s end to end |",
        "|---|---|---|---|",
    ]
    for p in policies:
        cells = [index[(p, "training", f"training_{k}")] for k in TRAINING_KEYS]
        lines.append(f"| `{p}` | " + " | ".join("-" if c["n"] == 0 else format_cell(c) for c in cells) + " |")
    total_steps = sum(r["timesteps"] for r in runs)
    total_train = sum(r["wall_clock_s"] for r in runs)
    return [
        *lines,
        "",
        f"Training throughput: {total_steps:,} environment steps in {total_train:.0f} s of training runs "
        f"= {total_steps / max(total_train, 1e-9):.0f} steps/s end to end (evaluation during training included). "
        f"Whole comparison: {wall_s:.0f} s wall-clock.",
        "",
    ]


def markdown_report(
    policies: Sequence[str],
    rows: Sequence[Row],
    sets: Sequence[EvalSet],
    runs: Sequence[dict[str, Any]],
    n_seeds: int,
    wall_s: float,
    budget: str,
) -> str:
    """``comparison.md``: a table per set, the training table, who wins where and the ``budget`` text."""
    index = {(r["policy"], r["set"], r["metric"]): r for r in rows}
    out = [
        "# PPO against the report's controller",
        "",
        f"IQM [95 % stratified-bootstrap CI] over {n_seeds} training seeds x the conditions of each set "
        "(a classical controller is one deterministic run). Signed errors are taken as absolute values; "
        "lower is better everywhere.",
        "",
    ]
    for s in sets:
        out += _set_table(policies, index, s)
    out += _training_section(policies, index, runs, wall_s)
    out += ["## Who wins where", "", *winners(rows, sets), "", "## Budget", "", budget, ""]
    return "\n".join(out)
