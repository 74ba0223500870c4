"""Confirm a tuned entry at the final budget: its table as written against the study's best.

    python -m experiments.confirm --variant {pure,residual-independent,residual-force,...} \\
        [--algo asym] [--action-mode motor_driver] [--seeds 100 101 102] [--write]

Trains both candidates for the comparison's budget on training seeds of their own and scores
them on the validation seeds, as the study scored its trials (``agents/confirm.py``). Writes the
page ``docs/tuning/{study}-confirmation.md`` and, with ``--write``, the outcome into the entry of
``agents/tuned_hyperparams.json``: an entry whose table wins is no longer applied. The runs
are kept in ``results/confirm/{study}/``; a call again resumes them.
"""

from __future__ import annotations

import sys
import time

import tyro

from agents.confirm import ConfirmConfig, confirm, confirmation_markdown, write_confirmation
from agents.io import write_text_atomic
from agents.tune import command_line


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    cfg = tyro.cli(ConfirmConfig, args=args, description=__doc__)
    t0 = time.perf_counter()
    record = confirm(cfg)
    written = None
    if cfg.write:
        write_confirmation(cfg, record)
        written = cfg.best_path
    page = cfg.docs / f"{cfg.page_name}-confirmation.md"
    write_text_atomic(
        page, confirmation_markdown(cfg, record, command_line("experiments.confirm", args), written)
    )
    print(
        f"[confirm] {cfg.page_name}: table {record['table']['mean']:.4g}, tuned {record['tuned']['mean']:.4g}: "
        f"kept the {record['kept']}; page {page}; {time.perf_counter() - t0:.0f} s"
    )


if __name__ == "__main__":
    main()
