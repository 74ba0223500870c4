"""The project's one statistics module: aggregates of scores over training runs and conditions
(IQM, mean, CVaR), their intervals, paired comparisons, performance profiles and bands over seeds.

Intervals over what varies (issue 18). A learner's aggregate takes
:func:`hierarchical_bootstrap_ci`, a two-stage bootstrap that resamples whole training runs
(rows) and whole conditions (columns): a training seed's spread enters the interval. On a
simulated benchmark (``tests/test_intervals.py``: mu + seed effect + condition effect + noise,
10 seeds x 50 conditions) its 95 % interval of the IQM holds the population IQM in 91-95 % of
150 benchmarks at seed spreads from 0 to twice the condition spread; rliable's stratified
interval below (:func:`stratified_bootstrap_ci`, which redraws the run per cell) held it in
42 % at 3 seeds and 60 % at 10 seeds with equal spreads. Two policies are compared on their
shared conditions by :func:`paired_difference_ci` (conditions drawn once for both) and
:func:`probability_of_improvement` (rliable's, with the same paired interval), at a
Bonferroni level (:func:`adjusted_confidence`) when several pairs are reported. :func:`mean_band`
gives curves over seeds their band. The two-stage functions draw from a
``numpy.random.Generator`` of their own.

The rliable conventions below hold for the IQM, the stratified bootstrap and the profiles.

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
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np
from rliable import metrics
from scipy import stats as sps

__all__ = [
    "STATISTICS",
    "Band",
    "IntervalEstimate",
    "PerformanceProfile",
    "adjusted_confidence",
    "cvar",
    "finite_columns",
    "hierarchical_bootstrap_ci",
    "iqm",
    "mean_band",
    "nan_estimate",
    "paired_difference_ci",
    "paired_difference_intervals",
    "performance_profile",
    "probability_of_improvement",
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


# ------------------------------------------------------------ intervals over what varies
#: The share of the worst episodes that :func:`cvar` averages (CVaR at 10 %).
CVAR_ALPHA = 0.1


def _iqm_last(x: np.ndarray) -> np.ndarray:
    return np.asarray(sps.trim_mean(x, 0.25, axis=-1))


def _mean_last(x: np.ndarray) -> np.ndarray:
    return np.asarray(np.mean(x, axis=-1))


def _cvar_last(x: np.ndarray, alpha: float = CVAR_ALPHA) -> np.ndarray:
    n = x.shape[-1]
    k = max(1, math.ceil(alpha * n - 1e-9))
    return np.asarray(np.mean(np.partition(x, n - k, axis=-1)[..., n - k :], axis=-1))


#: The aggregates, each over the last axis (all scores of one resample): the IQM (rliable's
#: ``aggregate_iqm``), the mean and ``cvar10``, the mean of the largest ``ceil(0.1 n)`` scores
#: (the worst 10 % of a lower-is-better score such as an absolute error).
STATISTICS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "iqm": _iqm_last,
    "mean": _mean_last,
    "cvar10": _cvar_last,
}


def cvar(scores: np.ndarray, alpha: float = CVAR_ALPHA) -> float:
    """Mean of the largest ``ceil(alpha * n)`` values of ``scores`` (any shape, finite, non-empty):
    the conditional value at risk of a lower-is-better score over its worst ``alpha`` share."""
    x = np.asarray(scores, dtype=float).ravel()
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise ValueError(f"cvar needs finite, non-empty scores, got {x.size} values")
    if not 0 < alpha <= 1:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")
    return float(_cvar_last(x, alpha))


def _statistic(name: str) -> Callable[[np.ndarray], np.ndarray]:
    if name not in STATISTICS:
        raise ValueError(f"statistic must be one of {sorted(STATISTICS)}, got {name!r}")
    return STATISTICS[name]


def _chunks(reps: int, cells: int, budget: int = 2_000_000) -> Iterator[tuple[int, int]]:
    step = max(1, budget // max(cells, 1))
    for start in range(0, reps, step):
        yield start, min(step, reps - start)


def _resample(s: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``s[rows_k][:, cols_k]`` for every replicate ``k``, flattened: ``(reps, n_rows * n_cols)``."""
    return s[rows[:, :, None], cols[:, None, :]].reshape(len(rows), -1)


