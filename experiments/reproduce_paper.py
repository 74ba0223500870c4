"""The main job: reproduce the report's Table 3 and Figures 2-5 in simulation.

    python -m experiments.reproduce_paper [--out results/paper]

Runs the eight cases (experiment 1: 120 deg about (2 m, 2 m); experiment 2:
10 ft at 30 deg; each positive and negative, without and with force control)
on the calibrated ``HERMIES_III`` preset, prints the simulated table beside the
report's, with what the robot could not measure (true rotation or distance
against the plan, final position error), and writes ``table3.json``,
``table3.csv`` and the figures (PNG) into ``--out``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from agents.io import save_figure_atomic, write_csv_atomic, write_json_atomic
from experiments.paper import TABLE3, CaseResult, pulling_fraction, run_case


def _fmt(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def print_table(results: list[CaseResult]) -> None:
    head = (
        f"{'exp':>3} {'case':>4} {'dir':>8} {'force':>5} | {'report ratio':>12} {'err %':>8} | "
        f"{'sim ratio':>9} {'err %':>7} | {'true rot/dist err %':>19} {'final pos err m':>15}"
    )
    print(head)
    print("-" * len(head))
    for r in results:
        row = r.row()
        rep_err = (
            _fmt(row["report_error_pct"], "8.2f")
            if row["report_error_pct"] is not None
            else f"{row['report_note']:>8}"
        )
        print(
            f"{row['experiment']:>3} {row['case']:>4} {row['direction']:>8} {('yes' if row['force_control'] else 'no'):>5} | "
            f"{_fmt(row['report_ratio'], '12.4f'):>12} {rep_err:>8} | "
            f"{_fmt(row['ratio'], '9.4f'):>9} {_fmt(row['error_pct'], '7.2f'):>7} | "
            f"{_fmt(row['rotation_error_pct'], '19.1f'):>19} {_fmt(row['final_position_error_m'], '15.3f'):>15}"
        )


def summary_lines(results: list[CaseResult]) -> list[str]:
    by = {r.case.number: r for r in results}
    lines = []
    for exp, off, on in ((1, (1, 2), (3, 4)), (2, (5, 6), (7, 8))):
        e_off = np.mean([abs(by[c].episode.metrics["ratio_error_pct"]) for c in off])
        e_on = np.mean([abs(by[c].episode.metrics["ratio_error_pct"]) for c in on])
        target = 20 if exp == 1 else 40
        lines.append(
            f"experiment {exp}: mean |ratio error| {e_off:.2f} % without force control, {e_on:.3f} % with: "
            f"{e_off / e_on:.0f}x reduction (report: more than {target}x)"
        )
    rot = by[1].episode.metrics["rotation_error_pct"]
    lines.append(
        f"ground truth, case 1 (no force control): the vehicle rotated {rot:+.1f} % relative to the plan "
        f"({120 * (1 + rot / 100):.1f} of 120 deg); with force control (case 3): "
        f"{by[3].episode.metrics['rotation_error_pct']:+.1f} %"
    )
    lines.append(
        f"wheels pulling against each other (opposite torque signs while moving), case 3: "
        f"{100 * pulling_fraction(by[3]):.0f} % of the motion (report, Fig. 5: most of the motion); "
        f"case 1: {100 * pulling_fraction(by[1]):.0f} %"
    )
    return lines


#: Window of the moving mean drawn over the raw (encoder-click-noisy) signals of Figs. 4 and 5, s.
SMOOTH_S = 0.25


def smooth(y: np.ndarray, dt: float = 0.01) -> np.ndarray:
    """Centred moving mean over :data:`SMOOTH_S` (the raw signal is drawn underneath)."""
    n = max(1, round(SMOOTH_S / dt))
    y = np.nan_to_num(np.asarray(y, dtype=float))
    return np.convolve(y, np.ones(n) / n, mode="same")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    save_figure_atomic(fig, path, dpi=120, bbox_inches="tight")
    _pyplot().close(fig)
    return path


def figure_rotation_ratio(results: list[CaseResult], experiment: int, fig_no: int, path: Path) -> Path:
    """Figs. 2 and 3: the rotation ratio over time of every case of ``experiment``, and its goal."""
    fig, ax = _pyplot().subplots(figsize=(7, 4))
    goal = None
    for r in results:
        if r.case.experiment != experiment:
            continue
        style = "-" if r.case.force_control else "--"
        label = (
            f"case {r.case.number}: {r.case.direction_name}, force {'on' if r.case.force_control else 'off'}"
        )
        ax.plot(r.episode.trace["time"], r.episode.trace["rotation_ratio"], style, lw=1.3, label=label)
        goal = r.goal_ratio
    ax.axhline(goal, color="k", lw=0.8, ls=":", label=f"goal {goal:.4f}")
    ax.set_ylim(goal * 0.85, goal * 1.15)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("rotation ratio w1 / w2")
    ax.set_title(f"Fig. {fig_no}: rotation ratio, experiment {experiment} (simulated)")
    ax.legend(fontsize=8)
    ax.grid(True, lw=0.3)
    return _save(fig, path)


def _figure_smoothed(
    t: np.ndarray, curves: list[tuple[np.ndarray, str]], title: str, unit: str, path: Path
) -> Path:
    """Raw signals (faint) with their :func:`smooth` moving mean on top."""
    fig, ax = _pyplot().subplots(figsize=(7, 4))
    for j, (y, name) in enumerate(curves):
        ax.plot(t, y, color=f"C{j}", lw=0.4, alpha=0.35)
        ax.plot(t, smooth(y), color=f"C{j}", lw=1.6, label=f"{name}, {SMOOTH_S:.2f} s mean")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(unit)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(True, lw=0.3)
    return _save(fig, path)


def figure_control_signals(result: CaseResult, path: Path) -> Path:
    """Fig. 4: the force/position controller's u1 (constraint) and u2 (pseudovelocity) channels."""
    sig = result.signals
    t = np.array([s.t for s in sig])
    u1 = np.array([s.u1[0] if len(s.u1) else np.nan for s in sig])
    u2 = np.array([s.u2[0] if len(s.u2) else np.nan for s in sig])
    return _figure_smoothed(
        t,
        [(u1, "u1 (constraint force channel)"), (u2, "u2 (pseudovelocity channel)")],
        f"Fig. 4: control signals u1, u2, case {result.case.number} (simulated)",
        "m/s^2",
        path,
    )


