"""What a memoryless policy can see of the pose error that the report's controller leaves.

    python -m experiments.observability [--episodes 40] [--out results/observability]

Drives the report's controller (``force``, through the motor-driver interface the ``-md``
learners use) on ``--episodes`` held-out conditions of ``HermiesRandom-v0`` (the comparison's
held-out seeds), with the ground truth, a gyro and pose fixes switched on so that every step
records the true pose error against the plan: the yaw error, and the position error along and
across the planned heading. Then, per observation set, a ridge regression from one step's
observation to each error, fitted on half of the episodes and scored (R^2) on the other half:

* ``encoders + plan``: what every encoder-only learner sees (the residual variants as well);
* ``+ gyro rate``: the gyro's current reading besides;
* ``+ gyro + pose fix``: also the last pose fix and the plan's pose (what ``pure-md-s`` sees).

Inputs are the blocks' values, the per-wheel tracking and velocity errors
(:mod:`agents.features`) and, with a fix, the fix's offset from the plan's pose in the plan's
frame (all functions of the observation), standardised, and their pairwise products (a quadratic model: what a
small network can represent around a point). An R^2 near 0 means that one step's observation
holds no information on the error: no memoryless policy on it, learned or not, can correct it.
The comparison's policies are memoryless (SB3's ``MlpPolicy``).

Then the same with memory (:data:`MEMORY_SETS`), beside the one-step table: the last
``H`` observations (``H`` in :data:`HISTORIES`: the full set's design of this step, quadratic,
and of the ``H - 1`` steps before it, linear; the first step of an episode repeats), and
the pose filter's estimate (``force_heading``'s filter, :class:`agents.features.FilterEstimate`:
gyro, odometry and the delayed fixes) added to the full one-step set. These are what the
``stack-md-s`` and ``filter-md-s`` learners get.

``--probe DIR`` (a trained recurrent model, e.g. a comparison's
``runs/pure-recurrent_ppo-md-s/seed0``) adds a linear probe of its memory: the policy drives the
same held-out conditions through its own interface, and a ridge regression from its LSTM state
(the actor's ``h`` and ``c``) to each pose error is fitted and scored as above, beside the
one-step observation's quadratic regression and the last 5 observations on the same runs (the
probe's baselines: a state that encodes the error scores above them).

Writes ``observability.json`` and ``observability.md`` into ``--out``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import tyro

from agents.config import HELD_OUT_SEED_BASE
from agents.features import FilterEstimate, ObservationFeatures
from agents.io import write_json_atomic, write_text_atomic
from controllers import CONTROLLERS
from hermies_env.observation import PER_WHEEL_BLOCKS

ENV_ID = "hermies_env:HermiesRandom-v0"
#: The interface of the recorded runs: the comparison's motor-driver interface, with the sensors
#: (and the ground truth) observed; the report's controller reads none of them.
ENV_KWARGS: dict[str, Any] = {
    "action_mode": "motor_driver",
    "wheel_driver_hz": 20.0,
    "sensors": ("gyro", "pose_fix"),
    "observe_ground_truth": True,
}
#: The observation sets: the blocks each adds (cumulative).
OBSERVATION_SETS: dict[str, tuple[str, ...]] = {
    "encoders + plan": (*PER_WHEEL_BLOCKS, "phase"),
    "+ gyro rate": ("gyro_rate",),
    "+ gyro + pose fix": ("pose_fix", "pose_fix_age", "plan_pose"),
}
TARGETS = ("yaw_error_deg", "along_track_error_m", "cross_track_error_m")
#: The ridge weights tried (per sample, on standardised features).
RIDGES = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
#: The history lengths of the memory table (observations stacked, at 20 Hz).
HISTORIES = (5, 10, 20)
#: The memory table's rows.
MEMORY_SETS = (*(f"last {h} observations" for h in HISTORIES), "+ filter estimate")


@dataclass
class Args:
    episodes: int = 40
    """Held-out conditions (seeds from the comparison's held-out base); half fit, half score."""
    histories: tuple[int, ...] = HISTORIES
    """The history lengths of the memory table."""
    policy: str = "force"
    """The classical controller that drives the recorded runs."""
    probe: Path | None = None
    """A trained recurrent model directory whose LSTM state is probed (linearly) for the pose
    error, on runs it drives itself (default: no probe)."""
    out: Path | None = Path("results/observability")
    """Output directory (``None``: print only)."""


def record(policy_name: str, seed: int) -> tuple[np.ndarray, np.ndarray, Any, np.ndarray]:
    """One episode: the observations ``(T, D)`` before each step, the errors ``(T, 3)`` after it,
    the layout, and the filter's estimate ``(T, 3)`` at each observation."""
    env = gym.make(ENV_ID, **ENV_KWARGS)
    policy = CONTROLLERS[policy_name].from_env(env)
    probe = FilterEstimate(env)
    layout = env.unwrapped.layout
    o, _ = env.reset(seed=seed)
    policy.reset()
    rows, start, done, estimates = [o], True, False, []
    while not done:
        action, _ = policy.predict(o, episode_start=np.array([start]))
        estimates.append(probe.compute(o[None, :], np.array([start]))[0])
        o, _, terminated, truncated, _ = env.step(action)
        rows.append(o)
        start, done = False, terminated or truncated
    obs = np.asarray(rows, dtype=np.float64)
    # the observation before step k predicts the error after it: the true pose observed after the
    # step against the plan's pose for the end of the step, which the observation before it holds
    # (``plan_pose`` is the plan for the end of the next step)
    errors = pose_errors(obs[1:, layout.slices["true_pose"]], obs[:-1, layout.slices["plan_pose"]])
    return obs[:-1], errors, layout, np.asarray(estimates, dtype=np.float64)


def pose_errors(truth: np.ndarray, plan: np.ndarray) -> np.ndarray:
    """(T, 3) the yaw error (deg) and the position error along and across the planned heading (m)
    of the poses ``truth`` (T, 3) against ``plan`` (T, 3)."""
    dyaw = np.angle(np.exp(1j * (truth[:, 2] - plan[:, 2])))
    d = truth[:, :2] - plan[:, :2]
    c, s = np.cos(plan[:, 2]), np.sin(plan[:, 2])
    return np.stack([np.degrees(dyaw), c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def record_recurrent(model_dir: Path, seed: int) -> tuple[np.ndarray, np.ndarray, Any, np.ndarray]:
    """One episode driven by the recurrent model in ``model_dir`` through its own interface: its
    observations ``(T, D)`` before each step, the true pose errors ``(T, 3)`` after it (from the
    simulation, which the policy does not observe), the layout, and the model's LSTM state
    ``(T, 2 * layers * units)`` (``h`` then ``c``) after reading each observation."""
    from agents.registry import policy_env_kwargs
    from agents.training import load_policy

    env = gym.make(ENV_ID, **policy_env_kwargs(model_dir))
    policy = load_policy(model_dir, env)
    sim = env.unwrapped.simulation
    o, _ = env.reset(seed=seed)
    policy.reset()
    obs, ticks, states = [], [], []
    state, start, done = None, True, False
    while not done:
        action, state = policy.predict(o, state=state, episode_start=np.array([start]))
        if state is None:
            raise ValueError(f"{model_dir} is not a recurrent model: it returns no hidden state")
        obs.append(o)
        states.append(np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1) for x in state]))
        o, _, terminated, truncated, _ = env.step(action)
        ticks.append(int(sim.episode[0]["k"]))  # the tick the step ended at
        start, done = False, terminated or truncated
    # the pose after each step, from the simulation's history, against the plan's pose for that tick
    errors = pose_errors(sim.pose_history(0)[ticks], sim.plan_pose[0, ticks]["pose"])
    layout = env.unwrapped.layout
    env.close()
    return np.asarray(obs, dtype=np.float64), errors, layout, np.asarray(states)


