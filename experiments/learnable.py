"""Learnable out of the box: a standard learner, none of the project's code, on a registered env.

Stable-baselines3's PPO with its default hyperparameters (``PPO("MlpPolicy", venv)``, nothing
changed) on 8 sub-envs made by ``gym.make`` (SB3's ``make_vec_env``, ``DummyVecEnv``), with
``VecNormalize`` (observations and rewards, its defaults), as rl-baselines3-zoo trains
continuous-control tasks. Then one deterministic episode on a fresh ``gym.make`` env, its
observations normalised with the training statistics; prints
``info["episode_metrics"]["ratio_error_pct"]`` and the other episode metrics::

    python -m experiments.learnable                       # HermiesRotate-v2, motor_driver, 300k steps, seed 0
    python -m experiments.learnable --env HermiesRotate-v1 --seeds 0 1 2 3 4 --out results/learnable
    python -m experiments.learnable --recipe cleanrl --seeds 0 1 2 3 4 --out results/learnable

``--recipe cleanrl`` trains with CleanRL's continuous PPO settings instead
(``ppo_continuous_action.py``: one env, 2,048-step rollouts, 32 minibatches, 10 epochs, a
learning rate of 3e-4 annealed to 0, and Gymnasium's wrappers for the normalisation:
``NormalizeObservation`` with the observations clipped to +-10, ``NormalizeReward`` with the
rewards clipped to +-10; SB3 clips the actions as CleanRL's ``ClipAction`` does), through SB3's
PPO, whose defaults already are CleanRL's network (separate 64x64 tanh actor and critic,
orthogonal initialisation, 0.01 on the actor's last layer, a state-independent log-std from 0);
:data:`CLEANRL_PPO` lists the settings. Two differences stay: CleanRL's value loss is
``0.5 * max(unclipped, clipped)``, SB3's the unclipped squared error, so ``vf_coef`` is 0.25 for
CleanRL's 0.5 * 0.5 and the value loss is not clipped; and the evaluation episode reads the
observation statistics frozen at the end of training.

Several seeds (``--seeds``) end with their summary: the mean absolute ratio error, true rotation
error and final position error with a 95 % bootstrap interval over the seeds, the median, the
worst, and how many seeds reach at most 1 % ratio error. With ``--out`` each seed's record is
written there as it finishes, and a rerun with the same settings reads it instead of training.

Nothing of ``agents`` is in the loop: what learns here is what the env itself offers (on
``-v1``: the ``tracking_error`` observation block, reward weights tracking 10 / ratio 0.2 and,
for the Motor Driver interface, the report's 20 Hz Wheel Driver; on ``-v2`` also the velocity
target measured from the plan's). Measured on this 2-core machine, two runs at a time, seeds
0-4, 300k steps (237-372 s a run), absolute ratio error per seed: HermiesRotate-v1 2.06 / 0.59
/ 0.34 / 0.004 / 4.58 %; HermiesRotate-v2 1.20 / 0.43 / 0.71 / 0.50 / 0.55 %; final position
1.29 / 1.08 / 1.38 / 1.20 / 1.95 m against 1.08 / 0.86 / 0.83 / 0.92 / 0.99 m; v2 seeds 5-9
0.54 / 0.03 / 0.17 / 1.33 / 0.32 %. With ``--recipe cleanrl`` on HermiesRotate-v2, seeds 0-4
(413-533 s a run): 0.008 / 0.046 / 0.067 / 0.027 / 0.018 %, final position 0.93 m on every seed
(the README's Versions section). HermiesRotate-v0, seed 0: -3.24 %, -53.3 %, 3.09 m.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.io import write_json_atomic
from agents.stats import hierarchical_bootstrap_ci

__all__ = [
    "CLEANRL_PPO",
    "RECIPES",
    "cleanrl_episode",
    "deterministic_episode",
    "make_cleanrl_env",
    "run_seed",
    "summary",
    "train_cleanrl",
    "train_ppo_defaults",
]

#: The training recipes: SB3's defaults on 8 sub-envs with ``VecNormalize`` (the zoo's way), or
#: CleanRL's continuous PPO settings (:data:`CLEANRL_PPO`).
RECIPES = ("sb3", "cleanrl")

#: CleanRL's ``ppo_continuous_action.py`` defaults as SB3 ``PPO`` keyword arguments, per sub-env
#: (``batch_size`` is ``n_envs * n_steps / 32``, CleanRL's ``num_minibatches``; the learning rate
#: anneals linearly from 3e-4 to 0, CleanRL's ``anneal_lr``).
CLEANRL_PPO: dict[str, Any] = {
    "n_steps": 2048, "n_epochs": 10, "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2,
    "normalize_advantage": True, "ent_coef": 0.0, "vf_coef": 0.25, "max_grad_norm": 0.5,
}  # fmt: skip
CLEANRL_LEARNING_RATE = 3e-4
CLEANRL_MINIBATCHES = 32
#: CleanRL's clip of the normalised observations and rewards.
CLEANRL_CLIP = 10.0


def train_ppo_defaults(
    env_id: str, timesteps: int, seed: int = 0, n_envs: int = 8, **env_kwargs: Any
) -> tuple[Any, Any]:
    """(model, VecNormalize) after ``timesteps`` steps of PPO's defaults on ``n_envs`` copies of
    ``gym.make(env_id, **env_kwargs)`` (sub-env ``i`` seeded ``seed + i``)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    venv = VecNormalize(make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs))
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu")
    model.learn(total_timesteps=timesteps)
    return model, venv


