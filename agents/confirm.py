"""Confirm a study's winner at the final budget before the comparison uses it.

A study (:mod:`agents.tune`) scores its trials at a quarter of the arm's final budget. That is a
bet that the order of the tables at 250k steps is their order at 1M. For ``pure`` through the
Motor Driver, the bet lost: the tuned table's held-out IQM ratio error at 1M was 1.39 %, against
0.48 % for the hand-set table in the run before. The confirmation tests the bet for each tuned
entry of ``agents/tuned_hyperparams.json``:

- two candidates, ``table`` (the study's trial 0: the arm's table without the entry confirmed,
  :func:`table_hyperparams`) and ``tuned`` (the study's best trial);
- each trained for the **final budget** (the table's ``n_timesteps``, the comparison's) on
  training seeds of its own (default 100, 101, 102: not the comparison's 0-9), with the
  comparison's env kwargs;
- scored as the study scores: the mean validation reward of the final evaluation (16 episodes,
  seeds 1,000,000+), averaged over the seeds, or the study's ``--objective`` metric (the entry's
  ``objective_metric``, minus its mean absolute value). Nothing is scored on Table 3, held-out or
  stress.

The tuned entry is kept when its mean is at least the table's. Otherwise the entry stays in the
file with the record ``confirmation.kept = "table"``, and :mod:`agents.config` no longer applies it
(:func:`agents.config.entry_applies`). ``python -m experiments.confirm --write`` records the outcome
either way. Every arm's entry gets the same test, so the tuning stays equal.

The runs resume: a call again trains only what is missing. The result is a function of the
configuration (each training run seeds itself), serial or on Ray alike.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from agents.config import (
    SENSING_KEY,
    SENSING_VARIANTS,
    TUNED_HYPERPARAMS_PATH,
    TrainConfig,
    hyperparams_for,
    load_tuned_hyperparams,
    sensing_entry,
    untuned_hyperparams_for,
)
from agents.io import write_json_atomic
from agents.parallel import run_trials
from agents.training import METRICS, train
from agents.tune import (
    as_cli_overrides,
    final_evaluation,
    interface_env_kwargs,
    is_tables_file,
    objective_text,
    relative_path,
    study_name,
)

__all__ = [
    "CANDIDATES",
    "ConfirmConfig",
    "candidate_hyperparams",
    "confirm",
    "confirmation_markdown",
    "summarise",
    "write_confirmation",
]

#: The two candidates of a confirmation, in the order they are reported.
CANDIDATES = ("table", "tuned")


@dataclass
class ConfirmConfig:
    """Settings of ``python -m experiments.confirm``."""

    variant: Literal[
        "pure", "residual-independent", "residual-force", "residual-force_heading", "stack", "filter"
    ] = "pure"
    """The variant whose tuned entry is confirmed."""
    algo: str = "ppo"
    """The learning algorithm of the entry (``asym``: the asymmetric actor-critic's)."""
    action_mode: Literal["torque", "motor_driver"] = "motor_driver"
    """The entry's action mode."""
    seeds: tuple[int, ...] = (100, 101, 102)
    """Training seeds of each candidate (0..999; not the comparison's 0-9 by default)."""
    timesteps: int | None = None
    """Environment steps per run; default the table's ``n_timesteps``, the comparison's budget."""
    evaluations: int = 4
    """Evaluations on the validation seeds per run, the last one scored."""
    n_eval_episodes: int = 16
    """Validation episodes per evaluation (the studies' 16)."""
    env: str = "HermiesRandom-v0"
    """The env the entry was tuned on."""
    jobs: int | None = None
    """Runs at a time (Ray tasks of one CPU each); default min(2, CPU count)."""
    serial: bool = False
    """Run one after another in this process, without Ray (same results)."""
    ray_address: str | None = None
    """Join the Ray cluster at this address; default a local Ray on this machine's cores."""
    out: Path | None = None
    """Directory of the runs; default ``results/confirm/{study}``."""
    docs: Path = Path("docs/tuning")
    """Directory of the confirmation's page, ``{study}-confirmation.md``."""
    write: bool = False
    """Record the outcome in the entry of ``--best-path`` (``confirmation``); a table that wins
    makes the entry inactive."""
    best_path: Path = TUNED_HYPERPARAMS_PATH
    """The tuned-hyperparameters file."""
    sensing: bool = False
    """Confirm an encoder variant's entry through the sensor interface
    (``agents.config.SENSOR_INTERFACE``, ``agents.config.SENSING_KEY``), the study ``{name}-s`` of
    ``experiments.tune --sensing``, as its ``-md-s`` arm trains (``pure``: ``pure-md-s``): the
    table is the one that arm trains without the entry, the encoder arm's. A sensor-only variant
    always trains through the sensors, under its own entry: for it this changes nothing."""

    def __post_init__(self) -> None:
        # a sensor-only variant always trains through the sensors, under its own entry
        self.sensing = bool(self.sensing) and self.variant in SENSING_VARIANTS
        if not self.seeds:
            raise ValueError("seeds must name at least one training seed, got ()")
        bad = [s for s in self.seeds if not 0 <= s <= 999]
        if bad:
            raise ValueError(f"seeds must be in 0..999, got {bad}")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must differ, got {list(self.seeds)}")
        if self.timesteps is not None and self.timesteps < 1:
            raise ValueError(f"timesteps must be >= 1, got {self.timesteps}")
        if self.evaluations < 1:
            raise ValueError(f"evaluations must be >= 1, got {self.evaluations}")
        if self.n_eval_episodes < 1:
            raise ValueError(f"n_eval_episodes must be >= 1, got {self.n_eval_episodes}")
        if self.jobs is not None and self.jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {self.jobs}")
        if self.serial and self.ray_address is not None:
            raise ValueError("serial runs without Ray: do not pass ray_address with it")

    @property
    def study_name(self) -> str:
        """The confirmed entry's study (its ``study`` field, which ``experiments.tune --name`` may
        have set, e.g. ``pure-motor_driver-pose``); without an entry that names one, the default
        name of the variant's study (:func:`agents.tune.study_name`). Two studies of one variant
        therefore keep their confirmations' runs and pages apart."""
        default = study_name(self.variant, self.action_mode, self.algo, self.sensing)
        try:
            return str(self.entry().get("study") or default)
        except (ValueError, OSError):
            return default

    @property
    def page_name(self) -> str:
        """The confirmation's name for its runs and page: the study's."""
        return self.study_name

    @property
    def out_dir(self) -> Path:
        return Path(self.out) if self.out is not None else Path("results") / "confirm" / self.page_name

    def entry(self, tuned: dict[str, Any] | None = None) -> dict[str, Any]:
        """The tuned entry being confirmed (from ``best_path`` unless ``tuned`` is given); raises
        ``ValueError`` when there is none."""
        tuned = load_tuned_hyperparams(self.best_path) if tuned is None else tuned
        if self.sensing:
            entry = sensing_entry(self.variant, self.action_mode, self.algo, tuned)
        else:
            where = tuned if self.algo == "ppo" else tuned.get(self.algo, {})
            entry = where.get(self.variant, {}).get(self.action_mode)
        if entry is None:
            through = f" through the sensors ({SENSING_KEY})" if self.sensing else ""
            raise ValueError(
                f"no tuned entry of {self.variant}/{self.action_mode} (algo {self.algo}){through} in "
                f"{self.best_path}: run experiments.tune with --write-best{' --sensing' if self.sensing else ''} first"
            )
        if entry["env_id"].split(":")[-1] != self.env.split(":")[-1]:
            raise ValueError(f"the tuned entry is for env {entry['env_id']!r}, not {self.env!r}")
        return entry

    def budget(self) -> int:
        if self.timesteps is not None:
            return self.timesteps
        return int(
            untuned_hyperparams_for(self.variant, self.env, self.action_mode, self.algo, self.sensing)[
                "n_timesteps"
            ]
        )


def table_hyperparams(cfg: ConfirmConfig) -> dict[str, Any]:
    """The ``table`` candidate: what the study's trial 0 trained, the arm's table without the entry
    being confirmed. For an entry of the tables' own file (``agents/tuned_hyperparams.json``)
    that is the table as written (:func:`agents.config.untuned_hyperparams_for`); for one in
    another file (an experiment, e.g. ``docs/pose_tuning/``) it is the table as the comparison
    trains it, the tables' kept entries applied (:func:`agents.config.hyperparams_for`), which
    ``experiments.tune`` enqueued as trial 0."""
    if is_tables_file(cfg.best_path):
        return untuned_hyperparams_for(cfg.variant, cfg.env, cfg.action_mode, cfg.algo, cfg.sensing)
    return hyperparams_for(cfg.variant, cfg.env, None, cfg.action_mode, cfg.algo, cfg.sensing)


def candidate_hyperparams(cfg: ConfirmConfig, entry: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per candidate, the overrides (over today's table, :func:`agents.config.hyperparams_for`)
    that make its hyperparameters: the table (:func:`table_hyperparams`), or it with the entry's
    overrides."""
    from agents.algorithms import get_algorithm
    from agents.config import _allowed_new_keys, _with_overrides

    table = table_hyperparams(cfg)
    targets = {
        "table": table,
        "tuned": _with_overrides(table, entry["overrides"], _allowed_new_keys(get_algorithm(cfg.algo))),
    }
    today = hyperparams_for(cfg.variant, cfg.env, None, cfg.action_mode, cfg.algo, cfg.sensing)
    out = {}
    for name, target in targets.items():
        overrides = {k: v for k, v in target.items() if k in entry["overrides"] or today.get(k) != v}
        got = hyperparams_for(cfg.variant, cfg.env, overrides, cfg.action_mode, cfg.algo, cfg.sensing)
        if got != target:
            diff = sorted(k for k in set(got) | set(target) if got.get(k) != target.get(k))
            raise RuntimeError(f"the {name} candidate's overrides do not rebuild its table (keys {diff})")
        out[name] = overrides
    return out


def _train_config(cfg: ConfirmConfig, candidate: str, seed: int, overrides: dict[str, Any]) -> TrainConfig:
    budget = cfg.budget()
    sensors = interface_env_kwargs(cfg.variant, cfg.sensing)
    return TrainConfig(
        algo=cfg.algo,
        variant=cfg.variant,
        env=cfg.env,
        action_mode=cfg.action_mode,
        timesteps=budget,
        seed=seed,
        out=cfg.out_dir / candidate / f"seed{seed}",
        env_kwargs=sensors,
        hyperparams=as_cli_overrides(overrides),
        eval_freq=max(budget // cfg.evaluations, 1),
        n_eval_episodes=cfg.n_eval_episodes,
        checkpoint_freq=max(budget // cfg.evaluations, 1),
        progress_bar=False,
        resume=True,
    )


def entry_objective(entry: dict[str, Any]) -> str:
    """What the entry's study maximised (:data:`agents.tune.OBJECTIVES`): ``reward`` unless it
    names a metric."""
    return str(entry.get("objective_metric", "reward"))


def _run(item: tuple[str, int, TrainConfig, str]) -> dict[str, Any]:
    """Train (or resume) one run and return its final validation score (of the objective) and its
    training wall clock: the run's own over all the calls that trained it (0 s for a call that
    found it finished would lose what it cost)."""
    candidate, seed, config, objective = item
    result = train(config)
    value, metrics = final_evaluation(config.model_dir() / "evaluations.npz", objective)
    return {
        "candidate": candidate,
        "seed": seed,
        "value": value,
        "metrics": metrics,
        "timesteps": int(result.timesteps),
        "wall_clock_s": float(result.wall_clock_s),
        "resumed": bool(result.skipped or result.resumed),
    }


def summarise(runs: list[dict[str, Any]], cfg: ConfirmConfig, entry: dict[str, Any]) -> dict[str, Any]:
    """The confirmation record: per candidate the seeds' values, their mean and the mean metrics;
    ``kept``: ``tuned`` when its mean is at least the table's, else ``table``."""
    objective = entry_objective(entry)
    record: dict[str, Any] = {
        "date": datetime.now(UTC).strftime("%Y-%m-%d"),
        "timesteps": cfg.budget(),
        "seeds": list(cfg.seeds),
        "n_eval_episodes": cfg.n_eval_episodes,
        "objective": f"final {objective_text(objective)}, mean over the seeds",
        **({} if objective == "reward" else {"objective_metric": objective}),
        "study_trial": entry.get("trial"),
    }
    for name in CANDIDATES:
        mine = sorted((r for r in runs if r["candidate"] == name), key=lambda r: r["seed"])
        record[name] = {
            "values": [r["value"] for r in mine],
            "mean": float(np.mean([r["value"] for r in mine])),
            "metrics": {m: float(np.nanmean([r["metrics"][m] for r in mine])) for m in METRICS},
            "wall_clock_s": float(sum(r["wall_clock_s"] for r in mine)),
        }
    record["kept"] = "tuned" if record["tuned"]["mean"] >= record["table"]["mean"] else "table"
    return record


def confirm(cfg: ConfirmConfig, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Train both candidates on every seed (resuming what exists) and return :func:`summarise`'s
    record."""
    entry = cfg.entry()
    overrides = candidate_hyperparams(cfg, entry)
    objective = entry_objective(entry)
    items = [(c, s, _train_config(cfg, c, s, overrides[c]), objective) for c in CANDIDATES for s in cfg.seeds]
    log(
        f"[confirm] {cfg.study_name}: {len(items)} runs of {cfg.budget():,} steps "
        f"(table and trial {entry.get('trial')}, seeds {list(cfg.seeds)}) in {cfg.out_dir}"
    )

    def report(i: int, r: dict[str, Any]) -> None:
        done = " (already trained)" if r["resumed"] else ""
        log(
            f"[confirm] {r['candidate']} seed {r['seed']}: value {r['value']:.4g} in {r['wall_clock_s']:.0f} s{done}"
        )

    runs = run_trials(
        _run, items, jobs=cfg.jobs or min(2, len(items)), serial=cfg.serial, ray_address=cfg.ray_address,
        on_result=report,
    )  # fmt: skip
    return summarise(runs, cfg, entry)


def write_confirmation(cfg: ConfirmConfig, record: dict[str, Any], path: Path | None = None) -> None:
    """Store ``record`` as the entry's ``confirmation`` in the tuned file (atomic)."""
    path = Path(path or cfg.best_path)
    tuned = load_tuned_hyperparams(path)
    cfg.entry(tuned)["confirmation"] = record  # the entry in ``tuned``, which exists
    write_json_atomic(path, tuned)


def _score_name(record: dict[str, Any]) -> str:
    """What the record's values are, for its page: "mean reward", or minus a metric's mean."""
    metric = record.get("objective_metric")
    return "mean reward" if metric is None else f"minus mean absolute `{metric}`"


def confirmation_markdown(
    cfg: ConfirmConfig, record: dict[str, Any], command: str, written: Path | None
) -> str:
    """The confirmation's page: the setting, per seed and candidate the final validation reward,
    the means, the mean metrics and the outcome."""
    budget = " (the comparison's budget)" if cfg.timesteps is None else ""
    lines = [
        f"# Confirmation of the study `{cfg.study_name}` at the final budget"
        + (" through the sensors" if cfg.sensing else ""),
        "",
        f"Written by `{command}` on {record['date']}. The protocol: `agents/confirm.py`.",
        "",
        f"Both candidates train for {record['timesteps']:,} steps{budget} on training seeds "
        f"{', '.join(map(str, record['seeds']))} and are scored on the last evaluation's "
        f"{_score_name(record)} over "
        f"{record['n_eval_episodes']} validation episodes (seeds 1,000,000+). `table` is the "
        + ("table as written" if is_tables_file(cfg.best_path) else "arm's table as the comparison trains it")
        + f" (the study's trial 0), `tuned` the study's best trial ({record['study_trial']}). Higher is better.",
        "",
        "| candidate | " + " | ".join(f"seed {s}" for s in record["seeds"]) + " | mean | ratio error (%) | rotation error (%) | position error (m) | training s |",
        "|---|" + "---|" * (len(record["seeds"]) + 5),
    ]  # fmt: skip
    for name in CANDIDATES:
        r = record[name]
        m = r["metrics"]
        lines.append(
            f"| `{name}` | " + " | ".join(f"{v:.4g}" for v in r["values"]) + f" | **{r['mean']:.4g}** | "
            f"{m['ratio_error_pct']:.3g} | {m['rotation_error_pct']:.3g} | {m['final_position_error_m']:.3g} | "
            f"{r['wall_clock_s']:.0f} |"
        )
    lines += [
        "",
        "The metrics are mean absolute values over the seeds' final validation episodes.",
        "",
    ]
    kept = record["kept"]
    tables = is_tables_file(cfg.best_path)
    if kept == "tuned":
        lines.append(
            "**Kept: the tuned entry.** Its mean is at least the table's"
            + (", so the comparison trains with it." if tables else ".")
        )
    else:
        lines.append(
            "**Kept: the table.** The study's best trial loses at the final budget, so its entry stays in the "
            "file as a record and is no longer applied (`agents.config.entry_applies`)."
        )
    if written is not None:
        lines += ["", f"Recorded as the entry's `confirmation` in `{relative_path(Path(written))}`."]
    if not tables:
        lines += [
            "",
            f"The entry is in `{relative_path(Path(cfg.best_path))}`, not the tables' "
            "`agents/tuned_hyperparams.json`: the comparison's tables do not use it, whichever was kept.",
        ]
    return "\n".join(lines) + "\n"
