"""Intervals over what varies (agents.stats): the two-stage bootstrap over training runs and
conditions, the paired verdicts, the mean and the tail, and their coverage on a simulated
benchmark whose truth is known."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from rliable import metrics as rly_metrics

from agents.stats import (
    adjusted_confidence,
    cvar,
    hierarchical_bootstrap_ci,
    iqm,
    mean_band,
    paired_difference_ci,
    probability_of_improvement,
    stratified_bootstrap_ci,
)

MU = 1.0
COND_SD = 1.0
NOISE_SD = 0.5


def simulate(rng: np.random.Generator, n_seeds: int, n_conditions: int, seed_sd: float) -> np.ndarray:
    """score = mu + seed effect + condition effect + noise, all normal (a crossed random-effects
    benchmark: a training seed shifts all its conditions, a condition all its seeds)."""
    return (
        MU
        + seed_sd * rng.standard_normal((n_seeds, 1))
        + COND_SD * rng.standard_normal((1, n_conditions))
        + NOISE_SD * rng.standard_normal((n_seeds, n_conditions))
    )


def population_aggregates(seed_sd: float) -> dict[str, float]:
    """The truth: the IQM and the mean over a very large population of seeds x conditions
    (2,000 x 2,000 cells). The model is symmetric about ``MU``, so both are ``MU``; computed, not assumed."""
    pop = simulate(np.random.default_rng(12345), 2_000, 2_000, seed_sd)
    return {"iqm": iqm(pop), "mean": float(pop.mean())}


def coverage(interval, n_seeds: int, seed_sd: float, statistic: str, repetitions: int) -> float:
    truth = population_aggregates(seed_sd)[statistic]
    assert truth == pytest.approx(MU, abs=0.06)
    rng = np.random.default_rng(int(100 * seed_sd) + n_seeds)
    hits = 0
    for k in range(repetitions):
        est = interval(simulate(rng, n_seeds, 50, seed_sd), statistic, k)
        hits += est.low <= truth <= est.high
    return hits / repetitions


def two_stage(scores, statistic, seed):
    return hierarchical_bootstrap_ci(scores, statistic, reps=500, seed=seed)


def stratified(scores, statistic, seed):  # the comparison's interval before: rliable's, conditions resampled
    stat = rly_metrics.aggregate_iqm if statistic == "iqm" else np.mean
    return stratified_bootstrap_ci(scores, stat, reps=300, task_bootstrap=True, seed=seed)


@pytest.mark.parametrize("seed_sd", [0.0, 0.5, 1.0, 2.0])
def test_two_stage_interval_covers_the_population_iqm_at_ten_seeds(seed_sd):
    """Seed spread 0, half, equal to and twice the condition spread: the 95 % interval of the IQM
    of 10 seeds x 50 conditions holds the population IQM in >= 90 % of 150 benchmarks."""
    assert coverage(two_stage, 10, seed_sd, "iqm", 150) >= 0.90


def test_two_stage_interval_covers_the_population_mean_at_equal_spreads():
    assert coverage(two_stage, 10, 1.0, "mean", 100) >= 0.90


def test_the_stratified_interval_under_covers_when_seeds_vary():
    """rliable's stratified bootstrap (the comparison's interval before) redraws the run per cell:
    with 3 seeds as varied as the conditions it holds the truth in about half the benchmarks or
    less (the issue measured 34 %), and still far too few at 10 seeds; the two-stage interval of
    the same benchmarks does better at 3 seeds and meets 90 % at 10."""
    old3 = coverage(stratified, 3, 1.0, "iqm", 60)
    old10 = coverage(stratified, 10, 1.0, "iqm", 60)
    new3 = coverage(two_stage, 3, 1.0, "iqm", 60)
    assert old3 <= 0.6 and old10 <= 0.8
    assert new3 > old3 + 0.2
    # with no seed spread both are right: the failure is the seed variance, not the method
    assert coverage(stratified, 3, 0.0, "iqm", 60) >= 0.88


def test_one_run_resamples_the_conditions_only_like_rliables_task_bootstrap():
    """A deterministic controller (one run): the two-stage interval is the condition bootstrap;
    its distribution matches rliable's task bootstrap (same scores, many replicates)."""
    s = np.random.default_rng(3).gamma(2.0, size=(1, 40))
    new = hierarchical_bootstrap_ci(s, "mean", reps=20_000, seed=1)
    old = stratified_bootstrap_ci(s, np.mean, reps=4_000, task_bootstrap=True, seed=1)
    assert new.point == pytest.approx(s.mean(), rel=1e-12) and new.n == 40
    assert new.low == pytest.approx(old.low, abs=0.04) and new.high == pytest.approx(old.high, abs=0.04)
    assert (
        hierarchical_bootstrap_ci(s, "mean", reps=500, seed=2, resample_tasks=False)[1:3] == (s.mean(),) * 2
    )


def test_two_stage_bootstrap_distribution_by_exact_enumeration():
    """2 runs x 2 conditions, the mean: every (rows, cols) draw has probability 1/16; the
    replicates' mean and spread match the enumeration."""
    s = np.array([[0.0, 1.0], [10.0, 30.0]])
    vals = [s[np.ix_(r, c)].mean() for r in itertools.product(range(2), repeat=2)
            for c in itertools.product(range(2), repeat=2)]  # fmt: skip
    est = hierarchical_bootstrap_ci(s, "mean", reps=40_000, seed=0, confidence=0.5)
    lo, hi = np.percentile(vals, [25, 75])
    assert abs(est.low - lo) <= 1.0 and abs(est.high - hi) <= 1.0
    assert est.point == 10.25


