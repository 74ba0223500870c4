"""Score any policy on the comparison's sets, beside the committed results.

``python -m experiments.evaluate --suite {table3,held_out,stress,all} --policy SPEC`` runs the
sets of :func:`agents.comparison.evaluation_sets` (with the sizes of the committed run, so the
conditions and their seeds are the same) and reports, per set and metric, the policy's IQM, mean
and CVaR10 with their 95 % bootstrap intervals (:func:`agents.comparison.aggregate`) beside every
committed policy's (``docs/results/comparison.json``), and the paired differences against the
references ``force-md`` and ``force_heading-md-s`` (:func:`agents.comparison.paired_row`), their
per-condition values read from the committed ``episodes.csv``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.comparison import (
    EXTRA_STATISTICS,
    METRICS,
    REFERENCES,
    EvalSet,
    PolicyFactory,
    Scores,
    aggregate,
    evaluate_on_set,
    evaluation_sets,
    format_cell,
    format_pair,
    paired_row,
    result_row,
)

#: The suites: the sets each runs.
SUITES: dict[str, tuple[str, ...]] = {
    "table3": ("table3",),
    "held_out": ("held_out",),
    "stress": ("stress_mu", "stress_payload", "stress_radius", "stress_4wd"),
    "all": ("table3", "held_out", "stress_mu", "stress_payload", "stress_radius", "stress_4wd"),
}
#: Where the committed results are (``python -m experiments.compare --publish docs/results``).
COMMITTED = Path("docs/results")


def committed_results(directory: str | Path = COMMITTED) -> dict[str, Any] | None:
    """The committed comparison in ``directory``: its rows (``comparison.json``), episodes
    (``episodes.csv``) and set sizes (``training.json``'s config); None when it is not there."""
    d = Path(directory)
    if not (d / "comparison.json").is_file():
        return None
    out: dict[str, Any] = {"rows": json.loads((d / "comparison.json").read_text()), "episodes": []}
    if (d / "episodes.csv").is_file():
        with open(d / "episodes.csv", newline="") as f:
            out["episodes"] = list(csv.DictReader(f))
    cfg = json.loads((d / "training.json").read_text())["config"] if (d / "training.json").is_file() else {}
    out["held_out"], out["stress"] = int(cfg.get("held_out", 50)), int(cfg.get("stress", 15))
    return out


def suite_sets(suite: str, held_out: int = 50, stress: int = 15) -> list[EvalSet]:
    """The sets of ``suite`` (:data:`SUITES`) at those sizes."""
    if suite not in SUITES:
        raise ValueError(f"suite must be one of {list(SUITES)}, got {suite!r}")
    return [s for s in evaluation_sets(held_out, stress) if s.name in SUITES[suite]]


def scores_from_episodes(episodes: Sequence[dict[str, str]], policy: str, eval_set: EvalSet) -> Scores:
    """A committed policy's :class:`Scores` on ``eval_set``, from ``episodes.csv``'s rows (conditions
    in the set's order; raises ``ValueError`` when the committed conditions differ)."""
    return scores_on_conditions(episodes, policy, eval_set.name, eval_set.labels)


def scores_on_conditions(
    episodes: Sequence[dict[str, str]],
    policy: str,
    set_name: str,
    labels: Sequence[str],
    strict: bool = True,
) -> Scores:
    """``policy``'s :class:`Scores` on set ``set_name`` from ``episodes.csv``'s rows, one column per
    condition of ``labels`` in that order (NaN where a run lacks one). An episode of another
    condition raises ``ValueError`` when ``strict``, and is left out otherwise."""
    mine = [e for e in episodes if e["policy"] == policy and e["set"] == set_name]
    runs = sorted({int(e["run"]) for e in mine})
    s = Scores(policy, set_name, runs)
    if not runs:
        return s
    columns = {label: j for j, label in enumerate(labels)}
    for m in [*METRICS, None]:
        key = "reward" if m is None else m.key
        v = np.full((len(runs), len(columns)), np.nan)
        for e in mine:
            if e["condition"] not in columns:
                if not strict:
                    continue
                raise ValueError(f"the committed episodes of {policy} on {set_name} have condition "
                                 f"{e['condition']!r}, not one of this set's")  # fmt: skip
            v[runs.index(int(e["run"])), columns[e["condition"]]] = float(e[key])
        if m is None:
            s.rewards = v
        else:
            s.values[key] = v
    return s


def score_policy(
    name: str,
    make: PolicyFactory,
    sets: Sequence[EvalSet],
    interface: dict[str, Any],
    reps: int = 2_000,
    n_envs: int = 8,
) -> tuple[dict[str, Scores], list[dict[str, Any]]]:
    """``make``'s policy on each of ``sets`` through ``interface``: its :class:`Scores` by set and
    its rows (:func:`agents.comparison.result_row`: IQM, mean, CVaR10 with 95 % CIs)."""
    scores, rows = {}, []
    for s in sets:
        episodes = evaluate_on_set(make, s, n_envs=n_envs, interface=interface)
        sc = scores[s.name] = Scores.from_runs(name, s.name, [(0, episodes)])
        for m in METRICS:
            extra = {st: aggregate(sc, m.key, reps, statistic=st) for st in EXTRA_STATISTICS}
            rows.append(result_row(name, s.name, m.key, aggregate(sc, m.key, reps), extra))
    return scores, rows


def paired_verdicts(
    scores: dict[str, Scores],
    committed: dict[str, Any] | None,
    sets: Sequence[EvalSet],
    references: Sequence[str] = REFERENCES,
    reps: int = 2_000,
) -> list[dict[str, Any]]:
    """Per set, metric and reference (of the committed ``episodes``), the paired difference of the
    policy against it on the shared conditions (:func:`agents.comparison.paired_row`; Bonferroni
    over the references compared)."""
    if committed is None or not committed["episodes"]:
        return []
    out = []
    for s in sets:
        mine = scores[s.name]
        refs = [scores_from_episodes(committed["episodes"], r, s) for r in references]
        refs = [r for r in refs if r.supported]
        if not mine.supported:
            continue
        for m in METRICS:
            out += [paired_row(mine, r, m.key, len(refs), reps) for r in refs]
    return out


def suite_report(
    name: str,
    rows: Sequence[dict[str, Any]],
    paired: Sequence[dict[str, Any]],
    committed: dict[str, Any] | None,
    sets: Sequence[EvalSet],
) -> str:
    """The Markdown printed by ``--suite``: per set a table of IQM [95 % CI] per metric, the
    committed policies then ``name`` (marked), and the paired differences against the references."""
    lines = []
    if committed is None:
        lines += [f"No committed results at {COMMITTED}/comparison.json (publish a run with "
                  "`python -m experiments.compare --publish docs/results`): this policy's rows only.", ""]  # fmt: skip
    every = list(committed["rows"] if committed else []) + list(rows)
    index = {(r["policy"], r["set"], r["metric"]): r for r in every}
    policies = list(dict.fromkeys(r["policy"] for r in every if r["policy"] != name)) + [name]
    for s in sets:
        lines += [f"## {s.name}: {s.description}", "",
                  "| policy | " + " | ".join(m.key for m in METRICS) + " |",
                  "|---|" + "---|" * len(METRICS)]  # fmt: skip
        for p in policies:
            cells = [index.get((p, s.name, m.key)) for m in METRICS]
            if all(c is None for c in cells):
                continue
            label = f"**{p}** (this policy)" if p == name else f"`{p}`"
            lines.append(
                f"| {label} | " + " | ".join("-" if c is None else format_cell(c) for c in cells) + " |"
            )
        mine = [p for p in paired if p["set"] == s.name]
        if mine:
            lines += ["", f"Paired IQM difference of {name} minus the reference on the shared conditions "
                      "[95 % CI], P(lower) [95 % CI] (negative: this policy's error is lower):", ""]  # fmt: skip
            lines += [
                f"- {p['metric']} vs `{p['baseline']}`: {format_pair(p, p['metric'])}, n={p['n']}"
                for p in mine
            ]
        lines.append("")
    return "\n".join(lines)