def make_cleanrl_env(env_id: str, gamma: float = CLEANRL_PPO["gamma"], **env_kwargs: Any) -> gym.Env:
    """``gym.make(env_id, **env_kwargs)`` in CleanRL's continuous-control wrappers, in its order:
    episode statistics, observations normalised by running statistics and clipped to +-10,
    rewards scaled by the running spread of the discounted return and clipped to +-10.

    CleanRL's ``ClipAction`` is left out because SB3 does its work: it clips each sampled action
    to the action space before the env steps and keeps the unclipped one for the update, as
    CleanRL does (``ClipAction`` would also make the space unbounded, which SB3 refuses)."""
    env = gym.make(env_id, **env_kwargs)
    env = gym.wrappers.RecordEpisodeStatistics(env)
    env = gym.wrappers.NormalizeObservation(env)
    env = gym.wrappers.TransformObservation(
        env, lambda obs: np.clip(obs, -CLEANRL_CLIP, CLEANRL_CLIP), env.observation_space
    )
    env = gym.wrappers.NormalizeReward(env, gamma=gamma)
    return gym.wrappers.TransformReward(env, lambda r: float(np.clip(r, -CLEANRL_CLIP, CLEANRL_CLIP)))


def train_cleanrl(
    env_id: str, timesteps: int, seed: int = 0, n_envs: int = 1, **env_kwargs: Any
) -> tuple[Any, Any]:
    """(model, training vector env) after ``timesteps`` steps of SB3's PPO with CleanRL's settings
    (:data:`CLEANRL_PPO`) on ``n_envs`` copies of :func:`make_cleanrl_env` (sub-env ``i`` seeded
    ``seed + i``)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    venv = make_vec_env(
        make_cleanrl_env, n_envs=n_envs, seed=seed, env_kwargs={"env_id": env_id, **env_kwargs}
    )
    model = PPO(
        "MlpPolicy", venv, seed=seed, device="cpu",
        learning_rate=lambda progress_remaining: CLEANRL_LEARNING_RATE * progress_remaining,
        batch_size=n_envs * CLEANRL_PPO["n_steps"] // CLEANRL_MINIBATCHES, **CLEANRL_PPO,
    )  # fmt: skip
    model.learn(total_timesteps=timesteps)
    return model, venv


def _observation_normalizer(env: gym.Env) -> gym.wrappers.NormalizeObservation:
    """The ``NormalizeObservation`` wrapper in ``env``'s chain (by type: ``get_wrapper_attr``
    would find ``NormalizeReward``'s ``update_running_mean`` first)."""
    while not isinstance(env, gym.wrappers.NormalizeObservation):
        env = env.env
    return env


