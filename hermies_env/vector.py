"""Many vehicles at once: a native vector env stepping M vehicles in one simulation.

:class:`HermiesVectorEnv` is a :class:`gymnasium.vector.VectorEnv` over ``M``
sub-environments of one :class:`~hermies_env.env.HermiesEnv` class. The
sub-envs are views on the vehicles of one shared
:class:`~hermies_env.simulation.Simulation` (:meth:`HermiesEnv.attach
<hermies_env.env.HermiesEnv.attach>`): every body lives in one Pymunk space,
and one control step of all vehicles is one compiled call, the same function
the single env runs for its one vehicle, so vehicle ``m`` is bit for bit the
single env with the same seed. What is per episode stays with each sub-env:
``reset`` (randomisation, plan), ``episode_metrics``, ``render``.

:meth:`HermiesVectorEnv.reset_env` and :meth:`HermiesVectorEnv.step_envs` are
the building blocks of ``reset`` and ``step`` (and of adapters with other
autoreset semantics, such as stable-baselines3's in :mod:`agents.vec_env`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hermies_env.core import build_infos, info_spec
from hermies_env.env import (
    HermiesEnv,
    HermiesRandomEnv,
    HermiesRotateEnv,
    HermiesTranslateEnv,
    deferred_simulation,
)
from hermies_env.simulation import Simulation
from hermies_env.state import EnvState, capture_env, restore_env
from hermies_env.threads import VehicleThreads, resolve_num_threads

__all__ = [
    "BatchStep",
    "HermiesRandomVectorEnv",
    "HermiesRotateVectorEnv",
    "HermiesTranslateVectorEnv",
    "HermiesVectorEnv",
]

#: HermiesEnv methods the vector env does not call (it steps the shared simulation
#: instead): a subclass that overrides one cannot be vectorised here (use SyncVectorEnv).
_BATCHED_METHODS = ("step",)


@dataclass
class BatchStep:
    """Results of one control step of the sub-envs ``index`` (rows in that order)."""

    index: np.ndarray  # (S,) sub-env indices
    obs: np.ndarray  # (S, D) float32
    reward: np.ndarray  # (S,) float64
    terminated: np.ndarray  # (S,) bool
    truncated: np.ndarray  # (S,) bool
    rows: np.ndarray  # (S, I) the info rows (hermies_env.core.info_slices)
    slices: dict[str, int | slice]  # info key -> slot in a row
    metrics: dict[int, dict[str, float]]  # sub-env index -> episode_metrics, for the terminated

    @cached_property
    def info(self) -> dict[str, np.ndarray]:
        """The per-step info keys, (S, ...) each."""
        return {key: self.rows[:, sl].copy() for key, sl in self.slices.items()}

    def env_infos(self) -> list[dict[str, Any]]:
        """Every row's info as the single env returns it (:func:`hermies_env.core.build_infos`)."""
        infos = build_infos(self.rows, info_spec(self.slices))
        if self.metrics:
            for info, m in zip(infos, self.index.tolist(), strict=True):
                if m in self.metrics:
                    info["episode_metrics"] = self.metrics[m]
        return infos

    def env_info(self, row: int) -> dict[str, Any]:
        """Row ``row``'s info as the single env returns it."""
        info = build_infos(self.rows[row : row + 1], info_spec(self.slices))[0]
        m = int(self.index[row])
        if m in self.metrics:
            info["episode_metrics"] = self.metrics[m]
        return info


