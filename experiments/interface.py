"""Torque against the Motor Driver with the recipe equal, over training seeds (issue 18 item 4).

    python -m experiments.interface [--seeds 10] [--timesteps 300000] [--out results/interface]

Trains ``pure`` PPO through both action interfaces with **one recipe**: every hyperparameter of
the tuned wide ``pure`` motor-driver table (``agents.config``: its rollout shape, learning rate,
discount, GAE, epochs, clip range, exploration scale, network, normalisation), its
``tracking_error`` feature and its reward weights, at the report's 20 Hz for both
(``wheel_driver_hz=20``: the torque policy's torques are held for 50 ms, as the Motor Driver
policy's setpoints are). Only ``action_mode`` differs. Each of ``--seeds`` training seeds of
``HermiesRandom-v0`` trains for ``--timesteps`` and is scored at its end on the validation
episodes (seeds 1,000,000 + k, ``--episodes`` of them; the same for every run). For each
interface and metric the script prints and writes the IQM with a 95 % interval from the
two-stage bootstrap over runs and episodes (``agents.stats.hierarchical_bootstrap_ci``), and the
paired difference torque minus Motor Driver on the shared episodes
(``agents.stats.paired_difference_ci``).

Runs go to ``--out``/``{torque,motor_driver}``/``seed{S}`` and resume where they stopped (a
finished run is kept); the two trainings run at a time as Ray tasks (``--jobs``). The table
is tuned through the Motor Driver (``docs/tuning/``); the torque interface gets no study of its
own, so the comparison is equal in recipe and budget, not in tuning. Writes ``interface.json``
and ``interface.md`` (atomically).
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
from agents.tune import as_cli_overrides

MODES = ("torque", "motor_driver")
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
    out: Path = Path("results/interface")
    """Output directory."""

    def __post_init__(self) -> None:
        for name in ("seeds", "timesteps", "episodes", "jobs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def recipe() -> dict[str, Any]:
    """The shared recipe: the tuned ``pure`` motor-driver table's entries (budget left out)."""
    hp = hyperparams_for("pure", "HermiesRandom-v0", action_mode="motor_driver")
    return {k: v for k, v in hp.items() if k != "n_timesteps"}


def train_config(args: Args, mode: str, seed: int) -> TrainConfig:
    return TrainConfig(
        variant="pure", action_mode=mode, env="HermiesRandom-v0", timesteps=args.timesteps, seed=seed,
        out=args.out / mode / f"seed{seed}", hyperparams=as_cli_overrides(recipe()),
        n_eval_episodes=args.episodes, eval_freq=max(args.timesteps // 4, 1), resume=True, progress_bar=False,
    )  # fmt: skip


def _train(config: TrainConfig) -> dict[str, Any]:
    result = train(config)
    with np.load(result.model_dir / "evaluations.npz") as ev:
        last = {m: np.abs(np.asarray(ev[f"metric_{m}"][-1], dtype=float)).tolist() for m in METRICS}
    return {"mode": config.action_mode, "seed": config.seed, "wall_clock_s": result.wall_clock_s, **last}


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per interface and metric the IQM [95 % CI]; per metric the paired difference torque - MD."""
    scores = {
        mode: {m: np.array([r[m] for r in runs if r["mode"] == mode]) for m in METRICS} for mode in MODES
    }
    out: dict[str, Any] = {"iqm": {}, "paired_torque_minus_motor_driver": {}}
    for mode in MODES:
        out["iqm"][mode] = {}
        for m in METRICS:
            e = hierarchical_bootstrap_ci(scores[mode][m])
            out["iqm"][mode][m] = {"point": e.point, "low": e.low, "high": e.high}
    for m in METRICS:
        d = paired_difference_ci(scores["torque"][m], scores["motor_driver"][m])
        out["paired_torque_minus_motor_driver"][m] = {"point": d.point, "low": d.low, "high": d.high}
    return out


def markdown(args: Args, summary: dict[str, Any], wall: float) -> str:
    unit = {"ratio_error_pct": "%", "rotation_error_pct": "%", "final_position_error_m": "m"}
    lines = [
        "# Torque against the Motor Driver, the recipe equal",
        "",
        f"`pure` PPO, {args.seeds} training seeds per interface, {args.timesteps:,} steps each, the tuned "
        f"`pure` motor-driver table's recipe for both, 20 Hz; IQM over runs x {args.episodes} validation "
        f"episodes [95 % CI, two-stage bootstrap]; {wall:.0f} s.",
        "",
        "| interface | " + " | ".join(f"{m} ({unit[m]})" for m in METRICS) + " |",
        "|---|" + "---|" * len(METRICS),
    ]
    for mode in MODES:
        cells = [summary["iqm"][mode][m] for m in METRICS]
        lines.append(
            f"| {mode} | "
            + " | ".join(f"{c['point']:.3g} [{c['low']:.3g}, {c['high']:.3g}]" for c in cells)
            + " |"
        )
    d = [summary["paired_torque_minus_motor_driver"][m] for m in METRICS]
    lines.append("| torque - motor_driver, paired | " + " | ".join(f"{c['point']:+.3g} [{c['low']:+.3g}, {c['high']:+.3g}]" for c in d) + " |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = tyro.cli(Args, args=sys.argv[1:] if argv is None else argv, description=__doc__)
    t0 = time.perf_counter()
    configs = [train_config(args, mode, s) for s in range(args.seeds) for mode in MODES]
    done = 0

    def progress(i: int, r: dict[str, Any]) -> None:
        nonlocal done
        done += 1
        print(f"[interface] {done}/{len(configs)} done: {r['mode']} seed {r['seed']} "
              f"(validation ratio error mean {np.mean(r['ratio_error_pct']):.2f} %), "
              f"{time.perf_counter() - t0:.0f} s elapsed", flush=True)  # fmt: skip

    runs = run_trials(_train, configs, jobs=args.jobs, serial=args.jobs == 1, on_result=progress)
    summary = summarize(runs)
    wall = time.perf_counter() - t0
    record = {"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
              "recipe": recipe(), "runs": runs, "summary": summary, "wall_s": wall}  # fmt: skip
    write_json_atomic(args.out / "interface.json", record)
    md = markdown(args, summary, wall)
    write_text_atomic(args.out / "interface.md", md)
    print(md)
    return record


if __name__ == "__main__":
    main()