def test_cvar_is_the_mean_of_the_worst_tenth():
    x = np.arange(1.0, 21.0)  # 20 values: the worst 10 % are 19 and 20
    assert cvar(x) == 19.5
    assert cvar(np.arange(1.0, 5.0)) == 4.0  # ceil(0.4) = 1 value
    assert cvar(x.reshape(4, 5), alpha=0.25) == 18.0
    with pytest.raises(ValueError, match="alpha"):
        cvar(x, alpha=0.0)
    est = hierarchical_bootstrap_ci(x.reshape(2, 10), "cvar10", reps=300)
    assert est.point == 19.5 and est.low <= 19.5 <= est.high and est.high <= 20.0


def test_paired_difference_removes_the_shared_condition_spread():
    """B = A + 0.1 on every condition, conditions spread widely: the unpaired intervals overlap,
    the paired difference is exactly -0.1 with a zero-width interval (one run each)."""
    a = np.random.default_rng(0).normal(0.0, 5.0, size=(1, 30))
    b = a + 0.1
    d = paired_difference_ci(a, b, "mean", reps=1_000)
    assert d.point == pytest.approx(-0.1) and d.high == pytest.approx(-0.1) and d.n == 30
    ia, ib = (hierarchical_bootstrap_ci(x, "mean", reps=1_000) for x in (a, b))
    assert ia.high > ib.low  # overlap: CI overlap would call it a tie
    with pytest.raises(ValueError, match="share their conditions"):
        paired_difference_ci(a, b[:, :5])


def test_paired_difference_carries_each_learners_seed_spread():
    rng = np.random.default_rng(1)
    cond = rng.normal(0, 1, size=(1, 50))
    a = cond + rng.normal(0, 1.0, size=(10, 1))  # seeds vary
    b = cond + 0.0 * a
    d = paired_difference_ci(a, b, "mean", reps=2_000)
    seed_only = hierarchical_bootstrap_ci(a - cond, "mean", reps=2_000, resample_tasks=False)
    assert d.high - d.low == pytest.approx(seed_only.high - seed_only.low, rel=0.15)


def test_probability_of_improvement_is_rliables_and_lower_is_better():
    rng = np.random.default_rng(2)
    a, b = rng.normal(0, 1, size=(3, 8)), rng.normal(0.5, 1, size=(4, 8))
    est = probability_of_improvement(a, b, lower_is_better=False, reps=500)
    assert est.point == pytest.approx(rly_metrics.probability_of_improvement(a, b), rel=1e-12)
    low = probability_of_improvement(a, b, reps=500)
    assert low.point == pytest.approx(1.0 - est.point, rel=1e-12)  # no ties
    assert low.low <= low.point <= low.high
    # the vectorised replicate statistic equals rliable's on the data itself
    from agents.stats import _improvement

    assert _improvement(a[None], b[None])[0] == pytest.approx(est.point, rel=1e-12)
    assert probability_of_improvement(a, a, reps=10).point == 0.5


def test_bonferroni_level_and_checks():
    assert adjusted_confidence(0.95, 5) == pytest.approx(0.99)
    assert adjusted_confidence(0.95, 1) == 0.95
    with pytest.raises(ValueError, match="n_comparisons"):
        adjusted_confidence(0.95, 0)
    with pytest.raises(ValueError, match="statistic must be one of"):
        hierarchical_bootstrap_ci(np.ones((2, 2)), "median")


def test_mean_band_over_seeds():
    curves = np.array([[0.0, 1.0, 2.0], [2.0, 3.0, 6.0]])
    band = mean_band(curves, reps=2_000)
    np.testing.assert_array_equal(band.mean, [1.0, 2.0, 4.0])
    # two runs: the resampled mean is run 0's, run 1's or their mean -> the band spans the runs
    np.testing.assert_array_equal(band.low, curves[0])
    np.testing.assert_array_equal(band.high, curves[1])
    assert band.n == 2


def test_evaluate_and_the_sensor_table_take_their_intervals_from_the_module():
    """experiments.evaluate's mean_ci and the sensor-controller table: the mean with the
    bootstrap interval of agents.stats (episodes resampled)."""
    from agents.evaluation import MEAN_CI_REPS, mean_ci
    from experiments.sensor_controller import CI_REPS, markdown, summary

    x = [1.0, 2.0, 4.0, 8.0, float("nan")]
    m, lo, hi = mean_ci(x)
    est = hierarchical_bootstrap_ci(np.array([[1.0, 2.0, 4.0, 8.0]]), "mean", reps=MEAN_CI_REPS)
    assert (m, lo, hi) == (3.75, est.low, est.high) and 1.0 < lo < m < hi < 8.0
    assert mean_ci([2.0]) == (2.0, 2.0, 2.0)
    eps = [{"rotation_error_pct": -v, "final_position_error_m": v / 10, "ratio_error_pct": 0.01, "rms_torque": v}
           for v in (1.0, 2.0, 4.0, 8.0)]  # fmt: skip
    s = summary(eps)
    ci = hierarchical_bootstrap_ci(np.array([[1.0, 2.0, 4.0, 8.0]]), "mean", reps=CI_REPS)
    assert s["abs_rotation_error_pct"] == 3.75 and s["abs_rotation_error_pct_ci"] == [ci.low, ci.high]
    assert s["rms_torque_ci"] == [ci.low, ci.high]
    assert f"3.75 [{ci.low:.2f}, {ci.high:.2f}]" in markdown({"c": {"v": {"summary": s}}}, [])
