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
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from agents.config import HELD_OUT_SEED_BASE, STRESS_SEED_BASE
from agents.evaluation import Episode
from agents.rollouts import evaluate_batch, make_eval_vec_env
from agents.stats import IntervalEstimate, finite_columns, nan_estimate, stratified_bootstrap_ci
from hermies_env import full_env_id
from hermies_env.randomization import Randomization
from hermies_env.vehicle import FOUR_WHEEL

__all__ = ["METRICS", "EvalSet", "Group", "Metric", "aggregate", "evaluate_on_set", "evaluation_sets"]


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
    make_policy: PolicyFactory, eval_set: EvalSet, n_envs: int = 8, native: bool | None = None
) -> list[Episode] | None:
    """Every condition of ``eval_set`` with the policy, batched; ``None`` if the policy does not fit the env."""
    episodes: list[Episode] = []
    for group in eval_set.groups:
        probe = gym.make(full_env_id(group.env_id), **group.env_kwargs)
        try:
            policy = make_policy(probe)
        except ValueError:
            return None
        finally:
            probe.close()
        venv = make_eval_vec_env(group.env_id, min(n_envs, len(group.seeds)), native, **group.env_kwargs)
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
