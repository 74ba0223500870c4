"""The comparison's paired verdicts (agents.comparison.paired_rows / verdict / markdown_report)
and its per-condition Table 3, on hand-made scores."""

from __future__ import annotations

import numpy as np
import pytest

from agents.comparison import (
    METRICS,
    EvalSet,
    Group,
    Scores,
    comparison_rows,
    condition_rows,
    markdown_report,
    paired_rows,
    winners,
)
from agents.stats import paired_difference_ci


def _scores(policy: str, values: np.ndarray, set_name: str = "s") -> Scores:
    runs = list(range(values.shape[0]))
    return Scores(policy, set_name, runs, {m.key: values for m in METRICS}, np.zeros_like(values))


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(0)
    cond = rng.uniform(1.0, 20.0, size=(1, 30))  # a wide spread over the conditions
    scores = {
        ("force-md", "s"): _scores("force-md", cond),
        # 0.5 lower on every condition: overlapping unpaired CIs, a clear paired difference
        ("force_heading-md-s", "s"): _scores("force_heading-md-s", cond - 0.5),
        ("pure-md", "s"): _scores("pure-md", cond + rng.normal(0.0, 0.05, size=(3, 30))),
    }
    sets = [EvalSet("s", "hand-made", ())]
    rows = comparison_rows(list(dict.fromkeys(p for p, _ in scores)), scores, sets, runs=[], reps=1_000)
    return scores, sets, rows, paired_rows(rows, scores, sets, reps=1_000)


def test_paired_rows_are_the_best_against_all_and_all_against_the_references(case):
    scores, _, rows, paired = case
    here = [(p["policy"], p["baseline"]) for p in paired if p["metric"] == "ratio_error_pct"]
    assert here == [
        ("force_heading-md-s", "force-md"),
        ("force_heading-md-s", "pure-md"),
        ("pure-md", "force-md"),
    ]
    p = next(p for p in paired if p["metric"] == "ratio_error_pct" and p["baseline"] == "force-md"
             and p["policy"] == "force_heading-md-s")  # fmt: skip
    assert p["diff"] == pytest.approx(-0.5) and p["diff_ci_high"] == pytest.approx(-0.5)
    assert p["p_lower"] == 1.0 and p["n"] == 30 and p["n_pairs"] == 3
    assert p["adjusted_confidence"] == pytest.approx(1 - 0.05 / 3)
    assert p["diff_adj_ci_low"] <= p["diff_ci_low"]
    d = paired_difference_ci(
        scores[("pure-md", "s")].values["rms_torque"],
        scores[("force-md", "s")].values["rms_torque"],
        reps=1_000,
    )
    q = next(q for q in paired if q["metric"] == "rms_torque" and q["policy"] == "pure-md")
    assert (q["diff"], q["diff_ci_low"], q["diff_ci_high"]) == (d.point, d.low, d.high)
    # the unpaired intervals overlap, so the old CI-overlap rule would have called it a tie
    r = {x["policy"]: x for x in rows if x["metric"] == "ratio_error_pct"}
    assert r["force_heading-md-s"]["ci_high"] > r["force-md"]["ci_low"]


def test_verdict_is_decided_by_the_paired_difference(case):
    _, sets, rows, paired = case
    line = next(w for w in winners(rows, sets, paired) if "rotation-ratio" in w)
    assert line.startswith("- **s**, abs. rotation-ratio error: `force_heading-md-s` lowest")
    nearest = "(the nearest, `force-md`: -0.50 [-0.50, -0.50], P(lower) 1.00 [1.00, 1.00])"
    assert f"ahead of `force-md`, `pure-md` {nearest}" in line
    assert line.endswith("at the Bonferroni level over 3 pairs all of these hold.")
    # without the paired evidence nothing is called ahead
    assert "not separated from `force-md`, `pure-md`" in next(
        w for w in winners(rows, sets) if "rotation-ratio" in w
    )


def test_report_lists_the_pairs_against_the_references(case):
    _, sets, rows, paired = case
    md = markdown_report([p for p, _ in case[0]], rows, sets, [], 3, 1.0, "b", paired)
    assert "## Paired against the references" in md
    assert "### s, abs. rotation-ratio error (3 pairs: Bonferroni level 98.33 %)" in md
    assert "| `force_heading-md-s` | -0.50 [-0.50, -0.50], P(lower) 1.00 [1.00, 1.00] ** | - |" in md
    assert "Mean / mean of the worst 10 %" in md


def test_table3_reports_each_condition_over_the_runs():
    table3 = EvalSet(
        "table3", "Table 3", (Group("HermiesRotate-v0", {}, (0, 0), ("exp1 positive", "exp1 negative")),)
    )
    values = np.array([[1.0, 10.0], [3.0, 10.0]])
    scores = {
        ("pure-md", "table3"): _scores("pure-md", values, "table3"),
        ("force-md", "table3"): _scores("force-md", np.array([[5.0, 6.0]]), "table3"),
    }
    cond = condition_rows(scores, table3, reps=500)
    first = next(
        c
        for c in cond
        if c["condition"] == "exp1 positive" and c["metric"] == "rms_torque" and c["policy"] == "pure-md"
    )
    assert (first["mean"], first["ci_low"], first["ci_high"], first["n"]) == (2.0, 1.0, 3.0, 2)
    second = next(
        c
        for c in cond
        if c["condition"] == "exp1 negative" and c["metric"] == "rms_torque" and c["policy"] == "pure-md"
    )
    assert (second["mean"], second["ci_low"], second["ci_high"]) == (10.0, 10.0, 10.0)
    rows = comparison_rows(["pure-md", "force-md"], scores, [table3], runs=[], reps=200)
    md = markdown_report(["pure-md", "force-md"], rows, [table3], [], 2, 1.0, "b", (), cond)
    assert "### exp1 positive" in md and "| `pure-md` | 2.00 [1.00, 3.00] |" in md
    assert "| `force-md` | 5.00 | 5.00 | 5.000 | 5.000 | 5.00 |" in md  # one run: its value