def probe_r2(model_dir: Path, seeds: list[int]) -> dict[str, dict[str, float]]:
    """Held-out R^2 per target on the runs the recurrent model drives (fitted on the first half of
    ``seeds``, scored on the second): its LSTM state by a linear ridge probe, and on the same steps
    the one-step observation (quadratic, as above) and the last 5 observations."""
    recorded = [record_recurrent(model_dir, s) for s in seeds]
    layout = recorded[0][2]
    blocks = tuple(b for added in OBSERVATION_SETS.values() for b in added if b in layout.slices)
    half = len(recorded) // 2
    fit, test = recorded[:half], recorded[half:]
    y_test = np.concatenate([r[1] for r in test])
    one = [design(r[0], layout, blocks) for r in recorded]
    width = one[0].shape[1]
    inputs = {
        "one step (what the policy observes)": (one, None),
        "the last 5 observations": ([lagged(x, 5) for x in one], width),
        "the LSTM state (linear probe)": ([r[3] for r in recorded], 0),
    }
    out = {}
    for name, (xs, w) in inputs.items():
        r2, _ = ridge_r2(xs[:half], [r[1] for r in fit], np.concatenate(xs[half:]), y_test, width=w)
        out[name] = {t: float(v) for t, v in zip(TARGETS, r2, strict=True)}
    return out


def lagged(x: np.ndarray, history: int) -> np.ndarray:
    """``x`` (T, F) followed by its rows 1 .. ``history - 1`` steps before (the first row repeated)."""
    idx = np.arange(len(x))
    return np.concatenate([x] + [x[np.maximum(idx - lag, 0)] for lag in range(1, history)], axis=1)


