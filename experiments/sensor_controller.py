"""The report's controller against ``force_heading``, which also reads a gyro and pose fixes.

    python -m experiments.sensor_controller [--seeds 0 1 2 3 4 5] [--search] [--out results/sensor_controller]

Runs the force/position controller (``force``, encoders only) and
:class:`~controllers.heading.ForceHeadingController` (``force_heading``) with the
sensors ``("gyro",)`` and ``("gyro", "pose_fix")``, each without and with
``steering_correction``, on Table 3's rotation (``HermiesRotate-v0``, cases 3 and 4,
over ``--noise-seeds`` draws of the sensors' noise) and on ``--seeds`` of
``HermiesRandom-v0``, and prints the true rotation (or distance) error, the final
position error and the encoder ratio error of each. ``--search`` first runs the
small gain search behind :class:`~controllers.heading.HeadingGains`' defaults, on
``HermiesRandom-v0`` seeds from 1000 on (disjoint from the evaluation), and prints it.
Writes ``sensor_controller.json`` and ``sensor_controller.md`` into ``--out``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from agents.io import write_json_atomic, write_text_atomic
from agents.rollouts import evaluate_batch, make_eval_vec_env
from agents.stats import hierarchical_bootstrap_ci
from controllers import CONTROLLERS
from controllers.heading import HeadingGains

METRICS = ("rotation_error_pct", "final_position_error_m", "ratio_error_pct")


@dataclass
class Args:
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4, 5])
    """``HermiesRandom-v0`` seeds of the evaluation."""
    noise_seeds: int = 3
    """Seeds (0 .. N-1) of Table 3's rotation: the task is fixed, the sensors' noise is drawn from the seed."""
    steering_correction: float = 0.05
    """The largest steering correction of the variants that steer, rad."""
    search: bool = False
    """Run the gain search first (on ``tuning_seeds`` seeds of ``HermiesRandom-v0`` from 1000 on)."""
    tuning_seeds: int = 8
    """``HermiesRandom-v0`` seeds of the search: 1000 .. 1000 + N - 1."""
    out: Path | None = Path("results/sensor_controller")
    """Output directory (``None``: print only)."""


@dataclass(frozen=True)
class Variant:
    """A controller and the env options it runs with."""

    label: str
    policy: str
    sensors: tuple[str, ...] = ()
    steering: bool = False

    def env_kwargs(self, steering_correction: float) -> dict[str, Any]:
        kw: dict[str, Any] = {"sensors": self.sensors} if self.sensors else {}
        if self.steering:
            kw["steering_correction"] = steering_correction
        return kw


VARIANTS = (
    Variant("force", "force"),
    Variant("force_heading, gyro", "force_heading", ("gyro",)),
    Variant("force_heading, gyro + fix", "force_heading", ("gyro", "pose_fix")),
    Variant("force_heading, gyro, steering", "force_heading", ("gyro",), True),
    Variant("force_heading, gyro + fix, steering", "force_heading", ("gyro", "pose_fix"), True),
)


def run(
    variant: Variant,
    env_id: str,
    seeds: list[int],
    steering_correction: float,
    gains: HeadingGains | None = None,
    **env_kwargs: Any,
) -> list[dict[str, float]]:
    """One episode per seed of ``variant`` on ``env_id`` (all seeds at once on a native vector env):
    each episode's metrics."""
    venv = make_eval_vec_env(env_id, len(seeds), **variant.env_kwargs(steering_correction), **env_kwargs)
    try:
        kw = {} if gains is None or variant.policy != "force_heading" else {"heading_gains": gains}
        policy = CONTROLLERS[variant.policy].from_env(venv, **kw)
        return [e.metrics for e in evaluate_batch(policy, venv, seeds)]
    finally:
        venv.close()


#: The means of :func:`summary`, each also given with its 95 % bootstrap CI over the episodes.
MEAN_KEYS = ("abs_rotation_error_pct", "final_position_error_m", "rms_torque")
CI_REPS = 2_000


def summary(episodes: list[dict[str, float]]) -> dict[str, Any]:
    """Mean |rotation error|, mean final position error, largest |ratio error| and mean RMS torque of
    some episodes; each mean also as ``{key}_ci``: ``[low, high]``, its 95 % percentile bootstrap
    interval over the episodes (``agents.stats.hierarchical_bootstrap_ci``, the episodes as the
    conditions of one run)."""
    rot = np.abs([e["rotation_error_pct"] for e in episodes])
    pos = np.array([e["final_position_error_m"] for e in episodes])
    ratio = np.abs([e["ratio_error_pct"] for e in episodes])
    torque = np.array([e["rms_torque"] for e in episodes])
    out: dict[str, Any] = {
        "abs_rotation_error_pct": float(rot.mean()),
        "final_position_error_m": float(pos.mean()),
        "max_abs_ratio_error_pct": float(np.nanmax(ratio)),
        "rms_torque": float(torque.mean()),
        "n": len(episodes),
    }
    for key, values in zip(MEAN_KEYS, (rot, pos, torque), strict=True):
        x = np.asarray(values, dtype=float)
        x = x[np.isfinite(x)]
        est = hierarchical_bootstrap_ci(x[None, :], "mean", reps=CI_REPS) if x.size else None
        out[f"{key}_ci"] = [est.low, est.high] if est else [math.nan, math.nan]
    return out


def _with_ci(s: dict[str, Any], key: str, digits: int) -> str:
    low, high = s.get(f"{key}_ci", (math.nan, math.nan))
    return f"{fmt(s[key], digits)} [{fmt(low, digits)}, {fmt(high, digits)}]"


