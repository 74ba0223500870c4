"""Two comparison runs, paired: what a change of table, budget or code did to each arm.

    python -m experiments.paired_runs BEFORE AFTER [--policies pure-md pure-md-s] \\
        [--sets held_out low_friction] [--metrics ratio_error_pct rotation_error_pct] \\
        [--out results/paired_runs]

``BEFORE`` and ``AFTER`` are directories an ``experiments.compare`` run wrote (or published:
``docs/results/``); only their ``episodes.csv`` is read. For every policy both runs hold (or those
of ``--policies``), every evaluation set and every metric, it gives the IQM of ``AFTER`` minus
that of ``BEFORE`` on the conditions both evaluated, with the 95 % paired two-stage bootstrap CI
of ``agents.stats.paired_difference_ci`` (each replicate draws the conditions once for both runs
and each run's training seeds within it) and the same CI at the Bonferroni level over the
policies compared per set and metric, and rliable's probability that a run of ``AFTER`` has the
lower error on a condition. Runs of the same seeds and sets share their conditions, so the
difference is the change's, not the draw's.

Writes ``paired_runs.json`` (one row per policy, set and metric) and ``paired_runs.md`` (one
table per set) into ``--out``, and prints the Markdown.
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tyro

from agents.comparison import METRICS, paired_row
from agents.io import write_json_atomic, write_text_atomic
from agents.suite import scores_on_conditions
from agents.tune import command_line

_METRIC_KEYS = tuple(m.key for m in METRICS)
_METRIC_UNITS = {m.key: m.unit for m in METRICS}


@dataclass
class PairedRunsConfig:
    before: tyro.conf.Positional[Path]
    """A comparison's directory (its ``episodes.csv``): the reference."""
    after: tyro.conf.Positional[Path]
    """A comparison's directory: the run whose difference from ``before`` is reported."""
    policies: tuple[str, ...] = ()
    """Policies to pair (each must be in both runs); default every policy both runs hold."""
    sets: tuple[str, ...] = ()
    """Evaluation sets to pair (each in both runs); default every set both hold."""
    metrics: tuple[str, ...] = ("ratio_error_pct", "rotation_error_pct", "final_position_error_m")
    """Metrics (``agents.comparison.METRICS``)."""
    out: Path = Path("results/paired_runs")
    """Directory for ``paired_runs.json`` and ``paired_runs.md``."""
    reps: int = 10_000
    """Bootstrap replicates."""
    title: str = field(default="")
    """The Markdown page's heading; default names the two directories."""

    def __post_init__(self) -> None:
        unknown = [m for m in self.metrics if m not in _METRIC_KEYS]
        if unknown or not self.metrics:
            raise ValueError(f"metrics must be among {list(_METRIC_KEYS)}, got {list(self.metrics)}")
        if self.reps < 100:
            raise ValueError(f"reps must be >= 100, got {self.reps}")


def read_episodes(directory: str | Path) -> list[dict[str, str]]:
    """The rows of ``episodes.csv`` of a comparison in ``directory``; ``ValueError`` naming the file
    if absent."""
    path = Path(directory) / "episodes.csv"
    if not path.is_file():
        raise ValueError(f"{directory}: no episodes.csv; give a directory experiments.compare wrote")
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _conditions(episodes: list[dict[str, str]], policy: str, set_name: str) -> set[str]:
    return {e["condition"] for e in episodes if e["policy"] == policy and e["set"] == set_name}


def _chosen(name: str, asked: tuple[str, ...], both: set[str], one: set[str]) -> list[str]:
    if not asked:
        return sorted(both)
    missing = [a for a in asked if a not in both]
    if missing:
        raise ValueError(
            f"{name} {missing} not in both runs; both hold {sorted(both)} (one: {sorted(one - both)})"
        )
    return list(asked)


