"""Observation features for the learners: signals that the observation holds only as a small
difference of two large values.

The observation reports each wheel's encoder distance and planned distance (m, growing to
metres over an episode); the error the controller must close is their difference (millimetres
to centimetres). ``VecNormalize`` scales each value on its own, so after it the difference is
a small fraction of either input, and a tanh network resolves it poorly. A feature appended to
the observation hands it over as a value of its own, normalised like the others. It is a pure
function of the observation (no hidden state, nothing the policy could not compute), so the
classical controllers keep the same information.

Each feature is soft-clipped, ``s tanh(d / s)`` of the difference ``d`` with a scale ``s``
(:data:`FEATURES`): the identity within a fraction of ``s`` and bounded by it. An untrained
policy's errors reach metres (the vehicle stands while the plan moves on); ``VecNormalize``'s
running variance keeps every value it has seen, so unclipped they would set the feature's scale
for the rest of the training and bury the centimetres that matter once it drives.

:data:`FEATURES` names the features; :class:`ObservationFeatures` computes them for a batch of
observations; :class:`FeaturesWrapper` (a Gymnasium wrapper) and :class:`VecFeatures` (an SB3
``VecEnvWrapper``) append them to an env's observations. A zoo ``env_wrapper`` entry
``{"agents.features.FeaturesWrapper": {"names": ["tracking_error"]}}`` switches them on for a
training run (:func:`features_spec`); the trained model records them in ``config.json`` and
:func:`agents.training.load_policy` applies them again.

Features come after everything else the learner observes (the env's observation, then a
residual variant's base action): they read the env's blocks, which keep their places.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from hermies_env.observation import ObservationLayout

__all__ = [
    "FEATURES",
    "FeaturesWrapper",
    "FilterEstimate",
    "ObservationFeatures",
    "ObservationMemory",
    "VecFeatures",
    "VecFilterEstimate",
    "features_spec",
    "memory_spec",
]

#: The features, each ``n_wheels`` values ``(minuend block, subtrahend block, soft-clip scale)``:
#: ``"tracking_error"``: per wheel, planned distance minus encoder distance, m, soft-clipped at
#: 0.1 m (what the reward's ``tracking`` term penalises; positive: the wheel lags its plan);
#: ``"velocity_error"``: per wheel, planned velocity minus encoder velocity, m/s, soft-clipped
#: at 0.2 m/s.
FEATURES: dict[str, tuple[str, str, float]] = {
    "tracking_error": ("plan_distance", "encoder_distance", 0.1),
    "velocity_error": ("plan_velocity", "encoder_velocity", 0.2),
}


class ObservationFeatures:
    """The features ``names`` (from :data:`FEATURES`, each at most once) of a vehicle with
    ``n_wheels`` wheels, in the order given.

    ``compute(obs)`` takes a batch ``(B, D)`` of env observations (or of learner
    observations that begin with them) and returns ``(B, size)`` float32;
    ``append(x, obs)`` returns ``x`` with them as its last columns.
    """

    def __init__(self, names: list[str] | tuple[str, ...], n_wheels: int) -> None:
        if isinstance(names, str) or not isinstance(names, list | tuple):
            raise ValueError(f"features must be a list of names from {sorted(FEATURES)}, got {names!r}")
        unknown = [n for n in names if n not in FEATURES]
        if unknown:
            raise ValueError(f"features holds {unknown}; allowed names: {sorted(FEATURES)}")
        if len(set(names)) != len(names):
            raise ValueError(f"features must name each feature once, got {list(names)}")
        layout = ObservationLayout(n_wheels)
        self.names = tuple(names)
        self.n_wheels = int(n_wheels)
        self._pairs = [(layout.slices[FEATURES[n][0]], layout.slices[FEATURES[n][1]]) for n in self.names]
        self.scales = tuple(FEATURES[n][2] for n in self.names)
        self.size = len(self.names) * self.n_wheels
        self._min_width = layout.size

    def compute(self, obs: np.ndarray) -> np.ndarray:
        batch = np.asarray(obs, dtype=np.float32)
        if batch.ndim != 2 or batch.shape[1] < self._min_width:
            raise ValueError(
                f"observations must have shape (B, >= {self._min_width}) for {self.n_wheels} wheels, "
                f"got {batch.shape}"
            )
        if not self._pairs:
            return np.zeros((len(batch), 0), np.float32)
        parts = [
            s * np.tanh((batch[:, a] - batch[:, b]) / s)
            for (a, b), s in zip(self._pairs, self.scales, strict=True)
        ]
        return np.concatenate(parts, axis=1).astype(np.float32)

    def append(self, x: np.ndarray, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(x, np.float32), self.compute(obs)], axis=1)

    def space(self, base: spaces.Box) -> spaces.Box:
        """``base`` (the observation space without the features) with the features' bounds appended."""
        bound = np.repeat(np.asarray(self.scales, np.float32), self.n_wheels)  # |s tanh(d / s)| <= s
        low = np.concatenate([np.asarray(base.low, np.float32), -bound])
        high = np.concatenate([np.asarray(base.high, np.float32), bound])
        return spaces.Box(low, high, dtype=np.float32)


