"""The default physics rate keeps the report's metrics where a much finer rate puts them."""

import pytest

from agents.convergence import run_metrics, table3_runs
from hermies_env.env import DEFAULT_PHYSICS_HZ

#: Largest allowed deviation from 1 kHz physics (the README's study finds 5-100x less at 100 Hz).
TOLERANCE = {
    "ratio_error_pct": 0.02,
    "rotation_error_pct": 0.1,
    "final_position_error_m": 0.02,
    "peak_friction_utilization": 0.03,
    "rms_torque": 1.0,
}


@pytest.mark.parametrize("case", [1, 3, 7])
def test_default_physics_rate_matches_a_fine_one(case):
    run = table3_runs()[case - 1]
    assert run.name == f"case {case}"
    default = run_metrics(run, DEFAULT_PHYSICS_HZ)
    fine = run_metrics(run, 1000.0)
    for metric, tol in TOLERANCE.items():
        assert abs(default[metric] - fine[metric]) <= tol, (metric, default[metric], fine[metric])