def design(obs: np.ndarray, layout: Any, blocks: tuple[str, ...]) -> np.ndarray:
    cols = [obs[:, layout.slices[b]] for b in blocks]
    if "encoder_distance" in blocks:
        feats = ObservationFeatures(["tracking_error", "velocity_error"], layout.n_wheels)
        cols.append(feats.compute(obs).astype(np.float64))
    if "pose_fix" in blocks:  # the fix against the plan now, in the plan's frame (a function of the blocks)
        fix, plan = obs[:, layout.slices["pose_fix"]], obs[:, layout.slices["plan_pose"]]
        d = fix[:, :2] - plan[:, :2]
        c, s = np.cos(plan[:, 2]), np.sin(plan[:, 2])
        dyaw = np.angle(np.exp(1j * (fix[:, 2] - plan[:, 2])))
        cols.append(np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], dyaw], axis=1))
    return np.concatenate(cols, axis=1)


def quadratic(x: np.ndarray, width: int | None = None) -> np.ndarray:
    """``x`` and the pairwise products of its first ``width`` columns (default all)."""
    i, j = np.triu_indices(x.shape[1] if width is None else width)
    return np.concatenate([x, x[:, i] * x[:, j]], axis=1)


def _standardise(fit: np.ndarray, *others: np.ndarray) -> list[np.ndarray]:
    mu, sd = fit.mean(0), fit.std(0)
    keep = sd > 1e-12
    return [(x[:, keep] - mu[keep]) / sd[keep] for x in (fit, *others)]


def _ridge_predict(qf: np.ndarray, y: np.ndarray, qt: np.ndarray, lam: float) -> np.ndarray:
    ym = y.mean(0)
    a = qf.T @ qf + lam * len(qf) * np.eye(qf.shape[1])
    return qt @ np.linalg.solve(a, qf.T @ (y - ym)) + ym


def _r2(y: np.ndarray, pred: np.ndarray) -> np.ndarray:
    return 1.0 - ((y - pred) ** 2).sum(0) / ((y - y.mean(0)) ** 2).sum(0)