def _row_draws(rng: np.random.Generator, k: int, n: int, resample: bool) -> np.ndarray:
    return rng.integers(0, n, size=(k, n)) if resample else np.broadcast_to(np.arange(n), (k, n))


def _counts(draws: np.ndarray, n: int) -> np.ndarray:
    """How often each of ``0 .. n-1`` occurs in each row of ``draws`` (k, m): ``(k, n)`` floats."""
    k = len(draws)
    flat = (np.asarray(draws) + n * np.arange(k)[:, None]).ravel()
    return np.bincount(flat, minlength=k * n).reshape(k, n).astype(float)


def _window(statistic: str, n: int) -> tuple[int, int] | None:
    """The sorted positions ``[lo, hi)`` a built-in statistic of ``n`` scores averages (the IQM:
    scipy's ``trim_mean(x, 0.25)``; ``cvar10``: the largest ``ceil(0.1 n)``); None for others."""
    if statistic == "mean":
        return 0, n
    if statistic == "iqm":
        cut = int(0.25 * n)
        return cut, n - cut
    if statistic == "cvar10":
        return n - max(1, math.ceil(CVAR_ALPHA * n - 1e-9)), n
    return None


def _weighted_replicates(
    s: np.ndarray, row_counts: np.ndarray, col_counts: np.ndarray, window: tuple[int, int]
) -> np.ndarray:
    """The statistic of ``window`` over each replicate ``s[rows_k][:, cols_k]``, from how often each
    row and column was drawn: cell ``(i, j)`` occurs ``row_counts[k, i] * col_counts[k, j]`` times,
    so with the cells sorted once the statistic is a weighted sum of the sorted values (each
    cell's share of the positions ``[lo, hi)`` of the replicate's sorted scores). The same value
    as sorting every replicate, without the sort."""
    lo, hi = window
    order = np.argsort(s.ravel(), kind="stable")
    values = s.ravel()[order]
    rows, cols = np.divmod(order, s.shape[1])
    w = row_counts[:, rows] * col_counts[:, cols]
    upper = np.cumsum(w, axis=1)
    share = np.clip(upper, lo, hi) - np.clip(upper - w, lo, hi)
    return share @ values / (hi - lo)


def _percentile_interval(point: float, reps: np.ndarray, confidence: float, n: int) -> IntervalEstimate:
    low, high = np.percentile(reps, [50 * (1 - confidence), 50 * (1 + confidence)])
    return IntervalEstimate(float(point), float(low), float(high), int(n))


def hierarchical_bootstrap_ci(
    scores: np.ndarray,
    statistic: str = "iqm",
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
    resample_runs: bool = True,
    resample_tasks: bool = True,
) -> IntervalEstimate:
    """Point estimate and percentile interval of an aggregate of ``(n_runs, n_tasks)`` scores from a
    two-stage bootstrap that resamples **whole runs** (rows) and **whole conditions** (columns).

    Each replicate draws ``n_runs`` row indices and ``n_tasks`` column indices with replacement
    and computes the statistic over all cells of ``scores[rows][:, cols]``: a bad training seed
    enters a replicate with all its conditions, or not at all, so the interval carries the
    seed-to-seed spread as well as the spread over conditions (rliable's stratified bootstrap,
    :func:`stratified_bootstrap_ci`, redraws the run per cell and averages a bad seed away). One
    run (a deterministic controller) leaves only the conditions to resample: the interval of
    rliable's ``task_bootstrap``.

    Parameters
    ----------
    scores:
        ``(n_runs, n_tasks)``, finite (see :func:`finite_columns`).
    statistic:
        A key of :data:`STATISTICS`: ``iqm``, ``mean`` or ``cvar10``.
    reps, confidence, seed:
        Replicates (>= 1), interval size in (0, 1) and the seed of the draws (a
        ``numpy.random.Generator`` of its own: the global generator is not touched).
    resample_runs, resample_tasks:
        Which of the two stages to draw (both by default).
    """
    s = _scores_matrix(scores)
    _check_bootstrap(reps, confidence)
    stat = _statistic(statistic)
    rng = np.random.default_rng(seed)
    n_runs, n_tasks = s.shape
    out = np.empty(reps)
    for start, k in _chunks(reps, s.size):
        rows = _row_draws(rng, k, n_runs, resample_runs)
        cols = _row_draws(rng, k, n_tasks, resample_tasks)
        out[start : start + k] = stat(_resample(s, rows, cols))
    return _percentile_interval(float(stat(s.ravel())), out, confidence, s.size)


