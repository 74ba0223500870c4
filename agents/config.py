"""Every setting of the learning experiments in one place: PPO hyperparameters, seeds, budgets.

(The other algorithms' tables, built on these entries' interface settings and budgets, are in
:mod:`agents.algorithms`; :func:`hyperparams_for` reads either with its ``algo`` argument.)

The hyperparameters are written as rl-baselines3-zoo writes ``hyperparams/ppo.yml``
(one entry per env id, the same keys: ``n_envs``, ``n_timesteps``, ``policy``,
``normalize``, ``n_steps``, ``batch_size``, ``learning_rate: lin_3e-4``,
``policy_kwargs``, ``env_wrapper``, ...), as Python dicts, one table per
variant::

    PPO_HYPERPARAMS["residual-force"]["HermiesRandom-v0"]["n_timesteps"]

Zoo users override a value with ``--hyperparams learning_rate:1e-4`` here too
(``python -m experiments.train``).

Variants
--------
``pure``
    The policy outputs the wheel torque commands (fractions of the limit).
``residual-independent``, ``residual-force``
    The policy outputs a correction, bounded to +-0.2 of the torque range, to
    the independent-wheel or the force/position controller
    (:class:`agents.residual.ResidualWrapper`, the zoo's ``env_wrapper`` entry).
    Both start exactly at their base controller: the policy's action layer is
    zeroed at the start (mean correction 0) and ``log_std_init=-2.5`` gives
    exploration noise of std 0.08 (1.6 % of the torque limit after the 0.2 scale).

Tuned hyperparameters
---------------------
``agents/tuned_hyperparams.json`` (written by ``python -m experiments.tune --write-best``)
holds the best overrides of the Optuna studies, one entry per variant and action mode; they
are merged into these tables at import (:func:`merge_tuned_hyperparams`). Its ``controllers``
key holds the gains of the classical controllers' studies (``python -m experiments.tune_gains
--write-best``), which the comparison's controllers and residual bases are built with
(:func:`tuned_controller_kwargs`).

Wide batches and the budget of the comparison (``python -m experiments.compare``)
-------------------------------------------------------------------------------
Every entry trains with :data:`WIDE_BATCH` (128 sub-envs x 32 steps, minibatch 1,024,
``lin_1e-3``), except the pure motor-driver table's :data:`LONG_ROLLOUTS` (64 x 64, minibatch
512, 2M steps: 32-step rollouts stall its validation ratio error) with
:data:`PURE_MOTOR_DRIVER_EPOCHS` (3) epochs; the entries before it are
:data:`LEGACY_HYPERPARAMS_BY_ACTION_MODE` (:func:`legacy_hyperparams_for`). ``n_timesteps`` of
each variant's ``HermiesRandom-v0`` entry (:data:`WIDE_BUDGETS`, :data:`LONG_ROLLOUT_BUDGET`;
:data:`BUDGET_NOTE`, also written into ``comparison.md``) is sized for the 10-seed default
comparison on 2 cores; ``agents/arm_costs.json`` holds each
arm's measured cost, from which the comparison prints its expected time. The settings tried
and the measurements behind the tables and budgets are recorded in
``docs/ppo_hyperparameter_sweeps.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from controllers.heading import HeadingGains
from hermies_env import ACTION_MODES, ENV_IDS

__all__ = [
    "BUDGET_NOTE",
    "CONTROLLER_GAINS",
    "ENV_IDS",
    "MOTOR_DRIVER_INTERFACE",
    "PPO_HYPERPARAMS",
    "SENSING_KEY",
    "SENSOR_INTERFACE",
    "TUNABLE_VARIANTS",
    "TUNED_HYPERPARAMS",
    "VARIANTS",
    "TrainConfig",
    "entry_applies",
    "hyperparams_for",
    "legacy_hyperparams_for",
    "load_tuned_hyperparams",
    "merge_tuned_hyperparams",
    "residual_spec",
    "sensing_entry",
    "train_env_seed",
    "tuned_controller_kwargs",
    "untuned_hyperparams_for",
]

Variant = Literal[
    "pure", "residual-independent", "residual-force", "residual-force_heading", "stack", "filter"
]
ActionMode = Literal["torque", "motor_driver"]
VecKind = Literal["native", "dummy", "subproc"]

VARIANTS: tuple[str, ...] = ("pure", "residual-independent", "residual-force")

# ---------------------------------------------------------------------------- seeds
#: Training run ``S`` seeds sub-env ``i`` with ``S * TRAIN_SEED_STRIDE + block + i``
#: (``block`` moves on at every resume); every training seed is below this bound.
TRAIN_SEED_STRIDE = 1_000
MAX_TRAIN_SEED = 999
#: Seeds of the evaluation during training (validation), never used in training.
VALIDATION_SEED_BASE = 1_000_000
#: Seeds of the comparison's held-out and stress sets (test), never used in training or validation.
HELD_OUT_SEED_BASE = 2_000_000
STRESS_SEED_BASE = 3_000_000

# ---------------------------------------------------------------------- interfaces
#: The motor-driver interface of the comparison: the ``-md`` learners' (their tables' env kwargs)
#: and the classical ``-md`` controllers'.
MOTOR_DRIVER_INTERFACE: dict[str, Any] = {"action_mode": "motor_driver", "wheel_driver_hz": 20.0}

#: The comparison's sensor group's interface (``-md-s``): the motor-driver interface plus a
#: yaw-rate gyro, pose fixes at 2 Hz (``hermies_env.sensors``' datasheet defaults) and a steering
#: correction of up to 0.05 rad per wheel, for ``force_heading`` and the learners that see the
#: sensors; ``force_heading``'s gains are tuned through it (:mod:`agents.gains`).
SENSOR_INTERFACE: dict[str, Any] = {
    **MOTOR_DRIVER_INTERFACE,
    "sensors": ("gyro", "pose_fix"),
    "steering_correction": 0.05,
}


def train_env_seed(seed: int, n_envs: int, resume_index: int = 0) -> int:
    """The seed of sub-env 0 of training run ``seed`` (sub-env ``i`` gets this ``+ i``).

    Each resume starts a fresh block of ``n_envs`` seeds, so a resumed run does not
    replay the episodes it started with. Raises ``ValueError`` if the blocks would
    leave the run's range ``[seed * 1000, seed * 1000 + 999]``.
    """
    if not 0 <= seed <= MAX_TRAIN_SEED:
        raise ValueError(
            f"seed must lie in [0, {MAX_TRAIN_SEED}] (training seeds stay below the held-out seeds), got {seed}"
        )
    first = resume_index * n_envs
    if first + n_envs > TRAIN_SEED_STRIDE:
        raise ValueError(
            f"too many resumes ({resume_index}) for {n_envs} envs: the run's seed block is exhausted"
        )
    return seed * TRAIN_SEED_STRIDE + first


# ------------------------------------------------------------------ hyperparameters
def _deep_copy(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


#: Shared by all variants (the zoo's YAML anchor). gamma = 0.999, a 10 s horizon: the
#: reward's cumulative encoder errors persist for the rest of a 10-40 s episode once made.
#: The discount factors tried: docs/ppo_hyperparameter_sweeps.md.
_COMMON: dict[str, Any] = {
    "n_envs": 8,
    "policy": "MlpPolicy",
    "normalize": {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0, "gamma": 0.999},
    "n_steps": 512,
    "batch_size": 256,
    "gamma": 0.999,
    "gae_lambda": 0.98,
    "n_epochs": 10,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
    "clip_range": 0.2,
    "learning_rate": "lin_3e-4",
}

#: The pure policy: white Gaussian exploration noise of std exp(-3) = 0.05 of the torque
#: limit (the useful torques are a few percent of it). No setting tried (white noise of
#: other widths, gSDE, other discount factors; docs/ppo_hyperparameter_sweeps.md) learned
#: to follow the plan within this budget; this one does no harm.
_PURE: dict[str, Any] = {
    **_COMMON,
    "n_timesteps": 400_000,
    "policy_kwargs": {
        "log_std_init": -3.0,
        "ortho_init": True,
        "activation_fn": "tanh",
        "net_arch": {"pi": [64, 64], "vf": [64, 64]},
    },
}

#: Residual policies start at their base controller (the action layer is zeroed,
#: :func:`agents.training.train`) and explore with white noise of std exp(-2.5) = 0.08
#: (1.6 % of the torque limit after the 0.2 scale); gSDE did worse
#: (docs/ppo_hyperparameter_sweeps.md).
_RESIDUAL_POLICY: dict[str, Any] = {
    "log_std_init": -2.5,
    "ortho_init": True,
    "activation_fn": "tanh",
    "net_arch": {"pi": [64, 64], "vf": [64, 64]},
}


def _residual(base: str, n_timesteps: int) -> dict[str, Any]:
    return {
        **_COMMON,
        "n_timesteps": n_timesteps,
        "policy_kwargs": dict(_RESIDUAL_POLICY),
        "env_wrapper": [{"agents.residual.ResidualWrapper": {"base": base, "scale": 0.2}}],
    }


#: ``PPO_HYPERPARAMS[variant][env_id]``: the zoo's ``ppo.yml``, one per variant.
#: ``n_timesteps`` of ``HermiesRandom-v0`` is the comparison's per-variant budget.
PPO_HYPERPARAMS: dict[str, dict[str, dict[str, Any]]] = {
    "pure": {env_id: _PURE for env_id in ENV_IDS},  # replaced by its wide-batch form below
    "residual-independent": {env_id: _residual("independent", 250_000) for env_id in ENV_IDS},
    "residual-force": {env_id: _residual("force", 200_000) for env_id in ENV_IDS},
}

#: The pure policy through the Motor Driver (``action_mode="motor_driver"``): it outputs each
#: wheel's velocity setpoint and setpoint rate, as the report's Wheel Driver, at the report's
#: Wheel Driver rate of 20 Hz (``wheel_driver_hz``: each action holds for five Motor Driver
#: ticks). At 100 Hz, white exploration noise on the setpoints is mostly filtered away by the
#: Motor Driver's rate limit and the policy learned about 3x slower per environment step.
#: It observes each wheel's tracking error (``agents.features``: planned minus encoder
#: distance, which ``VecNormalize`` otherwise buries in two large values; soft-clipped at
#: 0.1 m) and trains on a reward whose ``tracking`` weight is 10 and ``ratio`` weight 0.2
#: (10x the defaults): what it must learn is a position loop in encoder space, and with the
#: default weights the ``slip`` and ``effort`` terms drown that signal. 300k steps on
#: HermiesRotate-v0, seeds 0/1/2, ratio error of the seed-0 episode: neither -4.5 %; feature
#: and tracking weight -4.2/-0.7/-0.1 %; all three -0.7/-0.9/-0.2 % (docs/ppo_hyperparameter_sweeps.md).
#: Budget 2M steps: on HermiesRandom-v0 the validation ratio error levels off at about 0.04 %
#: from 1.3M steps on, while the validation reward still creeps up.
_PURE_MOTOR_DRIVER: dict[str, Any] = {
    **_COMMON,
    "n_timesteps": 2_000_000,
    "n_envs": 16,
    "n_steps": 256,
    "gamma": 0.98,
    "gae_lambda": 0.95,
    "normalize": {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0, "gamma": 0.98},
    "env_kwargs": {"wheel_driver_hz": 20.0, "reward_weights": {"tracking": 10.0, "ratio": 0.2}},
    "env_wrapper": [{"agents.features.FeaturesWrapper": {"names": ["tracking_error"]}}],
    "policy_kwargs": {
        "log_std_init": -1.0,
        "ortho_init": True,
        "activation_fn": "tanh",
        "net_arch": {"pi": [64, 64], "vf": [64, 64]},
    },
}


def _residual_motor_driver(base: str, n_timesteps: int) -> dict[str, Any]:
    hp = _residual(base, n_timesteps)
    hp["env_kwargs"] = {"wheel_driver_hz": 20.0}
    # a correction of at most 0.05 of the full scales: 0.04 m/s of setpoint, 0.1 m/s^2 of rate
    hp["env_wrapper"] = [{"agents.residual.ResidualWrapper": {"base": base, "scale": 0.05}}]
    return hp


#: The tables before issue 17's wide batches (``LEGACY_HYPERPARAMS_BY_ACTION_MODE``): today's
#: tables have their sub-env count, rollout, minibatch, learning rate and budget from
#: :func:`_wide`; these keep the shapes they replaced, for ``experiments.benchmark``'s old-against-new
#: rows (the figures of both: docs/ppo_hyperparameter_sweeps.md).
LEGACY_MOTOR_DRIVER_HYPERPARAMS: dict[str, dict[str, dict[str, Any]]] = {
    "pure": {env_id: _PURE_MOTOR_DRIVER for env_id in ENV_IDS},
    "residual-independent": {env_id: _residual_motor_driver("independent", 500_000) for env_id in ENV_IDS},
    "residual-force": {env_id: _residual_motor_driver("force", 500_000) for env_id in ENV_IDS},
}
LEGACY_PPO_HYPERPARAMS: dict[str, dict[str, dict[str, Any]]] = {
    variant: {env_id: _deep_copy(hp) for env_id, hp in envs.items()}
    for variant, envs in PPO_HYPERPARAMS.items()
}

#: Wide batches (issue 17 item 3), as massively parallel PPO trains: many sub-envs, short
#: rollouts, few large minibatches and a larger step size for the fewer updates. 128 sub-envs x
#: 32 steps (4,096 steps a rollout, as 16 x 256), minibatch 1,024 (4 a epoch, 10 epochs: 40
#: gradient steps a rollout instead of 160), ``lin_1e-3``. On ``pure-md`` (HermiesRandom-v0,
#: loaded 2-core machine, one run each) it trains 1.6x faster per wall-clock second than 16 x
#: 256 / 256 / ``lin_3e-4`` at the same validation ratio error per step
#: (docs/ppo_hyperparameter_sweeps.md, "Wide batches"). ``n_timesteps``: :data:`WIDE_BUDGETS`.
WIDE_ROLLOUT: dict[str, Any] = {"n_envs": 128, "n_steps": 32, "batch_size": 1024}
WIDE_BATCH: dict[str, Any] = {**WIDE_ROLLOUT, "learning_rate": "lin_1e-3"}


def _wide(hp: dict[str, Any], n_timesteps: int) -> dict[str, Any]:
    """``hp`` with :data:`WIDE_BATCH`'s shape and the budget ``n_timesteps``."""
    return {**_deep_copy(hp), **WIDE_BATCH, "n_timesteps": n_timesteps}


