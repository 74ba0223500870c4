"""Asymmetric actor-critic PPO: the critic sees the privileged state, the actor only what the robot measures.

The pattern of Pinto et al. (2018, "Asymmetric Actor Critic for Image-Based Robot Learning"),
which legged-robot RL uses for sim-to-real: during training the simulator knows the true pose,
so the value function may read it (a better baseline for the advantages) and the reward may
grade it; the policy that is deployed reads only the robot's own measurements.

The observation is ``[robot-computable blocks | privileged blocks]``: the env's layout
(:class:`hermies_env.observation.ObservationLayout`) names every block and
:data:`hermies_env.OBSERVATION_TABLE` marks each privileged or not. :func:`privileged_tail`
checks that every privileged block comes after every robot-computable one and returns how
many values they hold; :class:`AsymmetricActorCriticPolicy` (``share_features_extractor=False``)
gives the actor :class:`RobotObservation`, a features extractor that keeps the robot-computable
values, and the critic the whole observation. :class:`AsymmetricPPO` is SB3's PPO with that policy
(alias ``"AsymmetricPolicy"``); it reads the split from the env it trains on
(:func:`observation_split`). Values that a wrapper appends after the env's observation (a
residual's base action, :mod:`agents.residual`) are the actor's too: the project's base controllers
read only the robot-computable blocks they name, never ``pose_error``.

Registered as the algorithm ``asym`` (:data:`agents.algorithms.ALGORITHMS`; its tables are
:data:`ASYM_TABLES`): ``TrainConfig(algo="asym", action_mode="motor_driver")`` trains it on the
motor-driver interface with the privileged ``pose_error`` block in the critic's observation and
the privileged ``true_rotation`` and ``true_position`` reward terms on
(:data:`ASYM_ENV_KWARGS`; the residual variants: :data:`ASYM_RESIDUAL_ENV_KWARGS`, the pose terms
over the residual's own reward); ``agents.training.load_policy`` and ``experiments.evaluate`` load it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, MlpExtractor
from torch import nn

from agents.algorithms import (
    ALGORITHMS,
    AlgorithmSpec,
    _linear_layers,
    get_algorithm,
    register_algorithm,
    tables_like,
)
from agents.config import WIDE_ROLLOUT, _deep_copy
from hermies_env import OBSERVATION_TABLE
from hermies_env.observation import ObservationLayout

__all__ = [
    "ASYM_ENV_KWARGS",
    "ASYM_RESIDUAL_ENV_KWARGS",
    "ASYM_TABLES",
    "AsymmetricActorCriticPolicy",
    "AsymmetricPPO",
    "RobotObservation",
    "observation_split",
    "privileged_tail",
    "robot_blocks",
]


def privileged_tail(layout: ObservationLayout, obs_dim: int | None = None) -> int:
    """The number of privileged values at the end of ``layout``'s observation.

    ``ValueError`` when a privileged block comes before a robot-computable one (the actor's
    slice would read it), when there is none, or when ``obs_dim`` (the learner's observation
    size) is not the layout's. A learner whose observation has values appended after the env's
    (a residual's base action) is split by :func:`observation_split`.
    """
    if obs_dim is not None and int(obs_dim) != layout.size:
        raise ValueError(
            f"privileged_tail takes the env's own observation ({layout.size} values), got {obs_dim}: "
            "for one with values appended after it (a residual's base action), use observation_split"
        )
    names = list(layout.slices)
    flags = [OBSERVATION_TABLE[n].privileged for n in names]
    if not any(flags):
        raise ValueError(f"the observation has no privileged block for the critic: {names}")
    first = flags.index(True)
    if not all(flags[first:]):
        mixed = [n for n, f in zip(names[first:], flags[first:], strict=True) if not f]
        raise ValueError(
            f"privileged blocks must come after every robot-computable block; {mixed} follow "
            f"{names[first]!r} (observe_ground_truth puts true_pose before the registered blocks: "
            "ask for the privileged pose_error block instead)"
        )
    return layout.size - layout.slices[names[first]].start


def observation_split(layout: ObservationLayout, obs_dim: int) -> tuple[int, int]:
    """``(privileged_size, robot_tail)`` of a learner's observation of ``obs_dim`` values that
    begins with ``layout``'s: the privileged values at the end of the env's observation
    (:func:`privileged_tail`) and the robot-computable values a wrapper appended after it (a
    residual's base action; 0 for the env's own observation).

    ``ValueError`` as :func:`privileged_tail` for the layout, and when ``obs_dim`` is smaller than
    the layout's size (the learner's observation does not hold the env's).
    """
    if isinstance(obs_dim, bool) or int(obs_dim) != obs_dim or int(obs_dim) < layout.size:
        raise ValueError(
            f"obs_dim must be an integer >= the env's observation size {layout.size} (the learner's "
            f"observation begins with the env's), got {obs_dim!r}"
        )
    return privileged_tail(layout), int(obs_dim) - layout.size


def robot_blocks(layout: ObservationLayout) -> tuple[str, ...]:
    """The robot-computable blocks of ``layout``, in order: all that the deployed actor reads."""
    return tuple(n for n in layout.slices if not OBSERVATION_TABLE[n].privileged)


class RobotObservation(BaseFeaturesExtractor):
    """The robot-computable values of the (flat) observation: its first ``robot_size`` values and
    its last ``robot_tail`` (those a wrapper appended after the privileged blocks; default none)."""

    def __init__(self, observation_space: gym.spaces.Box, robot_size: int, robot_tail: int = 0) -> None:
        n = int(observation_space.shape[0])
        if isinstance(robot_tail, bool) or not isinstance(robot_tail, int) or not 0 <= robot_tail < n:
            raise ValueError(f"robot_tail must be an integer in [0, {n}), got {robot_tail!r}")
        if not 1 <= robot_size < n - robot_tail:
            raise ValueError(f"robot_size must lie in [1, {n - robot_tail}), got {robot_size!r}")
        super().__init__(observation_space, robot_size + robot_tail)
        self.robot_size = int(robot_size)
        self.robot_tail = int(robot_tail)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        flat = observations.flatten(1)
        if not self.robot_tail:
            return flat[:, : self.robot_size]
        return th.cat([flat[:, : self.robot_size], flat[:, -self.robot_tail :]], dim=1)


class AsymmetricMlpExtractor(nn.Module):
    """SB3's ``MlpExtractor`` with different input sizes for the actor (``pi_dim``) and the critic
    (``vf_dim``); its ``forward_actor`` / ``forward_critic`` take their own features."""

    def __init__(self, pi_dim: int, vf_dim: int, net_arch: Any, activation_fn: type[nn.Module], device: Any):
        super().__init__()
        actor = MlpExtractor(pi_dim, net_arch=net_arch, activation_fn=activation_fn, device=device)
        critic = MlpExtractor(vf_dim, net_arch=net_arch, activation_fn=activation_fn, device=device)
        self.policy_net, self.value_net = actor.policy_net, critic.value_net
        self.latent_dim_pi, self.latent_dim_vf = actor.latent_dim_pi, critic.latent_dim_vf

    def forward(self, features: tuple[th.Tensor, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
        pi_features, vf_features = features
        return self.forward_actor(pi_features), self.forward_critic(vf_features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return self.policy_net(features)

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.value_net(features)


class AsymmetricActorCriticPolicy(ActorCriticPolicy):
    """SB3's ``ActorCriticPolicy`` whose actor reads the observation without the
    ``privileged_size`` values that end the env's observation (:class:`RobotObservation`; after
    them come the ``robot_tail`` values a wrapper appended, which the actor reads) and whose
    critic reads all of it.

    The features extractors are not shared (``share_features_extractor`` is always False).
    """

    def __init__(self, *args: Any, privileged_size: int, robot_tail: int = 0, **kwargs: Any) -> None:
        if isinstance(privileged_size, bool) or not isinstance(privileged_size, int) or privileged_size < 1:
            raise ValueError(f"privileged_size must be an integer >= 1, got {privileged_size!r}")
        if isinstance(robot_tail, bool) or not isinstance(robot_tail, int) or robot_tail < 0:
            raise ValueError(f"robot_tail must be an integer >= 0, got {robot_tail!r}")
        self.privileged_size = privileged_size
        self.robot_tail = robot_tail
        kwargs["share_features_extractor"] = False
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        head = self.features_dim - self.privileged_size - self.robot_tail
        self.pi_features_extractor = RobotObservation(self.observation_space, head, self.robot_tail)
        self.features_extractor = self.pi_features_extractor
        self.mlp_extractor = AsymmetricMlpExtractor(
            self.pi_features_extractor.features_dim, self.features_dim, self.net_arch, self.activation_fn,
            self.device,
        )  # fmt: skip

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(privileged_size=self.privileged_size)
        if self.robot_tail:  # a model saved without it loads as before
            data.update(robot_tail=self.robot_tail)
        del data["share_features_extractor"]
        return data


class AsymmetricPPO(PPO):
    """SB3's PPO with :class:`AsymmetricActorCriticPolicy` (``"AsymmetricPolicy"``). Given an env
    of hermies vehicles, it sets the policy's ``privileged_size`` from the env's layout
    and its observation (:func:`observation_split`; ``ValueError`` if the layout does not put the
    privileged blocks last)."""

    policy_aliases = {**PPO.policy_aliases, "AsymmetricPolicy": AsymmetricActorCriticPolicy}

    def __init__(self, policy: Any, env: Any, *args: Any, policy_kwargs: dict | None = None, **kwargs: Any):
        policy_kwargs = dict(policy_kwargs or {})
        if env is not None and not isinstance(env, str) and "privileged_size" not in policy_kwargs:
            layout = (
                env.get_attr("layout", indices=[0])[0] if hasattr(env, "get_attr") else env.unwrapped.layout
            )
            privileged, tail = observation_split(layout, env.observation_space.shape[0])
            policy_kwargs["privileged_size"] = privileged
            if tail:
                policy_kwargs["robot_tail"] = tail
        super().__init__(policy, env, *args, policy_kwargs=policy_kwargs, **kwargs)


# ------------------------------------------------------------------------ the learner
#: The asymmetric learner's env kwargs on the motor-driver interface: the report's 20 Hz Wheel
#: Driver; the robot-computable ``tracking_error`` block and, for the critic only, the privileged
#: ``pose_error`` block (last); the ``-v1`` encoder weights (tracking 10, ratio 0.2) plus the
#: privileged pose terms, 10 per rad of yaw and 10 per m of position against the plan (computed
#: once per 20 Hz step, while the built-in terms sum over its five Motor Driver ticks).
ASYM_ENV_KWARGS: dict[str, Any] = {
    "wheel_driver_hz": 20.0,
    "observation_blocks": ["tracking_error", "pose_error"],
    "reward_weights": {"ratio": 0.2, "tracking": 10.0, "true_rotation": 10.0, "true_position": 10.0},
}


#: The residual variants' asymmetric env kwargs: the privileged ``pose_error`` block for the
#: critic and the pose terms at :data:`ASYM_ENV_KWARGS`' weights, over the residual's own reward
#: (the env's built-in weights, as PPO's residual tables train on) and its own Wheel Driver rate.
#: The actor reads the env's robot-computable blocks and the base action the residual appends.
ASYM_RESIDUAL_ENV_KWARGS: dict[str, Any] = {
    "observation_blocks": ["pose_error"],
    "reward_weights": {"true_rotation": 10.0, "true_position": 10.0},
}


def _asym_tables() -> dict[str, dict[str, dict[str, Any]]]:
    """PPO's motor-driver entries with ``AsymmetricPolicy``: the pure variant with
    :data:`ASYM_ENV_KWARGS` (the ``agents.features`` wrapper dropped: the ``tracking_error`` block
    replaces it), the wide batch's rollout (``agents.config.WIDE_ROLLOUT``, not PPO's pure table's
    longer one) and :data:`ASYM_BUDGET`; the residual variants with
    :data:`ASYM_RESIDUAL_ENV_KWARGS`, their wrapper and their budget. The memory variants
    (``stack``, ``filter``) are PPO's as they are."""
    tables = {"motor_driver": tables_like("ppo", {}, drop=())["motor_driver"]}
    for hp in tables["motor_driver"]["pure"].values():
        hp["policy"] = "AsymmetricPolicy"
        hp["env_kwargs"] = {**hp.get("env_kwargs", {}), **ASYM_ENV_KWARGS}
        hp.pop("env_wrapper", None)
        hp.update(WIDE_ROLLOUT)
        hp["n_timesteps"] = ASYM_BUDGET
    for variant, envs in tables["motor_driver"].items():
        if not variant.startswith("residual-"):
            continue
        for hp in envs.values():
            hp["policy"] = "AsymmetricPolicy"
            hp["env_kwargs"] = {**hp.get("env_kwargs", {}), **_deep_copy(ASYM_RESIDUAL_ENV_KWARGS)}
    return tables


