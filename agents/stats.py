"""Aggregate scores over runs and conditions with rliable: the interquartile mean, its
stratified-bootstrap CI and performance profiles.

rliable (Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical
Precipice", NeurIPS 2021) does the computing; this module fixes its conventions for the
project:

* scores form a matrix ``(n_runs, n_tasks)``: here one row per training seed and
  one column per evaluation condition (an episode seed or a Table 3 case);
* the **interquartile mean** (IQM) is ``rliable.metrics.aggregate_iqm``, i.e.
  ``scipy.stats.trim_mean(scores, 0.25, axis=None)``: sort all ``n = n_runs * n_tasks``
  values, drop ``floor(n / 4)`` from each end, average the rest;
* the **interval** is ``rliable.library.get_interval_estimates``: its stratified
  bootstrap (``StratifiedBootstrap``) draws, for each replicate, every cell's run index
  with replacement *within its column* (the columns are the strata), so each condition
  keeps ``n_runs`` scores; with ``task_bootstrap=True`` the columns are resampled with
  replacement too; the interval is the **percentile** interval of the statistic over the
  replicates;
* a **performance profile** is ``rliable.library.create_performance_profile``: at each
  threshold ``tau``, the fraction of all ``n_runs * n_tasks`` scores above ``tau`` (its
  "score distribution"), or at most ``tau`` for a lower-is-better score such as an
  absolute error, with the same stratified-bootstrap band.

With a single run (a deterministic classical controller) the within-column draw can only
pick that run, so only ``task_bootstrap=True`` gives an interval wider than a point: the
comparison uses it for every policy, so that every interval also reflects the spread over
the conditions drawn.

Seeds. rliable 1.2 draws its resampling indices from NumPy's global generator
(``StratifiedBootstrap.update_indices`` calls ``np.random.choice``; its ``random_state``
argument does not reach those draws). Each function here therefore seeds the global
generator with its ``seed`` for the duration of the call and puts the previous state back
afterwards: the same seed gives the same interval, and the caller's global random state is
left as it was. Two threads bootstrapping at once would share that generator.

NaN. rliable does not check its input: its IQM of scores holding a NaN is NaN (scipy's
``trim_mean`` propagates it). Every function here raises ``ValueError`` on a NaN or an
infinity instead; :func:`finite_columns` drops the conditions where some run has no value,
which is what the comparison does before aggregating (the count ``n`` says how many scores
are left).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np
from rliable import metrics

__all__ = [
    "IntervalEstimate",
    "PerformanceProfile",
    "finite_columns",
    "iqm",
    "nan_estimate",
    "performance_profile",
    "stratified_bootstrap_ci",
]


class IntervalEstimate(NamedTuple):
    """A point estimate with its confidence interval and the number of scores behind it."""

    point: float
    low: float
    high: float
    n: int


class PerformanceProfile(NamedTuple):
    """A performance profile: at each threshold ``tau``, the fraction of scores past it, with its CI."""

    tau: np.ndarray
    fraction: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: int


@contextmanager
def _seeded_global_rng(seed: int) -> Iterator[None]:
    """Seed NumPy's global generator (rliable draws from it) and restore its state afterwards."""
    state = np.random.get_state()  # noqa: NPY002 - rliable's bootstrap uses the global generator
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _scores_matrix(scores: np.ndarray) -> np.ndarray:
    s = np.asarray(scores, dtype=float)
    if s.ndim != 2 or s.size == 0:
        raise ValueError(f"scores must be a non-empty (n_runs, n_tasks) array, got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite (drop NaN/inf first, e.g. with finite_columns)")
    return s


