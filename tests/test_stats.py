"""The IQM, its stratified-bootstrap interval and performance profiles (agents.stats): against
hand-computed cases and against rliable called directly."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics as rly_metrics
from scipy import stats as sps

from agents.comparison import (
    METRICS,
    EvalSet,
    Scores,
    aggregate,
    comparison_rows,
    error_profile,
    profile_thresholds,
)
from agents.stats import finite_columns, iqm, performance_profile, stratified_bootstrap_ci


def test_iqm_by_hand():
    # 8 values: drop floor(8/4) = 2 from each end, average 3, 4, 5, 6
    assert iqm([8, 1, 7, 2, 6, 3, 5, 4]) == 4.5
    # 10 values: drop floor(2.5) = 2 from each end (-1000, 0 and 8, 1000), average the 6 left
    x = [-1000, 0, 2, 3, 4, 5, 6, 7, 8, 1000]
    assert iqm(x) == pytest.approx((2 + 3 + 4 + 5 + 6 + 7) / 6)
    # fewer than 4 values: nothing is trimmed
    assert iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)
    # a matrix counts all its values: n = 4, drop 1 from each end (1 and 100)
    assert iqm(np.array([[1, 2], [3, 100]])) == 2.5


def test_iqm_matches_scipy_trim_mean_and_rliable():
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 4, 5, 7, 8, 13, 50, 101):
        x = rng.standard_cauchy(n)
        assert iqm(x) == pytest.approx(sps.trim_mean(x, 0.25)), n
        assert iqm(x.reshape(1, -1)) == rly_metrics.aggregate_iqm(x.reshape(1, -1)), n


def test_iqm_rejects_nan_where_rliable_returns_nan():
    """rliable propagates a NaN into the IQM; ours refuses it and names the way out."""
    s = np.array([[1.0, 2.0], [3.0, math.nan]])
    assert math.isnan(rly_metrics.aggregate_iqm(s))
    with pytest.raises(ValueError, match="finite"):
        iqm(s)
    with pytest.raises(ValueError, match="empty"):
        iqm([])


def test_bootstrap_two_runs_one_task_by_hand():
    """Runs {0, 1} on one task: a resample is (0,0), (0,1), (1,0) or (1,1), each with p = 1/4;
    the IQM of 2 values is their mean (nothing trimmed), so the statistic is 0, 1/2 or 1 with
    p = 1/4, 1/2, 1/4. The 95 % percentile interval is [0, 1]; a 40 % interval is [1/2, 1/2]."""
    s = np.array([[0.0], [1.0]])
    est = stratified_bootstrap_ci(s, reps=5_000, task_bootstrap=False, seed=3)
    assert est.point == 0.5
    assert (est.low, est.high) == (0.0, 1.0)
    assert est.n == 2
    narrow = stratified_bootstrap_ci(s, reps=5_000, confidence=0.4, task_bootstrap=False, seed=3)
    assert (narrow.low, narrow.high) == (0.5, 0.5)


def test_bootstrap_is_stratified_by_task():
    """Two tasks with very different scores: a within-task resample keeps one value of
    each task in each of the 2 rows, so the mean over the resample stays in [5, 6]
    (task 0 in {0, 1}, task 1 in {10, 11}); an unstratified resample could reach 0 or 11."""
    s = np.array([[0.0, 10.0], [1.0, 11.0]])
    est = stratified_bootstrap_ci(
        s, statistic=np.mean, reps=2_000, confidence=0.999, task_bootstrap=False, seed=0
    )
    assert 5.0 <= est.low <= est.high <= 6.0
    assert est.point == 5.5


def test_bootstrap_distribution_matches_exact_enumeration():
    """3 runs x 2 tasks, the mean as statistic: enumerate all 3^6 equally likely
    within-task resamples and compare the exact percentiles with the bootstrap's."""
    s = np.array([[0.0, 4.0], [1.0, 7.0], [5.0, 9.0]])
    exact = []
    for idx in itertools.product(range(3), repeat=6):
        r = np.array(idx).reshape(3, 2)
        exact.append(s[r, np.arange(2)[None, :]].mean())
    exact = np.array(exact)
    est = stratified_bootstrap_ci(s, statistic=np.mean, reps=20_000, task_bootstrap=False, seed=5)
    lo, hi = np.percentile(exact, [2.5, 97.5])
    assert est.low == pytest.approx(lo, abs=0.2)
    assert est.high == pytest.approx(hi, abs=0.2)
    assert est.point == pytest.approx(s.mean())