#: Budgets of the default comparison (environment steps per run), per action mode and variant,
#: cut from the legacy 0.2-2M to what the 10-seed default run affords on 2 cores
#: (docs/ppo_hyperparameter_sweeps.md, "Cost of the comparison's arms"). The residual arms'
#: curves level off early (residual-force after about 115k steps); pure-md's does not: at 300k
#: its validation ratio error is about 2 % (1.1 % at 532k), against 0.04 % after 1.3M steps of the
#: legacy table. 1M: on the idle machine the wide table trains at 6-9k steps/s per run with two
#: runs at a time (the sensor group's pure-md-s, 400k steps: 6,193-8,893 steps/s, validation
#: ratio error still 4-36 % there), so a 10-seed default affords 1M for pure-md, pure-md-s and
#: pure-asym-md in about 45 minutes of training on 2 cores.
WIDE_BUDGETS: dict[str, dict[str, int]] = {
    "torque": {"pure": 200_000, "residual-independent": 150_000, "residual-force": 100_000},
    "motor_driver": {"pure": 1_000_000, "residual-independent": 150_000, "residual-force": 150_000},
}
PPO_HYPERPARAMS = {
    v: {env_id: _wide(hp, WIDE_BUDGETS["torque"][v]) for env_id, hp in envs.items()}
    for v, envs in LEGACY_PPO_HYPERPARAMS.items()
}
#: ``MOTOR_DRIVER_HYPERPARAMS[variant][env_id]``: the tables for ``action_mode="motor_driver"``.
MOTOR_DRIVER_HYPERPARAMS: dict[str, dict[str, dict[str, Any]]] = {
    v: {env_id: _wide(hp, WIDE_BUDGETS["motor_driver"][v]) for env_id, hp in envs.items()}
    for v, envs in LEGACY_MOTOR_DRIVER_HYPERPARAMS.items()
}
#: The wide ``pure`` motor-driver table's env kwargs: the report's 20 Hz Wheel Driver and the env's
#: default reward weights. The legacy table's weights (``tracking`` 10, ``ratio`` 0.2) were chosen on
#: one seed-0 episode of Table 3's experiment 1; redone on the validation seeds (issue 18 item 3:
#: 250k steps, a quarter of the budget, with the tuned hyperparameters, seeds 0 and 1, 16
#: validation episodes; docs/tuning/README.md, "Features and reward weights") the default weights
#: gave a mean validation ratio error of 4.21 % (4.58, 3.85) against 5.80 % (5.85, 5.76), and the
#: ``tracking_error`` feature stays (without it 49.9 %).
PURE_MOTOR_DRIVER_ENV_KWARGS: dict[str, Any] = {"wheel_driver_hz": 20.0}
for _hp in MOTOR_DRIVER_HYPERPARAMS["pure"].values():
    _hp["env_kwargs"] = dict(PURE_MOTOR_DRIVER_ENV_KWARGS)

