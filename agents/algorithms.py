"""The learning algorithms by name: an SB3-compatible class and its hyperparameter tables.

:data:`ALGORITHMS` maps a name (``TrainConfig.algo``, ``--algo``) to an :class:`AlgorithmSpec`:

| name | class | kind | policy |
|---|---|---|---|
| ``ppo`` | ``stable_baselines3.PPO`` | on-policy | ``MlpPolicy`` |
| ``sac`` | ``stable_baselines3.SAC`` | off-policy (replay buffer) | ``MlpPolicy`` |
| ``td3`` | ``stable_baselines3.TD3`` | off-policy, Gaussian action noise | ``MlpPolicy`` |
| ``recurrent_ppo`` | ``sb3_contrib.RecurrentPPO`` | on-policy, recurrent (LSTM) | ``MlpLstmPolicy`` |
| ``tqc`` | ``sb3_contrib.TQC`` | off-policy (replay buffer) | ``MlpPolicy`` |

Each spec holds the tables ``tables[action_mode][variant][env_id]`` (rl-baselines3-zoo
layout, see :mod:`agents.config`), the hyperparameter keys that are the class's constructor
keyword arguments, the keys that may be ``lin_X`` schedules, and the layers zeroed at the start
of a residual run (so that an untrained residual policy's mean correction is exactly 0).
:func:`agents.training.train`, :func:`agents.training.load_policy`, ``experiments.tune`` and
``experiments.compare`` read nothing else, so a new algorithm is one call from outside the
package::

    from stable_baselines3 import A2C  # any class with SB3's learn / save / load / predict

    from agents.algorithms import AlgorithmSpec, register_algorithm, tables_like

    register_algorithm(AlgorithmSpec(
        name="a2c", cls=A2C, policy="MlpPolicy",
        tables=tables_like("ppo", {"n_steps": 8, "learning_rate": 7e-4}),  # PPO's interface, A2C's keys
        model_keys=("n_steps", "gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm"),
        action_layers=lambda model: [model.policy.action_net],  # zeroed for a residual variant
    ))

after which ``TrainConfig(algo="a2c")``, ``load_policy`` and ``experiments.evaluate`` handle
it (in a process that has run that code; ``tests/test_algorithms.py`` does this).
The classes are named as ``"module:Class"`` strings and imported on first use, so this module
loads neither torch nor stable-baselines3.

Where the off-policy defaults come from
---------------------------------------
SAC and TQC: SB3's defaults and rl-baselines3-zoo's ``sac.yml`` / ``tqc.yml`` entries for the
PyBullet continuous-control tasks (learning rate 7.3e-4, batch 256, gamma 0.98, tau 0.02,
two 256-unit layers, 10k random steps first); TD3: SB3's defaults and the zoo's ``td3.yml``
(learning rate 1e-3, gamma 0.98, layers 400 and 300, Gaussian action noise of std 0.1). The
zoo trains those on one env with one gradient step per env step; here 8 sub-envs collect 8
steps each (64 transitions) between updates of 16 gradient steps (a quarter of a gradient
step per transition: on 2 cores the updates would otherwise cost more than the simulation).
The replay buffer holds 300k transitions. Observations are normalised (``VecNormalize``,
rewards left raw: the buffer's rewards must not change scale as the statistics move). The
interface settings (env kwargs, features, residual wrapper) and the budgets are PPO's
entries' (:func:`tables_like`), so that every algorithm learns the same task for the same
number of env steps. RecurrentPPO: the PPO entries with an LSTM of 64 units in the actor
and the critic (sb3-contrib's defaults otherwise). None of these were tuned on the Hermies
tasks (``python -m experiments.tune --algo NAME`` searches them).

The exception: SAC's and TQC's ``pure`` entries through the Motor Driver are the throughput
entries of :mod:`agents.offpolicy_config` (32 native sub-envs, batches of 512, an
update-to-data ratio of 1/8, 64x64 networks, a buffer of the whole budget, and their own
budget), on the same interface as PPO's ``pure``/``motor_driver`` entry; that module's
docstring has the measured curves. Every off-policy entry is checked
(:func:`agents.offpolicy_config.check_offpolicy_hyperparams`: ``gradient_steps >= 1`` and the
like) when :func:`agents.config.hyperparams_for` returns it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agents.config import (
    CONTROLLERS_KEY,
    HYPERPARAMS_BY_ACTION_MODE,
    SENSING_KEY,
    TUNABLE_VARIANTS,
    VARIANTS,
    WIDE_BUDGETS,
    WIDE_ROLLOUT,
    _deep_copy,
)
from agents.offpolicy_config import OFFPOLICY_MOTOR_DRIVER, check_offpolicy_hyperparams

__all__ = [
    "ALGORITHMS",
    "AlgorithmSpec",
    "OFF_POLICY_KEYS",
    "PPO_KEYS",
    "PPO_ONLY_KEYS",
    "algorithm_names",
    "get_algorithm",
    "register_algorithm",
    "tables_like",
]

Tables = dict[str, dict[str, dict[str, dict[str, Any]]]]
"""``tables[action_mode][variant][env_id]`` -> a zoo-style hyperparameter entry."""


def _linear_layers(*paths: str) -> Callable[[Any], list[Any]]:
    """The modules at dotted ``paths`` of a model (``policy.action_net``, ``policy.actor.mu.-2``)."""

    def layers(model: Any) -> list[Any]:
        out = []
        for path in paths:
            obj = model
            for part in path.split("."):
                obj = obj[int(part)] if part.lstrip("-").isdigit() else getattr(obj, part)
            out.append(obj)
        return out

    return layers


@dataclass(frozen=True)
class AlgorithmSpec:
    """One learning algorithm: what :func:`agents.training.train` needs to build, save and load it."""

    name: str
    """Its name in ``TrainConfig.algo`` / ``--algo`` and in ``config.json``."""
    cls: type | str
    """The SB3-compatible class, or ``"module:Class"`` (imported on first use)."""
    policy: str
    """The policy class name the tables default to (``MlpPolicy``, ``MlpLstmPolicy``)."""
    tables: Tables
    """``tables[action_mode][variant][env_id]``: the zoo-style entries (:mod:`agents.config`)."""
    model_keys: tuple[str, ...]
    """The hyperparameter keys passed to the class's constructor as they are."""
    off_policy: bool = False
    """True: a replay buffer (saved and restored at checkpoints)."""
    recurrent: bool = False
    """True: ``predict`` takes and returns a hidden state (``state``, ``episode_start``)."""
    schedule_keys: tuple[str, ...] = ("learning_rate",)
    """Keys whose ``lin_X`` value is a linear schedule (:class:`agents.training.LinearSchedule`)."""
    action_layers: Callable[[Any], list[Any]] | None = None
    """The output layers of the policy's mean action, zeroed at the start of a residual run."""
    extra_new_keys: tuple[str, ...] = ()
    """Keys a ``--hyperparams`` override may add beyond the tables' and :attr:`model_keys`."""
    check_hyperparams: Callable[[dict[str, Any]], None] | None = None
    """Raises ``ValueError`` for an entry (overrides applied) the class cannot train with
    (:func:`agents.config.hyperparams_for` calls it), e.g.
    :func:`agents.offpolicy_config.check_offpolicy_hyperparams`."""
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"algorithm name must be letters, digits and _, got {self.name!r}")
        if set(self.tables) - set(HYPERPARAMS_BY_ACTION_MODE):
            raise ValueError(
                f"{self.name}: tables' action modes must be among {list(HYPERPARAMS_BY_ACTION_MODE)}, "
                f"got {sorted(self.tables)}"
            )

    def load_class(self) -> type:
        """The class (importing it if :attr:`cls` is a ``"module:Class"`` string)."""
        if not isinstance(self.cls, str):
            return self.cls
        module, _, name = self.cls.partition(":")
        try:
            return getattr(importlib.import_module(module), name)
        except ImportError as e:
            raise ImportError(
                f"algorithm {self.name!r} needs {module} ({e}); install the 'rl' extra: pip install -e '.[rl]'"
            ) from e

    @property
    def checkpoint_prefix(self) -> str:
        """Checkpoint file names start with it (``ppo_4096_steps.zip``)."""
        return self.name

    @property
    def log_name(self) -> str:
        """TensorBoard run name (SB3's: the class name, ``PPO``)."""
        return self.cls.rsplit(":", 1)[-1] if isinstance(self.cls, str) else self.cls.__name__


