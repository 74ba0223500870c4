"""Time to quality: how fast, in wall-clock seconds, each rollout shape of ``pure-md`` learns.

    python -m experiments.time_to_quality [--shapes wide legacy ...] [--seeds 100 101] \\
        [--target 0.2] [--out results/time_to_quality] [--jobs 2]

Issue 17 asks that the training tables be chosen by time-to-quality curves, not by steps per
second. This trains ``pure`` through the Motor Driver on ``HermiesRandom-v0`` with each of
``--shapes`` (:data:`SHAPES`: today's table, the wide batch it replaced, and variations of their
rollout shape, learning rate and reward weights, each a set of ``experiments.train
--hyperparams`` overrides) on each of ``--seeds`` (training seeds, by default not the comparison's 0-9), validating every
``--eval-freq`` steps on ``--n-eval-episodes`` validation episodes (seeds 1,000,000+; never
Table 3, held-out or stress conditions). For each run it reports the wall-clock seconds and the
steps to the first validation whose mean absolute ratio error is at most ``--target`` percent
(validation time included, from the untrained policy's validation on), the best and final
validation errors, and the end-to-end steps per second.

Writes into ``--out``: each run in ``{shape}-seed{S}/`` (an ``experiments.train`` run
directory; a call again reuses the finished runs), ``time_to_quality.json`` (per run the
figures above and the validation curve), ``time_to_quality.md`` (the table) and
``time_to_quality.png`` (validation ratio error against wall-clock seconds and against steps,
one line per run). The runs train two at a time by default (Ray tasks of one CPU each); a run's
seconds are measured beside the other one, as the comparison trains.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from agents.config import TrainConfig
from agents.io import save_figure_atomic, write_json_atomic, write_text_atomic
from agents.parallel import run_trials
from agents.tune import command_line
from experiments.benchmark import epochs_before, table_overrides

ENV = "HermiesRandom-v0"
_LEGACY_WEIGHTS = "env_kwargs:{'wheel_driver_hz': 20.0, 'reward_weights': {'tracking': 10.0, 'ratio': 0.2}}"
_LR_LEGACY = "learning_rate:'lin_3e-4'"
#: The shapes measured before today's table's 3 epochs (agents.config.PURE_MOTOR_DRIVER_EPOCHS) keep
#: the 10 they were measured with.
_EPOCHS_10 = epochs_before()


def _long_rollouts(n_envs: int, n_steps: int, batch_size: int) -> tuple[str, tuple[str, ...]]:
    """A shape with ``n_envs`` x ``n_steps`` rollouts and minibatch ``batch_size`` at the legacy
    table's ``lin_3e-4`` and 2M steps, today's reward weights: (what it is, its overrides)."""
    return (
        f"{n_envs} x {n_steps}, minibatch {batch_size:,}, lin_3e-4, 2M, today's reward weights",
        (
            f"n_envs:{n_envs}",
            f"n_steps:{n_steps}",
            f"batch_size:{batch_size}",
            _LR_LEGACY,
            _EPOCHS_10,
            "n_timesteps:2000000",
        ),
    )


#: The wide batch's rollout and budget (``agents.config.WIDE_BATCH``, the table before
#: ``agents.config.LONG_ROLLOUTS``), as overrides of today's table.
_WIDE = table_overrides("wide")
*_WIDE_SHAPE, _WIDE_BUDGET = _WIDE  # n_envs, n_steps, batch_size, n_epochs; n_timesteps
_WIDE_ROLLOUT = tuple(_WIDE_SHAPE[:2])  # n_envs, n_steps

#: The shapes: name -> (what it is, its overrides of today's ``pure`` motor-driver table).
SHAPES: dict[str, tuple[str, tuple[str, ...]]] = {
    "table": ("today's table: 64 x 64, minibatch 512, lin_1e-3, 3 epochs, 2M", ()),
    "wide": ("the wide batch: 128 x 32, minibatch 1,024, lin_1e-3, 10 epochs, 1M", _WIDE),
    "wide_mb512": (
        "the wide batch, minibatch 512",
        (*_WIDE_ROLLOUT, "batch_size:512", _EPOCHS_10, _WIDE_BUDGET),
    ),
    "wide_mb256": (
        "the wide batch, minibatch 256",
        (*_WIDE_ROLLOUT, "batch_size:256", _EPOCHS_10, _WIDE_BUDGET),
    ),
    "wide_legacy_rest": (
        "the wide batch's shape with the legacy table's learning rate, budget and reward weights",
        (*_WIDE_SHAPE, _LR_LEGACY, "n_timesteps:2000000", _LEGACY_WEIGHTS),
    ),
    "legacy": ("the table before issue 17: 16 x 256, minibatch 256, lin_3e-4, 2M, weights 10/0.2", ()),
    "legacy_shape": (
        "the legacy shape (16 x 256, minibatch 256, lin_3e-4, 2M), today's reward weights",
        ("n_envs:16", "n_steps:256", "batch_size:256", _LR_LEGACY, _EPOCHS_10, "n_timesteps:2000000"),
    ),
    "32x128": _long_rollouts(32, 128, 512),
    "32x128_mb1024": _long_rollouts(32, 128, 1024),
    "64x64": _long_rollouts(64, 64, 512),
    # the update was the largest cost of the step at 10 epochs (README, Benchmarks): the epochs
    # today's table had before, and between
    "table_epochs10": ("today's table, 10 epochs (the table before its 3 epochs)", (_EPOCHS_10,)),
    "table_epochs5": ("today's table, 5 epochs", ("n_epochs:5",)),
    "table_epochs5_mb1024": ("today's table, 5 epochs, minibatch 1,024", ("n_epochs:5", "batch_size:1024")),
    # twice the sub-envs and the minibatch: half the update's and the rollout's per-call cost per step
    "table_128x64_mb1024": (
        "today's table with 128 x 64 rollouts and minibatch 1,024",
        ("n_envs:128", "batch_size:1024"),
    ),
}


def shape_overrides(name: str) -> tuple[str, ...]:
    """The ``--hyperparams`` overrides of shape ``name``; ``ValueError`` naming the allowed ones."""
    if name not in SHAPES:
        raise ValueError(f"shape must be one of {list(SHAPES)}, got {name!r}")
    return table_overrides("legacy") if name == "legacy" else SHAPES[name][1]


@dataclass
class TimeToQualityConfig:
    shapes: tuple[str, ...] = ("table", "wide", "legacy", "legacy_shape", "32x128")
    """Shapes to train (:data:`SHAPES`)."""
    seeds: tuple[int, ...] = (100, 101)
    """Training seeds of every shape (0..999)."""
    target: float = 0.2
    """The quality: a mean absolute validation ratio error (%) at most this."""
    eval_freq: int = 65_536
    """Environment steps between validations (at the next rollout end)."""
    n_eval_episodes: int = 16
    """Validation episodes per validation (seeds 1,000,000+)."""
    out: Path = Path("results/time_to_quality")
    """Directory of the runs and the result files."""
    jobs: int = 2
    """Runs at a time (Ray tasks of one CPU each)."""
    serial: bool = False
    """One run after another in this process, without Ray."""

    def __post_init__(self) -> None:
        for name in self.shapes:
            shape_overrides(name)
        if not self.shapes or not self.seeds:
            raise ValueError(f"shapes and seeds must each name at least one, got {self.shapes}, {self.seeds}")
        bad = [s for s in self.seeds if not 0 <= s <= 999]
        if bad:
            raise ValueError(f"seeds must be in 0..999, got {bad}")
        if not self.target > 0:
            raise ValueError(f"target must be > 0 (a ratio error in %), got {self.target}")
        if self.eval_freq < 1 or self.n_eval_episodes < 1 or self.jobs < 1:
            raise ValueError(
                f"eval_freq, n_eval_episodes and jobs must be >= 1, got {self.eval_freq}, "
                f"{self.n_eval_episodes}, {self.jobs}"
            )


def run_config(cfg: TimeToQualityConfig, shape: str, seed: int) -> TrainConfig:
    """The ``experiments.train`` run of ``shape`` and ``seed`` (resumed, or reused when finished)."""
    return TrainConfig(
        variant="pure", action_mode="motor_driver", env=ENV, seed=seed, out=cfg.out / f"{shape}-seed{seed}",
        hyperparams=shape_overrides(shape), eval_freq=cfg.eval_freq, n_eval_episodes=cfg.n_eval_episodes,
        checkpoint_freq=10**9, progress_bar=False, resume=True,
    )  # fmt: skip


def curve_summary(evaluations: Path, target: float) -> dict[str, Any]:
    """From a run's ``evaluations.npz``: the validation curve (steps, seconds since the first
    validation, mean absolute ratio / true rotation error in %, final position error in m), the
    first validation at most ``target`` (seconds and steps; None if never), and the best and
    final ratio errors."""
    with np.load(evaluations) as ev:
        steps = ev["timesteps"].astype(int)
        seconds = ev["wall_clock"] - ev["wall_clock"][0]
        ratio = np.abs(ev["metric_ratio_error_pct"]).mean(axis=1)
        rotation = np.abs(ev["metric_rotation_error_pct"]).mean(axis=1)
        position = np.abs(ev["metric_final_position_error_m"]).mean(axis=1)
    hit = np.flatnonzero(ratio <= target)
    return {
        "seconds_to_target": float(seconds[hit[0]]) if hit.size else None,
        "steps_to_target": int(steps[hit[0]]) if hit.size else None,
        "best_ratio_error_pct": float(ratio.min()),
        "best_at_steps": int(steps[int(ratio.argmin())]),
        "final_ratio_error_pct": float(ratio[-1]),
        "final_rotation_error_pct": float(rotation[-1]),
        "final_position_error_m": float(position[-1]),
        "curve": [
            [int(t), float(s), float(r), float(q), float(p)]
            for t, s, r, q, p in zip(steps, seconds, ratio, rotation, position, strict=True)
        ],
    }


def _run(item: tuple[TimeToQualityConfig, str, int]) -> dict[str, Any]:
    from agents.training import train

    cfg, shape, seed = item
    r = train(run_config(cfg, shape, seed))
    return {
        "shape": shape, "seed": seed, "timesteps": int(r.timesteps), "wall_clock_s": float(r.wall_clock_s),
        "steps_per_s": float(r.steps_per_s), "reused": bool(r.skipped),
        **curve_summary(r.model_dir / "evaluations.npz", cfg.target),
    }  # fmt: skip


def _fmt(x: float | None, spec: str) -> str:
    return "not reached" if x is None else format(x, spec)


def markdown(cfg: TimeToQualityConfig, runs: list[dict[str, Any]], command: str) -> str:
    lines = [
        "# Time to quality of `pure-md`'s rollout shapes",
        "",
        f"Written by `{command}`: `pure` through the Motor Driver on `{ENV}`, validation every "
        f"{cfg.eval_freq:,} steps on {cfg.n_eval_episodes} validation episodes (seeds 1,000,000+). "
        f"Quality: a mean absolute validation ratio error of at most {cfg.target:g} %. Seconds from the "
        "untrained policy's validation on, validation included, two runs at a time.",
        "",
        "| shape | what | seed | steps/s | seconds to quality | steps to quality | best ratio error (%) | "
        "final ratio / true rotation error (%), final position (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        lines.append(
            f"| `{r['shape']}` | {SHAPES[r['shape']][0]} | {r['seed']} | {r['steps_per_s']:,.0f} | "
            f"{_fmt(r['seconds_to_target'], '.0f')} | {_fmt(r['steps_to_target'], ',')} | "
            f"{r['best_ratio_error_pct']:.3f} at {r['best_at_steps']:,} | {r['final_ratio_error_pct']:.3f} / "
            f"{r['final_rotation_error_pct']:.2f} / {r['final_position_error_m']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def figure(cfg: TimeToQualityConfig, runs: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    colours = {name: f"C{k}" for k, name in enumerate(cfg.shapes)}
    for r in runs:
        c = np.asarray(r["curve"], dtype=float)
        for ax, x in zip(axes, (c[:, 1], c[:, 0] / 1e6), strict=True):
            ax.plot(x, c[:, 2], color=colours[r["shape"]], alpha=0.8, lw=1.2,
                    label=r["shape"] if r["seed"] == cfg.seeds[0] else None)  # fmt: skip
    for ax, xlabel in zip(
        axes, ("wall-clock seconds (validation included)", "environment steps (M)"), strict=True
    ):
        ax.axhline(cfg.target, color="k", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean |validation ratio error| (%)")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"pure-md: validation ratio error per rollout shape (seeds {', '.join(map(str, cfg.seeds))})"
    )
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    args = sys.argv[1:] if argv is None else argv
    cfg = tyro.cli(TimeToQualityConfig, args=args, description=__doc__)
    items = [(cfg, shape, seed) for shape in cfg.shapes for seed in cfg.seeds]
    t0 = time.perf_counter()
    print(
        f"[time_to_quality] {len(items)} runs ({len(cfg.shapes)} shapes x {len(cfg.seeds)} seeds) in {cfg.out}"
    )

    def report(i: int, r: dict[str, Any]) -> None:
        done = " (already trained)" if r["reused"] else ""
        secs = r["seconds_to_target"]
        reach = f"{secs:.0f} s to {cfg.target:g} %" if secs is not None else f"{cfg.target:g} % not reached"
        print(
            f"[time_to_quality] {r['shape']} seed {r['seed']}: {reach}, best {r['best_ratio_error_pct']:.3f} %, "
            f"{r['steps_per_s']:,.0f} steps/s{done}"
        )

    runs = run_trials(_run, items, jobs=min(cfg.jobs, len(items)), serial=cfg.serial, on_result=report)
    write_json_atomic(cfg.out / "time_to_quality.json", {"target_pct": cfg.target, "runs": runs})
    write_text_atomic(
        cfg.out / "time_to_quality.md", markdown(cfg, runs, command_line("experiments.time_to_quality", args))
    )
    figure(cfg, runs, cfg.out / "time_to_quality.png")
    finite = [r["seconds_to_target"] for r in runs if r["seconds_to_target"] is not None]
    print(
        f"[time_to_quality] {len(finite)} of {len(runs)} runs reached {cfg.target:g} %; files in {cfg.out}; "
        f"{time.perf_counter() - t0:.0f} s"
    )
    return runs


if __name__ == "__main__":
    main()