#: The pure motor-driver table's rollout (issue 17; docs/time_to_quality/README.md): 64 sub-envs x
#: 64 steps (4,096 steps a rollout, as the wide batch), minibatch 512, the wide table's
#: ``lin_1e-3``, for :data:`LONG_ROLLOUT_BUDGET` steps. On ``pure-md`` (HermiesRandom-v0, seeds
#: 100-101, validation only) every 32-step rollout stalls at a 0.2-1.2 % validation ratio error,
#: every rollout of 64 steps or more reaches 0.2 % in 58-120 s and levels off at 0.02-0.12 %; on
#: the comparison's ten seeds (``experiments.compare --hyperparams n_envs:64 n_steps:64
#: batch_size:512 n_timesteps:2000000``, docs/time_to_quality/shape_only) ``pure-md``'s held-out
#: IQM ratio error fell from 0.57 % to 0.19 %, and paired on the same seeds and conditions its
#: rotation error by 1.04 points and its final position error by 0.023 m; ``pure-md-s`` (the same
#: table through the sensors, its own tuned entry) 0.50 % -> 0.20 % and 0.238 -> 0.141 m, its
#: rotation tied. About 14,000 steps/s a run, two at a time on 2 cores. The sensor group's memory
#: arms (``stack``, ``filter``) and ``pure-asym-md`` keep :data:`WIDE_BATCH` (not measured with it).
LONG_ROLLOUTS: dict[str, Any] = {"n_envs": 64, "n_steps": 64, "batch_size": 512}
LONG_ROLLOUT_BUDGET = 2_000_000
#: The pure motor-driver table's epochs per rollout (issue 17; docs/time_to_quality/epochs/): 3, not
#: the 10 of every other PPO table. The update was the largest cost of its step (README,
#: Benchmarks); at 3 epochs it trains 1.7x as many steps per second (11,326-11,622 against
#: 6,417-6,686, seeds 100-101, two runs at a time) and reached a validation ratio error of 0.2 % on
#: both seeds (150 / 67 s; 10 epochs: 199 s / never); on the comparison's ten seeds its held-out
#: metrics tie 10 epochs' (paired differences +0.02 [-0.06, +0.09] points of ratio error, +0.29
#: [-0.14, +0.68] of true rotation, -0.007 [-0.019, +0.003] m of final position).
PURE_MOTOR_DRIVER_EPOCHS = 3
for _hp in MOTOR_DRIVER_HYPERPARAMS["pure"].values():
    _hp.update(LONG_ROLLOUTS, n_timesteps=LONG_ROLLOUT_BUDGET, n_epochs=PURE_MOTOR_DRIVER_EPOCHS)