def score(s: dict[str, float]) -> float:
    """The search's objective: mean |rotation error| (points) + 10 per metre of mean final position
    error (1 cm = 0.1 point); infinite if any ratio error exceeds 0.2 %."""
    if not s["max_abs_ratio_error_pct"] <= 0.2:
        return math.inf
    return s["abs_rotation_error_pct"] + 10.0 * s["final_position_error_m"]


#: A candidate within this fraction of the best score counts as as good (the differences below it are
#: of the order of one seed's noise draw).
TIE = 0.02


def pick(results: dict[float, tuple[float, HeadingGains]]) -> HeadingGains:
    """The lowest frequency whose score is within :data:`TIE` of the best: a lower bandwidth passes
    less of the sensors' noise and leaves more margin for a slower Wheel Driver."""
    best = min(r[0] for r in results.values())
    return results[min(w for w, r in results.items() if r[0] <= best * (1.0 + TIE))][1]


def gain_search(args: Args) -> tuple[HeadingGains, list[dict[str, Any]]]:
    """The yaw loop's natural frequency (critically damped) with the gyro and the steering, then the
    position loop's with the fixes added, each :func:`pick` ed by ``score`` on the tuning seeds."""
    seeds = [1000 + k for k in range(args.tuning_seeds)]
    rows: list[dict[str, Any]] = []
    best = HeadingGains()

    def trial(stage: str, gains: HeadingGains, variant: Variant, **values: float) -> float:
        s = summary(run(variant, "HermiesRandom-v0", seeds, args.steering_correction, gains))
        rows.append({"stage": stage, **values, **s, "score": score(s)})
        print(f"  {stage} {values}: {s} score {score(s):.3f}", flush=True)
        return score(s)

    yaw_variant, fix_variant = VARIANTS[3], VARIANTS[4]
    results = {}
    for w in (0.5, 1.0, 1.5, 2.5, 4.0):
        g = replace(best, k_yaw=2.0 * w, k_yaw_i=w * w)
        results[w] = (trial("yaw", g, yaw_variant, yaw_frequency=w), g)
    best = pick(results)
    results = {}
    for w in (0.25, 0.5, 1.0):
        g = replace(best, k_position=2.0 * w, k_position_i=w * w)
        results[w] = (trial("position", g, fix_variant, position_frequency=w), g)
    best = pick(results)
    return best, rows


def fmt(x: float, digits: int) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.{digits}f}"


def markdown(results: dict[str, Any], search_rows: list[dict[str, Any]]) -> str:
    lines = [
        "| condition | policy | abs. rotation error (%) | final position error (m) | abs. ratio error (%) | RMS torque (N m) |",
        "|---|---|---|---|---|---|",
    ]
    for cond, by_variant in results.items():
        for label, res in by_variant.items():
            s = res["summary"]
            lines.append(
                f"| {cond} | {label} | {_with_ci(s, 'abs_rotation_error_pct', 2)} | "
                f"{_with_ci(s, 'final_position_error_m', 3)} | {fmt(s['max_abs_ratio_error_pct'], 3)} | "
                f"{_with_ci(s, 'rms_torque', 0)} |"
            )
    text = (
        "Mean over the seeds of |rotation error| (the distance error for a plan measured by its "
        "distance), final position error and RMS torque [95 % bootstrap CI over the seeds]; the "
        "largest |ratio error|.\n\n" + "\n".join(lines)
    )
    if search_rows:
        head = "| stage | frequency (1/m) | abs. rotation error (%) | final position error (m) | abs. ratio error (%) | score |"
        rows = [head, "|---|---|---|---|---|---|"]
        for r in search_rows:
            f = r.get("yaw_frequency", r.get("position_frequency"))
            rows.append(
                f"| {r['stage']} | {f} | {fmt(r['abs_rotation_error_pct'], 2)} | {fmt(r['final_position_error_m'], 3)} | "
                f"{fmt(r['max_abs_ratio_error_pct'], 3)} | {fmt(r['score'], 3)} |"
            )
        text = "Gain search:\n\n" + "\n".join(rows) + "\n\nEvaluation:\n\n" + text
    return text


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = tyro.cli(Args, args=argv, description=__doc__)
    if args.noise_seeds < 1 or not args.seeds or args.tuning_seeds < 1:
        raise SystemExit("--noise-seeds and --tuning-seeds must be >= 1 and --seeds not empty")
    t0 = time.time()
    gains, search_rows = (None, [])
    if args.search:
        print("gain search:", flush=True)
        gains, search_rows = gain_search(args)
        print(f"best: {gains}", flush=True)
    noise = list(range(args.noise_seeds))
    conditions = {
        "Table 3 case 3 (rotation +120 deg)": ("HermiesRotate-v0", noise, {"direction": 1}),
        "Table 3 case 4 (rotation -120 deg)": ("HermiesRotate-v0", noise, {"direction": -1}),
        f"HermiesRandom-v0 seeds {args.seeds}": ("HermiesRandom-v0", list(args.seeds), {}),
    }
    results: dict[str, Any] = {}
    for cond, (env_id, seeds, kw) in conditions.items():
        results[cond] = {}
        for v in VARIANTS:
            episodes = run(v, env_id, seeds, args.steering_correction, gains, **kw)
            results[cond][v.label] = {"summary": summary(episodes), "episodes": episodes, "seeds": seeds}
    text = markdown(results, search_rows)
    print(text)
    print(f"({time.time() - t0:.0f} s)")
    out = {
        "gains": (gains or HeadingGains()).__dict__,
        "steering_correction": args.steering_correction,
        "search": search_rows,
        "results": results,
    }
    if args.out is not None:
        write_json_atomic(args.out / "sensor_controller.json", out)
        write_text_atomic(args.out / "sensor_controller.md", text)
    return out


if __name__ == "__main__":
    main()