def _paired_matrices(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y = _scores_matrix(a), _scores_matrix(b)
    if x.shape[1] != y.shape[1]:
        raise ValueError(
            f"paired scores must share their conditions (columns), got {x.shape[1]} and {y.shape[1]}"
        )
    return x, y


def _paired_replicates(
    x: np.ndarray,
    y: np.ndarray,
    reps: int,
    seed: int,
    combine: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray],
) -> np.ndarray:
    """``combine(x_row_counts, y_row_counts, col_counts, cols)`` per chunk of replicates: the
    conditions drawn once for both (``cols``, and how often each was drawn), the runs of each
    drawn within it (how often each run was drawn)."""
    rng = np.random.default_rng(seed)
    (rx, n_tasks), ry = x.shape, y.shape[0]
    out = np.empty(reps)
    for start, k in _chunks(reps, max(x.size, y.size) * max(rx, ry)):
        cols = rng.integers(0, n_tasks, size=(k, n_tasks))
        cx = _counts(rng.integers(0, rx, size=(k, rx)), rx)
        cy = _counts(rng.integers(0, ry, size=(k, ry)), ry)
        out[start : start + k] = combine(cx, cy, _counts(cols, n_tasks), cols)
    return out


def paired_difference_intervals(
    a: np.ndarray,
    b: np.ndarray,
    confidences: Sequence[float],
    statistic: str = "iqm",
    reps: int = 10_000,
    seed: int = 0,
) -> list[IntervalEstimate]:
    """:func:`paired_difference_ci` at several confidence levels from the same replicates (e.g.
    95 % and a Bonferroni-adjusted level, :func:`adjusted_confidence`)."""
    x, y = _paired_matrices(a, b)
    for c in confidences:
        _check_bootstrap(reps, c)
    stat = _statistic(statistic)
    wx, wy = _window(statistic, x.size), _window(statistic, y.size)

    def diff(cx: np.ndarray, cy: np.ndarray, cc: np.ndarray, cols: np.ndarray) -> np.ndarray:
        if wx is not None and wy is not None:
            return _weighted_replicates(x, cx, cc, wx) - _weighted_replicates(y, cy, cc, wy)
        xs, ys = (_resample(m, _draws_of(c), cols) for m, c in ((x, cx), (y, cy)))
        return stat(xs) - stat(ys)

    point = float(stat(x.ravel()) - stat(y.ravel()))
    replicates = _paired_replicates(x, y, reps, seed, diff)
    return [_percentile_interval(point, replicates, c, x.shape[1]) for c in confidences]