# ------------------------------------------------------- the sensor group's memory arms
#: The variants that run only through the sensor interface (``experiments.compare``'s sensor
#: group, ``-md-s``): the residual on ``force_heading`` (it reads the sensors' observation layout)
#: and the pure learner given memory: the last 10 observations stacked (``stack``; at 20 Hz, 0.5 s:
#: one pose-fix period) or the pose filter's estimate of its error against the plan (``filter``:
#: ``force_heading``'s filter, :class:`agents.features.FilterEstimate`; learning on top of a filter).
#: Every one trains with :data:`WIDE_BATCH`'s shape; budgets (:data:`SENSOR_ONLY_BUDGETS`): the
#: residual's as the other residuals' (150k: it starts at its base controller, zeroed action
#: layer), the memory learners' as ``pure-md-s``'s (1M). Measured on the idle 2-core machine,
#: HermiesRandom-v0, sensor interface, seed 0, 150k steps, one run beside another: training
#: steps/s (validation included) residual-force_heading 4,834 (its base controller runs every
#: step, batched), stack and filter: docs/ppo_hyperparameter_sweeps.md ("Sensor arms, wide").
#: (Before the wide shape, 16 sub-envs on a loaded machine: stack 525-830, filter 341-451,
#: residual-force_heading 180.) RecurrentPPO (``pure`` through ``recurrent_ppo``'s tables, LSTM
#: of 64, the wide shape): 3,127 steps/s alone (16k steps, seed 0), 1,415 a run with two at a time
#: (median of ten 1M runs), a fifth of pure-md-s: its arm is opt-in (README, "The memory arms").
SENSOR_ONLY_VARIANTS: tuple[str, ...] = ("residual-force_heading", "stack", "filter")
SENSOR_ONLY_BUDGETS: dict[str, int] = {
    "residual-force_heading": 150_000,
    "stack": 1_000_000,
    "filter": 1_000_000,
}
_STACK_MOTOR_DRIVER: dict[str, Any] = {
    **_PURE_MOTOR_DRIVER,
    "env_kwargs": dict(PURE_MOTOR_DRIVER_ENV_KWARGS),
    "frame_stack": 10,
}
_FILTER_MOTOR_DRIVER: dict[str, Any] = {
    **_PURE_MOTOR_DRIVER,
    "env_kwargs": dict(PURE_MOTOR_DRIVER_ENV_KWARGS),
    "env_wrapper": [*_PURE_MOTOR_DRIVER["env_wrapper"], {"agents.features.VecFilterEstimate": {}}],
}
_SENSOR_ONLY_TABLES: dict[str, dict[str, Any]] = {
    "residual-force_heading": _residual_motor_driver("force_heading", 0),
    "stack": _STACK_MOTOR_DRIVER,
    "filter": _FILTER_MOTOR_DRIVER,
}
MOTOR_DRIVER_HYPERPARAMS.update(
    {
        v: {env_id: _wide(hp, SENSOR_ONLY_BUDGETS[v]) for env_id in ENV_IDS}
        for v, hp in _SENSOR_ONLY_TABLES.items()
    }
)

#: The tables of each action mode.
#: Every variant with a table, the ones :func:`load_tuned_hyperparams` accepts entries of.
TUNABLE_VARIANTS: tuple[str, ...] = VARIANTS + SENSOR_ONLY_VARIANTS
HYPERPARAMS_BY_ACTION_MODE: dict[str, dict[str, dict[str, dict[str, Any]]]] = {
    "torque": PPO_HYPERPARAMS,
    "motor_driver": MOTOR_DRIVER_HYPERPARAMS,
}
#: The tables before the wide batches, per action mode (:func:`legacy_hyperparams_for`).
LEGACY_HYPERPARAMS_BY_ACTION_MODE: dict[str, dict[str, dict[str, dict[str, Any]]]] = {
    "torque": LEGACY_PPO_HYPERPARAMS,
    "motor_driver": LEGACY_MOTOR_DRIVER_HYPERPARAMS,
}


def legacy_hyperparams_for(variant: str, env_id: str, action_mode: str = "torque") -> dict[str, Any]:
    """A copy of PPO's entry before issue 17's wide batches (16 x 256 or 8 x 512 rollouts, minibatch
    256, ``lin_3e-4``, the old budgets): ``experiments.benchmark``'s old table. As overrides of
    today's entry, ``python -m experiments.train --hyperparams`` reproduces it."""
    if action_mode not in LEGACY_HYPERPARAMS_BY_ACTION_MODE:
        raise ValueError(
            f"action_mode must be one of {list(LEGACY_HYPERPARAMS_BY_ACTION_MODE)}, got {action_mode!r}"
        )
    table = LEGACY_HYPERPARAMS_BY_ACTION_MODE[action_mode]
    if variant not in table:
        raise ValueError(f"variant must be one of {list(VARIANTS)}, got {variant!r}")
    env_id = env_id.split(":")[-1]
    if env_id not in table[variant]:
        raise ValueError(f"no hyperparameters for env {env_id!r}; known: {sorted(table[variant])}")
    return _deep_copy(table[variant][env_id])


#: The comparison's budget, for the Budget section of ``comparison.md`` (``experiments.compare``).
#: The measurements behind it: docs/ppo_hyperparameter_sweeps.md.
def _budget(tables: dict[str, dict[str, dict[str, Any]]]) -> str:
    parts = []
    for v in VARIANTS:
        hp = tables[v]["HermiesRandom-v0"]
        parts.append(f"{v} {hp['n_timesteps'] / 1e6:g}M ({hp['n_envs']} x {hp['n_steps']}-step rollouts)")
    return ", ".join(parts)


BUDGET_NOTE = (
    "Budget per variant (environment steps per training run; `n_timesteps` in `agents/config.py`), "
    f"torque actions: **{_budget(PPO_HYPERPARAMS)}**; motor-driver actions (`-md`): "
    f"**{_budget(MOTOR_DRIVER_HYPERPARAMS)}**, native sub-envs, rounded up to whole rollouts. "
    "The learning curves behind the budgets and the settings tried: "
    "`docs/ppo_hyperparameter_sweeps.md`.\n"
)


def _parse_value(raw: str) -> Any:
    import ast

    try:
        return ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        return raw