# ------------------------------------------------------------------ the registry
ALGORITHMS: dict[str, AlgorithmSpec] = {}
"""Every algorithm by name; :func:`register_algorithm` adds to it."""


def register_algorithm(spec: AlgorithmSpec, *, replace: bool = False) -> AlgorithmSpec:
    """Add ``spec`` to :data:`ALGORITHMS` (``TrainConfig(algo=spec.name)`` trains it) and return it.

    Raises ``ValueError`` if the name is taken (pass ``replace=True`` to redefine it), names a
    section of the tuned file (``controllers``, ``through_sensors``) or a variant, or if a table
    lacks a variant of :data:`agents.config.VARIANTS`.
    """
    reserved = (CONTROLLERS_KEY, SENSING_KEY, *TUNABLE_VARIANTS)
    if spec.name in reserved:
        raise ValueError(
            f"algorithm name {spec.name!r} is a key of agents/tuned_hyperparams.json's own; "
            f"an algorithm may not be named any of {list(reserved)}"
        )
    if spec.name in ALGORITHMS and not replace:
        raise ValueError(f"algorithm {spec.name!r} is already registered (pass replace=True to redefine it)")
    for mode, table in spec.tables.items():
        missing = [v for v in VARIANTS if v not in table]
        if missing:
            raise ValueError(f"{spec.name}: the {mode} tables lack the variants {missing}")
    ALGORITHMS[spec.name] = spec
    if "_merge_tuned" in globals():  # the built-in ones are merged once they are all defined
        _merge_tuned(spec)
    return spec


