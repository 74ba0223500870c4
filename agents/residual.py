"""Residual policies: a classical controller's action plus a learned, bounded correction.

The learned policy outputs a correction ``c`` in ``[-1, 1]^N``; the vehicle receives

    a = clip(a_base + scale * clip(c, -1, 1), -1, 1)

with ``a_base`` the base controller's torque fractions (``"independent"``,
``"force"`` or, through the sensor interface, ``"force_heading"``, :mod:`controllers`; built
with the tuned gains of ``agents/tuned_hyperparams.json`` when it has them,
:func:`agents.config.tuned_controller_kwargs`) for the same observation, and ``scale`` (default
0.2: at most 20 % of each wheel's torque limit) the bound of the correction.
With ``c = 0`` the vehicle gets exactly ``a_base``: the wrapped env behaves as the
base controller does. The learner observes the env's observation followed by
``a_base`` (``observe_base_action=True``, the default), so it can tell what it is
correcting (as in residual policy learning, Silver et al. 2018).

Two forms with the same arithmetic (:class:`ResidualAction`):

* :class:`ResidualWrapper`, a Gymnasium wrapper of one env: any SB3 algorithm
  (or any other library) can train on it;
* :class:`VecResidual`, an SB3 ``VecEnvWrapper`` for a vector env that cannot take
  per-env Gymnasium wrappers (the native many-vehicles env of
  :mod:`hermies_env.vector`); the base controller then acts on the whole batch.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from agents.config import tuned_controller_kwargs
from controllers import CONTROLLERS, WheelPolicy, controller_info, make_controller
from hermies_env.vehicle import VehicleSpec

__all__ = ["DEFAULT_SCALE", "ResidualAction", "ResidualWrapper", "VecResidual", "make_base_controller"]

#: Default bound of the correction, as a fraction of each wheel's torque limit.
DEFAULT_SCALE = 0.2


def _check_base(base: str) -> None:
    if base not in CONTROLLERS:
        raise ValueError(f"base must be one of {sorted(CONTROLLERS)}, got {base!r}")


def make_base_controller(
    base: str, vehicle: VehicleSpec, dt: float, action_mode: str = "torque", **kwargs: Any
) -> WheelPolicy:
    """The base controller ``base`` (a name of :data:`controllers.CONTROLLERS`) for a nominal vehicle,
    commanding as the env's ``action_mode`` says, with its tuned gains if any
    (:func:`agents.config.tuned_controller_kwargs`); ``kwargs`` (e.g. ``observation_layout``) go
    to its constructor."""
    _check_base(base)
    return make_controller(
        base, vehicle, dt, action_mode=action_mode, **{**tuned_controller_kwargs(base), **kwargs}
    )


def _base_from_env(base: str, env: Any) -> WheelPolicy:
    """The base controller ``base`` for ``env`` (``from_env``), with its tuned gains if any."""
    _check_base(base)
    return CONTROLLERS[base].from_env(env, **tuned_controller_kwargs(base))


class ResidualAction:
    """The residual arithmetic shared by the wrappers and by loaded residual models.

    Parameters
    ----------
    controller:
        The base controller (its integrators live inside it, one set per env).
    scale:
        Bound of the correction as a fraction of the torque limit, in (0, 2].
    observe_base_action:
        Append the base action to the learner's observation.
    """

    def __init__(
        self, controller: WheelPolicy, scale: float = DEFAULT_SCALE, observe_base_action: bool = True
    ):
        if not (math.isfinite(scale) and 0 < scale <= 2):
            raise ValueError(f"scale must lie in (0, 2] (a fraction of the torque limit), got {scale!r}")
        self.controller = controller
        self.scale = float(scale)
        self.observe_base_action = bool(observe_base_action)
        self.n_wheels = controller.n_wheels
        self.action_size = int(controller.action_space.shape[0])

    @classmethod
    def from_spec(
        cls, spec: dict[str, Any], vehicle: VehicleSpec, dt: float, action_mode: str = "torque", **kwargs: Any
    ) -> ResidualAction:
        """The arithmetic of a residual variant's wrapper kwargs (``base``, ``scale``,
        ``observe_base_action``; :func:`agents.config.residual_spec`) for a nominal vehicle
        (``kwargs``: the base controller's, :func:`make_base_controller`)."""
        return cls(
            make_base_controller(spec["base"], vehicle, dt, action_mode, **kwargs),
            spec.get("scale", DEFAULT_SCALE),
            spec.get("observe_base_action", True),
        )

    @classmethod
    def for_env(cls, spec: dict[str, Any], env: Any) -> ResidualAction:
        """:meth:`from_spec` for ``env`` (a Hermies env, a Gymnasium or an SB3 vector env of them).

        A base controller that reads the sensors (``force_heading``) is built with
        ``from_env``, which gives it the env's observation layout, sensors and steering
        correction; the others for the env's nominal vehicle, as :meth:`from_spec` does, and with
        the env's layout when it has registered blocks (``observation_blocks``, e.g. the
        asymmetric critic's ``pose_error``), whose values they never read. Either has the tuned
        gains of ``agents/tuned_hyperparams.json`` when it has them.
        """
        base = spec["base"]
        _check_base(base)
        if controller_info(base).sensors:
            controller = _base_from_env(base, env)
            return cls(controller, spec.get("scale", DEFAULT_SCALE), spec.get("observe_base_action", True))
        get = _attr_reader(env)
        layout = get("layout")
        kwargs = {"observation_layout": layout} if layout.extra else {}
        return cls.from_spec(spec, get("base_vehicle"), get("step_dt"), get("action_mode"), **kwargs)

    def base_action(self, obs: np.ndarray, episode_start: np.ndarray | bool | None) -> np.ndarray:
        """The base controller's action for ``obs`` (one or a batch); advances its integrators."""
        action, _ = self.controller.predict(obs, episode_start=episode_start, deterministic=True)
        return action

    def observation(self, obs: np.ndarray, base_action: np.ndarray) -> np.ndarray:
        """The learner's observation: ``obs`` followed by the base action (if observed)."""
        if not self.observe_base_action:
            return np.asarray(obs, dtype=np.float32)
        return np.concatenate([obs, base_action], axis=-1).astype(np.float32)

    def observation_space(self, space: spaces.Box) -> spaces.Box:
        """The learner's observation space for an env observation space ``space``."""
        if not self.observe_base_action:
            return space
        n = self.action_size
        low = np.concatenate([space.low, -np.ones(n, np.float32)])
        high = np.concatenate([space.high, np.ones(n, np.float32)])
        return spaces.Box(low, high, dtype=np.float32)

    def action(self, base_action: np.ndarray, correction: np.ndarray) -> np.ndarray:
        """``clip(base + scale * clip(correction, -1, 1), -1, 1)``, float32 (the vehicle's action)."""
        c = np.clip(np.asarray(correction, dtype=np.float32), -1.0, 1.0)
        return np.clip(base_action + np.float32(self.scale) * c, -1.0, 1.0).astype(np.float32)


def _attr_reader(env: Any):
    """``name -> value`` of a Hermies env's attribute, or of a vector env's first sub-env."""
    base = env.unwrapped
    if hasattr(base, "base_vehicle"):
        return lambda name: getattr(base, name)
    if isinstance(env, VecEnv):
        return lambda name: env.get_attr(name, indices=[0])[0]
    return lambda name: env.get_attr(name)[0]  # a Gymnasium vector env


def _correction_space(n: int) -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)


