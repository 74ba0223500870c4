"""The native vector env as a stable-baselines3 ``VecEnv``, and the one call that makes training envs.

:class:`HermiesSB3VecEnv` adapts a :class:`hermies_env.vector.HermiesVectorEnv`
(all vehicles in one simulation) to SB3's semantics, through the vector env's
public building blocks (``reset_env``, ``check_actions``, ``step_envs``):

* a finished sub-env is reset in the same step; its last observation is
  ``infos[m]["terminal_observation"]`` and ``infos[m]["TimeLimit.truncated"]``
  tells a time-limit truncation;
* ``infos`` is a list of the single env's info dicts; rewards are float32;
* ``seed(s)`` seeds sub-env ``m`` with ``s + m`` at the next ``reset()``.

:func:`make_vec_env` builds either it (``native=True``) or SB3's own
``DummyVecEnv`` / ``SubprocVecEnv`` over the registered single env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor

from hermies_env import full_env_id
from hermies_env.vector import HermiesVectorEnv

__all__ = ["HermiesSB3VecEnv", "make_vec_env", "to_sb3"]


class HermiesSB3VecEnv(VecEnv):
    """A :class:`~hermies_env.vector.HermiesVectorEnv` as a stable-baselines3 ``VecEnv``
    (see the module docstring). The vector env's own autoreset mode is not used."""

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        venv = venv.unwrapped
        if not isinstance(venv, HermiesVectorEnv):
            raise TypeError(f"venv must be a HermiesVectorEnv, got {type(venv).__name__}")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._index = np.arange(venv.num_envs)

    def reset(self) -> np.ndarray:
        v = self.venv
        for m in range(self.num_envs):
            _, self.reset_infos[m] = v.reset_env(m, self._seeds[m], self._options[m] or None)
        self._reset_seeds()
        self._reset_options()
        return v.observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        v = self.venv
        r = v.step_envs(v.check_actions(self._actions), self._index)
        obs = r.obs
        dones = r.terminated | r.truncated
        infos = r.env_infos()
        for info, term, trunc in zip(infos, r.terminated.tolist(), r.truncated.tolist(), strict=True):
            info["TimeLimit.truncated"] = trunc and not term
        for m in np.flatnonzero(dones).tolist():
            infos[m]["terminal_observation"] = obs[m].copy()
            obs[m], self.reset_infos[m] = v.reset_env(m)
        return obs, r.reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv.envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for i in self._get_indices(indices):
            setattr(self.venv.envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [
            getattr(self.venv.envs[i], method_name)(*method_args, **method_kwargs)
            for i in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]  # the sub-envs are bare

    def get_images(self) -> list[np.ndarray | None]:
        return list(self.venv.render() or [None] * self.num_envs)


def to_sb3(venv: gym.vector.VectorEnv) -> HermiesSB3VecEnv:
    """``venv`` (e.g. from ``gym.make_vec(..., vectorization_mode="vector_entry_point")``) as an SB3 ``VecEnv``."""
    return HermiesSB3VecEnv(venv)


def make_vec_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    native: bool = True,
    *,
    subprocess: bool = False,
    **env_kwargs: Any,
) -> VecEnv:
    """``n_envs`` copies of a registered env as a stable-baselines3 ``VecEnv``, episode statistics logged.

    Parameters
    ----------
    env_id:
        A registered id, with or without the ``hermies_env:`` prefix.
    n_envs:
        Number of sub-envs, >= 1.
    seed:
        Sub-env ``i`` is seeded ``seed + i`` at the first reset (``None``: random).
    native:
        ``True``: the native :class:`~hermies_env.vector.HermiesVectorEnv` (one
        process, one simulation) through :func:`to_sb3`, wrapped in
        ``VecMonitor``. ``False``: SB3's own ``make_vec_env`` (a ``Monitor`` per
        sub-env) with ``DummyVecEnv``, or ``SubprocVecEnv`` if ``subprocess``.
    subprocess:
        Only with ``native=False``: one process per sub-env.
    **env_kwargs:
        Passed to every sub-env.
    """
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    if native and subprocess:
        raise ValueError("subprocess=True needs native=False (the native vector env runs in this process)")
    env_id = full_env_id(env_id)  # so that subprocesses register the envs too
    if native:
        venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **env_kwargs)
        vec_env = VecMonitor(to_sb3(venv))
        if seed is not None:
            vec_env.seed(seed)
        return vec_env
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env

    return sb3_make_vec_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        vec_env_cls=SubprocVecEnv if subprocess else DummyVecEnv,
        env_kwargs=env_kwargs,
    )
