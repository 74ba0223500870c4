"""The main job: reproduce the report's Table 3 and Figures 2-5 in simulation.

    python -m experiments.reproduce_paper [--out results/paper] [--video]
        [--wheel-driver-hz 20] [--wheel-driver-latency 0.01] [--integer]

Runs the eight cases (experiment 1: 120 deg about (2 m, 2 m); experiment 2:
10 ft at 30 deg; each positive and negative, without and with force control)
on the calibrated ``HERMIES_III`` preset, prints the simulated table beside the
report's, with what the robot could not measure (true rotation or distance
against the plan, final position error), and writes ``table3.json``,
``table3.csv``, ``predictions.json`` / ``.csv`` (every force-on prediction with its band) and
the figures (PNG) into ``--out``; ``--video`` also writes
``video_cases_1_3.gif``, cases 1 and 3 animated side by side.

The controllers run as the report's Wheel Driver, at 20 Hz by default, sending their
setpoints (one tick late) to the env's 100 Hz Motor Driver; ``--wheel-driver-hz 100``
runs them every tick with their own Motor Driver (the single loop of earlier versions,
which ``--integer`` needs). Below the table it prints what the calibration could not fix:
each force-on prediction beside its band across the equally good fits of every
hypothesis (``python -m experiments.calibrate``), and whether the report's -0.20 % lies
inside it.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.evaluation import run_episode
from agents.io import atomic_path, save_figure_atomic, write_csv_atomic, write_json_atomic
from controllers import CONTROLLERS, controller_info
from experiments.hypotheses import PREDICTIONS, REPORT_CASE3, calibration_bands, predictions_of
from experiments.paper import (
    TABLE3,
    Case,
    CaseResult,
    make_case_env,
    pulling_fraction,
    report_loops,
    run_case,
)
from hermies_env.render import FORCE_SCALE, FRICTION_CMAP, VehicleState, draw_vehicle

if TYPE_CHECKING:
    from hermies_env.tasks import Plan
    from hermies_env.vehicle import VehicleSpec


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


def prediction_rows(results: list[CaseResult]) -> list[dict[str, Any]]:
    """Each force-on prediction of this run (``predictions.json`` / ``.csv``): its key and label,
    this run's value and its band across the equally good fits of the last calibration
    (``band_low`` / ``band_high``; None before any calibration) and whether this run lies in it."""
    sim = predictions_of({r.case.number: r for r in results})
    found = calibration_bands()
    bands = found[0] if found else {}
    rows = []
    for key, label in PREDICTIONS:
        b = bands.get(key)
        rows.append({
            "key": key, "label": label, "this_run": float(sim[key]),
            "band_low": float(b[0]) if b else None, "band_high": float(b[1]) if b else None,
            "in_band": bool(b[0] <= sim[key] <= b[1]) if b else None,
        })  # fmt: skip
    return rows


def prediction_lines(results: list[CaseResult]) -> list[str]:
    """Each force-on prediction of this run beside its band across the equally good fits of the
    last calibration (the default preset's run is one of them at the report's loops)."""
    found = calibration_bands()
    lines = []
    if found is None:
        lines.append("no calibration bands (run python -m experiments.calibrate): this run's values only")
    bands, default = found if found else ({}, "?")
    head = f"{'prediction (not fitted)':<54} {'this run':>9}   band across the equally good fits"
    lines += [head, "-" * len(head)]
    for row in prediction_rows(results):
        ok = row["band_low"] is not None
        cell = f"[{row['band_low']:+8.2f}, {row['band_high']:+8.2f}]" if ok else "-"
        lines.append(f"{row['label']:<54} {row['this_run']:+9.2f}   {cell}")
    b = bands.get("case3_ratio_error_pct")
    if b:
        n = bands.get("fits", ["?"])[0]
        inside = b[0] <= REPORT_CASE3 <= b[1]
        lines.append(
            f"the report's {REPORT_CASE3:+.2f} % (case 3) lies {'inside' if inside else 'outside'} the band of "
            f"the {n} equally good fits; default preset: the {default} hypothesis"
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


#: The animation's file name in the output directory.
VIDEO_NAME = "video_cases_1_3.gif"


@dataclass(frozen=True)
class _Frame:
    """One drawn instant of a case's episode."""

    k: int
    """Control steps since the reset."""
    state: VehicleState
    """The plant's state."""
    ratio_error_pct: float
    """Encoder rotation-ratio error so far, % (NaN until the wheels move)."""