def hyperparams_for(
    variant: str,
    env_id: str,
    overrides: dict[str, Any] | None = None,
    action_mode: str = "torque",
    algo: str = "ppo",
    sensing: bool = False,
) -> dict[str, Any]:
    """A copy of the hyperparameters of ``variant`` on ``env_id`` (``hermies_env:`` prefix allowed)
    for ``action_mode`` and the algorithm ``algo`` (:data:`agents.algorithms.ALGORITHMS`; PPO's
    are this module's tables), with ``overrides`` applied (zoo style: ``policy_kwargs`` entries
    merge into the dict). ``sensing``: for training through the sensor interface, where the
    variant's sensing entry (:data:`SENSING_KEY`, :func:`sensing_entry`), when one applies, goes
    over the table before ``overrides``; without one, the table the encoder arm trains with.
    """
    from agents.algorithms import get_algorithm

    spec = get_algorithm(algo)
    if action_mode not in spec.tables:
        raise ValueError(f"action_mode must be one of {list(spec.tables)}, got {action_mode!r}")
    tables = spec.tables[action_mode]
    if variant not in tables:
        raise ValueError(
            f"variant must be one of {list(tables)} for action_mode {action_mode!r}, got {variant!r}"
        )
    env_id = env_id.split(":")[-1]
    table = tables[variant]
    if env_id not in table:
        raise ValueError(f"no hyperparameters for env {env_id!r}; known: {sorted(table)}")
    hp = table[env_id]
    entry = sensing_entry(variant, action_mode, algo) if sensing else None
    if entry is not None and entry["env_id"].split(":")[-1] == env_id and entry_applies(entry):
        hp = _with_overrides(hp, entry["overrides"], _allowed_new_keys(spec))
    hp = _with_overrides(hp, overrides or {}, _allowed_new_keys(spec))
    if spec.check_hyperparams is not None:  # e.g. the off-policy update schedule's bounds
        spec.check_hyperparams(hp)
    return hp


def _allowed_new_keys(spec: Any = None) -> set[str]:
    """The keys an override may add to an entry: the generic ones and the algorithm's own."""
    if spec is None:
        return set(_ALLOWED_NEW_KEYS)
    return _GENERIC_NEW_KEYS | set(spec.model_keys) | set(spec.extra_new_keys)


def _with_overrides(
    hp: dict[str, Any], overrides: dict[str, Any], allowed: set[str] | None = None
) -> dict[str, Any]:
    """A copy of ``hp`` with zoo-style ``overrides`` (``policy_kwargs`` entries merge into the dict)."""
    hp = _deep_copy(hp)
    allowed = _ALLOWED_NEW_KEYS if allowed is None else allowed
    for key, value in overrides.items():
        if key not in hp and key not in allowed:
            raise ValueError(f"unknown hyperparameter {key!r}; known: {sorted(set(hp) | allowed)}")
        if key == "policy_kwargs" and isinstance(value, dict):
            hp[key] = {**hp.get(key, {}), **value}
        else:
            hp[key] = value
    return hp


#: The keys an override may add to PPO's entries (:func:`_allowed_new_keys` adds every
#: algorithm's constructor keys to :data:`_GENERIC_NEW_KEYS`).
_ALLOWED_NEW_KEYS = {
    "target_kl",
    "use_sde",
    "sde_sample_freq",
    "normalize_advantage",
    "clip_range_vf",
    "policy_kwargs",
    "env_kwargs",
    "env_wrapper",
    "frame_stack",
}
_GENERIC_NEW_KEYS = {"policy_kwargs", "env_kwargs", "env_wrapper", "frame_stack"}


