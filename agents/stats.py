"""Aggregate scores over runs and conditions: the interquartile mean and its stratified-bootstrap CI.

This is the method of rliable (Agarwal et al., "Deep Reinforcement Learning at the
Edge of the Statistical Precipice", NeurIPS 2021), written here against its
definitions so that the project needs no extra dependency:

* scores form a matrix ``(n_runs, n_tasks)``: here one row per training seed and
  one column per evaluation condition (an episode seed or a Table 3 case);
* the **interquartile mean** (IQM) is ``scipy.stats.trim_mean(scores, 0.25,
  axis=None)``: sort all ``n = n_runs * n_tasks`` values, drop ``floor(n / 4)``
  from each end, average the rest (rliable's ``metrics.aggregate_iqm``);
* the **stratified bootstrap** (rliable's ``StratifiedBootstrap``) draws, for each
  replicate, every cell's run index with replacement *within its column* (the
  columns are the strata), so each condition keeps ``n_runs`` scores; with
  ``task_bootstrap=True`` the columns are resampled with replacement too;
* the interval is the **percentile** interval of the statistic over the
  replicates (rliable's default ``method="percentile"``).

With a single run (a deterministic classical controller) the within-column draw
can only pick that run, so only ``task_bootstrap=True`` gives an interval wider
than a point: the comparison uses it for every policy, so that every interval
also reflects the spread over the conditions drawn.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ["IntervalEstimate", "finite_columns", "iqm", "iqm_rows", "nan_estimate", "stratified_bootstrap_ci"]


class IntervalEstimate(NamedTuple):
    """A point estimate with its confidence interval and the number of scores behind it."""

    point: float
    low: float
    high: float
    n: int


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all values of ``scores`` (any shape; must be finite and non-empty).

    Equals ``scipy.stats.trim_mean(scores, 0.25, axis=None)``.
    """
    x = np.asarray(scores, dtype=float).ravel()
    if x.size == 0:
        raise ValueError("iqm of an empty array")
    if not np.all(np.isfinite(x)):
        raise ValueError("scores must be finite (drop NaN/inf first, e.g. with finite_columns)")
    return float(iqm_rows(x[None, :])[0])


def iqm_rows(samples: np.ndarray) -> np.ndarray:
    """Interquartile mean of each row of a 2-D array ``(n_samples, n)``: ``(n_samples,)``."""
    x = np.sort(np.asarray(samples, dtype=float), axis=1)
    n = x.shape[1]
    cut = int(0.25 * n)  # scipy.stats.trim_mean: int(proportiontocut * n) from each end
    return x[:, cut : n - cut].mean(axis=1)


def finite_columns(scores: np.ndarray) -> np.ndarray:
    """The columns (conditions) of ``(n_runs, n_tasks)`` scores whose every run is finite.

    A condition where some run produced no value (NaN, e.g. a ratio with a wheel
    that never moved) is dropped for that policy, and the count ``n`` says so.
    """
    s = np.asarray(scores, dtype=float)
    if s.ndim != 2:
        raise ValueError(f"scores must have shape (n_runs, n_tasks), got {s.shape}")
    return s[:, np.all(np.isfinite(s), axis=0)]


def stratified_bootstrap_ci(
    scores: np.ndarray,
    statistic=iqm_rows,
    reps: int = 10_000,
    confidence: float = 0.95,
    task_bootstrap: bool = True,
    seed: int = 0,
    chunk: int = 2_000,
) -> IntervalEstimate:
    """Point estimate and percentile stratified-bootstrap interval of ``statistic`` over ``scores``.

    Parameters
    ----------
    scores:
        ``(n_runs, n_tasks)``, finite (see :func:`finite_columns`); at least one value.
    statistic:
        Maps ``(n_samples, n_runs * n_tasks)`` flattened resamples to ``(n_samples,)``
        (default :func:`iqm_rows`; ``lambda x: x.mean(axis=1)`` for the mean).
    reps:
        Bootstrap replicates, >= 1.
    confidence:
        Interval size, in (0, 1).
    task_bootstrap:
        Also resample the tasks (columns) with replacement (rliable's option of the
        same name).
    seed:
        Seed of the resampling generator (the interval is reproducible).
    chunk:
        Replicates drawn at once (memory: ``chunk * n_runs * n_tasks`` indices).
    """
    s = np.asarray(scores, dtype=float)
    if s.ndim != 2 or s.size == 0:
        raise ValueError(f"scores must be a non-empty (n_runs, n_tasks) array, got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite (drop NaN/inf first, e.g. with finite_columns)")
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    n_runs, n_tasks = s.shape
    point = float(statistic(s.reshape(1, -1))[0])
    rng = np.random.default_rng(seed)
    columns = np.arange(n_tasks)
    out = np.empty(reps)
    for start in range(0, reps, chunk):
        m = min(chunk, reps - start)
        runs = rng.integers(n_runs, size=(m, n_runs, n_tasks))  # within-column draws
        cols = rng.integers(n_tasks, size=(m, 1, n_tasks)) if task_bootstrap else columns[None, None, :]
        sample = s[runs, np.broadcast_to(cols, runs.shape)]
        out[start : start + m] = statistic(sample.reshape(m, -1))
    alpha = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(out, [alpha, 100.0 - alpha])
    return IntervalEstimate(point, float(low), float(high), int(s.size))


def nan_estimate() -> IntervalEstimate:
    """The estimate of an empty set (an unsupported policy): NaN with ``n = 0``."""
    return IntervalEstimate(math.nan, math.nan, math.nan, 0)