def figure_torques(result: CaseResult, path: Path) -> Path:
    """Fig. 5: the two wheels' motor torques."""
    sig = result.signals
    t = np.array([s.t for s in sig])
    torque = np.array([s.torque for s in sig])
    return _figure_smoothed(
        t,
        [(torque[:, 0], "tau_R (wheel 1, right)"), (torque[:, 1], "tau_L (wheel 2, left)")],
        f"Fig. 5: torques, case {result.case.number} (simulated)",
        "motor torque (N m)",
        path,
    )


def figure_paths(results: list[CaseResult], path: Path) -> Path:
    """Top-down view of experiment-1 cases (rotation about (2 m, 2 m)): planned and driven path,
    the vehicle at the end of each."""
    from hermies_env.render import draw_vehicle
    from hermies_env.vehicle import HERMIES_III

    fig, axes = _pyplot().subplots(1, len(results), figsize=(5.5 * len(results), 5.5), squeeze=False)
    for ax, r in zip(axes[0], results, strict=True):
        pose = r.episode.trace["pose"]
        steering = r.plan_steering[-1]
        draw_vehicle(ax, HERMIES_III, pose[-1], steering, r.episode.trace["friction_utilization"][-1])
        ax.plot(r.plan_pose[:, 0], r.plan_pose[:, 1], "--", color="#5e81ac", label="planned")
        ax.plot(pose[:, 0], pose[:, 1], "-", color="#d08770", label="actual")
        ax.plot(2.0, 2.0, "x", color="#bf616a", ms=9, mew=2, label="centre (2, 2)")
        draw_vehicle(ax, HERMIES_III, r.plan_pose[-1], steering, np.zeros(len(steering)))
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3)
        ax.set_title(
            f"case {r.case.number}: force {'on' if r.case.force_control else 'off'}; "
            f"rotation {r.episode.metrics['rotation_error_pct']:+.1f} %, "
            f"end {r.episode.metrics['final_position_error_m']:.2f} m off"
        )
        ax.legend(fontsize=8, loc="lower left")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    return _save(fig, path)


def make_figures(results: list[CaseResult], out: Path) -> list[Path]:
    """Figs. 2-5 of the report and the paths of cases 1 and 3, as PNG files in ``out``."""
    by = {r.case.number: r for r in results}
    return [
        figure_rotation_ratio(results, 1, 2, out / "fig2_rotation_ratio_exp1.png"),
        figure_rotation_ratio(results, 2, 3, out / "fig3_rotation_ratio_exp2.png"),
        figure_control_signals(by[3], out / "fig4_u1_u2_case3.png"),
        figure_torques(by[3], out / "fig5_torques_case3.png"),
        figure_paths([by[1], by[3]], out / "path_cases_1_3.png"),
    ]


def main(argv: list[str] | None = None) -> list[CaseResult]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("results/paper"), help="output directory")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument(
        "--integer", action="store_true", help="run the Motor Driver as the robot's int32 loop"
    )
    args = parser.parse_args(argv)
    try:
        from tqdm import tqdm
    except ImportError:  # the progress bar is optional
        tqdm = None

    t0 = time.perf_counter()
    results = []
    bar = tqdm(TABLE3, desc="Table 3", unit="case") if tqdm else TABLE3
    for case in bar:
        results.append(run_case(case, integer=args.integer))
    print()
    print_table(results)
    print()
    for line in summary_lines(results):
        print(line)
    rows = [r.row() for r in results]
    write_json_atomic(args.out / "table3.json", rows)
    write_csv_atomic(args.out / "table3.csv", rows)
    written = [args.out / "table3.json", args.out / "table3.csv"]
    if not args.no_figures:
        written += make_figures(results, args.out)
    print()
    print(f"wrote {', '.join(str(p) for p in written)} in {time.perf_counter() - t0:.1f} s")
    return results


if __name__ == "__main__":
    main()
