"""The IQM and its stratified-bootstrap interval (agents.stats) against hand-computed cases."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats as sps

from agents.stats import finite_columns, iqm, iqm_rows, stratified_bootstrap_ci


def test_iqm_by_hand():
    # 8 values: drop floor(8/4) = 2 from each end, average 3, 4, 5, 6
    assert iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)
    # 10 values: drop floor(2.5) = 2 from each end (-1000, 0 and 8, 1000), average the 6 left
    x = [-1000, 0, 2, 3, 4, 5, 6, 7, 8, 1000]
    assert iqm(x) == pytest.approx((2 + 3 + 4 + 5 + 6 + 7) / 6)
    # fewer than 4 values: nothing is trimmed
    assert iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)
    # a matrix counts all its values: n = 4, drop 1 from each end (1 and 100)
    assert iqm(np.array([[1, 2], [3, 100]])) == pytest.approx(2.5)


def test_iqm_matches_scipy_trim_mean():
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 4, 5, 7, 8, 13, 50, 101):
        x = rng.standard_cauchy(n)
        assert iqm(x) == pytest.approx(sps.trim_mean(x, 0.25)), n
        assert iqm_rows(np.stack([x, 2 * x]))[1] == pytest.approx(sps.trim_mean(2 * x, 0.25))


def test_iqm_rejects_nan_and_empty():
    with pytest.raises(ValueError, match="finite"):
        iqm([1.0, math.nan])
    with pytest.raises(ValueError, match="empty"):
        iqm([])


def test_bootstrap_two_runs_one_task_by_hand():
    """Runs {0, 1} on one task: a resample is (0,0), (0,1), (1,0) or (1,1), each with p = 1/4;
    the IQM of 2 values is their mean (nothing trimmed), so the statistic is 0, 1/2 or 1 with
    p = 1/4, 1/2, 1/4. The 95 % percentile interval is [0, 1]; a 40 % interval is [1/2, 1/2]."""
    s = np.array([[0.0], [1.0]])
    est = stratified_bootstrap_ci(s, reps=20_000, task_bootstrap=False, seed=3)
    assert est.point == 0.5
    assert (est.low, est.high) == (0.0, 1.0)
    assert est.n == 2
    narrow = stratified_bootstrap_ci(s, reps=20_000, confidence=0.4, task_bootstrap=False, seed=3)
    assert (narrow.low, narrow.high) == (0.5, 0.5)


def test_bootstrap_is_stratified_by_task():
    """Two tasks with very different scores: a within-task resample keeps one value of
    each task in each of the 2 rows, so the mean over the resample stays in [5, 6]
    (task 0 in {0, 1}, task 1 in {10, 11}); an unstratified resample could reach 0 or 11."""
    s = np.array([[0.0, 10.0], [1.0, 11.0]])
    mean = lambda x: x.mean(axis=1)  # noqa: E731
    est = stratified_bootstrap_ci(
        s, statistic=mean, reps=5_000, confidence=0.999, task_bootstrap=False, seed=0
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
    mean = lambda x: x.mean(axis=1)  # noqa: E731
    est = stratified_bootstrap_ci(s, statistic=mean, reps=200_000, task_bootstrap=False, seed=5)
    lo, hi = np.percentile(exact, [2.5, 97.5])
    assert est.low == pytest.approx(lo, abs=0.1)
    assert est.high == pytest.approx(hi, abs=0.1)
    assert est.point == pytest.approx(s.mean())


def test_task_bootstrap_gives_a_deterministic_policy_an_interval():
    """One run (a classical controller): without task resampling the interval is a point;
    with it, it is the bootstrap interval over the tasks, here of the mean of {0, 1}."""
    s = np.array([[0.0, 1.0]])
    point = stratified_bootstrap_ci(s, reps=1_000, task_bootstrap=False)
    assert point.low == point.high == 0.5
    wide = stratified_bootstrap_ci(s, reps=20_000, task_bootstrap=True, seed=1)
    assert (wide.low, wide.high) == (0.0, 1.0)  # tasks (0,0), (0,1), (1,0), (1,1)


def test_bootstrap_is_reproducible_and_contains_the_point():
    rng = np.random.default_rng(0)
    s = rng.lognormal(size=(5, 50))
    a = stratified_bootstrap_ci(s, reps=3_000, seed=7)
    b = stratified_bootstrap_ci(s, reps=3_000, seed=7)
    assert a == b
    assert a.low <= a.point <= a.high
    assert a.n == 250


def test_finite_columns_drops_conditions_with_a_missing_run():
    s = np.array([[1.0, math.nan, 3.0], [4.0, 5.0, math.inf]])
    np.testing.assert_array_equal(finite_columns(s), [[1.0], [4.0]])


def test_bootstrap_argument_checks():
    with pytest.raises(ValueError, match="finite"):
        stratified_bootstrap_ci(np.array([[math.nan]]))
    with pytest.raises(ValueError, match="confidence"):
        stratified_bootstrap_ci(np.ones((2, 2)), confidence=1.5)
    with pytest.raises(ValueError, match="n_runs, n_tasks"):
        stratified_bootstrap_ci(np.ones(3))
