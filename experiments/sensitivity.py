"""The comparison's metrics and verdicts over the simulator's unknowns (issue 16 items 3-4).

    python -m experiments.sensitivity [--quick] [--draws 16] [--policy DIR ...] [--out results/sensitivity]

Draws the unknowns of :data:`hermies_env.unknowns.UNKNOWNS` from their ranges (a scrambled
Sobol sequence or a Latin hypercube), runs Table 3's four conditions and the held-out
randomised tasks with every compared classical controller through the comparison's
interfaces (``experiments.compare``'s entries: torque, ``-md``, ``-md-s``) and with the
trained policies given (on the first ``--policy-draws`` draws), and writes into ``--out``:
``draws/draw_NNNN.json`` (one per draw, as it completes: a rerun resumes), ``sensitivity.md``
(the band of every metric, the unknowns it moves with, and the verdicts across the band),
``sensitivity.csv``, ``verdicts.csv``, ``sensitivity.json`` and ``sensitivity.png``; with several
seeds of a learner (``runs/P/seed0 runs/P/seed1 ...``), ``learner_verdicts.csv`` and a table of
its verdicts over the seeds.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro

from agents.io import save_figure_atomic, write_csv_atomic, write_json_atomic, write_text_atomic
from agents.registry import policy_env_kwargs
from agents.sensitivity import (
    Arm,
    design,
    figure,
    learner_verdicts,
    markdown,
    run_design,
    sensitivity_rows,
    verdict_rows,
)
from experiments.compare import CompareConfig, entries
from hermies_env.unknowns import UNKNOWNS


@dataclass
class Args:
    quick: bool = False
    """Smoke-test size: 4 draws, 4 held-out tasks (about 5 minutes on 2 busy cores)."""
    draws: int | None = None
    """Draws of the unknowns; default 16 (4 with --quick): about 1.5 minutes each on 2 busy cores."""
    held_out: int | None = None
    """Held-out randomised tasks per draw; default 8 (4 with --quick)."""
    method: Literal["sobol", "lhs"] = "sobol"
    """The design: a scrambled Sobol sequence (powers of two balanced) or a Latin hypercube."""
    seed: int = 0
    """The design's seed."""
    unknowns: tuple[str, ...] | None = None
    """The unknowns drawn (names of hermies_env.unknowns.UNKNOWNS); default all, the rest at their defaults."""
    swivel_model: Literal["coulomb", "regularised"] = "coulomb"
    """The envs' swivel friction model (HermiesEnv's swivel_model)."""
    caster_solver: Literal["v0", "resolved", "implicit"] = "v0"
    """How the casters are solved (HermiesEnv's caster_solver; ``resolved``: -v3's, ``implicit``: -v4's)."""
    controllers: tuple[str, ...] | None = None
    """The classical arms (controllers.registry names); default the compared ones."""
    policy: list[Path] = field(default_factory=list)
    """Trained policies (run directories), repeatable; each through the interface it was trained on."""
    policy_draws: int = 4
    """The trained policies run on the first N draws only."""
    eval_envs: int = 8
    """Vehicles per batched evaluation."""
    out: Path | None = None
    """Output directory; default results/sensitivity (results/sensitivity_quick with --quick)."""


def policy_name(path: Path) -> str:
    """A trained policy's arm name: its run directory's name, or for a ``seedN`` directory (the
    comparison's ``runs/{policy}/seedN``) the policy's, ``{policy}@seedN``."""
    path = Path(path)
    if re.fullmatch(r"seed\d+", path.name) and path.parent.name:
        return f"{path.parent.name}@{path.name}"
    return path.name


def arms(args: Args) -> list[Arm]:
    """The classical arms of the comparison (its entries' names and interfaces), then the policies.
    Raises ``ValueError`` when two arms would share a name."""
    cfg = CompareConfig(variants=(), controllers=args.controllers)
    out = [Arm(e.name, controller=e.controller, interface=e.interface) for e in entries(cfg)]
    for path in args.policy:
        kwargs = policy_env_kwargs(path)
        out.append(Arm(policy_name(path), model_dir=str(path), interface=kwargs, subset=args.policy_draws))
    names = [a.name for a in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"--policy: two arms are named {twice}; give run directories with distinct names")
    return out


def main(argv: list[str] | None = None) -> dict:
    args = tyro.cli(Args, args=argv, description=__doc__)
    n_draws = args.draws if args.draws is not None else (4 if args.quick else 16)
    held_out = args.held_out if args.held_out is not None else (4 if args.quick else 8)
    out = args.out or Path("results/sensitivity_quick" if args.quick else "results/sensitivity")
    names = args.unknowns if args.unknowns is not None else tuple(UNKNOWNS)
    missing = [n for n in names if n not in UNKNOWNS]
    if missing:
        raise SystemExit(f"--unknowns: unknown names {missing}; allowed: {list(UNKNOWNS)}")
    draws = design({n: UNKNOWNS[n] for n in names}, n_draws, args.method, args.seed)
    compared = arms(args)
    print(
        f"{n_draws} draws of {len(names)} unknowns x {len(compared)} arms, {held_out} held-out tasks",
        flush=True,
    )
    t0 = time.perf_counter()
    env_kwargs = {"swivel_model": args.swivel_model}
    if args.caster_solver != "v0":  # v0's runs keep the kwargs (and stored draws) they had
        env_kwargs["caster_solver"] = args.caster_solver
    results = run_design(draws, compared, out, held_out, env_kwargs, args.eval_envs, print)
    sens = sensitivity_rows(results)
    verdicts = verdict_rows(results)
    text = markdown(sens, verdicts, len(results))
    print(text)
    print(f"{time.perf_counter() - t0:.0f} s", flush=True)
    write_text_atomic(out / "sensitivity.md", text)
    write_csv_atomic(out / "sensitivity.csv", sens)
    write_csv_atomic(out / "verdicts.csv", verdicts)
    per_learner = learner_verdicts(verdicts)
    if per_learner:
        write_csv_atomic(out / "learner_verdicts.csv", per_learner)
    summary = {
        "draws": draws, "unknowns": list(names), "held_out": held_out, "method": args.method,
        "swivel_model": args.swivel_model, "caster_solver": args.caster_solver,
        "arms": [a.name for a in compared],
        "sensitivity": sens, "verdicts": verdicts, "learner_verdicts": per_learner,
    }  # fmt: skip
    write_json_atomic(out / "sensitivity.json", summary)
    save_figure_atomic(figure(results, sens), out / "sensitivity.png", dpi=120, bbox_inches="tight")
    return summary


if __name__ == "__main__":
    main()
