"""Roll policies out on the environments and summarise their episode metrics.

A *policy* is anything with stable-baselines3's calling convention,
``predict(observation, state=None, episode_start=None, deterministic=True) ->
(action, state)``: a trained PPO model or a classical controller from
``controllers``. Controllers also have ``reset()``, called at every episode start.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np


class Policy(Protocol):
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True): ...


@dataclass
class Episode:
    """One evaluated episode: its metrics and, if recorded, its per-step trace."""

    seed: int | None
    metrics: dict[str, float]
    total_reward: float
    steps: int
    trace: dict[str, np.ndarray] = field(default_factory=dict)


TRACE_KEYS = (
    "time",
    "rotation_ratio",
    "ratio_error_pct",
    "pose",
    "torque",
    "friction_utilization",
    "wheel_distance",
)


def run_episode(
    policy: Policy,
    env: gym.Env,
    seed: int | None = None,
    record: bool = False,
    on_step: Callable[[dict[str, Any]], None] | None = None,
) -> Episode:
    """Run one episode of ``policy`` on ``env`` (deterministic actions).

    ``record`` keeps the per-step values of :data:`TRACE_KEYS` from ``info``;
    ``on_step(info)`` is called after every step (e.g. to log a controller's signals).
    """
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    state = None
    start = True
    total, steps = 0.0, 0
    rows: dict[str, list] = {k: [] for k in TRACE_KEYS} if record else {}
    while True:
        action, state = policy.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
        start = False
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        steps += 1
        if record:
            for k in TRACE_KEYS:
                rows[k].append(np.copy(info[k]))
        if on_step is not None:
            on_step(info)
        if terminated or truncated:
            break
    metrics = info.get("episode_metrics") or env.unwrapped.episode_metrics()
    trace = {k: np.asarray(v) for k, v in rows.items()}
    return Episode(seed, {k: float(v) for k, v in metrics.items()}, total, steps, trace)


#: Bootstrap replicates of :func:`mean_ci`.
MEAN_CI_REPS = 10_000


def mean_ci(values: Iterable[float], confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the mean and its percentile bootstrap interval over the episodes
    (``agents.stats.hierarchical_bootstrap_ci`` of one run, the episodes as its conditions,
    :data:`MEAN_CI_REPS` replicates, reproducible with ``seed``); NaNs (and infinities) are dropped.

    One value gives a degenerate interval (low = high = mean).
    """
    from agents.stats import hierarchical_bootstrap_ci

    x = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    est = hierarchical_bootstrap_ci(x[None, :], "mean", reps=MEAN_CI_REPS, confidence=confidence, seed=seed)
    return est.point, est.low, est.high


def summarize(episodes: list[Episode], confidence: float = 0.95) -> dict[str, dict[str, float]]:
    """Per metric: mean, CI bounds and the number of finite values."""
    keys = sorted({k for e in episodes for k in e.metrics})
    out = {}
    for k in keys:
        vals = [e.metrics.get(k, math.nan) for e in episodes]
        m, lo, hi = mean_ci(vals, confidence)
        out[k] = {"mean": m, "ci_low": lo, "ci_high": hi, "n": sum(math.isfinite(v) for v in vals)}
    return out
