"""experiments.paired_runs: two comparisons' episodes, paired on their shared conditions."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from agents.stats import iqm
from experiments.paired_runs import PairedRunsConfig, main, paired_runs, read_episodes

FIELDS = ["policy", "run", "set", "condition", "reward", "ratio_error_pct", "rotation_error_pct",
          "final_position_error_m", "peak_friction_utilization", "rms_torque"]  # fmt: skip


def write_run(directory, values, conditions):
    """``values[policy]``: a (runs, conditions) matrix of rotation errors (the other metrics 1.0)."""
    directory.mkdir(parents=True, exist_ok=True)
    with (directory / "episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        for policy, m in values.items():
            for run, row in enumerate(m):
                for c, v in zip(conditions, row):
                    w.writerow({"policy": policy, "run": run, "set": "held_out", "condition": c,
                                "reward": -v, "ratio_error_pct": 1.0, "rotation_error_pct": v,
                                "final_position_error_m": 1.0, "peak_friction_utilization": 0.5,
                                "rms_torque": 10.0})  # fmt: skip
    return directory


def test_the_difference_is_the_after_runs_iqm_minus_the_before_runs_on_shared_conditions(tmp_path):
    rng = np.random.default_rng(0)
    conds = [f"seed {k}" for k in range(12)]
    # conditions differ a lot, runs hardly: only a pairing on the conditions separates a 0.5 shift
    base = rng.uniform(1.0, 5.0, 12) + rng.normal(0.0, 0.05, (4, 12))
    before = write_run(tmp_path / "a", {"p": base, "ctl": np.full((1, 12), 2.0)}, conds)
    # the after run has one condition fewer and an extra one: only the 11 shared are paired
    after_conds = conds[:11] + ["seed 99"]
    after = write_run(tmp_path / "b", {"p": base - 0.5, "ctl": np.full((1, 12), 2.0)}, after_conds)
    rows = paired_runs(PairedRunsConfig(before, after, metrics=("rotation_error_pct",), reps=500))
    by = {r["policy"]: r for r in rows}
    assert by["p"]["n"] == 11 and by["p"]["runs_before"] == [0, 1, 2, 3]
    want = iqm((base[:, :11] - 0.5).ravel()) - iqm(base[:, :11].ravel())
    assert by["p"]["diff"] == pytest.approx(want) == pytest.approx(-0.5)
    assert -0.7 < by["p"]["diff_adj_ci_low"] and by["p"]["diff_adj_ci_high"] < -0.3  # about the shift
    assert by["ctl"]["diff"] == 0.0 and by["ctl"]["diff_ci_low"] == by["ctl"]["diff_ci_high"] == 0.0
    assert by["p"]["n_pairs"] == 2  # Bonferroni over the two policies of the set and metric


def test_main_writes_the_page_and_refuses_what_it_cannot_pair(tmp_path, capsys):
    conds = ["seed 0", "seed 1", "seed 2", "seed 3"]
    before = write_run(tmp_path / "a", {"p": np.ones((2, 4))}, conds)
    after = write_run(tmp_path / "b", {"p": np.full((2, 4), 3.0), "q": np.ones((1, 4))}, conds)
    rows = main([str(before), str(after), "--out", str(tmp_path / "out"), "--reps", "200"])
    assert {r["metric"] for r in rows} == {"ratio_error_pct", "rotation_error_pct", "final_position_error_m"}
    page = (tmp_path / "out" / "paired_runs.md").read_text()
    assert "| `p` | 2 / 2 | 4 |" in page and "+2.00 [+2.00, +2.00] **" in page and "`q`" not in page
    assert json.loads((tmp_path / "out" / "paired_runs.json").read_text()) == rows
    assert "paired_runs" in capsys.readouterr().out
    with pytest.raises(ValueError, match=r"policies \['q'\] not in both runs"):
        paired_runs(PairedRunsConfig(before, after, policies=("q",)))
    with pytest.raises(ValueError, match=r"metrics must be among .*got \['speed'\]"):
        PairedRunsConfig(before, after, metrics=("speed",))
    with pytest.raises(ValueError, match="no episodes.csv"):
        read_episodes(tmp_path)
