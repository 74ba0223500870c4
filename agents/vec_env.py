"""The native vector env as a stable-baselines3 ``VecEnv``, and the one call that makes training envs.

:class:`HermiesSB3VecEnv` adapts a :class:`hermies_env.vector.HermiesVectorEnv`
(all vehicles in one simulation) to SB3's semantics, through the vector env's
public building blocks (``reset_env``, ``check_actions``, ``step_envs``):

* a finished sub-env is reset in the same step; its last observation is
  ``infos[m]["terminal_observation"]`` and ``infos[m]["TimeLimit.truncated"]``
  tells a time-limit truncation;
* ``infos`` is a list of lean dicts by default: what SB3 and the project's wrappers read.
  A sub-env whose episode ended this step has ``TimeLimit.truncated``,
  ``terminal_observation`` and, if its plan terminated, ``episode_metrics`` (VecMonitor
  adds ``episode``); the others ``{}``. ``info_keys`` asks for more: a tuple of the
  single env's per-step info keys (e.g. ``("ratio_error_pct",)``) in every dict at every
  step, or ``"all"`` for the single env's whole info dicts (plus ``TimeLimit.truncated``
  at every step), as before the lean default. Building 256 full dicts per step cost about
  a tenth of a PPO run's time at 256 sub-envs;
* rewards are float32; ``seed(s)`` seeds sub-env ``m`` with ``s + m`` at the next ``reset()``.

:func:`make_vec_env` builds either it (``native=True``) or SB3's own
``DummyVecEnv`` / ``SubprocVecEnv`` over the registered single env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor

from hermies_env import full_env_id
from hermies_env.core import build_infos, info_spec
from hermies_env.vector import BatchStep, HermiesVectorEnv

__all__ = ["HermiesSB3VecEnv", "make_vec_env", "to_sb3"]


class HermiesSB3VecEnv(VecEnv):
    """A :class:`~hermies_env.vector.HermiesVectorEnv` as a stable-baselines3 ``VecEnv``
    (see the module docstring). The vector env's own autoreset mode is not used.

    ``info_keys``: ``()`` (lean infos, the default), a tuple of per-step info keys of the
    single env to add to every info, or ``"all"`` (the single env's whole infos).
    """

    def __init__(self, venv: gym.vector.VectorEnv, info_keys: tuple[str, ...] | str = ()) -> None:
        venv = venv.unwrapped
        if not isinstance(venv, HermiesVectorEnv):
            raise TypeError(f"venv must be a HermiesVectorEnv, got {type(venv).__name__}")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._index = np.arange(venv.num_envs)
        self.info_keys = info_keys
        self._spec = self._info_spec(info_keys)

    def _info_spec(self, info_keys: tuple[str, ...] | str) -> tuple | None:
        """The :func:`~hermies_env.core.info_spec` entries of ``info_keys`` (``None`` for ``"all"``)."""
        slices = self.venv.simulation.info_slices
        if info_keys == "all":
            return None
        if isinstance(info_keys, str) or not all(isinstance(k, str) for k in info_keys):
            raise ValueError(f"info_keys must be 'all' or a tuple of info keys, got {info_keys!r}")
        unknown = [k for k in info_keys if k not in slices]
        if unknown:
            raise ValueError(f"info_keys holds {unknown}, not info keys; allowed: {list(slices)}")
        return tuple(entry for entry in info_spec(slices) if entry[0] in info_keys)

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
        infos = self._infos(r)
        for m in np.flatnonzero(dones).tolist():
            infos[m]["TimeLimit.truncated"] = bool(r.truncated[m] and not r.terminated[m])
            infos[m]["terminal_observation"] = obs[m].copy()
            if m in r.metrics:
                infos[m]["episode_metrics"] = r.metrics[m]
            obs[m], self.reset_infos[m] = v.reset_env(m)
        return obs, r.reward.astype(np.float32), dones, infos

    def _infos(self, r: BatchStep) -> list[dict[str, Any]]:
        """The step's per-env infos before the episode ends are added (see ``info_keys``)."""
        if self._spec is None:
            infos = r.env_infos()
            for info, term, trunc in zip(infos, r.terminated.tolist(), r.truncated.tolist(), strict=True):
                info["TimeLimit.truncated"] = trunc and not term
            return infos
        if self._spec:
            return build_infos(r.rows, self._spec)
        return [{} for _ in range(self.num_envs)]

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


def to_sb3(venv: gym.vector.VectorEnv, info_keys: tuple[str, ...] | str = ()) -> HermiesSB3VecEnv:
    """``venv`` (e.g. from ``gym.make_vec(..., vectorization_mode="vector_entry_point")``) as an SB3
    ``VecEnv``; ``info_keys`` as :class:`HermiesSB3VecEnv`'s."""
    return HermiesSB3VecEnv(venv, info_keys)


def make_vec_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    native: bool = True,
    *,
    subprocess: bool = False,
    info_keys: tuple[str, ...] | str = (),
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
    info_keys:
        Only with ``native=True``: the per-step infos asked for (:class:`HermiesSB3VecEnv`;
        ``"all"``: the single env's). SB3's own vector envs always pass the whole infos.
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
        vec_env = VecMonitor(to_sb3(venv, info_keys))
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