def parse_overrides(items: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Zoo-style ``KEY:VALUE`` overrides (``learning_rate:1e-4``, ``n_envs:4``) as a dict."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition(":")
        if not sep or not key.isidentifier():
            raise ValueError(f"a hyperparameter override must look like KEY:VALUE, got {item!r}")
        out[key] = _parse_value(raw)
    return out


def wrapper_entry(entry: Any) -> tuple[str, dict[str, Any]]:
    """``(name, kwargs)`` of one zoo ``env_wrapper`` entry (a name, or ``{name: kwargs}``)."""
    name, kwargs = next(iter(entry.items())) if isinstance(entry, dict) else (entry, {})
    return name, dict(kwargs or {})


def is_residual_wrapper(name: str) -> bool:
    """Whether the ``env_wrapper`` name ``name`` is the residual's (``agents.residual``'s
    ``ResidualWrapper`` or ``VecResidual``, by their class names)."""
    return name.rsplit(".", 1)[-1] in ("ResidualWrapper", "VecResidual")


def residual_spec(hp: dict[str, Any]) -> dict[str, Any] | None:
    """The residual wrapper's kwargs (``base``, ``scale``, ...) of a zoo ``env_wrapper`` entry, or None."""
    spec = None
    for entry in hp.get("env_wrapper") or []:
        name, kwargs = wrapper_entry(entry)
        short = name.rsplit(".", 1)[-1]
        if is_residual_wrapper(name):
            spec = kwargs
        elif short not in ("FeaturesWrapper", "VecFeatures", "VecFilterEstimate"):
            raise ValueError(
                f"unsupported env_wrapper {name!r}: only agents.residual.ResidualWrapper, "
                "agents.features.FeaturesWrapper and agents.features.VecFilterEstimate"
            )
    return spec


# ------------------------------------------------------------ tuned hyperparameters
#: The best hyperparameters of the Optuna studies (``python -m experiments.tune --write-best``),
#: merged into the tables above at import, so that :func:`hyperparams_for` returns them.
TUNED_HYPERPARAMS_PATH = Path(__file__).with_name("tuned_hyperparams.json")


def load_tuned_hyperparams(path: str | Path = TUNED_HYPERPARAMS_PATH) -> dict[str, dict[str, dict[str, Any]]]:
    """The entries of a tuned-hyperparameters file, ``{variant: {action_mode: entry}}``; ``{}`` if
    the file does not exist.

    An entry holds ``env_id`` (the table entry it replaces), ``overrides`` (zoo-style, applied
    as :func:`hyperparams_for` applies ``--hyperparams``) and the study's record (``study``,
    ``storage``, ``trial``, ``value``, ``date``, ``timesteps_per_trial``, ``note``).
    Another algorithm's entries are under its name (``{algo: {variant: {action_mode: entry}}}``),
    the classical controllers' gains under ``controllers`` (``{controller: entry}``,
    :func:`_check_tuned_controllers`). Raises ``ValueError`` for an unknown variant or action
    mode or an entry without ``env_id`` or ``overrides``, and for a controllers entry that
    :func:`_check_tuned_controllers` refuses.
    """
    path = Path(path)
    if not path.is_file():
        return {}
    tuned = json.loads(path.read_text())
    _check_tuned_sections(path, tuned)
    through = tuned.get(SENSING_KEY, {})
    if not isinstance(through, dict):
        raise ValueError(
            f"{path}: {SENSING_KEY} must map variants (and algorithms) to entries, got {through!r}"
        )
    _check_tuned_sections(path, through, sensing=True)
    return tuned


def _check_tuned_sections(path: Path, tuned: dict[str, Any], sensing: bool = False) -> None:
    """The PPO entries (by variant), the other algorithms' and, at the top level, the controllers'
    and the sensing section's, of a tuned file (:func:`load_tuned_hyperparams`)."""
    variants = SENSING_VARIANTS if sensing else TUNABLE_VARIANTS
    where = f"{SENSING_KEY}: " if sensing else ""
    for key, value in tuned.items():
        if key in variants:
            _check_tuned_modes(path, key, value)
        elif not sensing and key == CONTROLLERS_KEY:
            _check_tuned_controllers(path, value)
        elif not sensing and key == SENSING_KEY:
            continue  # checked by the caller, with this function
        elif sensing and key in TUNABLE_VARIANTS:
            raise ValueError(
                f"{path}: {SENSING_KEY}: {key!r} always trains through the sensors; its entry belongs at the "
                f"top level. A key here must be a variant of {list(variants)} that also trains through the "
                "encoders (PPO's entries) or another algorithm's name"
            )
        elif key.replace("_", "").isalnum() and isinstance(value, dict) and key != "ppo":
            for variant, modes in value.items():  # another algorithm's: {algo: {variant: {mode: entry}}}
                if variant not in variants:
                    raise ValueError(
                        f"{path}: {where}{key}: variant must be one of {list(variants)}, got {variant!r}"
                    )
                _check_tuned_modes(path, variant, modes)
        elif sensing:
            raise ValueError(
                f"{path}: {SENSING_KEY}: a key must be a variant of {list(variants)} that also trains "
                f"through the encoders (PPO's entries) or another algorithm's name, got {key!r}"
            )  # e.g. "ppo"
        else:
            raise ValueError(
                f"{path}: a top-level key must be a variant of {list(VARIANTS)} (PPO's entries), "
                f"{CONTROLLERS_KEY!r} (the controllers' gains), {SENSING_KEY!r} (the entries through the "
                f"sensors) or another algorithm's name, got {key!r}"
            )


#: The top-level key of the tuned file under which the classical controllers' gains are.
CONTROLLERS_KEY = "controllers"
#: The top-level key of the tuned file under which the entries for training through the sensor
#: interface are, for a variant that also trains through the encoders (``pure``: ``pure-md-s``
#: apart from ``pure-md``). It holds what the top level holds, PPO's entries by variant and the
#: other algorithms' under their names, and :func:`hyperparams_for` with ``sensing=True`` applies
#: an entry's overrides over the table the encoder arm trains with.
SENSING_KEY = "through_sensors"
#: The variants a sensing entry may name: those that train through the encoders too (the
#: sensor-only variants' own entries are at the top level).
SENSING_VARIANTS: tuple[str, ...] = VARIANTS
#: The constructor keywords of the classical controllers that a gains study tunes, and the frozen
#: dataclass each holds (:mod:`agents.gains`): an entry's ``heading_gains`` is a
#: :class:`~controllers.heading.HeadingGains`'s fields.
CONTROLLER_GAINS: dict[str, type] = {"heading_gains": HeadingGains}
#: The keys of a controllers entry beside its gains: the study's record.
CONTROLLER_RECORD_KEYS = frozenset(
    {"study", "storage", "trial", "value", "default_value", "objective", "env_id",
     "n_eval_episodes", "n_trials", "date", "note"}
)  # fmt: skip


def _check_tuned_controllers(path: Path, entries: Any) -> None:
    """A ``controllers`` value: ``{name: entry}``, ``name`` a registered controller whose
    constructor takes each of the entry's gains keywords (:data:`CONTROLLER_GAINS`), each a dict of
    that dataclass's fields that builds it; the other keys are the study's record
    (:data:`CONTROLLER_RECORD_KEYS`). Raises ``ValueError`` naming the field, the value and what
    is allowed."""
    import inspect

    from controllers import CONTROLLERS

    if not isinstance(entries, dict):
        raise ValueError(f"{path}: {CONTROLLERS_KEY} must map controller names to entries, got {entries!r}")
    for name, entry in entries.items():
        where = f"{path}: {CONTROLLERS_KEY}.{name}"
        if name not in CONTROLLERS:
            raise ValueError(
                f"{path}: {CONTROLLERS_KEY}: controller must be one of {list(CONTROLLERS)}, got {name!r}"
            )
        if not isinstance(entry, dict):
            raise ValueError(f"{where} must be a dict, got {entry!r}")
        unknown = set(entry) - set(CONTROLLER_GAINS) - CONTROLLER_RECORD_KEYS
        if unknown:
            raise ValueError(
                f"{where}: unknown key(s) {sorted(unknown)}; allowed: the gains {sorted(CONTROLLER_GAINS)} "
                f"and the record {sorted(CONTROLLER_RECORD_KEYS)}"
            )
        accepted = inspect.signature(CONTROLLERS[name]).parameters
        for key in set(entry) & set(CONTROLLER_GAINS):
            if key not in accepted:
                raise ValueError(
                    f"{where}: {key} is not a keyword of {CONTROLLERS[name].__name__} (it takes {list(accepted)})"
                )
            _gains_of(where, key, entry[key])


def _gains_of(where: str, key: str, values: Any) -> Any:
    """The :data:`CONTROLLER_GAINS` dataclass ``key`` built from ``values`` (a dict of its fields);
    ``ValueError`` naming the field, the value and the allowed fields."""
    from dataclasses import fields

    cls = CONTROLLER_GAINS[key]
    names = [f.name for f in fields(cls)]
    if not isinstance(values, dict):
        raise ValueError(
            f"{where}: {key} must be a dict of the fields of {cls.__name__} {names}, got {values!r}"
        )
    for field_name, value in values.items():
        if field_name not in names:
            raise ValueError(
                f"{where}: {key}.{field_name} = {value!r} is not a field of {cls.__name__}; allowed: {names}"
            )
    try:
        return cls(**values)
    except ValueError as e:
        raise ValueError(f"{where}: {key}: {e}") from None


def _check_tuned_modes(path: Path, variant: str, modes: dict[str, Any]) -> None:
    for mode, entry in modes.items():
        if mode not in HYPERPARAMS_BY_ACTION_MODE:
            raise ValueError(
                f"{path}: action mode must be one of {list(HYPERPARAMS_BY_ACTION_MODE)}, got {mode!r}"
            )
        missing = {"env_id", "overrides"} - set(entry)
        if missing:
            raise ValueError(f"{path}: the entry of {variant}/{mode} lacks {sorted(missing)}")
        kept = _kept(entry)
        if kept not in ("tuned", "table"):
            raise ValueError(
                f"{path}: {variant}/{mode}: confirmation.kept must be 'tuned' or 'table', got {kept!r}"
            )


def _kept(entry: dict[str, Any]) -> str:
    """What a tuned entry's confirmation kept (``"tuned"`` when it has none)."""
    return entry.get("confirmation", {}).get("kept", "tuned")


def entry_applies(entry: dict[str, Any]) -> bool:
    """Whether a tuned entry replaces its table: yes unless its confirmation at the final budget
    (:mod:`agents.confirm`) kept the table (``entry["confirmation"]["kept"] == "table"``)."""
    return _kept(entry) == "tuned"


def merge_tuned_hyperparams(
    tuned: dict[str, dict[str, dict[str, Any]]],
    tables: dict[str, dict[str, dict[str, dict[str, Any]]]] = HYPERPARAMS_BY_ACTION_MODE,
    allowed: set[str] | None = None,
    untuned: dict[tuple[str, str, str], dict[str, Any]] | None = None,
) -> None:
    """Replace the table entries that ``tuned`` names (:func:`load_tuned_hyperparams`; its PPO
    entries, keyed by variant) by the entries with the tuned overrides applied, in place; the
    other env ids keep their entries, and so does an entry whose confirmation kept the table
    (:func:`entry_applies`). ``allowed``: the keys an override may add (PPO's). ``untuned``:
    filled with a copy of every replaced entry, keyed ``(action_mode, variant, env_id)``."""
    for variant, modes in tuned.items():
        if variant not in TUNABLE_VARIANTS:
            continue  # another algorithm's entries (agents.algorithms merges them), the sensing ones
        for mode, entry in modes.items():
            if variant not in tables[mode]:
                raise ValueError(f"no {mode} table of variant {variant!r} for its tuned entry")
            table = tables[mode][variant]
            env_id = entry["env_id"].split(":")[-1]
            if env_id not in table:
                raise ValueError(f"no hyperparameters for env {env_id!r}; known: {sorted(table)}")
            if not entry_applies(entry):
                continue
            if untuned is not None:
                untuned[(mode, variant, env_id)] = _deep_copy(table[env_id])
            table[env_id] = _with_overrides(table[env_id], entry["overrides"], allowed)


#: The entries of :data:`TUNED_HYPERPARAMS_PATH`, already merged into the tables.
TUNED_HYPERPARAMS = load_tuned_hyperparams()
#: Per algorithm, the table entries as written that a tuned entry replaced
#: (:func:`untuned_hyperparams_for`), keyed ``(action_mode, variant, env_id)``.
UNTUNED_ENTRIES: dict[str, dict[tuple[str, str, str], dict[str, Any]]] = {"ppo": {}}
merge_tuned_hyperparams(TUNED_HYPERPARAMS, untuned=UNTUNED_ENTRIES["ppo"])


def sensing_entry(
    variant: str, action_mode: str, algo: str = "ppo", tuned: dict[str, Any] | None = None
) -> dict[str, Any] | None:
    """The entry of ``variant`` through the sensor interface (:data:`SENSING_KEY`) for
    ``action_mode`` and ``algo`` in ``tuned`` (default :data:`TUNED_HYPERPARAMS`, read at the
    call), applied or not (:func:`entry_applies`); None when there is none."""
    section = (TUNED_HYPERPARAMS if tuned is None else tuned).get(SENSING_KEY, {})
    where = section if algo == "ppo" else section.get(algo, {})
    return where.get(variant, {}).get(action_mode)


def untuned_hyperparams_for(
    variant: str, env_id: str, action_mode: str = "torque", algo: str = "ppo", sensing: bool = False
) -> dict[str, Any]:
    """A copy of the table entry of ``variant`` on ``env_id`` as written, before its tuned entry
    replaced it (the study's trial 0); :func:`hyperparams_for` when no tuned entry applies.
    ``sensing``: before the sensing entry (:func:`sensing_entry`) replaced it, which is the table
    the encoder arm trains with, its own tuned entry included."""
    if sensing and variant not in SENSOR_ONLY_VARIANTS:
        return hyperparams_for(variant, env_id, None, action_mode, algo)
    key = (action_mode, variant, env_id.split(":")[-1])
    from agents.algorithms import get_algorithm

    get_algorithm(algo)  # validates the name (and merges the other algorithms' entries)
    entry = UNTUNED_ENTRIES.get(algo, {}).get(key)
    return (
        _deep_copy(entry) if entry is not None else hyperparams_for(variant, env_id, None, action_mode, algo)
    )


def tuned_controller_kwargs(name: str, tuned: dict[str, Any] | None = None) -> dict[str, Any]:
    """The constructor keywords of classical controller ``name`` from its study's entry in
    ``tuned`` (default :data:`TUNED_HYPERPARAMS`, read at the call), e.g. ``{"heading_gains":
    HeadingGains(...)}``; ``{}`` when there is no entry (the class defaults hold). The comparison,
    ``experiments.evaluate`` and the residual bases build their controllers with these."""
    tuned = TUNED_HYPERPARAMS if tuned is None else tuned
    entry = tuned.get(CONTROLLERS_KEY, {}).get(name)
    if entry is None:
        return {}
    where = f"{CONTROLLERS_KEY}.{name}"
    return {key: _gains_of(where, key, entry[key]) for key in CONTROLLER_GAINS if key in entry}


# ------------------------------------------------------------------- the training run
@dataclass
class TrainConfig:
    """One training run (``python -m experiments.train``)."""

    variant: Variant = "pure"
    """pure: the policy outputs the wheel torques; residual-independent / residual-force:
    a bounded correction to that classical controller; residual-force_heading, stack, filter:
    through the sensors only (``--env-kwarg "sensors=('gyro', 'pose_fix')"
    steering_correction=0.05``: the residual on force_heading, the last 10 observations, the pose
    filter's estimate appended)."""
    env: str = "HermiesRandom-v0"
    """A registered env id (``hermies_env`` ids need no prefix)."""
    action_mode: ActionMode = "torque"
    """What the policy commands: ``torque`` (the wheel torques) or ``motor_driver`` (per wheel the
    velocity setpoint and its rate, for the robot's Motor Driver, as the report's Wheel Driver)."""
    timesteps: int | None = None
    """Environment steps to train for; default: the variant's ``n_timesteps``."""
    seed: int = 0
    """Training seed, 0..999: torch, numpy, random, the PPO sampler and the envs (run ``S``'s
    sub-env ``i`` starts from env seed ``1000 S + i``)."""
    out: Path | None = None
    """Model directory; default ``results/train/{variant}/{env}/seed{S}``."""
    vec: VecKind | None = None
    """Vector env: native (many vehicles in one Pymunk space, the default when
    ``hermies_env.vector`` is available), dummy or subproc (SB3's)."""
    n_envs: int | None = None
    """Sub-envs; default the hyperparameters' ``n_envs``."""
    env_kwarg: tuple[str, ...] = ()
    """Env kwargs as KEY=VALUE Python literals (``angle_deg=10``, ``direction=-1``)."""
    hyperparams: tuple[str, ...] = ()
    """Zoo-style overrides KEY:VALUE (``learning_rate:1e-4``, ``n_steps:256``)."""
    eval_freq: int | None = None
    """Environment steps between evaluations on the validation seeds (at the next rollout end);
    default timesteps / 10."""
    n_eval_episodes: int = 5
    """Validation episodes per evaluation (seeds 1,000,000 + k, never trained on)."""
    checkpoint_freq: int | None = None
    """Environment steps between checkpoints (at the next rollout end, and at the end); default
    timesteps / 10."""
    resume: bool = False
    """Continue from the last checkpoint in ``out`` (a finished run is left as it is), with the
    checkpoint's envs, generators and replay buffer: a stopped run so resumed ends as if it had
    not stopped. (A finished run resumed to a larger ``timesteps`` follows the new total's
    ``lin_`` schedules from there on, so it differs from a straight run of that total.)"""
    progress_bar: bool = True
    """SB3's progress bar (tqdm + rich)."""
    torch_threads: int = 1
    """torch CPU threads (the envs are the bottleneck on 2 cores)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Env kwargs as objects (the library's form of ``env_kwarg``; not a CLI flag)."""
    algo: str = "ppo"
    """The learning algorithm, a name of :data:`agents.algorithms.ALGORITHMS` (ppo, sac, td3,
    recurrent_ppo, tqc, or one registered with ``agents.algorithms.register_algorithm``)."""
    robot_rewards: bool = False
    """Train on the reward terms the robot could compute only: every privileged term of
    ``hermies_env.REWARD_TABLE`` (``slip``: the true contact slip) weighted 0, in training and
    validation alike (:func:`robot_reward_weights`; recorded in ``config.json``). Naming a
    privileged term's weight in ``env_kwargs`` then raises ``ValueError``."""

    def __post_init__(self) -> None:
        from agents.algorithms import get_algorithm

        get_algorithm(self.algo)  # ValueError listing the registered names
        if self.variant not in VARIANTS + SENSOR_ONLY_VARIANTS:
            raise ValueError(
                f"variant must be one of {list(VARIANTS + SENSOR_ONLY_VARIANTS)}, got {self.variant!r}"
            )
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(ACTION_MODES)}, got {self.action_mode!r}")
        if self.timesteps is not None and self.timesteps < 1:
            raise ValueError(f"timesteps must be >= 1, got {self.timesteps}")
        if not 0 <= self.seed <= MAX_TRAIN_SEED:
            raise ValueError(f"seed must lie in [0, {MAX_TRAIN_SEED}], got {self.seed}")
        if self.vec not in (None, "native", "dummy", "subproc"):
            raise ValueError(f"vec must be native, dummy or subproc, got {self.vec!r}")
        if self.n_envs is not None and self.n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {self.n_envs}")
        if self.n_eval_episodes < 0:
            raise ValueError(f"n_eval_episodes must be >= 0, got {self.n_eval_episodes}")
        for name in ("eval_freq", "checkpoint_freq"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"{name} must be >= 1 step, got {v}")
        if self.torch_threads < 1:
            raise ValueError(f"torch_threads must be >= 1, got {self.torch_threads}")
        self.env_kwargs = dict(self.env_kwargs)  # the caller's dict stays as it was
        for item in self.env_kwarg:
            key, sep, raw = item.partition("=")
            if not sep or not key.isidentifier():
                raise ValueError(f"env_kwarg must look like KEY=VALUE, got {item!r}")
            self.env_kwargs.setdefault(key, _parse_value(raw))
        self.env_kwarg = ()
        mode = self.env_kwargs.get("action_mode", self.action_mode)
        if mode != self.action_mode:
            raise ValueError(f"env_kwarg action_mode={mode!r} contradicts action_mode={self.action_mode!r}")
        if self.action_mode != "torque":  # the envs' default stays implicit
            self.env_kwargs["action_mode"] = self.action_mode
        if self.variant in ("residual-force_heading", "filter") and not self.env_kwargs.get("sensors"):
            raise ValueError(
                f"variant {self.variant!r} reads force_heading's filter, which needs the sensors: pass "
                "env_kwarg \"sensors=('gyro', 'pose_fix')\" (and steering_correction=0.05, as the comparison)"
            )
        if self.robot_rewards:
            named = privileged_terms(self.env_kwargs.get("reward_weights"), named_only=True)
            if named:
                raise ValueError(f"robot_rewards=True trains without the privileged reward terms, but "
                                 f"env_kwargs reward_weights names {named}; drop them or robot_rewards")  # fmt: skip

    @property
    def env_id(self) -> str:
        """The id without the ``hermies_env:`` prefix."""
        return self.env.split(":")[-1]

    def resolved_hyperparams(self) -> dict[str, Any]:
        """The run's hyperparameters: its variant's table for its env, action mode and algorithm,
        with the tuned entry and the ``hyperparams`` overrides applied (:func:`hyperparams_for`)."""
        return hyperparams_for(
            self.variant, self.env_id, parse_overrides(self.hyperparams), self.action_mode, self.algo,
            sensing=self.through_sensors,
        )  # fmt: skip

    @property
    def through_sensors(self) -> bool:
        """Whether an encoder variant trains through the sensor interface here (``env_kwargs``
        names sensors, as the comparison's ``-md-s`` arms): its sensing entry applies
        (:func:`hyperparams_for`, ``sensing``). The sensor-only variants have tables of their own."""
        return bool(self.env_kwargs.get("sensors")) and self.variant not in SENSOR_ONLY_VARIANTS

    def model_dir(self) -> Path:
        """``out``, or ``results/train/{variant}[-{action_mode}][-{algo}]/{env}/seed{S}`` (PPO: no
        algorithm suffix)."""
        if self.out is not None:
            return Path(self.out)
        variant = self.variant if self.action_mode == "torque" else f"{self.variant}-{self.action_mode}"
        if self.algo != "ppo":
            variant = f"{variant}-{self.algo}"
        return Path("results") / "train" / variant / self.env_id / f"seed{self.seed}"


def privileged_terms(weights: Any = None, named_only: bool = False) -> list[str]:
    """The privileged terms (``hermies_env.REWARD_TABLE``: the robot cannot compute them) on with
    ``weights`` (a ``reward_weights`` value; None: the defaults), weight > 0; ``named_only``:
    those ``weights`` names explicitly (a dict's keys) with a weight > 0."""
    from hermies_env.rewards import REWARD_TABLE, RewardWeights

    if named_only:
        named = weights if isinstance(weights, dict) else {}
        return [n for n, w in named.items() if n in REWARD_TABLE and REWARD_TABLE[n].privileged and w > 0]
    on = RewardWeights.resolve(weights).by_name()
    return [n for n, w in on.items() if REWARD_TABLE[n].privileged and w > 0]


def robot_reward_weights(weights: Any = None) -> dict[str, float]:
    """``weights`` (a ``reward_weights`` value; None: the defaults) by term name, with every
    privileged term of ``hermies_env.REWARD_TABLE`` at 0: the robot-computable reward."""
    from hermies_env.rewards import REWARD_TABLE, RewardWeights

    out = RewardWeights.resolve(weights).by_name()
    return {n: (0.0 if REWARD_TABLE[n].privileged else w) for n, w in out.items()}