def test_task_bootstrap_gives_a_deterministic_policy_an_interval():
    """One run (a classical controller): without task resampling the interval is a point;
    with it, it is the bootstrap interval over the tasks, here of the mean of {0, 1}."""
    s = np.array([[0.0, 1.0]])
    point = stratified_bootstrap_ci(s, reps=500, task_bootstrap=False)
    assert point.low == point.high == 0.5
    wide = stratified_bootstrap_ci(s, reps=5_000, task_bootstrap=True, seed=1)
    assert (wide.low, wide.high) == (0.0, 1.0)  # tasks (0,0), (0,1), (1,0), (1,1)


def test_bootstrap_is_reproducible_and_leaves_the_global_generator_alone():
    rng = np.random.default_rng(0)
    s = rng.lognormal(size=(5, 50))
    np.random.seed(123)  # noqa: NPY002 - the caller's global state, which must survive the call
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    a = stratified_bootstrap_ci(s, reps=1_000, seed=7)
    assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002
    b = stratified_bootstrap_ci(s, reps=1_000, seed=7)
    c = stratified_bootstrap_ci(s, reps=1_000, seed=8)
    assert a == b
    assert (c.low, c.high) != (a.low, a.high)
    assert a.low <= a.point <= a.high
    assert a.n == 250


def _rliable_iqm_ci(s: np.ndarray, reps: int, task_bootstrap: bool, seed: int) -> tuple[float, float, float]:
    """rliable called directly, seeded the way agents.stats seeds it (the global generator)."""
    np.random.seed(seed)  # noqa: NPY002 - rliable 1.2 draws its resamples from the global generator
    point, ci = rly.get_interval_estimates(
        {"x": s},
        lambda x: np.array([rly_metrics.aggregate_iqm(x)]),
        task_bootstrap=task_bootstrap,
        reps=reps,
    )
    return float(point["x"][0]), float(ci["x"][0, 0]), float(ci["x"][1, 0])


#: A fixed case: 3 runs x 5 conditions of one metric; condition 2 lacks a run (NaN), so the
#: table uses the other 4 columns, 12 scores.
FIXED = np.array(
    [
        [0.8, 2.5, math.nan, 0.1, 4.0],
        [1.2, 3.0, 0.7, 0.4, 9.5],
        [0.5, 2.0, 0.9, 0.3, 3.5],
    ]
)


