"""Torque against the Motor Driver, the recipe equal and each interface tuned (issue 18 item 4).

    python -m experiments.interface [--seeds 10] [--timesteps 300000] [--tune-trials 16]
        [--out results/interface]

Trains ``pure`` PPO through both action interfaces with **one recipe**: every hyperparameter of
the tuned wide ``pure`` motor-driver table (``agents.config``: its rollout shape, learning rate,
discount, GAE, epochs, clip range, exploration scale, network, normalisation), its
``tracking_error`` feature and its reward weights, at the report's 20 Hz for both
(``wheel_driver_hz=20``: the torque policy's torques are held for 50 ms, as the Motor Driver
policy's setpoints are). Only ``action_mode`` differs. Each of ``--seeds`` training seeds of
``HermiesRandom-v0`` trains for ``--timesteps`` and is scored at its end on the validation
episodes (seeds 1,000,000 + k, ``--episodes`` of them; the same for every run).

**Each interface tuned** (``--tune-trials``, default 16; 0: the recipe only): before the runs,
each interface gets an Optuna study of its own by the protocol of ``docs/tuning/``
(:mod:`agents.tune`: ``--tune-trials`` trials of a quarter of ``--timesteps`` each, scored on
the validation seeds, the rollout's shape held, the recipe as trial 0, both interfaces in the
same search space, the Motor Driver's, which holds the recipe), named
``interface-{mode}`` (summaries in ``--docs``). Each study's best trial trains as an arm of its
own, ``{mode}_tuned``, over the same seeds, and replaces the recipe for that interface only if
its mean final validation reward over the seeds is higher (the protocol's confirmation at the
final budget). Nothing is scored on Table 3 or the held-out set.

For each arm and metric the script prints and writes the IQM with a 95 % interval from the
two-stage bootstrap over runs and episodes (``agents.stats.hierarchical_bootstrap_ci``), and the
paired difference torque minus Motor Driver on the shared episodes
(``agents.stats.paired_difference_ci``): with the recipe equal, and with each interface's
chosen hyperparameters.

Runs go to ``--out``/``{arm}``/``seed{S}`` and resume where they stopped (a finished run is
kept), the studies to ``--out``/``tune``; the trainings run two at a time as Ray tasks
(``--jobs``). Writes ``interface.json`` and ``interface.md`` (atomically).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from agents.config import TrainConfig, hyperparams_for
from agents.io import write_json_atomic, write_text_atomic
from agents.parallel import run_trials
from agents.stats import hierarchical_bootstrap_ci, paired_difference_ci
from agents.training import train
from agents.tune import TuneConfig, as_cli_overrides, command_line, optimize, summary_markdown

MODES = ("torque", "motor_driver")
#: The protocol's evaluations per trial (as the comparison's studies, docs/tuning/README.md).
TUNE_EVALUATIONS = 4
METRICS = ("ratio_error_pct", "rotation_error_pct", "final_position_error_m")


@dataclass
class Args:
    seeds: int = 10
    """Training seeds per interface (0 .. N-1)."""
    timesteps: int = 300_000
    """Environment steps per run."""
    episodes: int = 16
    """Validation episodes scored at each run's end (seeds 1,000,000 + k)."""
    jobs: int = 2
    """Trainings at a time (Ray tasks; 1: one after another here)."""
    tune_trials: int = 16
    """Trials of each interface's own study (each a quarter of ``--timesteps``); 0: no studies,
    the recipe for both."""
    out: Path = Path("results/interface")
    """Output directory."""
    docs: Path = Path("docs/tuning")
    """Directory of the studies' summaries (``interface-{mode}.md``)."""

    def __post_init__(self) -> None:
        for name in ("seeds", "timesteps", "episodes", "jobs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.tune_trials < 0:
            raise ValueError(f"tune_trials must be >= 0 (0: no studies), got {self.tune_trials}")


def recipe() -> dict[str, Any]:
    """The shared recipe: the tuned ``pure`` motor-driver table's entries (budget left out)."""
    hp = hyperparams_for("pure", "HermiesRandom-v0", action_mode="motor_driver")
    return {k: v for k, v in hp.items() if k != "n_timesteps"}


def study_config(args: Args, mode: str) -> TuneConfig:
    """The study of ``mode``'s own hyperparameters: the protocol's, from the recipe."""
    return TuneConfig(
        variant="pure", algo="ppo", action_mode=mode, env="HermiesRandom-v0", trials=args.tune_trials,
        timesteps=max(args.timesteps // 4, 1), evaluations=TUNE_EVALUATIONS, n_eval_episodes=args.episodes,
        hyperparams=as_cli_overrides({**recipe(), "n_timesteps": args.timesteps}), name=f"interface-{mode}",
        shape="table", space_mode="motor_driver",
        storage=f"sqlite:///{args.out / 'tune' / f'interface-{mode}.db'}", out=args.out / "tune" / mode,
        jobs=args.jobs, serial=args.jobs == 1, docs=args.docs,
        note=f"The interface comparison's study of the {mode} interface (experiments.interface): "
        f"the recipe as trial 0, each trial a quarter of its {args.timesteps:,}-step runs.",
    )  # fmt: skip


def tune(args: Args, mode: str, command: str) -> dict[str, Any] | None:
    """Run ``mode``'s study (resumed if stored), write its summary (written by ``command``); the
    best trial's overrides of the table (its budget left out), or ``None`` if the recipe (trial 0)
    is the best."""
    cfg = study_config(args, mode)
    study = optimize(cfg, log=lambda line: print(line, flush=True))
    write_text_atomic(cfg.docs / f"{cfg.study_name}.md", summary_markdown(study, cfg, command=command))
    best = study.best_trial
    if best.user_attrs.get("baseline"):
        return None
    return {k: v for k, v in best.user_attrs["overrides"].items() if k != "n_timesteps"}


def train_config(
    args: Args, mode: str, seed: int, arm: str | None = None, overrides: dict[str, Any] | None = None
) -> TrainConfig:
    """A run of ``mode`` (arm ``arm``, default ``mode``) with ``overrides`` (default the recipe)."""
    return TrainConfig(
        variant="pure", action_mode=mode, env="HermiesRandom-v0", timesteps=args.timesteps, seed=seed,
        out=args.out / (arm or mode) / f"seed{seed}", hyperparams=as_cli_overrides(overrides or recipe()),
        n_eval_episodes=args.episodes, eval_freq=max(args.timesteps // 4, 1), resume=True, progress_bar=False,
    )  # fmt: skip


def _train(config: TrainConfig) -> dict[str, Any]:
    result = train(config)
    with np.load(result.model_dir / "evaluations.npz") as ev:
        last = {m: np.abs(np.asarray(ev[f"metric_{m}"][-1], dtype=float)).tolist() for m in METRICS}
        reward = float(np.mean(ev["results"][-1]))
    arm = config.out.parent.name
    return {"arm": arm, "mode": config.action_mode, "seed": config.seed, "reward": reward,
            "wall_clock_s": result.wall_clock_s, **last}  # fmt: skip


def choose(runs: list[dict[str, Any]]) -> dict[str, str]:
    """Per interface the arm whose mean final validation reward over its seeds is highest: its
    tuned arm only if it beats the recipe (the protocol's confirmation)."""
    chosen = {}
    for mode in MODES:
        arms = sorted({r["arm"] for r in runs if r["mode"] == mode}, key=lambda a: a != mode)
        reward = {a: np.mean([r["reward"] for r in runs if r["arm"] == a]) for a in arms}
        chosen[mode] = max(arms, key=lambda a: (reward[a], a == mode))
    return chosen


def _paired(runs: list[dict[str, Any]], a: str, b: str) -> dict[str, Any]:
    out = {}
    for m in METRICS:
        d = paired_difference_ci(*(np.array([r[m] for r in runs if r["arm"] == x]) for x in (a, b)))
        out[m] = {"point": d.point, "low": d.low, "high": d.high}
    return out


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per arm and metric the IQM [95 % CI] and the mean final validation reward; per metric the
    paired difference torque - MD with the recipe (``paired_torque_minus_motor_driver``) and with
    each interface's chosen arm (``paired_chosen``; :func:`choose`)."""
    arms = sorted(
        {r["arm"] for r in runs}, key=lambda a: (a.removesuffix("_tuned") != "torque", a.endswith("_tuned"))
    )
    out: dict[str, Any] = {"iqm": {}, "reward": {}}
    for arm in arms:
        out["iqm"][arm] = {}
        out["reward"][arm] = float(np.mean([r["reward"] for r in runs if r["arm"] == arm]))
        for m in METRICS:
            e = hierarchical_bootstrap_ci(np.array([r[m] for r in runs if r["arm"] == arm]))
            out["iqm"][arm][m] = {"point": e.point, "low": e.low, "high": e.high}
    out["paired_torque_minus_motor_driver"] = _paired(runs, *MODES)
    out["chosen"] = choose(runs)
    out["paired_chosen"] = _paired(runs, out["chosen"]["torque"], out["chosen"]["motor_driver"])
    return out


def markdown(args: Args, summary: dict[str, Any], wall: float, tuned: dict[str, Any] | None = None) -> str:
    """The page: the arms' IQMs, the paired differences, and what each study chose."""
    unit = {"ratio_error_pct": "%", "rotation_error_pct": "%", "final_position_error_m": "m"}
    studies = (
        f"; each interface's own study: {args.tune_trials} trials of {max(args.timesteps // 4, 1):,} steps "
        f"(`{args.docs}/interface-{{mode}}.md`)"
        if args.tune_trials
        else ""
    )
    lines = [
        "# Torque against the Motor Driver, the recipe equal and each tuned",
        "",
        f"`pure` PPO, {args.seeds} training seeds per arm, {args.timesteps:,} steps each, the tuned "
        f"`pure` motor-driver table's recipe for both, 20 Hz{studies}; IQM over runs x {args.episodes} "
        f"validation episodes [95 % CI, two-stage bootstrap]; mean final validation reward; {wall:.0f} s.",
        "",
        "| arm | " + " | ".join(f"{m} ({unit[m]})" for m in METRICS) + " | reward |",
        "|---|" + "---|" * (len(METRICS) + 1),
    ]
    for arm, row in summary["iqm"].items():
        cells = [row[m] for m in METRICS]
        lines.append(
            f"| {arm} | "
            + " | ".join(f"{c['point']:.3g} [{c['low']:.3g}, {c['high']:.3g}]" for c in cells)
            + f" | {summary['reward'][arm]:.4g} |"
        )

    def paired(name: str, key: str) -> str:
        d = [summary[key][m] for m in METRICS]
        return (
            f"| {name} | "
            + " | ".join(f"{c['point']:+.3g} [{c['low']:+.3g}, {c['high']:+.3g}]" for c in d)
            + " | |"
        )

    lines.append(
        paired("torque - motor_driver, paired, the recipe equal", "paired_torque_minus_motor_driver")
    )
    chosen = summary["chosen"]
    if any(chosen[m] != m for m in MODES):
        lines.append(
            paired(f"{chosen['torque']} - {chosen['motor_driver']}, paired, each tuned", "paired_chosen")
        )
    lines.append("")
    for mode in MODES if args.tune_trials else ():
        if tuned is not None and tuned.get(mode) is None:
            lines.append(f"- `{mode}`: its study's best trial is the recipe (trial 0); no tuned arm.")
        else:
            kept = (
                "kept (higher mean validation reward)"
                if chosen[mode] != mode
                else "not kept: the recipe's validation reward is higher"
            )
            lines.append(f"- `{mode}_tuned`: its study's best trial, {kept}.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = sys.argv[1:] if argv is None else argv
    args = tyro.cli(Args, args=argv, description=__doc__)
    t0 = time.perf_counter()
    command = command_line("experiments.interface", list(argv))
    tuned = {mode: tune(args, mode, command) for mode in MODES} if args.tune_trials else {}
    configs = [
        train_config(args, mode, s, arm, over)
        for s in range(args.seeds)
        for mode in MODES
        for arm, over in ((mode, None), (f"{mode}_tuned", tuned.get(mode)))
        if arm == mode or over is not None
    ]
    done = 0

    def progress(i: int, r: dict[str, Any]) -> None:
        nonlocal done
        done += 1
        print(f"[interface] {done}/{len(configs)} done: {r['arm']} seed {r['seed']} "
              f"(validation ratio error mean {np.mean(r['ratio_error_pct']):.2f} %), "
              f"{time.perf_counter() - t0:.0f} s elapsed", flush=True)  # fmt: skip

    runs = run_trials(_train, configs, jobs=args.jobs, serial=args.jobs == 1, on_result=progress)
    summary = summarize(runs)
    wall = time.perf_counter() - t0
    record = {"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
              "recipe": recipe(), "tuned_overrides": tuned, "runs": runs, "summary": summary,
              "wall_s": wall}  # fmt: skip
    write_json_atomic(args.out / "interface.json", record)
    md = markdown(args, summary, wall, tuned if args.tune_trials else None)
    write_text_atomic(args.out / "interface.md", md)
    print(md)
    return record


if __name__ == "__main__":
    main()