class ResidualWrapper(gym.Wrapper):
    """A Gymnasium wrapper whose action is a bounded correction to a classical controller.

    ## Action Space

    ``Box(-1, 1, (N,), float32)``: the correction ``c``; the wrapped env receives
    ``clip(a_base + scale * c, -1, 1)``.

    ## Observation Space

    The wrapped env's observation followed by the base action (``N`` values in
    ``[-1, 1]``), or the wrapped env's observation alone with
    ``observe_base_action=False``.

    ## Arguments

    | argument | default | meaning |
    |---|---|---|
    | ``base`` | ``"force"`` | ``"independent"``, ``"force"`` (for the env's nominal vehicle) or ``"force_heading"`` (the env's sensors) |
    | ``scale`` | 0.2 | bound of the correction, fraction of the torque limit, in (0, 2] |
    | ``observe_base_action`` | ``True`` | append the base action to the observation |

    The base controller (with its tuned gains, :func:`agents.config.tuned_controller_kwargs`)
    is reset at every ``reset``; ``info["base_action"]`` holds the base action the correction
    was added to.
    """

    def __init__(
        self,
        env: gym.Env,
        base: str = "force",
        scale: float = DEFAULT_SCALE,
        observe_base_action: bool = True,
    ) -> None:
        super().__init__(env)
        controller = _base_from_env(base, env)
        self.base = base
        self.residual = ResidualAction(controller, scale, observe_base_action)
        self.observation_space = self.residual.observation_space(env.observation_space)
        self.action_space = _correction_space(self.residual.action_size)
        self._base_action: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.residual.controller.reset()
        self._base_action = self.residual.base_action(obs, episode_start=True)
        return self.residual.observation(obs, self._base_action), info

    def step(self, action):
        if self._base_action is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        base_action = self._base_action
        obs, reward, terminated, truncated, info = self.env.step(self.residual.action(base_action, action))
        info["base_action"] = base_action
        self._base_action = self.residual.base_action(obs, episode_start=False)
        return self.residual.observation(obs, self._base_action), reward, terminated, truncated, info


class VecResidual(VecEnvWrapper):
    """:class:`ResidualWrapper` for a whole SB3 ``VecEnv`` at once (e.g. the native vector env).

    Same arguments and spaces as :class:`ResidualWrapper`. The base controller acts
    on the batch, its integrators reset for every sub-env whose episode just ended
    (SB3 vector envs reset those in the same step). A truncated episode's
    ``infos[m]["terminal_observation"]`` carries the base action of the last step
    before it (the controller has moved on to the new episode); the Hermies envs
    end by termination, where SB3 does not read that observation.
    """

    def __init__(
        self, venv, base: str = "force", scale: float = DEFAULT_SCALE, observe_base_action: bool = True
    ):
        spec = {"base": base, "scale": scale, "observe_base_action": observe_base_action}
        self.base = base
        self.residual = ResidualAction.for_env(spec, venv)
        super().__init__(
            venv,
            observation_space=self.residual.observation_space(venv.observation_space),
            action_space=_correction_space(self.residual.action_size),
        )
        self._base_action: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        self.residual.controller.reset()
        self._base_action = self.residual.base_action(obs, episode_start=np.ones(self.num_envs, dtype=bool))
        return self.residual.observation(obs, self._base_action)

    def step_async(self, actions: np.ndarray) -> None:
        if self._base_action is None:
            raise RuntimeError("call reset() before step()")
        self.venv.step_async(self.residual.action(self._base_action, actions))

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        last = self._base_action
        self._base_action = self.residual.base_action(obs, episode_start=np.asarray(dones, dtype=bool))
        for m in np.flatnonzero(dones).tolist():
            term = infos[m].get("terminal_observation")
            if term is not None:
                infos[m]["terminal_observation"] = self.residual.observation(term, last[m])
        return self.residual.observation(obs, self._base_action), rewards, dones, infos