def ridge_r2(
    x_fit: list[np.ndarray],
    y_fit: list[np.ndarray],
    x_test: np.ndarray,
    y_test: np.ndarray,
    width: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Held-out R^2 per target column of a ridge regression on standardised quadratic features
    (products of the first ``width`` columns, default all), and the ridge weight of each (chosen
    per target by 4-fold cross-validation over the fitting episodes, ``x_fit``/``y_fit`` one
    array per episode)."""
    k = min(4, len(x_fit))
    folds = [list(range(i, len(x_fit), k)) for i in range(k)]
    cv = np.zeros((len(RIDGES), y_fit[0].shape[1]))
    for fold in folds:
        inner = [i for i in range(len(x_fit)) if i not in fold]
        xf, xv = np.concatenate([x_fit[i] for i in inner]), np.concatenate([x_fit[i] for i in fold])
        yf, yv = np.concatenate([y_fit[i] for i in inner]), np.concatenate([y_fit[i] for i in fold])
        qf, qv = _standardise(*(quadratic(z, width) for z in _standardise(xf, xv)))
        for j, lam in enumerate(RIDGES):
            cv[j] += _r2(yv, _ridge_predict(qf, yf, qv, lam)) / k
    best = np.asarray(RIDGES)[np.argmax(cv, axis=0)]
    xf, yf = np.concatenate(x_fit), np.concatenate(y_fit)
    qf, qt = _standardise(*(quadratic(z, width) for z in _standardise(xf, x_test)))
    r2 = np.array(
        [_r2(y_test[:, [t]], _ridge_predict(qf, yf[:, [t]], qt, lam))[0] for t, lam in enumerate(best)]
    )
    return r2, best


def run(args: Args) -> dict[str, Any]:
    if args.episodes < 2:
        raise ValueError(f"episodes must be >= 2 (half fit, half score), got {args.episodes}")
    if args.policy not in CONTROLLERS:
        raise ValueError(f"policy must be one of {sorted(CONTROLLERS)}, got {args.policy!r}")
    t0 = time.perf_counter()
    seeds = [HELD_OUT_SEED_BASE + k for k in range(args.episodes)]
    recorded = [record(args.policy, s) for s in seeds]
    layout = recorded[0][2]
    half = len(recorded) // 2
    fit, test = recorded[:half], recorded[half:]
    y_fit = np.concatenate([r[1] for r in fit])
    y_test = np.concatenate([r[1] for r in test])
    results: dict[str, dict[str, float]] = {}
    ridges: dict[str, dict[str, float]] = {}
    blocks: tuple[str, ...] = ()
    for name, added in OBSERVATION_SETS.items():
        blocks = (*blocks, *added)
        x_fit = [design(r[0], layout, blocks) for r in fit]
        x_test = np.concatenate([design(r[0], layout, blocks) for r in test])
        r2, lam = ridge_r2(x_fit, [r[1] for r in fit], x_test, y_test)
        results[name] = {t: float(v) for t, v in zip(TARGETS, r2, strict=True)}
        ridges[name] = {t: float(v) for t, v in zip(TARGETS, lam, strict=True)}
    memory = memory_r2(fit, test, y_test, blocks, args.histories)
    spread = {t: float(np.sqrt(np.mean(y_test[:, k] ** 2))) for k, t in enumerate(TARGETS)}
    out = {
        "policy": args.policy,
        "env_id": ENV_ID,
        "env_kwargs": {k: list(v) if isinstance(v, tuple) else v for k, v in ENV_KWARGS.items()},
        "seeds": [seeds[0], seeds[-1]],
        "steps_fit": int(len(y_fit)),
        "steps_scored": int(len(y_test)),
        "rms_error_scored": spread,
        "r2": results,
        "ridge": ridges,
        "r2_memory": {k: v[0] for k, v in memory.items()},
        "ridge_memory": {k: v[1] for k, v in memory.items()},
    }
    if args.probe is not None:
        out["probe"] = {"model": str(args.probe), "r2": probe_r2(Path(args.probe), seeds)}
    out["wall_s"] = time.perf_counter() - t0
    return out


def memory_r2(
    fit: list, test: list, y_test: np.ndarray, blocks: tuple[str, ...], histories: tuple[int, ...]
) -> dict[str, tuple[dict[str, float], dict[str, float]]]:
    """The memory table: per row of :data:`MEMORY_SETS` (for ``histories``), the held-out R^2 and
    ridge weight per target, on the full set's ``blocks``."""
    layout = fit[0][2]
    one = {id(r): design(r[0], layout, blocks) for r in (*fit, *test)}
    width = next(iter(one.values())).shape[1]
    variants: dict[str, Any] = {
        f"last {h} observations": (lambda r, h=h: lagged(one[id(r)], h)) for h in histories
    }
    variants["+ filter estimate"] = lambda r: np.concatenate([one[id(r)], r[3]], axis=1)
    out = {}
    for name, make in variants.items():
        w = width if name.startswith("last") else None
        r2, lam = ridge_r2([make(r) for r in fit], [r[1] for r in fit],
                           np.concatenate([make(r) for r in test]), y_test, width=w)  # fmt: skip
        out[name] = (
            {t: float(v) for t, v in zip(TARGETS, r2, strict=True)},
            {t: float(v) for t, v in zip(TARGETS, lam, strict=True)},
        )
    return out


def markdown(res: dict[str, Any]) -> str:
    rms = res["rms_error_scored"]
    head = "| observation | " + " | ".join(f"R^2 {t}" for t in TARGETS) + " |\n"
    head += "|---|" + "---|" * len(TARGETS) + "\n"
    rows = "".join(
        f"| {name} | " + " | ".join(f"{v:.2f}" for v in r2.values()) + " |\n"
        for name, r2 in res["r2"].items()
    )
    mem = "".join(
        f"| {name} | " + " | ".join(f"{v:.2f}" for v in r2.values()) + " |\n"
        for name, r2 in res.get("r2_memory", {}).items()
    )
    if mem:
        rows += (
            "\nWith memory (the full set above; the history's earlier steps linear, the filter's "
            "estimate from `force_heading`'s filter):\n\n" + head + mem
        )
    if "probe" in res:
        probe = "".join(
            f"| {name} | " + " | ".join(f"{v:.2f}" for v in r2.values()) + " |\n"
            for name, r2 in res["probe"]["r2"].items()
        )
        rows += (
            f"\nThe recurrent policy's memory (`{res['probe']['model']}` driving the same conditions "
            "through its own interface; its LSTM state linear, the observations as above):\n\n" + head + probe
        )
    return (
        f"`{res['policy']}` through the motor-driver interface on {res['steps_fit'] + res['steps_scored']:,} steps "
        f"of {res['seeds'][1] - res['seeds'][0] + 1} held-out `HermiesRandom-v0` conditions (seeds "
        f"{res['seeds'][0]}-{res['seeds'][1]}; fitted on the first half, scored on the second). RMS of the "
        f"scored errors: yaw {rms['yaw_error_deg']:.2f} deg, along-track {rms['along_track_error_m']:.3f} m, "
        f"cross-track {rms['cross_track_error_m']:.3f} m.\n\n" + head + rows
    )


def main(args: Args) -> None:
    res = run(args)
    text = markdown(res)
    print(text)
    print(f"{res['wall_s']:.0f} s")
    if args.out is not None:
        out = Path(args.out)
        write_json_atomic(out / "observability.json", res)
        write_text_atomic(out / "observability.md", text)
        print(f"wrote {out / 'observability.json'} and {out / 'observability.md'}")


if __name__ == "__main__":
    main(tyro.cli(Args))