def paired_difference_ci(
    a: np.ndarray,
    b: np.ndarray,
    statistic: str = "iqm",
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> IntervalEstimate:
    """The aggregate of ``a`` minus that of ``b``, two policies' ``(n_runs, n_tasks)`` scores on the
    **same** conditions (column ``j`` of both is condition ``j``), with a percentile interval
    from a paired two-stage bootstrap: each replicate draws the conditions once, for both
    policies, and each policy's runs within it (independently: the policies' runs are not
    paired). ``n`` is the number of shared conditions. Arguments as in
    :func:`hierarchical_bootstrap_ci`.
    """
    return paired_difference_intervals(a, b, (confidence,), statistic, reps, seed)[0]


def _draws_of(counts: np.ndarray) -> np.ndarray:
    """Row draws with these ``counts`` (k, n), in index order (a statistic ignores the order)."""
    return np.array([np.repeat(np.arange(counts.shape[1]), c.astype(int)) for c in counts])


def _improvement_from_counts(x: np.ndarray, y: np.ndarray):
    """The replicates of :func:`_improvement` from draw counts: per condition, the half-credit
    win table of every run of ``x`` against every run of ``y`` is computed once, and each replicate
    weighs it by how often each run and condition was drawn."""
    table = (x[:, None, :] > y[None, :, :]) + 0.5 * (x[:, None, :] == y[None, :, :])  # (rx, ry, tasks)
    total = x.shape[0] * y.shape[0] * x.shape[1]

    def combine(cx: np.ndarray, cy: np.ndarray, cc: np.ndarray, cols: np.ndarray) -> np.ndarray:
        per_y = np.einsum("ki,ilj->klj", cx, table)
        return np.einsum("klj,kl,kj->k", per_y, cy, cc) / total

    return combine


def _improvement(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """rliable's probability of improvement of ``(k, runs_x, tasks)`` over ``(k, runs_y, tasks)``:
    per task ``P(X > Y) + P(X = Y) / 2`` over all pairs of runs, averaged over the tasks."""
    gt = (xs[:, :, None, :] > ys[:, None, :, :]).mean(axis=(1, 2))
    eq = (xs[:, :, None, :] == ys[:, None, :, :]).mean(axis=(1, 2))
    return np.mean(gt + 0.5 * eq, axis=-1)


def probability_of_improvement(
    a: np.ndarray,
    b: np.ndarray,
    lower_is_better: bool = True,
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> IntervalEstimate:
    """rliable's probability of improvement (``rliable.metrics.probability_of_improvement``): the
    chance that a run of ``a`` beats a run of ``b`` on a condition, averaged over the shared
    conditions (ties count half), with the percentile interval of the paired two-stage
    bootstrap of :func:`paired_difference_ci`. ``lower_is_better`` (an error): beating is
    scoring lower (rliable's function is called on the negated scores)."""
    x, y = _paired_matrices(a, b)
    _check_bootstrap(reps, confidence)
    if lower_is_better:
        x, y = -x, -y
    point = float(metrics.probability_of_improvement(x, y))
    return _percentile_interval(
        point, _paired_replicates(x, y, reps, seed, _improvement_from_counts(x, y)), confidence, x.shape[1]
    )


def adjusted_confidence(confidence: float, n_comparisons: int) -> float:
    """Bonferroni: the confidence level of each of ``n_comparisons`` intervals so that all of them
    hold together with probability at least ``confidence``."""
    if n_comparisons < 1:
        raise ValueError(f"n_comparisons must be >= 1, got {n_comparisons}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    return 1.0 - (1.0 - confidence) / n_comparisons


class Band(NamedTuple):
    """Per point of a curve: the mean over runs and its bootstrap interval over runs."""

    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: int


def mean_band(curves: np.ndarray, reps: int = 2_000, confidence: float = 0.95, seed: int = 0) -> Band:
    """The mean of ``(n_runs, n_points)`` curves (e.g. a validation reward per training seed and
    evaluation step) and, at every point, the percentile interval of that mean over the runs
    resampled with replacement (the whole curve of a run is drawn: the points share the draws)."""
    c = _scores_matrix(curves)
    _check_bootstrap(reps, confidence)
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, c.shape[0], size=(reps, c.shape[0]))
    reps_mean = c[rows].mean(axis=1)  # (reps, n_points)
    low, high = np.percentile(reps_mean, [50 * (1 - confidence), 50 * (1 + confidence)], axis=0)
    return Band(c.mean(axis=0), low, high, c.shape[0])
