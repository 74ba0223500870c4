"""The episode metrics against the physics rate (the evidence for the default ``physics_hz``).

    python -m experiments.convergence [--rates 100 200 500 1000 4000] [--random 10] [--swivel-model coulomb]
        [--caster-solver implicit] [--perturb 1e-7] [--out results/convergence]
    python -m experiments.convergence --plot A/convergence.json B/convergence.json [--labels a b]
        [--figure results/convergence/convergence_compared.png]

Runs Table 3's eight cases and ``--random`` randomised tasks (with both
classical controllers) at every rate, prints the largest deviation of each
metric from the finest rate, and writes ``convergence.json`` and
``convergence.md`` into ``--out``. ``--swivel-model`` picks the casters' swivel friction
(``HermiesEnv(swivel_model=...)``: ``coulomb``, v0's, or ``regularised``), ``--caster-solver``
how the casters are solved (Chipmunk's joints, ``v0`` or ``resolved``: ``-v3``'s; or ``implicit``,
``-v4``'s and the default). ``--perturb``
adds how well the finest rate itself defines each metric: its spread when a wheel's toe
moves by a tiny amount.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro

from agents.convergence import (
    conditioning,
    convergence_study,
    figure,
    markdown,
    random_runs,
    step_cost,
    table3_runs,
)
from agents.io import save_figure_atomic, write_json_atomic, write_text_atomic


@dataclass
class Args:
    rates: list[float] = field(default_factory=lambda: [100.0, 200.0, 500.0, 1000.0, 4000.0])
    """Physics rates, Hz, each a multiple of the 100 Hz control rate; the finest is the reference."""
    random: int = 10
    """Randomised tasks (``HermiesRandom-v0`` seeds 0 .. N-1), each run with both controllers."""
    swivel_model: Literal["coulomb", "regularised"] = "coulomb"
    """The casters' swivel friction model of every env (``HermiesEnv(swivel_model=...)``)."""
    caster_solver: Literal["v0", "resolved", "implicit"] | None = None
    """How the casters are solved in every env (``HermiesEnv(caster_solver=...)``: Chipmunk's
    joints, ``v0`` or ``resolved`` (``-v3``'s default), or ``implicit``, in the contact solve
    (``-v4``'s default)); default the latest version's, ``implicit``, or with ``--swivel-model
    regularised`` ``v0`` (the implicit solver takes the Coulomb swivel)."""
    perturb: float = 0.0
    """If > 0: the conditioning of the reference, every episode again at the finest rate with
    the second wheel's toe shifted by +- this many rad (e.g. 1e-7), and the largest spread of each
    metric (``agents.convergence.conditioning``); 0: not measured."""
    plot: tuple[Path, ...] = ()
    """Instead of the study: draw the ``convergence.json`` files given (earlier runs' ``--out``)
    into one figure, one line per file, labelled by ``--labels``, written to ``--figure``."""
    labels: tuple[str, ...] = ()
    """The ``--plot`` files' labels (default: each run's swivel model and caster solver)."""
    figure: Path = Path("results/convergence/convergence_compared.png")
    """Where ``--plot`` writes its figure."""
    step_cost: bool = False
    """Instead of the study: the step's cost at 100 Hz with v0's physics, the regularised swivel,
    the resolved and the implicit caster solver, alternated (the single env and the vector env of 64)."""
    out: Path = Path("results/convergence")
    """Output directory."""


def main(argv: list[str] | None = None) -> dict:
    args = tyro.cli(Args, args=argv, description=__doc__)
    if args.random < 0:
        raise SystemExit(f"--random must be >= 0, got {args.random}")
    if not args.perturb >= 0.0:
        raise SystemExit(f"--perturb must be >= 0 rad (0: not measured), got {args.perturb}")
    if args.plot:
        return plot(args)
    if args.step_cost:
        cost = step_cost()
        for name, shapes in cost.items():
            for shape, times in shapes.items():
                ratio = min(times) / min(cost["coulomb"][shape])
                print(
                    f"{name} ({shape}): {' '.join(f'{1e6 * t:.1f}' for t in times)} us/step, "
                    f"best {ratio:.3f}x coulomb (v0)"
                )
        return cost
    if args.caster_solver is None:
        args.caster_solver = "implicit" if args.swivel_model == "coulomb" else "v0"
    if args.caster_solver == "implicit" and args.swivel_model != "coulomb":
        raise SystemExit(
            "--caster-solver implicit solves the Coulomb swivel: drop --swivel-model regularised"
        )
    kwargs = () if args.swivel_model == "coulomb" else (("swivel_model", args.swivel_model),)
    if args.caster_solver != "v0":
        kwargs += (("caster_solver", args.caster_solver),)
    runs = table3_runs(kwargs) + random_runs(args.random, env_kwargs=kwargs)
    done = []

    def progress(name: str) -> None:
        done.append(name)
        print(f"[{len(done)}/{len(runs)}] {name}", flush=True)

    study = convergence_study(args.rates, runs, progress)
    if args.perturb > 0.0:
        done.clear()
        conditioning(study, runs, args.perturb, progress)
    study["swivel_model"] = args.swivel_model
    study["caster_solver"] = args.caster_solver
    text = f"Swivel friction: {args.swivel_model}; caster solver: {args.caster_solver}.\n\n" + markdown(study)
    print(text)
    write_json_atomic(args.out / "convergence.json", study)
    write_text_atomic(args.out / "convergence.md", text)
    save_figure_atomic(figure({study_label(study): study}), args.out / "convergence.png", dpi=120)
    return study


def study_label(study: dict) -> str:
    """A study's physics as a label: its swivel model and caster solver (v0's where a study written
    before they were recorded lacks them)."""
    return f"{study.get('swivel_model', 'coulomb')}, {study.get('caster_solver', 'v0')}"


def plot(args: Args) -> dict:
    """``--plot``: earlier studies in one figure."""
    import json

    if args.labels and len(args.labels) != len(args.plot):
        raise SystemExit(f"--labels: {len(args.labels)} labels for {len(args.plot)} --plot files")
    studies = {}
    for i, path in enumerate(args.plot):
        if not path.is_file():
            raise SystemExit(f"--plot: no file {path} (a convergence.json of an earlier run)")
        study = json.loads(path.read_text())
        studies[args.labels[i] if args.labels else study_label(study)] = study
    save_figure_atomic(figure(studies), args.figure, dpi=120)
    print(f"wrote {args.figure}")
    return studies


if __name__ == "__main__":
    main()