class HermiesVectorEnv(VectorEnv):
    """## Description

    ``num_envs`` vehicles of one :class:`~hermies_env.env.HermiesEnv` class,
    stepped together in one simulation with one compiled call per control step
    (see the module docstring). Each vehicle is its own episode,
    with its own seed, randomised physics and plan.

    ## Action Space

    ``Box(-1, 1, (num_envs, A), float32)``: row ``m`` is sub-env ``m``'s action of ``A``
    values (see :class:`~hermies_env.env.HermiesEnv`: ``A`` = N torques, 2N Motor Driver
    commands, plus N steering corrections). NaN, inf or a wrong shape raise
    ``ValueError`` before anything moves.

    ## Observation Space

    ``Box(float32)`` of shape ``(num_envs, D)``: row ``m`` is sub-env ``m``'s
    observation, the single env's.

    ## Rewards, Starting State, Episode End

    As the single env, per sub-env. ``max_episode_steps`` (``gym.make_vec``
    passes the registration's) truncates as Gymnasium's TimeLimit does.

    ## Autoreset

    Gymnasium 1.x modes (``autoreset_mode``): ``NEXT_STEP`` (default; the step
    after a sub-env's last one resets it, ignores its action and returns its
    reset observation with reward 0, ``terminated = truncated = False`` and the
    reset info), ``SAME_STEP`` (reset at once; ``info["final_obs"]`` and
    ``info["final_info"]`` hold the last step's) or ``DISABLED`` (call
    ``reset(options={"reset_mask": ...})``; stepping a finished sub-env raises).

    ## Info

    Gymnasium's vector format: a dict of arrays with a boolean mask ``_key``
    telling which sub-envs have ``key`` (``episode_metrics`` is a nested dict,
    present for the terminated), exactly as ``SyncVectorEnv`` over the single env.

    ## Arguments

    | argument | default | meaning |
    |---|---|---|
    | ``num_envs`` | 1 | number of vehicles M, >= 1 |
    | ``env_cls`` | ``HermiesEnv`` | the sub-env class (registered ids use their own) |
    | ``max_episode_steps`` | ``None`` | TimeLimit of each sub-env; ``None``: none |
    | ``autoreset_mode`` | ``NEXT_STEP`` | an ``AutoresetMode`` or its value |
    | ``num_threads`` | ``None`` | threads stepping the vehicles, an integer >= 1 (1: the serial loop); ``None``: the environment variable ``HERMIES_NUM_THREADS`` if set, else every core the process may use |
    | ``**env_kwargs`` | | passed to every sub-env (``render_mode``: ``None`` or ``"rgb_array"``) |

    Attribute changes of a sub-env (``set_attr``) take effect at its next reset.

    ## Threads

    Each vehicle has its own Chipmunk space and its own rows of the arrays, so the
    vehicles of a step are shared among ``num_threads`` threads
    (:mod:`hermies_env.threads`; a step of little work, below
    ``hermies_env.simulation.MIN_PARALLEL_WORK`` vehicle physics steps, stays on one thread). The
    results are bit for bit those of one thread whatever the count, and a state saved
    (``get_state``, ``pickle``) with one count restores into an env with another.
    ``num_threads`` (the count in use) is an attribute; anything but None or an integer
    >= 1, here or in ``HERMIES_NUM_THREADS``, raises ``ValueError``.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        env_cls: type[HermiesEnv] = HermiesEnv,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        num_threads: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if not (isinstance(env_cls, type) and issubclass(env_cls, HermiesEnv)):
            raise TypeError(f"env_cls must be a HermiesEnv subclass, got {env_cls!r}")
        overridden = [
            name for name in _BATCHED_METHODS if getattr(env_cls, name) is not getattr(HermiesEnv, name)
        ]
        if overridden:
            raise TypeError(
                f"{env_cls.__name__} overrides {overridden}, which the vector env does in batch: "
                "vectorise it with gymnasium.vector.SyncVectorEnv instead"
            )
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int | np.integer)
            or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be an integer >= 1 or None, got {max_episode_steps!r}")
        try:
            autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError as e:
            modes = [m.value for m in AutoresetMode]
            raise ValueError(f"autoreset_mode must be one of {modes}, got {autoreset_mode!r}") from e
        num_threads = resolve_num_threads(num_threads)
        render_mode = env_kwargs.get("render_mode")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array' for a vector env, got {render_mode!r}")

        self.num_envs = int(num_envs)
        with deferred_simulation():  # the sub-envs are views on one simulation of M: they build none
            self.envs: list[HermiesEnv] = [env_cls(**env_kwargs) for _ in range(self.num_envs)]
        first = self.envs[0]
        self.simulation = Simulation(first.config, self.num_envs)
        self.simulation.threads = VehicleThreads(num_threads)
        for m, env in enumerate(self.envs):
            env.attach(self.simulation, m)
        self.env_cls = env_cls
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.autoreset_mode = autoreset_mode
        self.render_mode = render_mode
        self.metadata = {
            **self.metadata,
            "autoreset_mode": autoreset_mode,
            "render_fps": first.metadata["render_fps"],
        }
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.n_wheels = first.n_wheels
        self.dt = first.dt
        self._done = np.zeros(self.num_envs, dtype=bool)  # finished at the last step, not yet reset
        self._ready = np.zeros(self.num_envs, dtype=bool)  # reset at least once
        self._all = np.arange(self.num_envs)
        self._everyone = np.ones(self.num_envs, dtype=bool)

    @property
    def num_threads(self) -> int:
        """The threads stepping the vehicles (the ``num_threads`` setting, resolved)."""
        return self.simulation.threads.num_threads

    # ------------------------------------------------------------ building blocks
    def observations(self) -> np.ndarray:
        """(M, D) every sub-env's current observation (a copy)."""
        return self.simulation.obs.copy()

    def reset_env(self, m: int, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset sub-env ``m`` (its own ``reset``); returns its (observation, info)."""
        obs, info = self.envs[m].reset(seed=seed, options=options)
        self._done[m] = False
        self._ready[m] = True
        return obs, info

    def check_actions(self, actions: Any) -> np.ndarray:
        """``actions`` as a float64 (M, A) array; ``ValueError`` for a wrong shape or a NaN/inf."""
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(
                f"actions must be an array of shape {self.action_space.shape}, got {actions!r}"
            ) from e
        shape = self.action_space.shape
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise ValueError(
                f"actions must be finite, got NaN/inf for sub-envs {np.flatnonzero(bad).tolist()}"
            )
        return a

    def step_envs(self, actions: np.ndarray, index: np.ndarray) -> BatchStep:
        """One control step of the sub-envs ``index`` (``actions``: checked, one row per sub-env, all M).

        The other sub-envs stand still (they must be at rest: just reset, or not
        yet stepped; or finished). The sub-envs whose episode ends here are marked done
        (with autoreset disabled, :meth:`step` then asks for their reset). Raises ``gymnasium.error.ResetNeeded`` before the first
        reset, ``RuntimeError`` for a sub-env whose plan has ended.
        """
        if not self._ready.all():
            raise gym.error.ResetNeeded("call reset() before step()")
        sim = self.simulation
        ep = sim.episode
        ended = index[ep["k"][index] >= ep["n_steps"][index]]
        if ended.size:
            raise RuntimeError(f"sub-envs {ended.tolist()} have finished their plans: reset them first")
        if index.size == self.num_envs:
            active = self._everyone
        else:
            active = np.zeros(self.num_envs, dtype=bool)
            active[index] = True
        sim.step(actions, active, index)
        rows = sim.info_rows[index]
        terminated = sim.terminated[index]
        if self.max_episode_steps is None:
            truncated = np.zeros(index.size, dtype=bool)
        else:
            truncated = sim.episode["steps"][index] >= self.max_episode_steps  # as TimeLimit counts
        metrics = {int(index[i]): sim.episode_metrics(int(index[i])) for i in np.flatnonzero(terminated)}
        self._done[index] = terminated | truncated
        return BatchStep(
            index, sim.obs[index], sim.reward[index], terminated, truncated, rows, sim.info_slices, metrics
        )

    # --------------------------------------------------------------------- API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the sub-envs (all, or those of ``options["reset_mask"]``).

        ``seed``: ``None``, an int ``s`` (sub-env ``m`` gets ``s + m``) or a list
        of one seed (or ``None``) per sub-env, as ``SyncVectorEnv``.
        """
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + m for m in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"seed must be an int, None or a list of {self.num_envs} seeds, got {len(seeds)}"
                )
        options = dict(options) if options is not None else None
        mask = None if options is None else options.pop("reset_mask", None)
        if mask is None:
            index = range(self.num_envs)
        else:
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {mask!r}"
                )
            if not mask.any():
                raise ValueError("options['reset_mask'] must select at least one sub-env")
            index = np.flatnonzero(mask).tolist()
        infos: dict[str, Any] = {}
        for m in index:
            _, info = self.reset_env(m, seeds[m], options)
            infos = self._add_info(infos, info, m)
        return self.observations(), infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env (autoresetting as ``autoreset_mode`` says); returns batched results."""
        a = self.check_actions(actions)
        if not self._ready.all():
            raise gym.error.ResetNeeded("call reset() before step()")
        m_all = self.num_envs
        infos: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = np.flatnonzero(self._done)
            for m in resetting.tolist():
                _, info = self.reset_env(m)
                infos = self._add_info(infos, info, m)
            index = self._all if not resetting.size else np.setdiff1d(self._all, resetting)
        else:
            if self.autoreset_mode == AutoresetMode.DISABLED and self._done.any():
                raise RuntimeError(
                    f"sub-envs {np.flatnonzero(self._done).tolist()} have finished: reset them with "
                    "reset(options={'reset_mask': mask}) before stepping (autoreset_mode=DISABLED)"
                )
            index = self._all
        rewards = np.zeros(m_all)
        terminated = np.zeros(m_all, dtype=bool)
        truncated = np.zeros(m_all, dtype=bool)
        if index.size:
            r = self.step_envs(a, index)
            rewards[index] = r.reward
            terminated[index] = r.terminated
            truncated[index] = r.truncated
            done = r.terminated | r.truncated
            self._done[index] = done
            keep = np.ones(index.size, dtype=bool)
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                for i in np.flatnonzero(done).tolist():
                    m = int(index[i])
                    infos = self._add_info(infos, {"final_obs": r.obs[i], "final_info": r.env_info(i)}, m)
                    _, info = self.reset_env(m)
                    infos = self._add_info(infos, info, m)
                keep = ~done
            infos = self._add_step_info(infos, r, keep)
        return self.observations(), rewards, terminated, truncated, infos

    def _add_step_info(self, infos: dict[str, Any], r: BatchStep, keep: np.ndarray) -> dict[str, Any]:
        """Merge the rows ``keep`` of a step's info into ``infos`` (as ``VectorEnv._add_info`` would)."""
        m_all = self.num_envs
        rows = np.flatnonzero(keep)
        index = r.index[rows]
        everyone = index.size == m_all
        # every key's mask a row of one block: one allocation, no two masks sharing memory
        masks = iter(np.ones((len(r.slices), m_all), dtype=bool)) if everyone else None
        for key, arr in r.info.items():
            if key in infos:
                full = infos[key]
                mask = infos[f"_{key}"]
            elif everyone:
                infos[key], infos[f"_{key}"] = arr, next(masks)
                continue
            else:
                full = np.zeros((m_all, *arr.shape[1:]), dtype=arr.dtype)
                mask = np.zeros(m_all, dtype=bool)
            full[index] = arr[rows]
            mask[index] = True
            infos[key], infos[f"_{key}"] = full, mask
        kept = set(index.tolist()) if r.metrics else set()
        for m, metrics in r.metrics.items():
            if m in kept:
                infos = self._add_info(infos, {"episode_metrics": metrics}, m)
        return infos

    def render(self) -> tuple[Any, ...] | None:
        """Every sub-env's frame (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        return tuple(env.render() for env in self.envs)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call (or get, if not callable) ``name`` on every sub-env, as ``SyncVectorEnv.call``."""
        out = []
        for env in self.envs:
            attr = getattr(env, name)
            out.append(attr(*args, **kwargs) if callable(attr) else attr)
        return tuple(out)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """``name`` of every sub-env."""
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: Any) -> None:
        """Set ``name`` on every sub-env (a list: one value each); effective at each sub-env's next reset."""
        if not isinstance(values, list | tuple):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"values must be one value or a list of {self.num_envs}, got {len(values)}")
        for env, value in zip(self.envs, values, strict=True):
            setattr(env, name, value)

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.env_cls.__name__}, num_envs={self.num_envs})"

    # ------------------------------------------------------------------ state
    def get_state(self) -> EnvState:
        """Every sub-env's whole state in one record (:class:`hermies_env.state.EnvState`): the
        shared simulation, each sub-env's generator, vehicle and plan, the autoreset flags.
        ``set_state`` on a vector env built with the same arguments continues from it exactly."""
        return capture_env(self)

    def set_state(self, state: EnvState) -> None:
        """Continue from ``state`` (from ``get_state`` of a vector env built like this one);
        ``ValueError`` naming what differs, and nothing changed, otherwise."""
        restore_env(self, state)


class HermiesRotateVectorEnv(HermiesVectorEnv):
    """``HermiesRotate-v0``, ``num_envs`` at once (arguments of :class:`~hermies_env.env.HermiesRotateEnv`)."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, env_cls=HermiesRotateEnv, **kwargs)


class HermiesTranslateVectorEnv(HermiesVectorEnv):
    """``HermiesTranslate-v0``, ``num_envs`` at once (arguments of :class:`~hermies_env.env.HermiesTranslateEnv`)."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, env_cls=HermiesTranslateEnv, **kwargs)


class HermiesRandomVectorEnv(HermiesVectorEnv):
    """``HermiesRandom-v0``, ``num_envs`` at once (arguments of :class:`~hermies_env.env.HermiesRandomEnv`)."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, env_cls=HermiesRandomEnv, **kwargs)