def _case_frames(
    case: Case, frame_every: int, integer: bool, **env_kwargs: Any
) -> tuple[list[_Frame], VehicleSpec, Plan, np.ndarray, float]:
    """Step ``case``'s env with its controller (as :func:`run_case`, seed 0) and keep the
    plant's state every ``frame_every`` control steps from the first, and at the end.

    Returns the frames, the episode's vehicle and plan, the driven poses ((k + 1, 3), row 0
    at the reset) and the control period (s)."""
    env = make_case_env(case, **env_kwargs)
    policy = CONTROLLERS[case.controller].from_env(env, record=False, integer=integer)
    sim = env.unwrapped
    frames: list[_Frame] = []

    def keep(info: dict[str, Any]) -> None:
        # the first step's state, then one every frame_every ticks (a step may be several ticks)
        if not frames or sim.k >= frames[-1].k + frame_every:
            frames.append(_Frame(sim.k, VehicleState.of(sim.plant), float(info["ratio_error_pct"])))

    episode = run_episode(policy, env, seed=0, on_step=keep)
    if frames[-1].k != sim.k:
        frames.append(_Frame(sim.k, VehicleState.of(sim.plant), episode.metrics["ratio_error_pct"]))
    history = np.array(sim.history)
    vehicle, plan, dt = sim.vehicle, sim.plan, sim.dt
    env.close()
    return frames, vehicle, plan, history, dt


def write_video(
    path: Path,
    cases: tuple[int, int] = (1, 3),
    frame_every: int = 25,
    fps: float = 10.0,
    hold_s: float = 2.0,
    integer: bool = False,
    **env_kwargs: Any,
) -> Path:
    """An animated GIF of two experiment-1 cases of Table 3 side by side, top-down.

    Each panel shows the vehicle (wheels at their true steering angles, casters at
    their headings), its planned (dashed) and driven (solid) path so far, and the tyre
    forces on the chassis as arrows at the wheels; wheels and arrows are coloured by
    friction use |F| / (mu N) on a shared colour bar. The titles give the case, its
    controller, the time, the encoder ratio error so far and the true rotation so far
    against the plan's.

    A frame every ``frame_every`` control steps (must be >= 1), played at ``fps``
    frames per second (the default, 25 steps of 10 ms at 10 fps, is 2.5x real time);
    the last frame is held ``hold_s`` s. ``env_kwargs`` (e.g. ``angle_deg`` for a
    shortened run) pass to the cases' envs. Written atomically; returns ``path``.
    """
    import imageio.v3 as iio
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    if frame_every < 1:
        raise ValueError(f"frame_every must be >= 1, got {frame_every!r}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    by = {c.number: c for c in TABLE3 if c.experiment == 1}
    if len(cases) != 2 or any(n not in by for n in cases):
        raise ValueError(f"cases must be two experiment-1 cases of {sorted(by)}, got {cases!r}")
    runs = [_case_frames(by[n], frame_every, integer, **env_kwargs) for n in cases]

    # one view for every frame and both panels: all planned and driven poses, the centres of
    # rotation, and room for the chassis and the force arrows around them
    pts = [p for _, _, plan, history, _ in runs for p in (plan.pose[:, :2], history[:, :2])]
    pts += [np.asarray([plan.icr]) for _, _, plan, _, _ in runs if plan.icr is not None]
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0) - 1.3, allp.max(axis=0) + 1.3
    span = hi - lo

    # layout in inches: two panels of the view's aspect, titles above, a colour bar at the right
    w = 4.2
    h = float(np.clip(w * span[1] / span[0], 2.5, 5.0))
    left, gap, bar_gap, bar_w, right, top, bottom = 0.6, 0.4, 0.2, 0.15, 0.75, 0.7, 0.8
    fig_w, fig_h = left + 2 * w + gap + bar_gap + bar_w + right, bottom + h + top
    plt = _pyplot()
    fig = plt.figure(figsize=(fig_w, fig_h), dpi=96)
    axes = [
        fig.add_axes(((left + j * (w + gap)) / fig_w, bottom / fig_h, w / fig_w, h / fig_h)) for j in range(2)
    ]
    cax = fig.add_axes(((left + 2 * w + gap + bar_gap) / fig_w, bottom / fig_h, bar_w / fig_w, h / fig_h))
    fig.colorbar(ScalarMappable(Normalize(0.0, 1.0), colormaps[FRICTION_CMAP]), cax=cax).set_label(
        "friction use |F| / (mu N)"
    )
    fig.text(
        0.5,
        0.12 / fig_h,
        f"planned path dashed, driven path solid; arrows: tyre forces on the chassis "
        f"({1 / FORCE_SCALE / 1000:g} kN per m), coloured like the wheels",
        ha="center",
        fontsize=9,
    )
    # what stays: the plan, the axes and the legend; the driven path's line changes its data
    driven, static = [], []
    for ax, (_, _, plan, _, _) in zip(axes, runs, strict=True):
        ax.plot(plan.pose[:, 0], plan.pose[:, 1], "--", color="#5e81ac", lw=1.2, label="planned", zorder=1)
        # over the chassis (zorder 2), under the wheels: the path ends at the reference point
        driven.append(ax.plot([], [], "-", color="#d08770", lw=1.8, label="driven", zorder=3)[0])
        if plan.icr is not None:
            ax.plot(*plan.icr, "x", color="#bf616a", ms=8, mew=2, label="centre (plan)")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3)
        ax.set_xlabel("x (m)")
        ax.legend(loc="upper left", fontsize=8)
        static.append(set(ax.get_children()))
    axes[0].set_ylabel("y (m)")
    n_frames = max(len(frames) for frames, *_ in runs)
    images = []
    for i in range(n_frames):
        for j, (ax, case_no, (frames, spec, plan, history, dt)) in enumerate(
            zip(axes, cases, runs, strict=True)
        ):
            for artist in ax.get_children():
                if artist not in static[j]:
                    artist.remove()
            f = frames[min(i, len(frames) - 1)]
            case = by[case_no]
            st = f.state
            draw_vehicle(
                ax,
                spec,
                st.pose,
                st.steering,
                st.utilization,
                caster_angles=st.caster_angles,
                tyre_force=st.tyre_force,
            )
            driven[j].set_data(history[: f.k + 1, 0], history[: f.k + 1, 1])
            turned = math.degrees(st.pose[2] - history[0, 2])
            planned = math.degrees(plan.pose[min(f.k, plan.n_steps), 2] - plan.pose[0, 2])
            err = f"{f.ratio_error_pct:+.2f} %" if math.isfinite(f.ratio_error_pct) else "-"
            ax.set_title(
                f"case {case.number}: {controller_info(case.controller).title}\n"
                f"t = {f.k * dt:4.1f} s   encoder ratio error {err}\n"
                f"rotated {turned:5.1f} deg of the plan's {planned:5.1f} deg",
                fontsize=9,
            )
        fig.canvas.draw()
        images.append(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy())
    plt.close(fig)
    frame_ms = 1000.0 / fps
    durations = [frame_ms] * (len(images) - 1) + [max(frame_ms, 1000.0 * hold_s)]
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, np.stack(images), extension=".gif", duration=durations, loop=0)
    return path