#: The package's algorithms defined in modules that load torch (name -> module): registered
#: when first asked for by name, so that this module stays light.
PACKAGE_ALGORITHMS = {"asym": "agents.asymmetric"}


def algorithm_names() -> list[str]:
    return [*ALGORITHMS, *(n for n in PACKAGE_ALGORITHMS if n not in ALGORITHMS)]


def get_algorithm(name: str) -> AlgorithmSpec:
    """The spec of ``name``; ``ValueError`` listing the registered names for an unknown one."""
    if name not in ALGORITHMS and name in PACKAGE_ALGORITHMS:
        importlib.import_module(PACKAGE_ALGORITHMS[name])
    if name not in ALGORITHMS:
        raise ValueError(f"algo must be one of {algorithm_names()}, got {name!r}")
    return ALGORITHMS[name]


# -------------------------------------------------------------------- the tables
#: PPO's constructor keys (besides ``learning_rate`` and ``clip_range``, which may be schedules).
PPO_KEYS = (
    "n_steps", "batch_size", "gamma", "gae_lambda", "n_epochs", "ent_coef", "vf_coef", "max_grad_norm",
    "target_kl", "use_sde", "sde_sample_freq", "normalize_advantage",
)  # fmt: skip
#: The keys of a PPO entry that are PPO's own (dropped when an off-policy entry is made from it).
PPO_ONLY_KEYS = (*PPO_KEYS, "clip_range", "learning_rate", "policy_kwargs")
#: SAC's / TQC's / TD3's shared constructor keys.
OFF_POLICY_KEYS = (
    "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "train_freq", "gradient_steps",
)  # fmt: skip