def paired_runs(cfg: PairedRunsConfig) -> list[dict[str, Any]]:
    """One row per policy, set and metric: ``after`` minus ``before`` (``agents.comparison.PairRow``
    fields, with ``before``/``after`` the directories)."""
    before, after = read_episodes(cfg.before), read_episodes(cfg.after)
    held_b, held_a = ({(e["policy"], e["set"]) for e in eps} for eps in (before, after))
    pb, pa = {p for p, _ in held_b}, {p for p, _ in held_a}
    sb, sa = {s for _, s in held_b}, {s for _, s in held_a}
    policies = _chosen("policies", cfg.policies, pb & pa, pb | pa)
    sets = _chosen("sets", cfg.sets, sb & sa, sb | sa)
    rows = []
    for set_name in sets:
        here = [p for p in policies if (p, set_name) in held_b & held_a]
        for metric in cfg.metrics:
            for policy in here:
                shared = _conditions(before, policy, set_name) & _conditions(after, policy, set_name)
                if not shared:
                    continue
                conditions = sorted(shared)
                a = scores_on_conditions(after, policy, set_name, conditions, strict=False)
                b = scores_on_conditions(before, policy, set_name, conditions, strict=False)
                row = paired_row(a, b, metric, len(here), cfg.reps)
                rows.append({**row, "before": str(cfg.before), "after": str(cfg.after),
                             "runs_before": b.runs, "runs_after": a.runs})  # fmt: skip
    return rows


def _fmt(x: float, metric: str) -> str:
    return f"{x:+.3f}" if _METRIC_UNITS[metric] == "m" else f"{x:+.2f}"


def markdown(cfg: PairedRunsConfig, rows: list[dict[str, Any]], command: str) -> str:
    """One table per set: per policy and metric, the difference, its 95 % and Bonferroni CIs."""
    title = cfg.title or f"`{cfg.after}` minus `{cfg.before}`, paired"
    lines = [
        f"# {title}",
        "",
        f"    {command}",
        "",
        "IQM of the after run minus that of the before run on the conditions both evaluated [95 % "
        "paired two-stage bootstrap CI]; ** marks a CI that excludes 0 at the Bonferroni level over "
        "the policies compared in that set and metric. Negative: the after run has the lower error. "
        "Points for %, metres for m.",
    ]
    by_set: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        by_set[r["set"]].append(r)
    for set_name, set_rows in by_set.items():
        metrics = [m for m in cfg.metrics if any(r["metric"] == m for r in set_rows)]
        lines += ["", f"## {set_name}", "", "| policy | runs (before / after) | conditions | "
                  + " | ".join(f"{m} ({_METRIC_UNITS[m] or '1'})" for m in metrics) + " |",
                  "|---|---|---|" + "---|" * len(metrics)]  # fmt: skip
        for policy in dict.fromkeys(r["policy"] for r in set_rows):
            cells = []
            first = None
            for m in metrics:
                r = next((x for x in set_rows if x["policy"] == policy and x["metric"] == m), None)
                if r is None:
                    cells.append("")
                    continue
                first = first or r
                star = " **" if r["diff_adj_ci_low"] > 0 or r["diff_adj_ci_high"] < 0 else ""
                cells.append(
                    f"{_fmt(r['diff'], m)} [{_fmt(r['diff_ci_low'], m)}, {_fmt(r['diff_ci_high'], m)}]{star}"
                )
            runs = f"{len(first['runs_before'])} / {len(first['runs_after'])}"
            lines.append(f"| `{policy}` | {runs} | {first['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    args = sys.argv[1:] if argv is None else argv
    cfg = tyro.cli(PairedRunsConfig, args=args, description=__doc__)
    rows = paired_runs(cfg)
    page = markdown(cfg, rows, command_line("experiments.paired_runs", args))
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(cfg.out / "paired_runs.json", rows)
    write_text_atomic(cfg.out / "paired_runs.md", page)
    print(page)
    print(f"wrote {cfg.out}/paired_runs.{{json,md}}")
    return rows


if __name__ == "__main__":
    main()
