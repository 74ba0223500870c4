"""Learnable out of the box: a standard learner, none of the project's code, on a registered env.

Stable-baselines3's PPO with its default hyperparameters (``PPO("MlpPolicy", venv)``, nothing
changed) on 8 sub-envs made by ``gym.make`` (SB3's ``make_vec_env``, ``DummyVecEnv``), with
``VecNormalize`` (observations and rewards, its defaults), as rl-baselines3-zoo trains
continuous-control tasks. Then one deterministic episode on a fresh ``gym.make`` env, its
observations normalised with the training statistics; prints
``info["episode_metrics"]["ratio_error_pct"]`` and the other episode metrics::

    python -m experiments.learnable                       # HermiesRotate-v1, motor_driver, 300k steps
    python -m experiments.learnable --env HermiesRotate-v0 --timesteps 300000 --seed 0

Nothing of ``agents`` is used: what learns here is what the env itself offers (on ``-v1``: the
``tracking_error`` observation block, reward weights tracking 10 / ratio 0.2 and, for the
Motor Driver interface, the report's 20 Hz Wheel Driver). Measured (seed 0, 300k steps, on a
machine loaded by seven other runs): HermiesRotate-v1 ratio error -2.06 %, true rotation error
-21.4 %, 1.29 m from the goal (1,881 s); HermiesRotate-v0 -3.24 %, -53.3 %, 3.09 m (827 s).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym

__all__ = ["deterministic_episode", "train_ppo_defaults"]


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


def deterministic_episode(
    model: Any, venv: Any, env_id: str, seed: int = 0, **env_kwargs: Any
) -> dict[str, float]:
    """The episode metrics of one deterministic episode of ``model`` on ``gym.make(env_id,
    **env_kwargs)``, its observations normalised by ``venv``'s statistics (not updated)."""
    env = gym.make(env_id, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    while True:
        action, _ = model.predict(venv.normalize_obs(obs[None, :]), deterministic=True)
        obs, _, terminated, truncated, info = env.step(action[0])
        if terminated or truncated:
            env.close()
            if "episode_metrics" not in info:
                raise RuntimeError(f"{env_id}: the episode was truncated before the plan terminated")
            return dict(info["episode_metrics"])


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="HermiesRotate-v1", help="a registered id (hermies_env: prefix optional)")
    p.add_argument("--action-mode", default="motor_driver", choices=("torque", "motor_driver"))
    p.add_argument("--timesteps", type=int, default=300_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=8)
    a = p.parse_args(argv)
    if a.timesteps < 1 or a.n_envs < 1:
        raise ValueError(f"timesteps and n_envs must be >= 1, got {a.timesteps} and {a.n_envs}")
    env_id = a.env if ":" in a.env else f"hermies_env:{a.env}"
    t0 = time.perf_counter()
    model, venv = train_ppo_defaults(env_id, a.timesteps, a.seed, a.n_envs, action_mode=a.action_mode)
    seconds = time.perf_counter() - t0
    metrics = deterministic_episode(model, venv, env_id, a.seed, action_mode=a.action_mode)
    print(
        f"{a.env} action_mode={a.action_mode} PPO defaults, {a.n_envs} envs + VecNormalize, "
        f"{a.timesteps} steps, seed {a.seed}: {seconds:.0f} s ({a.timesteps / seconds:.0f} steps/s)"
    )
    for key, value in metrics.items():
        print(f"  {key}: {value:.4g}")
    return metrics


if __name__ == "__main__":
    main()
