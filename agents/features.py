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

__all__ = ["FEATURES", "FeaturesWrapper", "ObservationFeatures", "VecFeatures", "features_spec"]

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
    for entry in hp.get("env_wrapper") or []:
        name, kwargs = next(iter(entry.items())) if isinstance(entry, dict) else (entry, {})
        if name.rsplit(".", 1)[-1] in ("FeaturesWrapper", "VecFeatures"):
            names = (kwargs or {}).get("names", ["tracking_error"])
            ObservationFeatures(names, 2)  # the names are checked here, before any env is built
            return list(names)
    return []