def _episode(model: Any, env: gym.Env, normalize: Any, seed: int) -> dict[str, float]:
    obs, _ = env.reset(seed=seed)
    while True:
        action, _ = model.predict(normalize(obs[None, :]), deterministic=True)
        obs, _, terminated, truncated, info = env.step(action[0])
        if terminated or truncated:
            env.close()
            if "episode_metrics" not in info:
                raise RuntimeError(f"{env.spec.id}: the episode was truncated before the plan terminated")
            return dict(info["episode_metrics"])


def deterministic_episode(
    model: Any, venv: Any, env_id: str, seed: int = 0, **env_kwargs: Any
) -> dict[str, float]:
    """The episode metrics of one deterministic episode of ``model`` on ``gym.make(env_id,
    **env_kwargs)``, its observations normalised by ``venv``'s statistics (not updated)."""
    return _episode(model, gym.make(env_id, **env_kwargs), venv.normalize_obs, seed)


def cleanrl_episode(model: Any, venv: Any, env_id: str, seed: int = 0, **env_kwargs: Any) -> dict[str, float]:
    """The episode metrics of one deterministic episode of ``model`` on a fresh
    :func:`make_cleanrl_env`, its observation statistics those of ``venv``'s first sub-env at the
    end of training, frozen."""
    env = make_cleanrl_env(env_id, **env_kwargs)
    frozen = _observation_normalizer(env)
    frozen.obs_rms = copy.deepcopy(_observation_normalizer(venv.envs[0]).obs_rms)
    frozen.update_running_mean = False
    return _episode(model, env, lambda obs: obs, seed)


#: The episode metrics a summary over seeds reports (absolute values: lower is better).
SUMMARY_METRICS = ("ratio_error_pct", "rotation_error_pct", "final_position_error_m")


def _stem(env_id: str, recipe: str) -> str:
    name = env_id.split(":")[-1]
    return name if recipe == "sb3" else f"{name}_{recipe}"


def run_seed(
    env_id: str,
    timesteps: int,
    seed: int,
    n_envs: int,
    action_mode: str,
    out: Path | None = None,
    recipe: str = "sb3",
) -> dict[str, Any]:
    """One seed's record (``env``, ``recipe``, ``seed``, ``timesteps``, ``seconds``, ``metrics``):
    read from ``out/{env}_seed{seed}.json`` (``{env}_{recipe}_seed{seed}.json`` for a recipe other
    than ``"sb3"``) when a run with the same settings wrote it, else trained, evaluated and (with
    ``out``) written there atomically."""
    if recipe not in RECIPES:
        raise ValueError(f"recipe must be one of {RECIPES}, got {recipe!r}")
    name = env_id.split(":")[-1]
    path = None if out is None else out / f"{_stem(env_id, recipe)}_seed{seed}.json"
    want = {"env": name, "action_mode": action_mode, "seed": seed, "timesteps": timesteps,
            "n_envs": n_envs, "recipe": recipe}  # fmt: skip
    if path is not None and path.exists():
        record = json.loads(path.read_text())
        if {k: record.get(k, "sb3" if k == "recipe" else None) for k in want} == want:
            return record
    train, episode = (
        (train_ppo_defaults, deterministic_episode) if recipe == "sb3" else (train_cleanrl, cleanrl_episode)
    )
    t0 = time.perf_counter()
    model, venv = train(env_id, timesteps, seed, n_envs, action_mode=action_mode)
    seconds = time.perf_counter() - t0
    metrics = episode(model, venv, env_id, seed, action_mode=action_mode)
    record = {**want, "seconds": seconds, "metrics": metrics}
    if path is not None:
        write_json_atomic(path, record)
    return record