def _check_bootstrap(reps: int, confidence: float) -> None:
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all values of ``scores`` (any shape; must be finite and non-empty).

    ``rliable.metrics.aggregate_iqm``, i.e. ``scipy.stats.trim_mean(scores, 0.25, axis=None)``.
    """
    x = np.asarray(scores, dtype=float)
    if x.size == 0:
        raise ValueError("iqm of an empty array")
    if not np.all(np.isfinite(x)):
        raise ValueError("scores must be finite (drop NaN/inf first, e.g. with finite_columns)")
    return float(metrics.aggregate_iqm(x))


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
    statistic: Callable[[np.ndarray], float] = metrics.aggregate_iqm,
    reps: int = 10_000,
    confidence: float = 0.95,
    task_bootstrap: bool = True,
    seed: int = 0,
) -> IntervalEstimate:
    """Point estimate and percentile stratified-bootstrap interval of ``statistic`` over ``scores``
    (``rliable.library.get_interval_estimates``).

    Parameters
    ----------
    scores:
        ``(n_runs, n_tasks)``, finite (see :func:`finite_columns`); at least one value.
    statistic:
        Maps one ``(n_runs, n_tasks)`` resample to a number (default the IQM,
        ``rliable.metrics.aggregate_iqm``; ``np.mean`` for the mean).
    reps:
        Bootstrap replicates, >= 1.
    confidence:
        Interval size, in (0, 1).
    task_bootstrap:
        Also resample the tasks (columns) with replacement (rliable's option of the
        same name).
    seed:
        Seed of the resampling (the interval is reproducible; see the module docstring).
    """
    from rliable import library  # imports arch and statsmodels (~2 s): only where an interval is drawn

    s = _scores_matrix(scores)
    _check_bootstrap(reps, confidence)
    with _seeded_global_rng(seed):
        points, intervals = library.get_interval_estimates(
            {"scores": s},
            lambda x: np.atleast_1d(statistic(x)),
            method="percentile",
            task_bootstrap=task_bootstrap,
            reps=reps,
            confidence_interval_size=confidence,
        )
    low, high = intervals["scores"][:, 0]
    return IntervalEstimate(float(points["scores"][0]), float(low), float(high), int(s.size))


def performance_profile(
    scores: np.ndarray,
    tau: np.ndarray,
    lower_is_better: bool = False,
    reps: int = 2_000,
    confidence: float = 0.95,
    task_bootstrap: bool = True,
    seed: int = 0,
) -> PerformanceProfile:
    """Performance profile of ``scores`` at the thresholds ``tau``, with a percentile
    stratified-bootstrap band (``rliable.library.create_performance_profile``).

    Parameters
    ----------
    scores:
        ``(n_runs, n_tasks)``, finite (see :func:`finite_columns`); at least one value.
    tau:
        Thresholds, 1-D, finite, at least one.
    lower_is_better:
        False: rliable's score distribution, the fraction of scores ``> tau``. True: the
        fraction of scores ``<= tau`` (for errors: pass absolute values).
    reps, confidence, task_bootstrap, seed:
        As in :func:`stratified_bootstrap_ci` (default ``reps``: rliable's for profiles).
    """
    from rliable import library

    s = _scores_matrix(scores)
    _check_bootstrap(reps, confidence)
    taus = np.asarray(tau, dtype=float)
    if taus.ndim != 1 or taus.size == 0 or not np.all(np.isfinite(taus)):
        raise ValueError(f"tau must be a non-empty 1-D array of finite thresholds, got shape {taus.shape}")

    def at_most(x: np.ndarray, t: np.ndarray) -> np.ndarray:
        return np.mean(x.reshape(-1, 1) <= t[None, :], axis=0)

    with _seeded_global_rng(seed):
        fractions, bands = library.create_performance_profile(
            {"scores": s},
            taus,
            custom_profile_func=at_most if lower_is_better else None,
            method="percentile",
            task_bootstrap=task_bootstrap,
            reps=reps,
            confidence_interval_size=confidence,
        )
    low, high = bands["scores"]
    return PerformanceProfile(taus, np.asarray(fractions["scores"], dtype=float), low, high, int(s.size))


def nan_estimate() -> IntervalEstimate:
    """The estimate of an empty set (an unsupported policy): NaN with ``n = 0``."""
    return IntervalEstimate(math.nan, math.nan, math.nan, 0)
