"""The episode metrics against the physics rate (the evidence for the default ``physics_hz``).

    python -m experiments.convergence [--rates 100 200 500 1000 4000] [--random 10] [--out results/convergence]

Runs Table 3's eight cases and ``--random`` randomised tasks (with both
classical controllers) at every rate, prints the largest deviation of each
metric from the finest rate, and writes ``convergence.json`` and
``convergence.md`` into ``--out``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import tyro

from agents.convergence import convergence_study, markdown, random_runs, table3_runs
from agents.io import write_json_atomic, write_text_atomic


@dataclass
class Args:
    rates: list[float] = field(default_factory=lambda: [100.0, 200.0, 500.0, 1000.0, 4000.0])
    """Physics rates, Hz, each a multiple of the 100 Hz control rate; the finest is the reference."""
    random: int = 10
    """Randomised tasks (``HermiesRandom-v0`` seeds 0 .. N-1), each run with both controllers."""
    out: Path = Path("results/convergence")
    """Output directory."""


def main(argv: list[str] | None = None) -> dict:
    args = tyro.cli(Args, args=argv, description=__doc__)
    if args.random < 0:
        raise SystemExit(f"--random must be >= 0, got {args.random}")
    runs = table3_runs() + random_runs(args.random)
    done = []

    def progress(name: str) -> None:
        done.append(name)
        print(f"[{len(done)}/{len(runs)}] {name}", flush=True)

    study = convergence_study(args.rates, runs, progress)
    text = markdown(study)
    print(text)
    write_json_atomic(args.out / "convergence.json", study)
    write_text_atomic(args.out / "convergence.md", text)
    return study


if __name__ == "__main__":
    main()