def tables_like(base: str, entry: dict[str, Any], drop: tuple[str, ...] = PPO_ONLY_KEYS) -> Tables:
    """Tables with every entry of algorithm ``base``'s (its interface settings: env kwargs,
    wrappers, ``n_envs``, ``n_timesteps``, normalisation), less the ``drop`` keys, plus ``entry``.

    ``base`` is ``"ppo"`` or a registered name. A ``normalize`` dict of ``entry`` replaces the base's
    (its ``gamma`` then follows ``entry``'s ``gamma``)."""
    source = HYPERPARAMS_BY_ACTION_MODE if base == "ppo" else get_algorithm(base).tables
    out: Tables = {}
    for mode, variants in source.items():
        out[mode] = {}
        for variant, envs in variants.items():
            out[mode][variant] = {}
            for env_id, hp in envs.items():
                new = {k: _deep_copy(v) for k, v in hp.items() if k not in drop}
                new.update(_deep_copy(entry))
                out[mode][variant][env_id] = new
    return out


#: SAC (SB3 defaults, the zoo's PyBullet entries; see the module docstring).
_SAC: dict[str, Any] = {
    "policy": "MlpPolicy",
    "n_envs": 8,
    "normalize": {"norm_obs": True, "norm_reward": False, "clip_obs": 10.0},
    "learning_rate": 7.3e-4,
    "buffer_size": 300_000,
    "learning_starts": 10_000,
    "batch_size": 256,
    "gamma": 0.98,
    "tau": 0.02,
    "train_freq": 8,
    "gradient_steps": 16,
    "ent_coef": "auto",
    "policy_kwargs": {"net_arch": [256, 256]},
}
#: TD3 (SB3 defaults, the zoo's PyBullet entries): Gaussian action noise of std 0.1.
_TD3: dict[str, Any] = {
    **_SAC,
    "learning_rate": 1e-3,
    "tau": 0.005,
    "noise_type": "normal",
    "noise_std": 0.1,
    "policy_kwargs": {"net_arch": [400, 300]},
}
del _TD3["ent_coef"]
#: TQC (sb3-contrib defaults, the zoo's PyBullet entries): SAC's plus 5 critics of 25 quantiles,
#: 2 dropped per critic.
_TQC: dict[str, Any] = {
    **_SAC,
    "top_quantiles_to_drop_per_net": 2,
    "policy_kwargs": {"net_arch": [256, 256], "n_critics": 5, "n_quantiles": 25},
}


def _offpolicy_tables(algo: str, entry: dict[str, Any]) -> Tables:
    """:func:`tables_like` PPO's with ``entry``, and the pure variant through the Motor Driver
    replaced by the throughput entry :data:`agents.offpolicy_config.OFFPOLICY_MOTOR_DRIVER`
    (over the interface settings of PPO's ``pure``/``motor_driver`` entries)."""
    tables = tables_like("ppo", entry)
    md = tables_like("ppo", OFFPOLICY_MOTOR_DRIVER[algo])["motor_driver"]["pure"]
    tables["motor_driver"]["pure"] = md
    return tables


def _recurrent_tables() -> Tables:
    """PPO's entries with ``MlpLstmPolicy`` and an LSTM of 64 units in actor and critic; the pure
    motor-driver entries with the wide batch's rollout and budget (``agents.config.WIDE_ROLLOUT``,
    1M), which its arm was measured with, not PPO's longer ones (``agents.config.LONG_ROLLOUTS``:
    at the LSTM's 1,415 steps/s a run, 2M steps would be 24 minutes a run)."""
    tables = tables_like("ppo", {}, drop=())
    for hp in tables["motor_driver"]["pure"].values():
        hp.update(WIDE_ROLLOUT)
        hp["n_timesteps"] = WIDE_BUDGETS["motor_driver"]["pure"]
    for variants in tables.values():
        for envs in variants.values():
            for hp in envs.values():
                hp["policy"] = "MlpLstmPolicy"
                hp["policy_kwargs"] = {
                    **hp.get("policy_kwargs", {}),
                    "lstm_hidden_size": 64,
                    "n_lstm_layers": 1,
                    "enable_critic_lstm": True,
                }
    return tables