#: Environment steps per training run (``n_timesteps``). The validation curve (HermiesRandom-v0,
#: seed 0, 5 validation episodes, median |value|; a 200k run resumed to 500k): ratio error
#: 25.6 % untrained, 4.3 % at 200k, 2.5 % at 307k, 1.3 % at 467k, 0.90 % at 504k; true rotation
#: error 98 / 44 / 1.8 / 4.7 / 2.1 %; final position 3.19 / 1.25 / 0.17 / 0.11 / 0.105 m. Still
#: falling at 500k (the symmetric ``pure-md`` levels off from 1.3M); 1,156 s per 500k run at
#: 436 steps/s on a machine loaded by seven others. Budget 1M: ``pure-md``'s until it took the
#: longer rollouts and 2M steps (``agents.config.LONG_ROLLOUTS``), and what the 10-seed default
#: comparison affords on 2 cores: the asymmetric critic trains at 5,549 steps/s alone (64 x 64,
#: seed 0, 262k steps; a third of ``pure-md``'s), so 2M of it would add about 40 minutes to
#: that run, and its arm was not measured with the longer rollouts.
ASYM_BUDGET = 1_000_000
ASYM_TABLES = _asym_tables()

if "asym" not in ALGORITHMS:
    register_algorithm(AlgorithmSpec(
        name="asym", cls=AsymmetricPPO, policy="AsymmetricPolicy", tables=ASYM_TABLES,
        model_keys=get_algorithm("ppo").model_keys, schedule_keys=("learning_rate", "clip_range"),
        action_layers=_linear_layers("policy.action_net"), extra_new_keys=("clip_range_vf",),
        description="PPO, asymmetric actor-critic: the critic also reads the privileged pose error",
    ))  # fmt: skip
