"""hermies_env: a simulator of vehicles with two or more steerable, slipping drive wheels.

Importing the package registers the Gymnasium environments:

* ``HermiesRotate-v0``: the report's experiment 1 (120 deg about (2 m, 2 m));
* ``HermiesTranslate-v0``: experiment 2 (10 ft with the wheels at 30 deg);
* ``HermiesRandom-v0``: a training distribution of tasks and physics;

and their ``-v1`` to ``-v4`` versions (:data:`ENV_VERSIONS`: the same tasks with the defaults
that a standard learner learns from; the env docstring's Version History says what changed and
why).

``gym.make("hermies_env:HermiesRotate-v0")`` imports it for you.

Two tables are open from outside the package: :func:`register_reward_term` adds a
reward term (switched on by naming it in ``reward_weights``) and
:func:`register_observation_block` an observation block (switched on by
``observation_blocks=(...)``); both are functions of the step's :class:`StepArrays`.
An env's configuration is one :class:`EnvConfig` (``env.unwrapped.config``).
"""

import warnings
from functools import partial
from typing import Any

import gymnasium as gym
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

#: The tasks; each is registered once per version of :data:`ENV_VERSIONS` as ``{task}-{version}``.
TASKS = ("HermiesRotate", "HermiesTranslate", "HermiesRandom")

#: version -> the default env kwargs of every task of that version (the one version table).
#: The kwargs a call passes replace these, each as a whole (``reward_weights={...}`` on ``-v1``
#: replaces v1's weights; it does not merge into them). ``motor_driver_defaults`` apply only when
#: the env's ``action_mode`` is ``"motor_driver"`` (and the call does not set them): the 20 Hz
#: Wheel Driver is the report's rate for setpoints to the Motor Driver, not for torques.
#: Why each v1 default changed: the env docstring's Version History (:class:`HermiesEnv`).
ENV_VERSIONS: dict[str, dict[str, Any]] = {
    "v0": {},
    "v1": {
        "observation_blocks": ("tracking_error",),
        "reward_weights": {"ratio": 0.2, "tracking": 10.0},
        "motor_driver_defaults": {"wheel_driver_hz": 20.0},
    },
    "v2": {
        "observation_blocks": ("tracking_error",),
        "reward_weights": {"ratio": 0.2, "tracking": 10.0},
        "motor_driver_defaults": {"wheel_driver_hz": 20.0, "setpoint_reference": "plan"},
    },
    "v3": {
        "observation_blocks": ("tracking_error",),
        "reward_weights": {"ratio": 0.2, "tracking": 10.0},
        "caster_solver": "resolved",
        "motor_driver_defaults": {"wheel_driver_hz": 20.0, "setpoint_reference": "plan"},
    },
    "v4": {
        "observation_blocks": ("tracking_error",),
        "reward_weights": {"ratio": 0.2, "tracking": 10.0},
        "caster_solver": "implicit",
        "motor_driver_defaults": {"wheel_driver_hz": 20.0, "setpoint_reference": "plan"},
    },
}
#: The latest version: what :data:`LATEST_ENV_IDS` and :func:`env_ids` default to.
LATEST_VERSION = "v4"

#: The ``-v0`` ids (kept as they were: public, and what the project's tables are keyed by).
ENV_IDS = tuple(f"{task}-v0" for task in TASKS)


def env_ids(version: str = LATEST_VERSION) -> tuple[str, ...]:
    """The ids of ``version`` (a key of :data:`ENV_VERSIONS`), in the order of :data:`TASKS`."""
    if version not in ENV_VERSIONS:
        raise ValueError(f"version must be one of {list(ENV_VERSIONS)}, got {version!r}")
    return tuple(f"{task}-{version}" for task in TASKS)


ENV_IDS_V1 = env_ids("v1")
ENV_IDS_V2 = env_ids("v2")
ENV_IDS_V3 = env_ids("v3")
ENV_IDS_V4 = env_ids("v4")
LATEST_ENV_IDS = env_ids(LATEST_VERSION)


def version_kwargs(version: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """The kwargs an env of ``version`` is built with: ``kwargs`` (a call's) over the version's
    defaults (the registration's ``kwargs`` hold the plain ones; this adds the action mode's)."""
    if version not in ENV_VERSIONS:
        raise ValueError(f"version must be one of {list(ENV_VERSIONS)}, got {version!r}")
    defaults = dict(ENV_VERSIONS[version])
    by_mode = defaults.pop("motor_driver_defaults", {})
    out = {**defaults, **kwargs}
    if out.get("action_mode", "torque") == "motor_driver":
        out = {**by_mode, **out}
    return out


def _versioned_env(task: str, version: str, **kwargs: Any) -> gym.Env:
    """Entry point of ``{task}-{version}`` (a version after v0): the single env."""
    from hermies_env import env as env_module

    return getattr(env_module, f"{task}Env")(**version_kwargs(version, kwargs))


def _versioned_vector_env(task: str, version: str, num_envs: int = 1, **kwargs: Any) -> gym.vector.VectorEnv:
    """Vector entry point of ``{task}-{version}`` (a version after v0)."""
    from hermies_env import vector

    return getattr(vector, f"{task}VectorEnv")(num_envs, **version_kwargs(version, kwargs))


def full_env_id(env_id: str) -> str:
    """``env_id`` with the ``hermies_env:`` module prefix that ``gym.make`` uses to import the package.

    An id that already names a module (``"pkg:Id"``) is returned unchanged, so that
    subprocesses and other packages' ids work too.
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env_id must be a non-empty string, got {env_id!r}")
    return env_id if ":" in env_id else f"hermies_env:{env_id}"


# v0, v1 and v2 stay supported versions (the project's tables and recorded results use v0), not
# deprecated ones: Gymnasium's "out of date, consider upgrading" warning is silenced for their ids.
warnings.filterwarnings(
    "ignore",
    message=r".*The environment Hermies(Rotate|Translate|Random)-v[012] is out of date",
    category=DeprecationWarning,
)

# ``gym.make_vec(id, num_envs=M, vectorization_mode="vector_entry_point")`` steps M vehicles in one
# Pymunk space (hermies_env.vector). v0 is registered as it always was (the classes themselves);
# later versions through the entry points above, with the version's plain defaults as the
# registration's kwargs (``gym.spec(id).kwargs`` shows them).
for _version in ENV_VERSIONS:
    for _task in TASKS:
        _id = f"{_task}-{_version}"
        if _id in registry:
            continue
        if _version == "v0":
            _entry, _vector, _kwargs = (
                f"hermies_env.env:{_task}Env",
                f"hermies_env.vector:{_task}VectorEnv",
                {},
            )
        else:
            _entry = partial(_versioned_env, _task, _version)
            _vector = partial(_versioned_vector_env, _task, _version)
            _kwargs = {k: v for k, v in ENV_VERSIONS[_version].items() if k != "motor_driver_defaults"}
        register(
            id=_id, entry_point=_entry, vector_entry_point=_vector, max_episode_steps=MAX_EPISODE_STEPS,
            kwargs=_kwargs,
        )  # fmt: skip

__all__ = [
    "ACTION_MODES",
    "ENV_IDS",
    "ENV_IDS_V1",
    "ENV_IDS_V2",
    "ENV_IDS_V3",
    "ENV_IDS_V4",
    "ENV_VERSIONS",
    "LATEST_ENV_IDS",
    "LATEST_VERSION",
    "TASKS",
    "env_ids",
    "version_kwargs",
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