def summary(records: list[dict[str, Any]], threshold: float = 1.0) -> dict[str, Any]:
    """Over the seeds of ``records``: per metric of :data:`SUMMARY_METRICS` the mean absolute value
    with a 95 % bootstrap interval over the seeds (``agents.stats.hierarchical_bootstrap_ci``),
    the median and the worst; and how many seeds reach an absolute ratio error of at most
    ``threshold`` percent."""
    out: dict[str, Any] = {"seeds": [r["seed"] for r in records]}
    for key in SUMMARY_METRICS:
        values = np.abs([r["metrics"][key] for r in records])
        ci = hierarchical_bootstrap_ci(values[:, None], "mean", resample_tasks=False)
        out[key] = {
            "mean": ci.point, "low": ci.low, "high": ci.high,
            "median": float(np.median(values)), "worst": float(values.max()),
        }  # fmt: skip
    ratio = np.abs([r["metrics"]["ratio_error_pct"] for r in records])
    out["within_threshold"] = {"threshold_pct": threshold, "seeds": int(np.sum(ratio <= threshold))}
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="HermiesRotate-v2", help="a registered id (hermies_env: prefix optional)")
    p.add_argument("--action-mode", default="motor_driver", choices=("torque", "motor_driver"))
    p.add_argument("--timesteps", type=int, default=300_000)
    p.add_argument("--seed", type=int, default=None, help="one seed (default 0); or --seeds")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="several seeds, then their summary")
    p.add_argument(
        "--recipe",
        default="sb3",
        choices=RECIPES,
        help="sb3: SB3's defaults, 8 envs, VecNormalize; cleanrl: CleanRL's continuous PPO settings, 1 env",
    )
    p.add_argument("--n-envs", type=int, default=None, help="sub-envs (default 8 for sb3, 1 for cleanrl)")
    p.add_argument("--out", type=Path, default=None, help="write each seed's record here (a rerun resumes)")
    a = p.parse_args(argv)
    if a.n_envs is None:
        a.n_envs = 8 if a.recipe == "sb3" else 1
    if a.timesteps < 1 or a.n_envs < 1:
        raise ValueError(f"timesteps and n_envs must be >= 1, got {a.timesteps} and {a.n_envs}")
    if a.seed is not None and a.seeds is not None:
        raise ValueError(f"give --seed or --seeds, not both (got --seed {a.seed} and --seeds {a.seeds})")
    seeds = a.seeds if a.seeds is not None else [0 if a.seed is None else a.seed]
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"seeds must be distinct and >= 0, got {seeds}")
    env_id = a.env if ":" in a.env else f"hermies_env:{a.env}"
    records = []
    for seed in seeds:
        r = run_seed(env_id, a.timesteps, seed, a.n_envs, a.action_mode, a.out, a.recipe)
        records.append(r)
        how = (
            "PPO defaults, {} envs + VecNormalize"
            if a.recipe == "sb3"
            else "PPO, CleanRL's settings, {} env(s)"
        )
        print(
            f"{a.env} action_mode={a.action_mode} {how.format(a.n_envs)}, "
            f"{a.timesteps} steps, seed {seed}: {r['seconds']:.0f} s ({a.timesteps / r['seconds']:.0f} steps/s)",
            flush=True,
        )
        for key, value in r["metrics"].items():
            print(f"  {key}: {value:.4g}")
    if len(records) == 1:
        return records[0]["metrics"]
    result = {"env": a.env, "recipe": a.recipe, "runs": records, "summary": summary(records)}
    s = result["summary"]
    print(
        f"{a.env}, {len(seeds)} seeds {seeds}: mean of the absolute values [95 % CI over seeds], median, worst"
    )
    for key in SUMMARY_METRICS:
        m = s[key]
        print(
            f"  {key}: {m['mean']:.3g} [{m['low']:.3g}, {m['high']:.3g}], median {m['median']:.3g}, worst {m['worst']:.3g}"
        )
    w = s["within_threshold"]
    print(f"  seeds with at most {w['threshold_pct']:g} % ratio error: {w['seeds']} of {len(seeds)}")
    if a.out is not None:
        write_json_atomic(a.out / f"{_stem(a.env, a.recipe)}_summary.json", result)
    return result


if __name__ == "__main__":
    main()
