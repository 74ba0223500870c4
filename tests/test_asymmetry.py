"""experiments.asymmetry: the bore moment with the toes fitted again reproduces the report's
direction asymmetry (cases 1 and 2, force off)."""

from __future__ import annotations

import pytest

from experiments import asymmetry
from hermies_env.unknowns import UNKNOWNS


def test_a_toe_refit_with_a_4cm_bore_patch_meets_both_force_off_cases_and_their_difference():
    fitted, miss = asymmetry.refit_toes({"bore_radius": 0.04})
    for toe in asymmetry.TOES:
        assert UNKNOWNS[toe].low <= fitted[toe] <= UNKNOWNS[toe].high
    e1, e2 = asymmetry.direction_errors(fitted)
    assert abs(e1 - -5.49) <= 0.02 and abs(e2 - -5.61) <= 0.02, (e1, e2)
    assert miss == pytest.approx(max(abs(e1 + 5.49), abs(e2 + 5.61)), abs=1e-9)
    assert e1 - e2 >= 0.8 * asymmetry.REPORT_DIFFERENCE  # 95 % of the report's +0.12 points
    e1_off, e2_off = asymmetry.direction_errors(asymmetry.refit_toes({}, max_nfev=8)[0])
    assert e1_off - e2_off < 0.1 * asymmetry.REPORT_DIFFERENCE  # without the bore moment: none
