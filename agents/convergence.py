"""How the episode metrics depend on the physics rate: the evidence behind the default ``physics_hz``.

:func:`convergence_study` runs the same episodes at several physics rates (the
control rate fixed at the report's 100 Hz) and measures, per metric, how far
each rate lies from the finest: Table 3's eight cases with the report's
controllers, and randomised ``HermiesRandom-v0`` tasks (rotations, straight
moves, moving-ICR paths on randomised vehicles) with both classical controllers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from agents.evaluation import run_episode
from controllers import controller_class, report_controller
from hermies_env.unknowns import UNKNOWNS, unknown_env_kwargs

#: The metrics compared, with the unit of their deviation.
METRICS = {
    "ratio_error_pct": "points",
    "rotation_error_pct": "points",
    "final_position_error_m": "m",
    "peak_friction_utilization": "",
    "rms_torque": "N m",
}


@dataclass(frozen=True)
class Run:
    """One episode of the study: an env (id and kwargs), a controller and a seed."""

    name: str
    env_id: str
    env_kwargs: tuple[tuple[str, object], ...]
    controller: str
    seed: int


def table3_runs(env_kwargs: tuple[tuple[str, object], ...] = ()) -> list[Run]:
    """The report's eight cases (Table 3); ``env_kwargs`` added to every env's (e.g.
    ``(("swivel_model", "regularised"),)``)."""
    runs = []
    for experiment, env_id in ((1, "hermies_env:HermiesRotate-v0"), (2, "hermies_env:HermiesTranslate-v0")):
        for force in (False, True):
            for direction in (1, -1):
                case = 4 * (experiment - 1) + 2 * force + (1 if direction > 0 else 2)
                controller = report_controller(force)
                kwargs = (("direction", direction), *env_kwargs)
                runs.append(Run(f"case {case}", env_id, kwargs, controller, 0))
    return runs


def random_runs(n: int, seed: int = 0, env_kwargs: tuple[tuple[str, object], ...] = ()) -> list[Run]:
    """``n`` randomised tasks (seeds ``seed .. seed + n - 1``), each with the report's two
    controllers (force control off, then on); ``env_kwargs`` added to the env's."""
    return [
        Run(f"random {s} {c}", "hermies_env:HermiesRandom-v0", tuple(env_kwargs), c, s)
        for s in range(seed, seed + n)
        for c in (report_controller(False), report_controller(True))
    ]


def run_metrics(run: Run, physics_hz: float, toe_shift: float = 0.0) -> dict[str, float]:
    """The episode metrics of ``run`` at ``physics_hz``; ``toe_shift`` (rad) added to the second
    wheel's toe (``hermies_env.unknowns``' ``toe_2``: on a randomised task, to its drawn steering
    offset), a perturbation for :func:`conditioning`."""
    kwargs = dict(run.env_kwargs)
    if toe_shift:
        toe = UNKNOWNS["toe_2"].default + toe_shift
        kwargs = unknown_env_kwargs({"toe_2": toe}, run.env_id, **kwargs)
    env = gym.make(run.env_id, physics_hz=physics_hz, **kwargs)
    policy = controller_class(run.controller).from_env(env)
    episode = run_episode(policy, env, seed=run.seed)
    env.close()
    return {k: episode.metrics[k] for k in METRICS}


