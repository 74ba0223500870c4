"""The default physics rate keeps the report's metrics where a much finer rate puts them."""

from dataclasses import replace

import pytest

from agents.convergence import random_runs, run_metrics, table3_runs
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


#: The random task (seed, controller) on which Coulomb swivel friction moves the true rotation most
#: between 100 Hz and 4 kHz physics (1.3 points; the README's convergence table).
WORST_RANDOM = random_runs(4)[6]


@pytest.mark.parametrize("model, within", [("regularised", True), ("coulomb", False)])
def test_regularised_swivel_converges_at_the_default_rate(model, within):
    """The regularised swivel friction keeps the true rotation within 0.3 points of 4 kHz physics
    at the default rate on the random task where Coulomb friction is 1.3 points off."""
    run = replace(WORST_RANDOM, env_kwargs=(("swivel_model", model),))
    assert run.name == "random 3 independent"
    default = run_metrics(run, DEFAULT_PHYSICS_HZ)["rotation_error_pct"]
    fine = run_metrics(run, 4000.0)["rotation_error_pct"]
    assert (abs(default - fine) <= 0.3) is within, (model, default, fine)
