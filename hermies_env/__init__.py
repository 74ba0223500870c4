"""hermies_env: a simulator of vehicles with two or more steerable, slipping drive wheels.

Importing the package registers the Gymnasium environments:

* ``HermiesRotate-v0``: the report's experiment 1 (120 deg about (2 m, 2 m));
* ``HermiesTranslate-v0``: experiment 2 (10 ft with the wheels at 30 deg);
* ``HermiesRandom-v0``: a training distribution of tasks and physics.

``gym.make("hermies_env:HermiesRotate-v0")`` imports it for you.

Two tables are open from outside the package: :func:`register_reward_term` adds a
reward term (switched on by naming it in ``reward_weights``) and
:func:`register_observation_block` an observation block (switched on by
``observation_blocks=(...)``); both are functions of the step's :class:`StepArrays`.
An env's configuration is one :class:`EnvConfig` (``env.unwrapped.config``).
"""

from gymnasium.envs.registration import register, registry

from hermies_env.config import ACTION_MODES, EnvConfig
from hermies_env.env import HermiesEnv, HermiesRandomEnv, HermiesRotateEnv, HermiesTranslateEnv
from hermies_env.observation import (
    OBSERVATION_TABLE,
    Observation,
    ObservationBlock,
    ObservationLayout,
    register_observation_block,
)
from hermies_env.plant import VehiclePlant
from hermies_env.randomization import Randomization
from hermies_env.rewards import REWARD_TABLE, RewardTerm, RewardWeights, register_reward_term
from hermies_env.tasks import Plan, Segment
from hermies_env.vehicle import (
    FOUR_WHEEL,
    HERMIES_III,
    Caster,
    Chassis,
    DriveWheel,
    MotorDriverGains,
    Payload,
    Steering,
    Tyre,
    VehicleSpec,
)
from hermies_env.views import StepArrays

#: Episodes end when the plan completes; this TimeLimit is only a safety net (100 s at 100 Hz).
MAX_EPISODE_STEPS = 10_000

ENV_IDS = ("HermiesRotate-v0", "HermiesTranslate-v0", "HermiesRandom-v0")


def full_env_id(env_id: str) -> str:
    """``env_id`` with the ``hermies_env:`` module prefix that ``gym.make`` uses to import the package.

    An id that already names a module (``"pkg:Id"``) is returned unchanged, so that
    subprocesses and other packages' ids work too.
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env_id must be a non-empty string, got {env_id!r}")
    return env_id if ":" in env_id else f"hermies_env:{env_id}"


# ``gym.make_vec(id, num_envs=M, vectorization_mode="vector_entry_point")`` steps M vehicles in one
# Pymunk space (hermies_env.vector).
for _id, _cls in zip(ENV_IDS, ("HermiesRotate", "HermiesTranslate", "HermiesRandom"), strict=True):
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"hermies_env.env:{_cls}Env",
            vector_entry_point=f"hermies_env.vector:{_cls}VectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
        )

__all__ = [
    "ACTION_MODES",
    "ENV_IDS",
    "OBSERVATION_TABLE",
    "REWARD_TABLE",
    "EnvConfig",
    "ObservationBlock",
    "RewardTerm",
    "StepArrays",
    "register_observation_block",
    "register_reward_term",
    "full_env_id",
    "FOUR_WHEEL",
    "HERMIES_III",
    "Caster",
    "Chassis",
    "DriveWheel",
    "HermiesEnv",
    "HermiesRandomEnv",
    "HermiesRotateEnv",
    "HermiesTranslateEnv",
    "MotorDriverGains",
    "Observation",
    "ObservationLayout",
    "Payload",
    "Plan",
    "RewardWeights",
    "Randomization",
    "Segment",
    "Steering",
    "Tyre",
    "VehicleSpec",
    "VehiclePlant",
]