class FeaturesWrapper(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """A Gymnasium env whose observations end with the features ``names``."""

    def __init__(self, env: gym.Env, names: list[str] | tuple[str, ...] = ("tracking_error",)) -> None:
        features = ObservationFeatures(names, env.unwrapped.n_wheels)  # checks the names
        gym.utils.RecordConstructorArgs.__init__(self, names=list(features.names))
        gym.ObservationWrapper.__init__(self, env)
        self.features = features
        self.observation_space = self.features.space(env.observation_space)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return self.features.append(observation[None, :], observation[None, :])[0]


class VecFeatures(VecEnvWrapper):
    """An SB3 vector env whose observations (and ``terminal_observation`` entries) end with the
    features ``names``."""

    def __init__(self, venv: VecEnv, names: list[str] | tuple[str, ...] = ("tracking_error",)) -> None:
        n_wheels = int(venv.get_attr("n_wheels", indices=[0])[0])
        self.features = ObservationFeatures(names, n_wheels)
        super().__init__(venv, observation_space=self.features.space(venv.observation_space))

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        return self.features.append(obs, obs)

    def reset(self) -> np.ndarray:
        return self._augment(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            terminal = info.get("terminal_observation")
            if terminal is not None:
                info["terminal_observation"] = self._augment(np.asarray(terminal)[None, :])[0]
        return self._augment(obs), rewards, dones, infos


def features_spec(hp: dict[str, Any]) -> list[str]:
    """The feature names of a zoo ``env_wrapper`` entry ``agents.features.FeaturesWrapper``
    (``[]`` without one)."""
    from agents.config import wrapper_entry

    for entry in hp.get("env_wrapper") or []:
        name, kwargs = wrapper_entry(entry)
        if name.rsplit(".", 1)[-1] in ("FeaturesWrapper", "VecFeatures"):
            names = kwargs.get("names", ["tracking_error"])
            ObservationFeatures(names, 2)  # the names are checked here, before any env is built
            return list(names)
    return []


# ------------------------------------------------------------------------- memory
#: The memory a learner may be given beside its observation (a zoo-style table entry each):
#: ``"frame_stack": n`` (the last ``n`` learner observations, SB3's ``VecFrameStack`` in training
#: and its ``StackedObservations`` in evaluation) and an ``env_wrapper`` entry
#: ``{"agents.features.VecFilterEstimate": {}}`` (the pose filter's estimate, :class:`FilterEstimate`).
FILTER_ESTIMATE_SIZE = 3


class FilterEstimate:
    """The pose error that ``force_heading``'s filter estimates, for a batch of sub-envs.

    The filter (:class:`controllers.estimation.PoseFilter`: gyro, odometry and the delayed pose
    fixes) is the one :class:`controllers.heading.ForceHeadingController` runs, with the env's
    sensors as its noise model and its tuned gains if any (:func:`agents.config.tuned_controller_kwargs`;
    the filter reads only ``odometry_noise`` of them, which the gains study holds), and the error is
    the one its heading loop feeds back: the plan's
    pose minus the estimate, in the estimated vehicle frame (along-track m, cross-track m, yaw rad;
    without pose fixes the position part is 0). A probe controller runs beside the learner and
    only its filter's output is used (its action is discarded). ``compute(obs, starts)`` advances
    it by one step; ``starts`` (one flag per sub-env) restarts those sub-envs' filters.
    """

    size = FILTER_ESTIMATE_SIZE

    def __init__(self, env: Any) -> None:
        from agents.config import tuned_controller_kwargs
        from controllers.heading import ForceHeadingController

        tuned = tuned_controller_kwargs("force_heading")
        if isinstance(env, VecEnv):  # its observations may hold more than the env's: no shape check
            get = lambda name: env.get_attr(name, indices=[0])[0]  # noqa: E731
            self.probe = ForceHeadingController(
                get("base_vehicle"), get("step_dt"), action_mode=get("action_mode"),
                observation_layout=get("layout"), steering_correction=get("steering_correction"),
                sensors=get("sensors"), **tuned,
            )  # fmt: skip
        else:
            self.probe = ForceHeadingController.from_env(env, **tuned)
        if not self.probe.layout.sensors:
            raise ValueError("the filter estimate needs an env with sensors (gyro and/or pose_fix), got none")

    def reset(self) -> None:
        self.probe.reset()

    def compute(self, obs: np.ndarray, starts: np.ndarray | None) -> np.ndarray:
        batch = np.asarray(obs, dtype=np.float32)
        starts = np.ones(len(batch), bool) if starts is None else np.asarray(starts, bool).reshape(-1)
        self.probe.predict(batch, episode_start=starts, deterministic=True)
        heading = self.probe.heading
        rows = (heading,) if hasattr(heading, "error") else heading  # one env: one HeadingSignals
        return np.array([h.error for h in rows], dtype=np.float32).reshape(len(batch), self.size)

    def space(self, base: spaces.Box) -> spaces.Box:
        """``base`` with the estimate's bounds (unbounded) appended."""
        inf = np.full(self.size, np.inf, np.float32)
        low = np.concatenate([np.asarray(base.low, np.float32), -inf])
        high = np.concatenate([np.asarray(base.high, np.float32), inf])
        return spaces.Box(low, high, dtype=np.float32)


class VecFilterEstimate(VecEnvWrapper):
    """An SB3 vector env whose observations end with :class:`FilterEstimate`'s pose error.

    The filter of a sub-env restarts at the first observation of each of its episodes (the
    observation after ``dones[m]``). A ``terminal_observation`` gets the estimate the filter
    held before the restart.
    """

    def __init__(self, venv: VecEnv) -> None:
        self.filter = FilterEstimate(venv)
        self.env_size = int(venv.observation_space.shape[0])
        super().__init__(venv, observation_space=self.filter.space(venv.observation_space))
        self._last: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        self.filter.reset()
        self._last = self.filter.compute(obs[:, : _env_width(self)], None)
        return np.concatenate([obs, self._last], axis=1).astype(np.float32)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        last = self._last
        self._last = self.filter.compute(obs[:, : _env_width(self)], np.asarray(dones, bool))
        for m in np.flatnonzero(dones).tolist():
            term = infos[m].get("terminal_observation")
            if term is not None:
                infos[m]["terminal_observation"] = np.concatenate([term, last[m]]).astype(np.float32)
        return np.concatenate([obs, self._last], axis=1).astype(np.float32), rewards, dones, infos


def _env_width(wrapper: VecFilterEstimate) -> int:
    """The width of the env's own observation inside the learner's (which begins with it)."""
    return int(wrapper.filter.probe.layout.size)


def memory_spec(hp: dict[str, Any]) -> dict[str, Any]:
    """The memory of a table entry: ``{"filter": bool, "frame_stack": n}`` (``n = 1``: none)."""
    n = hp.get("frame_stack", 1)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"frame_stack must be an integer >= 1 (observations stacked), got {n!r}")
    names = [
        (next(iter(e)) if isinstance(e, dict) else e).rsplit(".", 1)[-1] for e in hp.get("env_wrapper") or []
    ]
    return {"filter": "VecFilterEstimate" in names, "frame_stack": int(n)}


class ObservationMemory:
    """The memory of :func:`memory_spec` applied to a policy's batches at evaluation: the filter's
    estimate appended, then the last ``frame_stack`` learner observations stacked (SB3's
    ``StackedObservations``, as ``VecFrameStack`` does in training). ``episode_start`` restarts a
    sub-env's filter and empties its stack; ``reset()`` forgets every sub-env."""

    def __init__(self, spec: dict[str, Any], env: Any) -> None:
        self.filter = FilterEstimate(env) if spec.get("filter") else None
        self.n_stack = int(spec.get("frame_stack", 1))
        self._stack = None

    def reset(self) -> None:
        self._stack = None
        if self.filter is not None:
            self.filter.reset()

    def apply(self, x: np.ndarray, obs: np.ndarray, starts: np.ndarray | None) -> np.ndarray:
        """The learner's observation ``x`` (for the env observations ``obs``) with the memory."""
        from stable_baselines3.common.vec_env.stacked_observations import StackedObservations

        n = len(x)
        starts = np.ones(n, bool) if starts is None else np.broadcast_to(np.asarray(starts, bool), (n,))
        if self.filter is not None:
            x = np.concatenate([x, self.filter.compute(obs, starts)], axis=1).astype(np.float32)
        if self.n_stack == 1:
            return x
        if self._stack is None or self._stack.stacked_obs.shape[0] != n:
            space = spaces.Box(-np.inf, np.inf, shape=(x.shape[1],), dtype=np.float32)
            self._stack = StackedObservations(n, self.n_stack, space)
            return np.array(self._stack.reset(x))
        infos = [{"terminal_observation": row} if s else {} for row, s in zip(x, starts, strict=True)]
        return np.array(self._stack.update(x, starts, infos)[0])