def test_table_gives_the_two_stage_interval_and_rliables_iqm_on_a_fixed_case():
    """The comparison's table (comparison_rows -> aggregate): rliable's IQM to the last digit (and
    its hand value), with the two-stage interval over runs and conditions
    (agents.stats.hierarchical_bootstrap_ci), and the mean and CVaR beside it. (Before issue 18 the
    interval was rliable's stratified bootstrap, which under-covers when training seeds differ:
    tests/test_intervals.py.)"""
    from agents.stats import cvar, hierarchical_bootstrap_ci

    sc = Scores("p", "s", runs=[0, 1, 2], values={m.key: FIXED for m in METRICS})
    rows = comparison_rows(["p"], {("p", "s"): sc}, [EvalSet("s", "fixed", ())], runs=[], reps=2_000)
    finite = FIXED[:, [0, 1, 3, 4]]
    # 12 sorted scores: 0.1 0.3 0.4 | 0.5 0.8 1.2 2.0 2.5 3.0 | 3.5 4.0 9.5 -> drop 3 from each end
    hand = (0.5 + 0.8 + 1.2 + 2.0 + 2.5 + 3.0) / 6
    point, _, _ = _rliable_iqm_ci(finite, reps=2_000, task_bootstrap=True, seed=0)
    assert point == pytest.approx(hand, rel=1e-15)
    est = hierarchical_bootstrap_ci(finite, "iqm", reps=2_000, seed=0)
    assert est.point == pytest.approx(point, rel=1e-15)
    for m in METRICS:
        row = next(r for r in rows if r["metric"] == m.key)
        assert (row["iqm"], row["ci_low"], row["ci_high"], row["n"]) == tuple(est)
        assert row["mean"] == pytest.approx(finite.mean()) and row["cvar10"] == cvar(finite)
        assert row["cvar10"] == pytest.approx((9.5 + 4.0) / 2)  # ceil(0.1 * 12) = 2 worst values
        assert row["mean_ci_low"] < row["mean"] < row["mean_ci_high"]
    assert aggregate(sc, "rms_torque", reps=2_000, seed=4) == hierarchical_bootstrap_ci(
        finite, reps=2_000, seed=4
    )
    # one run (a classical controller): the conditions are resampled, rliable's task bootstrap's role
    one = Scores("c", "s", runs=[0], values={m.key: FIXED[:1] for m in METRICS})
    single = aggregate(one, "rms_torque", reps=2_000)
    assert single.n == 4 and single.low < single.point < single.high


def test_training_rows_use_rliable_over_runs():
    """The training statistics: runs as the one stratum, no task resampling."""
    runs = [{"variant": "p", "timesteps": t, "wall_clock_s": 10.0 * t, "steps_per_s": 0.1} for t in (3, 5, 9)]
    sc = Scores("p", "s", runs=[0], values={m.key: np.ones((1, 1)) for m in METRICS})
    rows = comparison_rows(["p"], {("p", "s"): sc}, [EvalSet("s", "one", ())], runs, reps=500)
    row = next(r for r in rows if r["metric"] == "training_timesteps")
    point, low, high = _rliable_iqm_ci(np.array([[3.0], [5.0], [9.0]]), 500, task_bootstrap=False, seed=0)
    assert (row["iqm"], row["ci_low"], row["ci_high"], row["n"]) == (point, low, high, 3)
    assert point == pytest.approx(17 / 3)  # 3 values: nothing trimmed


def test_finite_columns_drops_conditions_with_a_missing_run():
    s = np.array([[1.0, math.nan, 3.0], [4.0, 5.0, math.inf]])
    np.testing.assert_array_equal(finite_columns(s), [[1.0], [4.0]])


def test_bootstrap_argument_checks():
    with pytest.raises(ValueError, match="finite"):
        stratified_bootstrap_ci(np.array([[math.nan]]))
    with pytest.raises(ValueError, match="confidence"):
        stratified_bootstrap_ci(np.ones((2, 2)), confidence=1.5)
    with pytest.raises(ValueError, match="reps"):
        stratified_bootstrap_ci(np.ones((2, 2)), reps=0)
    with pytest.raises(ValueError, match="n_runs, n_tasks"):
        stratified_bootstrap_ci(np.ones(3))


# ------------------------------------------------------------------ performance profiles
def test_profile_at_most_tau_by_hand():
    """One run, four conditions with errors 0, 1, 2, 3: at most 0.5 -> 1/4, at most 2 -> 3/4,
    at most 3 -> 1. Without task resampling a single run's band is the profile itself."""
    s = np.array([[0.0, 1.0, 2.0, 3.0]])
    p = performance_profile(s, [0.5, 2.0, 3.0], lower_is_better=True, reps=200, task_bootstrap=False)
    np.testing.assert_array_equal(p.fraction, [0.25, 0.75, 1.0])
    np.testing.assert_array_equal(p.low, p.fraction)
    np.testing.assert_array_equal(p.high, p.fraction)
    assert p.n == 4
    wide = performance_profile(s, [0.5, 2.0, 3.0], lower_is_better=True, reps=2_000, seed=1)
    assert np.all(wide.low <= wide.fraction) and np.all(wide.fraction <= wide.high)
    assert wide.low[0] == 0.0 and wide.high[0] >= 0.5  # resampled conditions can miss or repeat the 0
    assert wide.low[2] == wide.high[2] == 1.0  # every score is <= 3 in every resample


