"""Tune a variant's hyperparameters with an Optuna study (TPE, median pruning, SQLite).

    python -m experiments.tune --variant {pure,residual-independent,residual-force} --trials N \\
        [--algo {ppo,sac,td3,recurrent_ppo,tqc}] [--action-mode {torque,motor_driver}] \\
        [--timesteps STEPS] [--jobs J] [--objective {reward,rotation_error_pct,...}] \\
        [--residual-scales V ...] [--serial | --ray-address ADDRESS] [--write-best] [--note TEXT]

Runs the study until it holds N finished trials, as Ray tasks (a local Ray on this machine's
cores, or the cluster at ``--ray-address``) or, with ``--serial``, one after another here: the
same trials either way. The study (``{variant}-{action_mode}`` for PPO, ``{algo}-{variant}-{action_mode}``
for the other algorithms, each with its search space: ``agents.tune.SEARCH_SPACES``) is stored in
``sqlite:///results/tune/{study}.db``:
call again to resume it (the same N: nothing to do; a larger N: the difference). Writes the
study's summary to ``docs/tuning/{study}.md`` and, with ``--write-best``, the best
trial's overrides to ``agents/tuned_hyperparams.json``, from which ``agents.config`` takes them.
The search space, objective, pruning and determinism: ``agents/tune.py``.
"""

from __future__ import annotations

import sys
import time

import tyro

from agents.io import write_text_atomic
from agents.tune import TuneConfig, command_line, finished_trials, optimize, summary_markdown, write_best


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    cfg = tyro.cli(TuneConfig, args=args, description=__doc__)
    t0 = time.perf_counter()
    study = optimize(cfg)
    written = None
    if cfg.write_best:
        entry = write_best(study, cfg)
        written = cfg.best_path
        print(f"[tune] best trial {entry['trial']} (value {entry['value']:.4g}) written into {written}")
    summary = cfg.docs / f"{cfg.study_name}.md"
    command = command_line("experiments.tune", args)
    write_text_atomic(summary, summary_markdown(study, cfg, written, command))
    print(
        f"[tune] {cfg.study_name}: {len(finished_trials(study))} finished trials in {cfg.storage_url}; "
        f"summary in {summary}; this call took {time.perf_counter() - t0:.0f} s"
    )


if __name__ == "__main__":
    main()