def convergence_study(
    rates: Sequence[float],
    runs: Sequence[Run],
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Every run at every rate; per rate and metric, the largest deviation from the finest rate.

    Returns ``{"rates": [...], "reference_hz": ..., "runs": {name: {rate: metrics}},
    "deviation": {group: {rate: {metric: max |x - x_ref|}}}}`` with the groups
    ``"table3"`` and ``"random"``.
    """
    rates = sorted(float(r) for r in rates)
    if len(rates) < 2:
        raise ValueError(f"rates must hold at least two physics rates, got {rates}")
    ref = rates[-1]
    results: dict[str, dict[float, dict[str, float]]] = {}
    for run in runs:
        results[run.name] = {}
        for hz in rates:
            results[run.name][hz] = run_metrics(run, hz)
        if progress is not None:
            progress(run.name)
    deviation: dict[str, dict[float, dict[str, float]]] = {}
    for group, names in _groups(runs).items():
        deviation[group] = {}
        for hz in rates[:-1]:
            deviation[group][hz] = {
                metric: _max_abs([results[n][hz][metric] - results[n][ref][metric] for n in names])
                for metric in METRICS
            }
    return {"rates": rates, "reference_hz": ref, "runs": results, "deviation": deviation}


def conditioning(
    study: dict, runs: Sequence[Run], shift: float, progress: Callable[[str], None] | None = None
) -> dict:
    """How well the reference itself is defined: every run of ``study`` again at its reference
    rate with the second wheel's toe shifted by ``+shift`` and ``-shift`` rad (far below any
    alignment tolerance), and per group and metric the largest spread over the three episodes.

    A metric that moves by ``x`` under such a shift at the finest rate cannot be pinned down to
    better than about ``x`` by any rate: the task's outcome is that sensitive (a caster's
    stick-slip deciding which way it swings). Adds ``"conditioning": {"shift": ..., "runs":
    {name: {metric: spread}}, "spread": {group: {metric: max spread}}}`` to ``study``."""
    if not shift > 0.0:
        raise ValueError(f"shift must be > 0 rad, got {shift!r}")
    ref = study["reference_hz"]
    spread: dict[str, dict[str, float]] = {}
    for run in runs:
        values = [study["runs"][run.name][ref], run_metrics(run, ref, shift), run_metrics(run, ref, -shift)]
        spread[run.name] = {m: max(v[m] for v in values) - min(v[m] for v in values) for m in METRICS}
        if progress is not None:
            progress(run.name)
    groups = {
        g: {m: _max_abs([spread[n][m] for n in names]) for m in METRICS} for g, names in _groups(runs).items()
    }
    study["conditioning"] = {"shift": shift, "runs": spread, "spread": groups}
    return study


def _groups(runs: Sequence[Run]) -> dict[str, list[str]]:
    """The runs' names by group, ``"table3"`` (Table 3's cases) and ``"random"``, the empty ones
    left out."""
    out = {
        g: [r.name for r in runs if r.name.startswith(p)]
        for g, p in (("table3", "case"), ("random", "random"))
    }
    return {g: names for g, names in out.items() if names}


def _max_abs(values: list[float]) -> float:
    finite = [abs(v) for v in values if math.isfinite(v)]
    return max(finite) if finite else math.nan


def markdown(study: dict) -> str:
    """The deviation tables of a study as Markdown."""
    ref = study["reference_hz"]
    lines = []
    for group, title in (
        ("table3", "Table 3's eight cases"),
        ("random", "randomised tasks, both controllers"),
    ):
        if group not in study["deviation"]:
            continue
        n = sum(1 for name in study["runs"] if name.startswith("case" if group == "table3" else "random"))
        lines.append(f"Largest deviation from {ref:g} Hz over {title} ({n} episodes):\n")
        head = " | ".join(f"{m} ({u})" if u else m for m, u in METRICS.items())
        lines.append(f"| physics_hz | {head} |")
        lines.append("|" + "---|" * (len(METRICS) + 1))
        for hz, dev in study["deviation"][group].items():
            cells = " | ".join(_fmt(dev[m]) for m in METRICS)
            lines.append(f"| {float(hz):g} | {cells} |")
        cond = study.get("conditioning", {}).get("spread", {}).get(group)
        if cond is not None:
            cells = " | ".join(_fmt(cond[m]) for m in METRICS)
            lines.append(f"| {ref:g}, toe +-{study['conditioning']['shift']:g} rad (spread) | {cells} |")
        lines.append("")
    return "\n".join(lines)


#: The metrics :func:`figure` draws, with their axis labels.
FIGURE_METRICS = {
    "rotation_error_pct": "true rotation error (points)",
    "ratio_error_pct": "rotation-ratio error (points)",
    "final_position_error_m": "final position (m)",
}


def figure(studies: Mapping[str, dict]):
    """Per metric of :data:`FIGURE_METRICS` and group (Table 3, random tasks), the largest
    deviation from each study's reference rate against the physics rate, one line per study
    (``{label: study}``, as :func:`convergence_study` returns them), log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = (("random", "random tasks"), ("table3", "Table 3"))
    fig, axes = plt.subplots(
        len(groups),
        len(FIGURE_METRICS),
        figsize=(4.2 * len(FIGURE_METRICS), 3.4 * len(groups)),
        squeeze=False,
    )
    for row, (group, title) in enumerate(groups):
        for col, (metric, label) in enumerate(FIGURE_METRICS.items()):
            ax = axes[row, col]
            for name, study in studies.items():
                dev = study["deviation"].get(group, {})
                rates = [float(hz) for hz in dev]
                values = [max(dev[hz][metric], 1e-6) for hz in dev]
                ax.loglog(rates, values, "o-", label=f"{name} (against {float(study['reference_hz']):g} Hz)")
            ax.set_xlabel("physics rate (Hz)")
            ax.set_ylabel(f"largest deviation: {label}", fontsize=8)
            ax.set_title(title, fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "-"
    return f"{x:.2g}" if x < 0.01 else f"{x:.3f}"


#: The physics variants :func:`step_cost` compares by default: v0's, and each option that
#: changes how the casters are solved (the README's convergence study).
COST_VARIANTS: dict[str, dict[str, object]] = {
    "coulomb": {},
    "regularised": {"swivel_model": "regularised"},
    "resolved": {"caster_solver": "resolved"},
    "implicit": {"caster_solver": "implicit"},
}


def step_cost(
    variants: dict[str, dict[str, object]] | None = None,
    episodes: int = 4,
    repeats: int = 3,
    physics_hz: float = 100.0,
    num_envs: int = 64,
    vector_steps: int = 200,
) -> dict[str, dict[str, list[float]]]:
    """Seconds per step of each physics variant (name -> env kwargs, default :data:`COST_VARIANTS`),
    ``repeats`` times with the variants alternated (compare ratios of one call: the machine's
    load moves absolute times): ``"env"``, per step of the single ``HermiesRandom-v0`` env with
    the force controller (seeds ``0 .. episodes - 1``); ``"vector"``, per vehicle-step of the
    native vector env of ``num_envs`` vehicles on one thread under random torques
    (``vector_steps`` steps), the shape training steps. Everything runs once before timing
    (compilation)."""
    import time

    variants = COST_VARIANTS if variants is None else variants
    envs = {
        name: gym.make("hermies_env:HermiesRandom-v0", physics_hz=physics_hz, **kw)
        for name, kw in variants.items()
    }
    vecs = {
        name: gym.make_vec(
            "hermies_env:HermiesRandom-v0",
            num_envs=num_envs,
            vectorization_mode="vector_entry_point",
            num_threads=1,
            physics_hz=physics_hz,
            **kw,
        )  # fmt: skip
        for name, kw in variants.items()
    }
    policies = {name: controller_class(report_controller(True)).from_env(env) for name, env in envs.items()}
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (vector_steps, *next(iter(vecs.values())).action_space.shape))

    def run_vector(venv: gym.vector.VectorEnv) -> None:
        venv.reset(seed=0)
        for a in actions:
            venv.step(a)

    for name in variants:
        run_episode(policies[name], envs[name], seed=0)
        run_vector(vecs[name])
    out: dict[str, dict[str, list[float]]] = {name: {"env": [], "vector": []} for name in variants}
    for _ in range(repeats):
        for name in variants:
            steps, t0 = 0, time.perf_counter()
            for seed in range(episodes):
                steps += run_episode(policies[name], envs[name], seed=seed).steps
            out[name]["env"].append((time.perf_counter() - t0) / steps)
            t0 = time.perf_counter()
            run_vector(vecs[name])
            out[name]["vector"].append((time.perf_counter() - t0) / (vector_steps * num_envs))
    for env in (*envs.values(), *vecs.values()):
        env.close()
    return out
