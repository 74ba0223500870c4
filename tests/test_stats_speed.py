"""The paired bootstrap's replicates from draw counts equal those of resampling every replicate."""

import numpy as np
import pytest

from agents import stats


def _brute_force(x, y, reps, seed, combine):
    """The draws of agents.stats._paired_replicates (one chunk), each replicate resampled in full."""
    rng = np.random.default_rng(seed)
    (rx, n), ry = x.shape, y.shape[0]
    cols = rng.integers(0, n, size=(reps, n))
    rows_x = rng.integers(0, rx, size=(reps, rx))
    rows_y = rng.integers(0, ry, size=(reps, ry))
    out = []
    for k in range(reps):
        xs, ys = x[rows_x[k]][:, cols[k]], y[rows_y[k]][:, cols[k]]
        out.append(combine(xs, ys))
    return np.array(out)


@pytest.mark.parametrize("statistic", ["iqm", "mean", "cvar10"])
@pytest.mark.parametrize("shape_y", [(7, 13), (1, 13)])
def test_paired_difference_replicates_are_the_resampled_ones(statistic, shape_y):
    rng = np.random.default_rng(3)
    x, y = rng.gamma(2.0, 1.0, (5, 13)), rng.gamma(2.0, 1.0, shape_y)
    x[0, :4] = y[0, :4]  # ties
    stat = stats.STATISTICS[statistic]
    want = _brute_force(x, y, 300, 4, lambda a, b: float(stat(a.ravel()) - stat(b.ravel())))
    (got,) = stats.paired_difference_intervals(x, y, (0.9,), statistic, reps=300, seed=4)
    low, high = np.percentile(want, [5, 95])
    assert got.low == pytest.approx(low, rel=1e-12, abs=1e-12)
    assert got.high == pytest.approx(high, rel=1e-12, abs=1e-12)


def test_probability_of_improvement_replicates_are_the_resampled_ones():
    rng = np.random.default_rng(5)
    x, y = rng.integers(0, 4, (6, 11)).astype(float), rng.integers(0, 4, (3, 11)).astype(float)  # many ties
    want = _brute_force(-x, -y, 400, 2, lambda a, b: float(stats._improvement(a[None], b[None])[0]))
    got = stats.probability_of_improvement(x, y, lower_is_better=True, reps=400, confidence=0.8, seed=2)
    low, high = np.percentile(want, [10, 90])
    assert (got.low, got.high) == (pytest.approx(low, abs=1e-12), pytest.approx(high, abs=1e-12))