_SAC_KEYS = (*OFF_POLICY_KEYS, "ent_coef", "target_update_interval", "target_entropy", "use_sde",
             "sde_sample_freq", "use_sde_at_warmup")  # fmt: skip

register_algorithm(AlgorithmSpec(
    name="ppo", cls="stable_baselines3:PPO", policy="MlpPolicy", tables=HYPERPARAMS_BY_ACTION_MODE,
    model_keys=PPO_KEYS, schedule_keys=("learning_rate", "clip_range"),
    action_layers=_linear_layers("policy.action_net"), extra_new_keys=("clip_range_vf",),
    description="PPO (stable-baselines3)",
))  # fmt: skip
register_algorithm(AlgorithmSpec(
    name="sac", cls="stable_baselines3:SAC", policy="MlpPolicy", tables=_offpolicy_tables("sac", _SAC),
    model_keys=_SAC_KEYS, off_policy=True, check_hyperparams=check_offpolicy_hyperparams, action_layers=_linear_layers("policy.actor.mu"),
    description="SAC (stable-baselines3)",
))  # fmt: skip
register_algorithm(AlgorithmSpec(
    name="td3", cls="stable_baselines3:TD3", policy="MlpPolicy", tables=tables_like("ppo", _TD3),
    model_keys=(*OFF_POLICY_KEYS, "policy_delay", "target_policy_noise", "target_noise_clip"),
    off_policy=True, action_layers=_linear_layers("policy.actor.mu.-2", "policy.actor_target.mu.-2"),
    check_hyperparams=check_offpolicy_hyperparams,
    extra_new_keys=("noise_type", "noise_std"), description="TD3 (stable-baselines3)",
))  # fmt: skip
register_algorithm(AlgorithmSpec(
    name="recurrent_ppo", cls="sb3_contrib:RecurrentPPO", policy="MlpLstmPolicy",
    tables=_recurrent_tables(), model_keys=PPO_KEYS, recurrent=True,
    schedule_keys=("learning_rate", "clip_range"), action_layers=_linear_layers("policy.action_net"),
    description="RecurrentPPO (sb3-contrib), an LSTM policy",
))  # fmt: skip
register_algorithm(AlgorithmSpec(
    name="tqc", cls="sb3_contrib:TQC", policy="MlpPolicy", tables=_offpolicy_tables("tqc", _TQC),
    model_keys=(*_SAC_KEYS, "top_quantiles_to_drop_per_net"), off_policy=True,
    check_hyperparams=check_offpolicy_hyperparams,
    action_layers=_linear_layers("policy.actor.mu"), description="TQC (sb3-contrib)",
))  # fmt: skip


def _merge_tuned(spec: AlgorithmSpec) -> None:
    """Merge ``agents/tuned_hyperparams.json``'s entries of ``spec`` (``{name: {variant: {mode:
    entry}}}``) into its tables; PPO's are merged by :mod:`agents.config` itself."""
    from agents.config import TUNED_HYPERPARAMS, UNTUNED_ENTRIES, _allowed_new_keys, merge_tuned_hyperparams

    if spec.name != "ppo" and spec.name in TUNED_HYPERPARAMS:
        untuned = UNTUNED_ENTRIES.setdefault(spec.name, {})
        merge_tuned_hyperparams(TUNED_HYPERPARAMS[spec.name], spec.tables, _allowed_new_keys(spec), untuned)


for _spec in ALGORITHMS.values():
    _merge_tuned(_spec)
