"""Calibration as model comparison: fit every hypothesis to the report's force-OFF cases only.

    python -m experiments.calibrate [--out results/calibration] [--jobs 2] [--max-evals 45]
        [--hypotheses toe compliance ...] [--write-preset]

The report gives no motor-loop gain, tyre stiffness or alignment data. For each
hypothesis of :data:`hermies_env.vehicle.HYPOTHESES` this fits its parameters,
inside their plausible ranges (:data:`hermies_env.vehicle.CALIBRATION_RANGES`), so
that the independent-wheel controller reproduces Table 3's cases 1 and 2 (-5.49 and
-5.61 %) and cases 5 and 6 (more than 8 % in size): first with the Motor Driver's
gain held at each of ``experiments.hypotheses.PROFILE_KP`` (the profile of the
direction the force-off cases cannot fix), then with the gain free, starting from the
best profile fit. It runs every fit's predictions with the
report's two loops (a 20 Hz Wheel Driver through the 100 Hz Motor Driver): the
force-on cases, the true rotation, the straight move's heading change, torques and
friction use. The force-on cases are never fitted: they test the fits.

Writes into ``--out``: ``calibration.json`` (every fit, its predictions, the bands
across the equally good fits, the chosen default) and ``calibration.md`` (the table of
the README). Only with ``--write-preset`` does it also rewrite the package's presets,
``hermies_env/calibrations.json`` (the fitted presets, ``"hermies_iii_{hypothesis}"``,
and the default ``"hermies_iii"``, which the package loads at import); by default the
installed presets are left as they are (``--no-write-presets``, the former opt-out, is
accepted and changes nothing). Every fit and prediction is cached in ``--out/tasks/``,
so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import tyro

from agents.io import write_json_atomic, write_text_atomic
from experiments import hypotheses as H
from experiments.hypotheses import NOMINAL, PREDICTIONS, loss, to_params, to_unit  # noqa: F401  (the coordinates)
from hermies_env.vehicle import CALIBRATION_RANGES, CALIBRATIONS_FILE, HYPOTHESES


@dataclass
class Args:
    out: Path = Path("results/calibration")
    """Output directory (and the cache of finished fits)."""
    jobs: int = 2
    """Fits run at once (processes)."""
    max_evals: int = 45
    """Simulations per fit (four force-off episodes each)."""
    hypotheses: tuple[str, ...] = tuple(HYPOTHESES)
    """The hypotheses to fit."""
    write_preset: bool = False
    """Also write the fits into hermies_env/calibrations.json, the presets the package loads (default: report only)."""


@dataclass(frozen=True)
class Task:
    hypothesis: str
    kp: float | None  # None: the free fit

    @property
    def name(self) -> str:
        return self.hypothesis if self.kp is None else f"{self.hypothesis}-kp{self.kp:g}"


def run_task(task: Task, out: str, max_evals: int, start: dict[str, float] | None = None) -> dict:
    """Fit (from ``start``, default the nominal guess) and predict one task (cached in
    ``out/tasks/{name}.json``, reused when it was started from the same values)."""
    path = Path(out) / "tasks" / f"{task.name}.json"
    if path.is_file():
        record = json.loads(path.read_text())
        if record.get("start") == start:
            return record
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    fixed = None if task.kp is None else {"kp": task.kp}
    f = H.fit(task.hypothesis, fixed=fixed, max_evals=max_evals, start=start)
    record = {
        "task": task.name,
        "hypothesis": task.hypothesis,
        "start": start,
        "fixed": f.fixed,
        "params": f.params,
        "force_off_errors_pct": {str(k): v for k, v in f.errors.items()},
        "loss": f.loss,
        "fit_loss": f.fit_loss,
        "targets_met": f.targets_met,
        "at_edges": f.at_edges(),
        "evaluations": f.evaluations,
        "predictions": H.predict(f.params),
    }
    write_json_atomic(path, record)
    return record


@dataclass
class Summary:
    fits: dict[str, dict]
    bands: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    default: str = "toe"
    reason: str = ""


def summarize(records: list[dict]) -> Summary:
    """Per hypothesis: its free fit, and the band of each prediction across its equally good fits
    (the free one and the profile's); the default: the free fit that meets the targets with no
    parameter at a range's edge and the lowest loss (the prior prefers plausible values)."""
    free = {r["hypothesis"]: r for r in records if not r["fixed"]}
    best = min(r["fit_loss"] for r in records)
    bands: dict[str, dict[str, list[float]]] = {}
    for hyp in free:
        good = [r for r in records if r["hypothesis"] == hyp and r["fit_loss"] <= best + H.EQUALLY_GOOD]
        bands[hyp] = (
            {k: list(H.band([r["predictions"][k] for r in good])) for k, _ in PREDICTIONS} if good else {}
        )
        bands[hyp]["fits"] = [len(good)]
    good_all = [r for r in records if r["fit_loss"] <= best + H.EQUALLY_GOOD]
    bands["all"] = {k: list(H.band([r["predictions"][k] for r in good_all])) for k, _ in PREDICTIONS}
    bands["all"]["fits"] = [len(good_all)]
    candidates = [r for r in free.values() if r["targets_met"] and not r["at_edges"]] or [
        r for r in free.values() if r["targets_met"]
    ]
    chosen = min(candidates or free.values(), key=lambda r: r["loss"])
    reason = (
        f"{chosen['hypothesis']}: meets the force-off targets"
        + (" with no parameter at the edge of its range" if not chosen["at_edges"] else "")
        + f", and has the lowest loss with the prior toward nominal values ({chosen['loss']:.3f}) among those"
    )
    return Summary(free, bands, chosen["hypothesis"], reason)


def markdown(summary: Summary) -> str:
    """The model-comparison table (one column per hypothesis) and the bands."""
    hyps = list(summary.fits)
    lines = ["| | " + " | ".join(f"`{h}`" for h in hyps) + " |", "|---|" + "---|" * len(hyps)]

    def row(label: str, cells: list[str]) -> None:
        lines.append(f"| {label} | " + " | ".join(cells) + " |")

    row("fit residual (loss without prior)", [f"{summary.fits[h]['fit_loss']:.3f}" for h in hyps])
    for c in ("1", "2", "5", "6"):
        row(f"case {c} ratio error (%)", [f"{summary.fits[h]['force_off_errors_pct'][c]:+.2f}" for h in hyps])
    row("targets met", ["yes" if summary.fits[h]["targets_met"] else "no" for h in hyps])
    row(
        "parameters",
        ["<br>".join(f"{k} = {v:.4g}" for k, v in summary.fits[h]["params"].items()) for h in hyps],
    )
    row("at a range's edge", [", ".join(summary.fits[h]["at_edges"]) or "-" for h in hyps])
    for key, label in PREDICTIONS:
        cells = []
        for h in hyps:
            v = summary.fits[h]["predictions"][key]
            b = summary.bands.get(h, {}).get(key)
            cells.append(f"{v:+.2f} [{b[0]:+.2f}, {b[1]:+.2f}]" if b else f"{v:+.2f}")
        row(label, cells)
    row("equally good fits (of 4)", [str(summary.bands.get(h, {}).get("fits", [0])[0]) for h in hyps])
    lo, hi = summary.bands["all"]["case3_ratio_error_pct"]
    inside = lo <= H.REPORT_CASE3 <= hi
    lines += [
        "",
        "Values: the free fit; in brackets, the band across the equally good fits of the same "
        "hypothesis (the free fit and the fits with the Motor Driver's gain held at "
        + ", ".join(f"{k:g}" for k in H.PROFILE_KP)
        + f" N m/(m/s); equally good: a residual within {H.EQUALLY_GOOD} of the best).",
        "",
        f"Across all {summary.bands['all']['fits'][0]} equally good fits of every hypothesis, the force-on "
        f"ratio error of case 3 lies in [{lo:+.2f}, {hi:+.2f}] %: the report's {H.REPORT_CASE3:+.2f} % is "
        + ("inside" if inside else "outside")
        + " it. The true rotation error with force control lies in "
        + "[{:+.1f}, {:+.1f}] %.".format(*summary.bands["all"]["rotation_error_pct_on"]),
        "",
        f"Default preset (`hermies_iii`): **{summary.default}**, {summary.reason}.",
    ]
    return "\n".join(lines) + "\n"


def write_presets(summary: Summary) -> None:
    data = {
        "default": summary.default,
        "note": "The fits of python -m experiments.calibrate (the free fit of each hypothesis); "
        f"default chosen: {summary.reason}.",
        "fits": {
            h: {
                "params": r["params"],
                "force_off_errors_pct": r["force_off_errors_pct"],
                "fit_loss": r["fit_loss"],
            }
            for h, r in summary.fits.items()
        },
        "bands": summary.bands,
    }
    write_json_atomic(CALIBRATIONS_FILE, data)


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    # the former opt-out flag: not writing the presets is the default now
    args = tyro.cli(Args, args=[a for a in argv if a != "--no-write-presets"], description=__doc__)
    unknown = set(args.hypotheses) - set(HYPOTHESES)
    if unknown:
        raise SystemExit(f"--hypotheses must be among {sorted(HYPOTHESES)}, got {sorted(unknown)}")
    if args.jobs < 1 or args.max_evals < 2:
        raise SystemExit("--jobs must be >= 1 and --max-evals >= 2")
    profiles = [Task(h, kp) for h in args.hypotheses for kp in H.PROFILE_KP]
    n = len(profiles) + len(args.hypotheses)
    done = sum((args.out / "tasks" / f"{t.name}.json").is_file() for t in profiles)
    print(f"{n} fits ({done} profile fits cached in {args.out / 'tasks'}), {args.jobs} at a time", flush=True)
    # the profile first; each free fit starts from its hypothesis' best profile fit, so that it
    # is at least as good as that (Nelder-Mead finds a local minimum only)
    records = _run(profiles, [None] * len(profiles), args, 0, n)
    starts = [min((r for r in records if r["hypothesis"] == h), key=lambda r: r["loss"])["params"]
              for h in args.hypotheses]  # fmt: skip
    records += _run([Task(h, None) for h in args.hypotheses], starts, args, len(records), n)
    summary = summarize(records)
    text = markdown(summary)
    print(text)
    result = {
        **asdict(summary),
        "ranges": {k: list(v) for k, v in CALIBRATION_RANGES.items()},
        "tasks": records,
    }
    write_json_atomic(args.out / "calibration.json", result)
    write_text_atomic(args.out / "calibration.md", text)
    if args.write_preset:
        write_presets(summary)
        print(f"wrote the presets into {CALIBRATIONS_FILE}")
    else:
        print(f"presets left as they are (write them into {CALIBRATIONS_FILE} with --write-preset)")
    return result


def _run(tasks: list[Task], starts: list, args: Args, offset: int, n: int) -> list[dict]:
    records = []
    if args.jobs == 1:
        for t, s in zip(tasks, starts, strict=True):
            records.append(run_task(t, str(args.out), args.max_evals, s))
            _report(records[-1], offset + len(records), n)
        return records
    with ProcessPoolExecutor(args.jobs, mp_context=get_context("spawn")) as pool:
        futures = [
            pool.submit(run_task, t, str(args.out), args.max_evals, s)
            for t, s in zip(tasks, starts, strict=True)
        ]
        for fut in futures:
            records.append(fut.result())
            _report(records[-1], offset + len(records), n)
    return records


def _report(r: dict, i: int, n: int) -> None:
    errs = "  ".join(f"case {k}: {v:+6.2f} %" for k, v in r["force_off_errors_pct"].items())
    print(f"[{i}/{n}] {r['task']:24s} residual {r['fit_loss']:.3f}  {errs}", flush=True)


if __name__ == "__main__":
    main()