def main(argv: list[str] | None = None) -> list[CaseResult]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("results/paper"), help="output directory")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument(
        "--integer",
        action="store_true",
        help="run the Motor Driver as the robot's int32 loop (needs --wheel-driver-hz 100)",
    )
    parser.add_argument(
        "--wheel-driver-hz",
        type=float,
        default=20.0,
        help="the controllers' (Wheel Driver's) rate, Hz; 100: every Motor Driver tick (default 20)",
    )
    parser.add_argument(
        "--wheel-driver-latency",
        type=float,
        default=None,
        help="delay of the Wheel Driver's setpoints, s (default 0.01 below 100 Hz, else 0)",
    )
    parser.add_argument(
        "--video",
        action="store_true",
        help=f"also write {VIDEO_NAME}: cases 1 and 3 animated side by side (about 25 s more)",
    )
    args = parser.parse_args(argv)
    if not (math.isfinite(args.wheel_driver_hz) and 0 < args.wheel_driver_hz <= 100):
        parser.error(f"--wheel-driver-hz must be in (0, 100] and divide 100, got {args.wheel_driver_hz}")
    loops = report_loops(args.wheel_driver_hz, args.wheel_driver_latency)
    if args.integer and loops:
        parser.error(
            "--integer runs the controller's own int32 Motor Driver every tick: it needs "
            f"--wheel-driver-hz 100 (and no latency), got {args.wheel_driver_hz} Hz"
        )
    try:
        from tqdm import tqdm
    except ImportError:  # the progress bar is optional
        tqdm = None

    t0 = time.perf_counter()
    results = []
    bar = tqdm(TABLE3, desc="Table 3", unit="case") if tqdm else TABLE3
    for case in bar:
        results.append(run_case(case, integer=args.integer, **loops))
    print()
    print(
        f"Wheel Driver at {args.wheel_driver_hz:g} Hz"
        + (f", {loops['wheel_driver_latency'] * 1000:g} ms late," if loops else ",")
        + " Motor Driver at 100 Hz"
    )
    print_table(results)
    print()
    for line in summary_lines(results):
        print(line)
    print()
    for line in prediction_lines(results):
        print(line)
    rows = [r.row() for r in results]
    write_json_atomic(args.out / "table3.json", rows)
    write_csv_atomic(args.out / "table3.csv", rows)
    predictions = prediction_rows(results)
    write_json_atomic(args.out / "predictions.json", predictions)
    write_csv_atomic(args.out / "predictions.csv", predictions)
    written = [args.out / n for n in ("table3.json", "table3.csv", "predictions.json", "predictions.csv")]
    if not args.no_figures:
        written += make_figures(results, args.out)
    if args.video:
        written.append(write_video(args.out / VIDEO_NAME, integer=args.integer, **loops))
    print()
    print(f"wrote {', '.join(str(p) for p in written)} in {time.perf_counter() - t0:.1f} s")
    return results


if __name__ == "__main__":
    main()
