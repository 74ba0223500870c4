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

Results: :func:`comparison_rows` (the IQM, mean and CVaR10 with their CIs, two-stage bootstrap
over training runs and conditions, of every policy, set and metric, and of the training runs),
:func:`paired_rows` (paired differences and probabilities of improvement), :func:`condition_rows`
(Table 3 condition by condition over the runs), :func:`episode_rows`, :func:`winners` (a
:func:`verdict` per set and metric: the lowest IQM and, against each other policy, whether the
paired difference's CI excludes zero),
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

from agents.config import HELD_OUT_SEED_BASE, STRESS_SEED_BASE, VALIDATION_SEED_BASE, tuned_controller_kwargs
from agents.evaluation import Episode
from agents.rollouts import evaluate_batch, make_eval_vec_env
from agents.stats import (
    IntervalEstimate,
    PerformanceProfile,
    adjusted_confidence,
    finite_columns,
    hierarchical_bootstrap_ci,
    nan_estimate,
    paired_difference_intervals,
    performance_profile,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from controllers import controller_class, controller_names
from hermies_env import full_env_id
from hermies_env.randomization import Randomization
from hermies_env.vehicle import FOUR_WHEEL

__all__ = [
    "EFFORT_METRICS",
    "EFFORT_TASK_LIMIT_PCT",
    "EXTRA_STATISTICS",
    "METRICS",
    "PROFILE_METRICS",
    "REFERENCES",
    "EvalSet",
    "Group",
    "Metric",
    "Scores",
    "aggregate",
    "classical_validation_rewards",
    "comparison_rows",
    "condition_rows",
    "episode_rows",
    "error_profile",
    "evaluate_on_set",
    "evaluation_sets",
    "format_cell",
    "markdown_report",
    "paired_row",
    "paired_rows",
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


def aggregate(
    scores: Scores, metric: str, reps: int = 10_000, seed: int = 0, statistic: str = "iqm"
) -> IntervalEstimate:
    """An aggregate of one metric (``statistic``: ``iqm``, ``mean`` or ``cvar10``, see
    :data:`agents.stats.STATISTICS`) with its 95 % two-stage bootstrap CI: whole training runs
    and whole conditions resampled (:func:`agents.stats.hierarchical_bootstrap_ci`; a classical
    controller's one run leaves the conditions). Conditions with a missing run are dropped."""
    if not scores.supported:
        return nan_estimate()
    s = finite_columns(scores.values[metric])
    if s.size == 0:
        return nan_estimate()
    return hierarchical_bootstrap_ci(s, statistic, reps=reps, seed=seed)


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
    stratified-bootstrap band (rliable's, conditions resampled too; conditions with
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
    weights), the references drawn beside that learner's curves; each with its tuned gains if any."""
    seeds = [VALIDATION_SEED_BASE + k for k in range(n_episodes)]
    out = {}
    for name in controller_names(compared=True, sensors=False) if names is None else names:
        cls, kwargs = controller_class(name), tuned_controller_kwargs(name)
        venv = make_eval_vec_env(env_id, len(seeds), **(env_kwargs or {}))
        try:
            out[name] = float(
                np.mean([e.total_reward for e in evaluate_batch(cls.from_env(venv, **kwargs), venv, seeds)])
            )
        finally:
            venv.close()
    return out


# ------------------------------------------------------------------ result rows
Row = dict[str, Any]
"""One aggregate (a line of ``comparison.json``/``.csv``): ``policy``, ``set``, ``metric``,
``iqm``, ``ci_low``, ``ci_high`` (None where not finite) and ``n`` (scores behind it, 0: unsupported);
then the mean and the tail with their CIs (:data:`EXTRA_STATISTICS`): ``mean``, ``mean_ci_low``,
``mean_ci_high``, ``cvar10``, ``cvar10_ci_low``, ``cvar10_ci_high``."""

#: The aggregates beside the IQM in every row: the mean, and the mean of the worst 10 % of the
#: episodes (the largest absolute errors), each with its interval.
EXTRA_STATISTICS = ("mean", "cvar10")

#: Training statistics of :func:`comparison_rows`: the ``set`` ``"training"``, metric ``training_{key}``.
TRAINING_KEYS = ("timesteps", "wall_clock_s", "steps_per_s")


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def result_row(
    policy: str,
    set_name: str,
    metric: str,
    est: IntervalEstimate,
    extra: dict[str, IntervalEstimate] | None = None,
) -> Row:
    """A :data:`Row`; ``extra``: the estimates of :data:`EXTRA_STATISTICS` (missing ones: None)."""
    row = {"policy": policy, "set": set_name, "metric": metric, "iqm": _finite(est.point),
           "ci_low": _finite(est.low), "ci_high": _finite(est.high), "n": int(est.n)}  # fmt: skip
    for name in EXTRA_STATISTICS:
        e = (extra or {}).get(name, nan_estimate())
        row.update(
            {name: _finite(e.point), f"{name}_ci_low": _finite(e.low), f"{name}_ci_high": _finite(e.high)}
        )
    return row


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
    statistics are the IQM and interval over the runs of that policy (rliable's bootstrap of
    the runs; none for a classical controller). Every row also has the mean and ``cvar10``
    with their intervals (:data:`EXTRA_STATISTICS`, the same bootstrap as the IQM's).
    """
    rows = []
    for policy in policies:
        for s in sets:
            sc = scores[(policy, s.name)]
            for m in METRICS:
                extra = {name: aggregate(sc, m.key, reps, statistic=name) for name in EXTRA_STATISTICS}
                rows.append(result_row(policy, s.name, m.key, aggregate(sc, m.key, reps), extra))
        mine = [r for r in runs if r.get("policy", r["variant"]) == policy]
        for key in TRAINING_KEYS:
            vals = np.array([[r[key]] for r in mine], dtype=float)  # (runs, 1)
            est, extra = nan_estimate(), {}
            if vals.size:
                est = stratified_bootstrap_ci(vals, reps=reps, task_bootstrap=False)
                extra = {name: hierarchical_bootstrap_ci(vals, name, reps=reps) for name in EXTRA_STATISTICS}
            rows.append(result_row(policy, "training", f"training_{key}", est, extra))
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


def condition_rows(
    scores: dict[tuple[str, str], Scores], eval_set: EvalSet, reps: int = 10_000
) -> list[dict[str, Any]]:
    """Each condition of ``eval_set`` on its own (``conditions.json``; Table 3's four): per policy and
    metric the mean over the training runs with its 95 % bootstrap CI over the runs (one run, a
    classical controller: its value)."""
    out = []
    for (policy, set_name), sc in sorted(scores.items()):
        if set_name != eval_set.name or not sc.supported:
            continue
        for j, label in enumerate(eval_set.labels):
            for m in METRICS:
                col = sc.values[m.key][:, [j]]
                col = col[np.isfinite(col[:, 0])]
                est = hierarchical_bootstrap_ci(col, "mean", reps=reps) if col.size else nan_estimate()
                out.append({"policy": policy, "set": set_name, "condition": label, "metric": m.key,
                            "mean": _finite(est.point), "ci_low": _finite(est.low),
                            "ci_high": _finite(est.high), "n": int(est.n)})  # fmt: skip
    return out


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


def format_cell(row: Row, statistic: str = "iqm") -> str:
    """``IQM [low, high]`` (``statistic``: ``iqm``, ``mean`` or ``cvar10``, the keys of a
    :data:`Row`), or ``unsupported`` for a row without scores."""
    if row["n"] == 0:
        return "unsupported"
    m = row["metric"]
    point, low, high = (("iqm", "ci_low", "ci_high") if statistic == "iqm"
                        else (statistic, f"{statistic}_ci_low", f"{statistic}_ci_high"))  # fmt: skip
    return f"{format_value(row[point], m)} [{format_value(row[low], m)}, {format_value(row[high], m)}]"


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


#: The references every policy is paired against in the report: the report's controller through
#: the learners' interface and the best classical controller (the sensor group's).
REFERENCES = ("force-md", "force_heading-md-s")

PairRow = dict[str, Any]
"""One paired comparison (a line of ``paired.json``): ``set``, ``metric``, ``policy``,
``baseline``; ``diff``, ``diff_ci_low``, ``diff_ci_high``: IQM of ``policy`` minus IQM of
``baseline`` on their shared conditions, 95 % paired two-stage bootstrap CI;
``adjusted_confidence``, ``diff_adj_ci_low``, ``diff_adj_ci_high``: the same at the Bonferroni
level over the ``n_pairs`` pairs of that set and metric; ``p_lower``, ``p_lower_ci_low``,
``p_lower_ci_high``: rliable's probability of improvement (here: that a run of ``policy`` has a
lower error than one of ``baseline`` on a condition) with its 95 % CI; ``n``: shared conditions."""


def _candidates(rows: Sequence[Row], set_name: str, metric: str, moving: set[str] | None) -> list[Row]:
    """The rows with a score of ``metric`` on ``set_name``, lowest IQM first (for the
    :data:`EFFORT_METRICS`, only the ``moving`` policies)."""
    cand = [
        r for r in rows
        if r["set"] == set_name and r["metric"] == metric and r["n"] > 0 and r["iqm"] is not None
        and (metric not in EFFORT_METRICS or moving is None or r["policy"] in moving)
    ]  # fmt: skip
    return sorted(cand, key=lambda r: r["iqm"])


def _pairs(cand: Sequence[Row], references: Sequence[str]) -> list[tuple[str, str]]:
    """The lowest against each other candidate, and every candidate against each reference."""
    names = [r["policy"] for r in cand]
    pairs = [(names[0], other) for other in names[1:]]
    pairs += [(p, ref) for ref in references if ref in names for p in names if p != ref]
    seen: set[frozenset[str]] = set()
    return [pr for pr in pairs if not (frozenset(pr) in seen or seen.add(frozenset(pr)))]


def paired_row(a: Scores, b: Scores, metric: str, n_pairs: int, reps: int = 10_000, seed: int = 0) -> PairRow:
    """A :data:`PairRow` of ``a`` against ``b`` on the conditions where every run of both has a value."""
    va, vb = a.values[metric], b.values[metric]
    shared = np.all(np.isfinite(va), axis=0) & np.all(np.isfinite(vb), axis=0)
    x, y = va[:, shared], vb[:, shared]
    level = adjusted_confidence(0.95, n_pairs)
    diff, adj = paired_difference_intervals(x, y, (0.95, level), "iqm", reps, seed)
    poi = probability_of_improvement(x, y, lower_is_better=True, reps=reps, seed=seed)
    return {"set": a.set, "metric": metric, "policy": a.policy, "baseline": b.policy,
            "diff": diff.point, "diff_ci_low": diff.low, "diff_ci_high": diff.high,
            "adjusted_confidence": level, "diff_adj_ci_low": adj.low, "diff_adj_ci_high": adj.high,
            "p_lower": poi.point, "p_lower_ci_low": poi.low, "p_lower_ci_high": poi.high,
            "n": int(shared.sum()), "n_pairs": n_pairs}  # fmt: skip


def paired_rows(
    rows: Sequence[Row],
    scores: dict[tuple[str, str], Scores],
    sets: Sequence[EvalSet],
    references: Sequence[str] = REFERENCES,
    reps: int = 10_000,
) -> list[PairRow]:
    """Per set and metric, the paired comparisons the report states (``paired.json``): the policy
    with the lowest IQM against every other, and every policy against each of ``references``
    (those compared). Their CIs are also given at the Bonferroni level over that set's and
    metric's pairs."""
    out = []
    for s in sets:
        moving = moving_policies(rows, s.name)
        for m in METRICS:
            cand = _candidates(rows, s.name, m.key, moving)
            pairs = _pairs(cand, references) if cand else []
            for a, b in pairs:
                out.append(paired_row(scores[(a, s.name)], scores[(b, s.name)], m.key, len(pairs), reps))
    return out


def _pair_index(paired: Sequence[PairRow]) -> dict[tuple[str, str, str, str], PairRow]:
    """Each pair under both orders (the reversed one with the difference negated)."""
    index = {}
    for p in paired:
        index[(p["set"], p["metric"], p["policy"], p["baseline"])] = p
        index[(p["set"], p["metric"], p["baseline"], p["policy"])] = _reversed(p)
    return index


def _reversed(p: PairRow) -> PairRow:
    return {**p, "policy": p["baseline"], "baseline": p["policy"], "diff": -p["diff"],
            "diff_ci_low": -p["diff_ci_high"], "diff_ci_high": -p["diff_ci_low"],
            "diff_adj_ci_low": -p["diff_adj_ci_high"], "diff_adj_ci_high": -p["diff_adj_ci_low"],
            "p_lower": 1.0 - p["p_lower"], "p_lower_ci_low": 1.0 - p["p_lower_ci_high"],
            "p_lower_ci_high": 1.0 - p["p_lower_ci_low"]}  # fmt: skip


def format_pair(p: PairRow, metric: str) -> str:
    """``diff [low, high], P(lower) p [low, high]`` of a :data:`PairRow`."""
    f = lambda x: format_value(x, metric)  # noqa: E731
    return (
        f"{f(p['diff'])} [{f(p['diff_ci_low'])}, {f(p['diff_ci_high'])}], "
        f"P(lower) {p['p_lower']:.2f} [{p['p_lower_ci_low']:.2f}, {p['p_lower_ci_high']:.2f}]"
    )


def verdict(
    rows: Sequence[Row], set_name: str, metric: Metric, moving: set[str], paired: Sequence[PairRow] = ()
) -> str | None:
    """One Markdown bullet: the lowest IQM of ``metric`` on ``set_name``, and against each other
    policy whether the paired IQM difference's 95 % CI (``paired``, :func:`paired_rows`)
    excludes zero (ahead) or not (tied), and whether it still does at the Bonferroni level;
    None if no policy has a score there.

    For the :data:`EFFORT_METRICS` only the ``moving`` policies count (the others are named).
    """
    every = _candidates(rows, set_name, metric.key, None)
    cand = _candidates(rows, set_name, metric.key, moving)
    note = ""
    dropped = sorted({r["policy"] for r in every} - {r["policy"] for r in cand})
    if dropped:
        note = (
            f" (not counted: {_policy_list(dropped)}, which miss the motion by more than "
            f"{EFFORT_TASK_LIMIT_PCT:.0f} %)"
        )
    if not cand:
        return None
    best, rest = cand[0], cand[1:]
    head = f"- **{set_name}**, {metric.label}:"
    if not rest:
        return f"{head} only `{best['policy']}` counts here ({format_cell(best)}){note}."
    index = _pair_index(paired)
    ahead, lost, tied, m, evidence = [], [], [], 0, ""
    for r in rest:
        p = index.get((set_name, metric.key, best["policy"], r["policy"]))
        if p is None or not p["diff_ci_high"] < 0:
            tied.append(r["policy"])
            continue
        evidence = evidence or f" (the nearest, `{r['policy']}`: {format_pair(p, metric.key)})"
        ahead.append(r["policy"])
        lost += [] if p["diff_adj_ci_high"] < 0 else [r["policy"]]
        m = p["n_pairs"]
    parts = [f"ahead of {_policy_list(ahead)}{evidence}"] if ahead else []
    if tied:
        parts.append(f"not separated from {_policy_list(tied)} (paired 95 % CI of the difference holds 0)")
    if ahead:
        parts.append(
            f"at the Bonferroni level over {m} pairs "
            + (f"not ahead of {_policy_list(lost)}" if lost else "all of these hold")
        )
    return f"{head} `{best['policy']}` lowest ({format_cell(best)}); {'; '.join(parts)}{note}."


def winners(rows: Sequence[Row], sets: Sequence[EvalSet], paired: Sequence[PairRow] = ()) -> list[str]:
    """Who wins where: a :func:`verdict` per set and metric, decided by the paired differences."""
    lines = []
    for s in sets:
        moving = moving_policies(rows, s.name)
        for m in METRICS:
            line = verdict(rows, s.name, m, moving, paired)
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
    lines += ["", "Mean / mean of the worst 10 % of runs x conditions (CVaR), each [95 % CI]:", "",
              lines[2], lines[3]]  # fmt: skip
    for p in policies:
        cells = [index[(p, s.name, m.key)] for m in METRICS]
        lines.append(
            f"| `{p}` | " + " | ".join(f"{format_cell(c, 'mean')} / {format_cell(c, 'cvar10')}"
                                       if c["n"] else "unsupported" for c in cells) + " |"
        )  # fmt: skip
    return [*lines, ""]


def _condition_tables(policies: Sequence[str], conditions: Sequence[dict[str, Any]], s: EvalSet) -> list[str]:
    """``s``'s conditions one by one (Table 3's): the mean over the training runs [95 % CI over runs]."""
    index = {(c["policy"], c["condition"], c["metric"]): c for c in conditions if c["set"] == s.name}
    out = [f"## {s.name}: {s.description}, each condition over the training runs", "",
           "Mean over the runs [95 % bootstrap CI over the runs]; a classical controller: its one run.", ""]  # fmt: skip
    for label in s.labels:
        out += [f"### {label}", "", "| policy | " + " | ".join(_metric_header(m) for m in METRICS) + " |",
                "|---" * (len(METRICS) + 1) + "|"]  # fmt: skip
        for p in policies:
            cells = [index.get((p, label, m.key)) for m in METRICS]
            out.append(f"| `{p}` | " + " | ".join(_condition_cell(c) for c in cells) + " |")
        out.append("")
    return out


def _condition_cell(c: dict[str, Any] | None) -> str:
    """``mean [low, high]`` over the runs; one run: its value; ``unsupported`` without one."""
    if c is None or c["n"] == 0:
        return "unsupported"
    f = lambda x: format_value(x, c["metric"])  # noqa: E731
    return f(c["mean"]) if c["n"] == 1 else f"{f(c['mean'])} [{f(c['ci_low'])}, {f(c['ci_high'])}]"


def _paired_section(
    policies: Sequence[str], paired: Sequence[PairRow], sets: Sequence[EvalSet], references: Sequence[str]
) -> list[str]:
    """Per set and metric, every policy against each reference: the paired IQM difference (policy
    minus reference, on the shared conditions) and the probability of a lower error."""
    index = _pair_index(paired)
    out = ["## Paired against the references", "",
           "IQM of the policy minus the reference's on the shared conditions [95 % paired two-stage "
           "bootstrap CI: conditions drawn once for both, runs within each], and P(lower): rliable's "
           "probability of improvement (that a run of the policy has the lower error on a condition) "
           "[95 % CI]. A difference whose CI excludes 0 is marked *; ** if it also excludes 0 at the "
           "Bonferroni level over that table's pairs (given in its heading).", ""]  # fmt: skip
    for s in sets:
        for m in METRICS:
            here = [p for p in paired if p["set"] == s.name and p["metric"] == m.key]
            refs = [r for r in references if any(r in (p["policy"], p["baseline"]) for p in here)]
            if not refs:
                continue
            involved = {x for p in here for x in (p["policy"], p["baseline"])}
            names = [p for p in policies if p in involved]
            out += [f"### {s.name}, {m.label} ({here[0]['n_pairs']} pairs: Bonferroni level "
                    f"{100 * here[0]['adjusted_confidence']:.2f} %)", "",
                    "| policy | " + " | ".join(f"minus `{r}`" for r in refs) + " |",
                    "|---" * (len(refs) + 1) + "|"]  # fmt: skip
            for name in names:
                cells = []
                for r in refs:
                    p = index.get((s.name, m.key, name, r)) if name != r else None
                    cells.append("-" if p is None else format_pair(p, m.key) + _stars(p))
                out.append(f"| `{name}` | " + " | ".join(cells) + " |")
            out.append("")
    return out


def _stars(p: PairRow) -> str:
    excludes = lambda lo, hi: lo > 0 or hi < 0  # noqa: E731
    if excludes(p["diff_adj_ci_low"], p["diff_adj_ci_high"]):
        return " **"
    return " *" if excludes(p["diff_ci_low"], p["diff_ci_high"]) else ""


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
    paired: Sequence[PairRow] = (),
    conditions: Sequence[dict[str, Any]] = (),
    references: Sequence[str] = REFERENCES,
) -> str:
    """``comparison.md``: a table per set (``table3``: a table per condition from ``conditions``,
    :func:`condition_rows`, when given), the training table, who wins where (decided by the
    ``paired`` differences, :func:`paired_rows`), the paired tables against ``references`` and
    the ``budget`` text."""
    index = {(r["policy"], r["set"], r["metric"]): r for r in rows}
    out = [
        "# PPO against the report's controller",
        "",
        f"IQM [95 % CI] over {n_seeds} training seeds x the conditions of each set (a classical "
        "controller is one deterministic run). The CI is a two-stage bootstrap: whole training runs "
        "and whole conditions resampled. Signed errors are taken as absolute values; lower is better "
        "everywhere.",
        "",
    ]
    for s in sets:
        by_condition = s.name == "table3" and any(c["set"] == s.name for c in conditions)
        out += _condition_tables(policies, conditions, s) if by_condition else _set_table(policies, index, s)
    out += _training_section(policies, index, runs, wall_s)
    out += ["## Who wins where", "",
            "The lowest IQM, and against each other policy the paired IQM difference on the shared "
            "conditions [95 % CI], P(lower) [95 % CI]: ahead where the difference's CI excludes 0.", "",
            *winners(rows, sets, paired), ""]  # fmt: skip
    if paired:
        out += _paired_section(policies, paired, sets, references)
    out += ["## Budget", "", budget, ""]
    return "\n".join(out)
