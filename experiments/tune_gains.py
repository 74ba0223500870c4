"""Tune a classical controller's gains with an Optuna study (TPE, SQLite) on the validation seeds.

    python -m experiments.tune_gains --controller force_heading --trials 16 \\
        [--n-eval-episodes 16] [--write-best] [--note TEXT]

Runs the study until it holds N finished trials, one after another in this process (a trial is
one batch of validation episodes). The controllers with a study are ``agents.gains.GAIN_STUDIES``'
(``force_heading``; the report's ``force`` keeps the report's gains). The study
``gains-{controller}`` is stored in ``sqlite:///results/tune/gains-{controller}.db``: call again to
resume it (the same N: nothing to do; a larger N: the difference). Writes the study's summary to
``docs/tuning/gains-{controller}.md`` and, with ``--write-best``, the best trial's gains to
``agents/tuned_hyperparams.json``'s ``controllers`` key, with which the comparison builds the
controller. The search space, objective and determinism: ``agents/gains.py``.
"""

from __future__ import annotations

import sys
import time

import tyro

from agents.gains import GainsConfig, optimize, summary_markdown, write_best
from agents.io import write_text_atomic
from agents.tune import command_line, finished_trials


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    cfg = tyro.cli(GainsConfig, args=args, description=__doc__)
    t0 = time.perf_counter()
    study = optimize(cfg)
    written = None
    if cfg.write_best:
        entry = write_best(study, cfg)
        written = cfg.best_path
        defaults = "" if entry["default_value"] is None else f", the defaults {entry['default_value']:.4g}"
        print(
            f"[tune_gains] best trial {entry['trial']} (value {entry['value']:.4g}{defaults}) written into {written}"
        )
    summary = cfg.docs / f"{cfg.study_name}.md"
    command = command_line("experiments.tune_gains", args)
    write_text_atomic(summary, summary_markdown(study, cfg, written, command, time.perf_counter() - t0))
    print(
        f"[tune_gains] {cfg.study_name}: {len(finished_trials(study))} finished trials in {cfg.storage_url}; "
        f"summary in {summary}; this call took {time.perf_counter() - t0:.0f} s"
    )


if __name__ == "__main__":
    main()