def test_profile_above_tau_equals_rliable():
    """``lower_is_better=False`` is rliable's own score distribution, to the last digit."""
    s = np.random.default_rng(2).lognormal(size=(4, 6))
    taus = np.linspace(0.0, 3.0, 13)
    p = performance_profile(s, taus, reps=500, task_bootstrap=False, seed=9)
    np.random.seed(9)  # noqa: NPY002
    fraction, band = rly.create_performance_profile({"x": s}, taus, reps=500)
    np.testing.assert_array_equal(p.fraction, fraction["x"])
    np.testing.assert_array_equal(np.stack([p.low, p.high]), band["x"])
    np.testing.assert_array_equal(p.fraction, [(s > t).mean() for t in taus])
    q = performance_profile(s, taus, lower_is_better=True, reps=500, task_bootstrap=False, seed=9)
    # <= tau is the complement of > tau, on the same resamples (same seed)
    np.testing.assert_allclose(q.fraction, 1.0 - p.fraction)
    np.testing.assert_allclose(q.low, 1.0 - p.high, atol=1e-12)


def test_profile_argument_checks():
    with pytest.raises(ValueError, match="finite"):
        performance_profile(np.array([[1.0, math.nan]]), [1.0])
    with pytest.raises(ValueError, match="tau"):
        performance_profile(np.ones((2, 2)), [])
    with pytest.raises(ValueError, match="tau"):
        performance_profile(np.ones((2, 2)), [1.0, math.inf])


def test_error_profile_of_a_policy_drops_missing_conditions_and_counts_absolute_errors():
    """FIXED without its NaN column, as absolute errors (signs flipped on one run: same profile)."""
    signed = FIXED * np.array([[1.0], [-1.0], [1.0]])
    sc = Scores("p", "s", runs=[0, 1, 2], values={"ratio_error_pct": signed})
    tau = np.array([0.3, 1.0, 9.5])
    prof = error_profile(sc, "ratio_error_pct", tau, reps=500, seed=2)
    # the 12 finite scores: 0.1 and 0.3 are <= 0.3; 0.1 0.3 0.4 0.5 0.8 are <= 1; all are <= 9.5
    np.testing.assert_array_equal(prof.fraction, [2 / 12, 5 / 12, 1.0])
    assert prof.n == 12
    same = error_profile(
        Scores("p", "s", [0, 1, 2], {"ratio_error_pct": FIXED}), "ratio_error_pct", tau, 500, 2
    )
    np.testing.assert_array_equal(np.stack([prof.low, prof.high]), np.stack([same.low, same.high]))
    assert error_profile(Scores("p", "s"), "ratio_error_pct", tau) is None  # unsupported
    all_nan = Scores("p", "s", [0], {"ratio_error_pct": np.full((1, 3), math.nan)})
    assert error_profile(all_nan, "ratio_error_pct", tau) is None


def test_profile_thresholds_span_the_positive_absolute_errors_on_a_log_scale():
    a = Scores("a", "s", [0], {"m": np.array([[0.0, -0.01, 2.0]])})
    b = Scores("b", "s", [0, 1], {"m": np.array([[math.nan, 10.0], [0.5, 1.0]])})
    tau = profile_thresholds([a, b, Scores("c", "s")], "m", n=4)
    np.testing.assert_allclose(tau, [0.01, 0.1, 1.0, 10.0])
    zeros = Scores("z", "s", [0], {"m": np.zeros((1, 2))})
    np.testing.assert_array_equal(profile_thresholds([zeros], "m", n=3), [0.0, 0.5, 1.0])
