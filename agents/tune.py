"""Hyperparameter search for the variants of each algorithm: an Optuna study (TPE sampler, median
pruner, SQLite storage) whose trials are training runs, one after another or as Ray tasks.

    python -m experiments.tune --variant pure --trials 50 [--action-mode motor_driver] [--algo sac]

Search space (:func:`search_space`, :data:`SEARCH_SPACES` per algorithm)
------------------------------------------------------------------------
PPO's:

| parameter | distribution | zoo key it sets |
|---|---|---|
| ``learning_rate`` | log-uniform [1e-5, 1e-3] | ``learning_rate: lin_X`` (the tables' linear decay) |
| ``n_steps`` | {32, 64, 128, 256, 512, 1024} | ``n_steps`` (per sub-env) |
| ``batch_size`` | {64, 128, 256, 512, 1024, 2048} | ``batch_size`` (at most ``n_steps * n_envs``) |
| ``gamma`` | {0.99, 0.995, 0.999, 0.9995} | ``gamma`` and ``normalize.gamma`` |
| ``gae_lambda`` | {0.9, 0.95, 0.98, 0.99} | ``gae_lambda`` |
| ``n_epochs`` | {3, 5, 10, 20} | ``n_epochs`` |
| ``ent_coef`` | {0, 1e-5, 1e-4, 1e-3} | ``ent_coef`` |
| ``clip_range`` | {0.1, 0.2, 0.3} | ``clip_range`` |
| ``log_std_init`` | uniform, per variant and action mode (:data:`LOG_STD_RANGES`) | ``policy_kwargs.log_std_init`` |
| ``net_width`` | {32, 64, 128, 256} | ``policy_kwargs.net_arch``: two layers of that width, policy and value |

RecurrentPPO: PPO's and ``lstm_hidden_size`` {32, 64, 128, 256} (``policy_kwargs``). SAC:
``learning_rate`` log-uniform [1e-5, 2e-3] (constant), ``batch_size`` {64, ..., 512}, ``gamma``
{0.95, 0.98, 0.99, 0.995, 0.999}, ``tau`` {0.005, 0.01, 0.02, 0.05}, ``train_freq`` {1, 4, 8, 16}
and ``gradient_steps`` {4, 8, 16, 32} (per sub-env step), ``learning_starts`` {1k, 5k, 10k, 20k},
``net_width`` {64, 128, 256, 400}; TD3: SAC's and ``noise_std`` {0.05, 0.1, 0.2, 0.3}; TQC: SAC's
and ``top_quantiles_to_drop_per_net`` {0, 1, 2, 3, 5}. Each holds its table's values
(:mod:`agents.algorithms`).

``--shape table`` holds the rollout's shape (``n_steps``, ``batch_size``; ``n_envs`` always) at
the table's, the wide batch chosen for throughput (``agents.config.WIDE_BATCH``), and searches the
learning parameters: PPO's table above without those two, ``gamma`` from {0.95, 0.98, 0.99, 0.995,
0.999} (the motor-driver tables' 0.98 inside), ``n_epochs`` {3, 5, 10, 20} (3 since the pure
motor-driver table trains 3), ``net_width`` {64, 128, 256}. ``asym`` (:mod:`agents.asymmetric`) searches PPO's space. The sensor-only variants
(``residual-force_heading``, ``stack``, ``filter``) train and validate through
``agents.config.SENSOR_INTERFACE``, as the comparison runs them; ``pure-md-s`` shares ``pure``'s
motor-driver table, so its study is ``pure-md``'s.

``--residual-scales V ...`` (a residual variant) adds the correction's bound, the residual
wrapper's ``scale``, as a categorical parameter over those values (``residual_scale``).
Every other hyperparameter (``n_envs``, the normalisation, the residual wrapper's base, ...) is
the table's (:func:`agents.config.hyperparams_for`). The first trial of a new study is the table's
own values (enqueued), so the study always ranks the hand-set configuration too.

Objective and pruning
---------------------
A trial trains ``timesteps`` steps (training seed ``seed``, the same for every trial) and is
evaluated ``evaluations`` times on the validation seeds (1,000,000 + k; never the comparison's
held-out or stress seeds), plus once untrained. Its value is the **final** evaluation's mean
validation reward (the model a trial leaves is its final one, as in the comparison); its final
episode metrics are kept as user attributes. ``--objective METRIC`` scores a validation episode
metric instead, as minus its mean absolute value (e.g. ``rotation_error_pct``: the true
rotation, which the return ``force_heading``'s gains were chosen on grades, :mod:`agents.gains`).
It is privileged, as a score on validation seeds may be, and never an input of the policy. Each evaluation is reported to Optuna at step
``timesteps_so_far // eval_freq`` (so that trials with other rollout sizes report at the same
steps) by :class:`PruningCallback`, an SB3 callback inside the training, and Optuna's
``MedianPruner`` (after :data:`PRUNER_STARTUP_TRIALS` complete trials and the first 30 % of the
evaluations) stops a trial whose value is below the median of the complete trials' at that step.

Batches, Ray and determinism
----------------------------
The study runs in batches of ``jobs`` trials: the driver asks the sampler for a batch (TPE's
constant liar keeps a batch's trials apart), runs them with :func:`agents.parallel.run_trials`,
serially or as Ray tasks, and tells the study each result. The sampler is re-seeded for every
trial from ``(seed, trial number)``, and a trial's pruning compares it with the trials completed
before its batch (a copy of them travels with the trial, :func:`run_trial`), so the study is a
function of the seed, the settings and the batch size alone: Ray and serial runs, on any
machine or cluster, give the same trials, and a study stopped after whole batches and resumed
is the one run at once.

Why the ask/tell loop and not Ray Tune's ``OptunaSearch``: ``OptunaSearch`` (Ray 2.61) can keep
its study in SQLite, but it suggests a trial whenever one finishes, so the suggestions depend on
which trial finished first; Ray Tune prunes through its own schedulers (ASHA), whose decisions
depend on timing too, and it records a trial its scheduler stopped as COMPLETE with its
intermediate value; and it keeps its own experiment state besides the study. Here the SQLite
study is the one record, pruned trials are PRUNED, and a parallel run equals a serial one.

Resume
------
The study lives in ``sqlite:///results/tune/{variant}-{action_mode}.db`` (``--storage``; inspect
it with ``optuna-dashboard`` or ``optuna.load_study``). ``--trials N`` is the number of finished
trials (complete, pruned or failed) the study should hold: a second call with the same ``N``
runs nothing, a larger ``N`` runs the difference. A call with other settings (budget,
evaluations, env, seed, search space) than the study's raises ``ValueError``. A trial left
running by an interrupted call is marked failed and its parameters run again as a new trial.
A trial that raises (e.g. a diverging learning rate) is recorded as failed with its error.

Outputs
-------
``results/tune/{study}/trial{NNNN}/`` (each trial's training run), the summary
``docs/tuning/{study}.md`` (:func:`summary_markdown`), and with ``--write-best`` the best
trial's overrides in ``agents/tuned_hyperparams.json`` (:func:`write_best`), which
:mod:`agents.config` merges into its tables.
"""

from __future__ import annotations

import math
import os
import re
import shlex
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
import optuna
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution
from optuna.trial import FrozenTrial, TrialState
from stable_baselines3.common.callbacks import BaseCallback

from agents.config import (
    SENSING_KEY,
    SENSING_VARIANTS,
    SENSOR_INTERFACE,
    SENSOR_ONLY_VARIANTS,
    TUNABLE_VARIANTS,
    TUNED_HYPERPARAMS_PATH,
    TrainConfig,
    hyperparams_for,
    is_residual_wrapper,
    load_tuned_hyperparams,
    parse_overrides,
    residual_spec,
    wrapper_entry,
)
from agents.io import write_json_atomic
from agents.parallel import run_trials
from agents.training import METRICS, train

__all__ = [
    "LOG_STD_RANGES",
    "PruningCallback",
    "SEARCH_SPACES",
    "TrialOutcome",
    "TrialSpec",
    "TuneConfig",
    "optimize",
    "overrides_from_params",
    "params_from_hyperparams",
    "run_trial",
    "search_space",
    "summary_markdown",
    "trial_spec",
    "write_best",
]

#: Range of ``log_std_init`` (the policy's initial exploration noise, log of its std) per action
#: mode and kind of variant. Torque, pure: std 0.011..0.22 of the torque limit around the table's
#: 0.05; torque or Motor Driver, residual: 0.018..0.37 of the correction's bound (the tables:
#: 0.08); Motor Driver, pure: 0.05..1 of the setpoint's full scale (the table: 0.22).
LOG_STD_RANGES: dict[tuple[str, str], tuple[float, float]] = {
    ("torque", "pure"): (-4.5, -1.5),
    ("torque", "residual"): (-4.0, -1.0),
    ("motor_driver", "pure"): (-3.0, 0.0),
    ("motor_driver", "residual"): (-4.0, -1.0),
}
#: Complete trials before the median pruner prunes at all.
PRUNER_STARTUP_TRIALS = 5
#: Random trials before TPE models the results (TPE's default).
SAMPLER_STARTUP_TRIALS = 10


#: The rollout's shape (``--shape table`` holds these at the table's values).
SHAPE_PARAMS = ("n_steps", "batch_size")

#: What a study maximises (``--objective``): ``reward``, the mean validation reward; or one of the
#: validation episodes' metrics (:data:`agents.training.METRICS`), as minus its mean absolute value
#: (so that every study maximises). The privileged ones (true rotation and position) are what the
#: simulator knows and the robot does not: a score for choosing on validation seeds, not an input.
OBJECTIVES: tuple[str, ...] = ("reward", *METRICS)

#: The search parameter that sets a residual variant's bound (``--residual-scales``): the
#: ``scale`` of the table's residual wrapper (:func:`agents.config.residual_spec`).
RESIDUAL_SCALE = "residual_scale"


def evaluation_score(data: Any, index: int, objective: str = "reward") -> float:
    """The ``objective`` (:data:`OBJECTIVES`) of evaluation ``index`` of an ``evaluations.npz``
    (``data``, as ``np.load`` gives it): its mean reward, or minus the mean absolute value of a
    metric over its episodes (NaN when no episode has the metric)."""
    if objective == "reward":
        return float(np.mean(data["results"][index]))
    vals = np.abs(np.asarray(data[f"metric_{objective}"][index], dtype=float))
    return -float(np.nanmean(vals)) if np.isfinite(vals).any() else math.nan


def objective_text(objective: str) -> str:
    """How a page names the ``objective``: "mean validation reward" or "minus the mean absolute
    validation METRIC"."""
    return (
        "mean validation reward"
        if objective == "reward"
        else f"minus the mean absolute validation `{objective}`"
    )


def _check_objective(objective: str) -> None:
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}")


def _with_residual_scale(base: dict[str, Any], scale: float) -> list[Any]:
    """``base``'s ``env_wrapper`` with its residual wrapper's ``scale`` set to ``scale``; raises
    ``ValueError`` when ``base`` has no residual wrapper (:func:`agents.config.residual_spec`)."""
    if residual_spec(base) is None:
        raise ValueError(
            f"{RESIDUAL_SCALE} needs a table with a residual wrapper, got {base.get('env_wrapper')!r}"
        )
    out = []
    for entry in base["env_wrapper"]:
        name, kwargs = wrapper_entry(entry)
        out.append({name: {**kwargs, "scale": float(scale)}} if is_residual_wrapper(name) else entry)
    return out


def is_tables_file(path: Path) -> bool:
    """Whether ``path`` is the tuned-hyperparameters file the tables merge at import
    (:data:`agents.config.TUNED_HYPERPARAMS_PATH`)."""
    return Path(path).resolve() == TUNED_HYPERPARAMS_PATH.resolve()


def _ppo_space(variant: str, action_mode: str) -> dict[str, BaseDistribution]:
    """PPO's search (the module docstring's table)."""
    kind = "residual" if variant.startswith("residual") else "pure"
    low, high = LOG_STD_RANGES[(action_mode, kind)]
    return {
        "learning_rate": FloatDistribution(1e-5, 1e-3, log=True),
        "n_steps": CategoricalDistribution([32, 64, 128, 256, 512, 1024]),  # 32, 64: wide batches
        "batch_size": CategoricalDistribution([64, 128, 256, 512, 1024, 2048]),
        "gamma": CategoricalDistribution([0.99, 0.995, 0.999, 0.9995]),
        "gae_lambda": CategoricalDistribution([0.9, 0.95, 0.98, 0.99]),
        "n_epochs": CategoricalDistribution([3, 5, 10, 20]),
        "ent_coef": CategoricalDistribution([0.0, 1e-5, 1e-4, 1e-3]),
        "clip_range": CategoricalDistribution([0.1, 0.2, 0.3]),
        "log_std_init": FloatDistribution(low, high),
        "net_width": CategoricalDistribution([32, 64, 128, 256]),
    }


#: SAC's search: its tables' values (:mod:`agents.algorithms`) in the middle of each range.
_SAC_SPACE: dict[str, BaseDistribution] = {
    "learning_rate": FloatDistribution(1e-5, 2e-3, log=True),
    "batch_size": CategoricalDistribution([64, 128, 256, 512]),
    "gamma": CategoricalDistribution([0.95, 0.98, 0.99, 0.995, 0.999]),
    "tau": CategoricalDistribution([0.005, 0.01, 0.02, 0.05]),
    "train_freq": CategoricalDistribution([1, 4, 8, 16]),
    "gradient_steps": CategoricalDistribution([4, 8, 16, 32]),
    "learning_starts": CategoricalDistribution([1_000, 5_000, 10_000, 20_000]),
    "net_width": CategoricalDistribution([64, 128, 256, 400]),
}

#: ``SEARCH_SPACES[algo](variant, action_mode)``: the distributions of a study, by parameter name.
#: A parameter named as a hyperparameter key sets that key; ``net_width`` sets two layers of that
#: width (``policy_kwargs.net_arch``, in the table's format), and ``log_std_init``,
#: ``lstm_hidden_size`` and ``n_quantiles`` set ``policy_kwargs`` entries
#: (:func:`overrides_from_params`). Add an entry for a registered algorithm to tune it.
SEARCH_SPACES: dict[str, Callable[[str, str], dict[str, BaseDistribution]]] = {
    "ppo": _ppo_space,
    "asym": _ppo_space,  # agents.asymmetric: PPO whose critic also reads the privileged pose
    "recurrent_ppo": lambda variant, mode: {
        **_ppo_space(variant, mode),
        "lstm_hidden_size": CategoricalDistribution([32, 64, 128, 256]),
    },
    "sac": lambda variant, mode: dict(_SAC_SPACE),
    "td3": lambda variant, mode: {**_SAC_SPACE, "noise_std": CategoricalDistribution([0.05, 0.1, 0.2, 0.3])},
    "tqc": lambda variant, mode: {
        **_SAC_SPACE,
        "top_quantiles_to_drop_per_net": CategoricalDistribution([0, 1, 2, 3, 5]),
    },
}
#: Search parameters that are ``policy_kwargs`` entries.
_POLICY_PARAMS = ("log_std_init", "lstm_hidden_size", "n_quantiles")


def _table_shape_space(space: dict[str, BaseDistribution]) -> dict[str, BaseDistribution]:
    """``space`` for a rollout held at the table's shape (``--shape table``): without
    :data:`SHAPE_PARAMS`; PPO's ``gamma`` also offers the motor-driver table's 0.98 and 0.95,
    ``n_epochs`` 3..20 (3: the pure motor-driver table's, ``agents.config.PURE_MOTOR_DRIVER_EPOCHS``,
    so that its study starts at the table) and ``net_width`` 64..256 (no 32-wide nets)."""
    out = {k: d for k, d in space.items() if k not in SHAPE_PARAMS}
    if "gae_lambda" in out:  # PPO's family
        out["gamma"] = CategoricalDistribution([0.95, 0.98, 0.99, 0.995, 0.999])
        out["n_epochs"] = CategoricalDistribution([3, 5, 10, 20])
        out["net_width"] = CategoricalDistribution([64, 128, 256])
    return out


def search_space(
    variant: str, action_mode: str, algo: str = "ppo", shape: str = "search"
) -> dict[str, BaseDistribution]:
    """The distributions of the search of ``algo`` (:data:`SEARCH_SPACES`), by parameter name;
    ``shape="table"``: the rollout's shape held at the table's (:func:`_table_shape_space`)."""
    if variant not in TUNABLE_VARIANTS:
        raise ValueError(f"variant must be one of {list(TUNABLE_VARIANTS)}, got {variant!r}")
    if shape not in ("search", "table"):
        raise ValueError(f"shape must be 'search' or 'table', got {shape!r}")
    if variant in SENSOR_ONLY_VARIANTS and action_mode != "motor_driver":
        raise ValueError(
            f"variant {variant!r} runs through the sensor interface only: action_mode must be "
            f"motor_driver, got {action_mode!r}"
        )
    if action_mode not in ("torque", "motor_driver"):
        raise ValueError(f"action_mode must be torque or motor_driver, got {action_mode!r}")
    if algo not in SEARCH_SPACES:
        raise ValueError(
            f"algo must be one of {list(SEARCH_SPACES)} (those with a search space), got {algo!r}"
        )
    space = SEARCH_SPACES[algo](variant, action_mode)
    return _table_shape_space(space) if shape == "table" else space


def _net_arch(base: dict[str, Any], width: int) -> Any:
    """Two layers of ``width`` in the format of ``base``'s ``net_arch`` (PPO's ``{pi, vf}`` dict
    or the off-policy algorithms' list)."""
    net = (base.get("policy_kwargs") or {}).get("net_arch")
    return [width, width] if isinstance(net, list) else {"pi": [width, width], "vf": [width, width]}


def _plain(value: Any) -> Any:
    return float(value) if isinstance(value, float) else int(value) if isinstance(value, int) else value


def overrides_from_params(params: dict[str, Any], base: dict[str, Any], n_envs: int) -> dict[str, Any]:
    """The zoo-style overrides (``hyperparams_for``'s ``overrides``) of a trial's ``params`` on the
    table entry ``base``, for a run of ``n_envs`` sub-envs (an on-policy batch is at most one
    rollout). A ``lin_X`` learning rate in ``base`` stays a linear schedule."""
    out: dict[str, Any] = {}
    policy: dict[str, Any] = {}
    for name, value in params.items():
        if name == "learning_rate":
            lin = str(base.get("learning_rate", "")).startswith("lin_")
            out[name] = f"lin_{float(value)!r}" if lin else float(value)
        elif name == "net_width":
            policy["net_arch"] = _net_arch(base, int(value))
        elif name == RESIDUAL_SCALE:
            out["env_wrapper"] = _with_residual_scale(base, float(value))
        elif name in _POLICY_PARAMS:
            policy[name] = _plain(value)
        else:
            out[name] = _plain(value)
    if "n_steps" in out and "batch_size" in out:
        out["batch_size"] = min(out["batch_size"], out["n_steps"] * n_envs)
    if policy:
        out["policy_kwargs"] = {k: policy[k] for k in (*_POLICY_PARAMS, "net_arch") if k in policy}
    if "gamma" in out and isinstance(base.get("normalize"), dict) and "gamma" in base["normalize"]:
        out["normalize"] = {**base["normalize"], "gamma": out["gamma"]}  # the return's discount
    return out


def params_from_hyperparams(hp: dict[str, Any], space: dict[str, BaseDistribution]) -> dict[str, Any]:
    """The search parameters that a table entry ``hp`` has, where they lie in ``space`` (the
    baseline trial; parameters outside the space are left to the sampler)."""
    lr = hp.get("learning_rate")
    policy = hp.get("policy_kwargs") or {}
    net = policy.get("net_arch")
    if isinstance(net, dict) and net.get("pi") == net.get("vf"):
        net = net.get("pi")
    raw = {
        **{k: hp.get(k) for k in space},
        **{k: policy.get(k) for k in _POLICY_PARAMS},
        "learning_rate": float(lr[4:]) if isinstance(lr, str) and lr.startswith("lin_") else lr,
        "net_width": net[0] if isinstance(net, list) and len(set(net)) == 1 else None,
        RESIDUAL_SCALE: (residual_spec(hp) or {}).get("scale"),
    }
    out = {}
    for name, dist in space.items():
        value = raw.get(name)
        if value is None or isinstance(value, str):
            continue
        if isinstance(dist, CategoricalDistribution) and value in dist.choices:
            out[name] = dist.choices[dist.choices.index(value)]
        elif isinstance(dist, FloatDistribution) and dist.low <= float(value) <= dist.high:
            out[name] = float(value)
    return out


def command_line(module: str, args: list[str]) -> str:
    """``python -m module ARGS`` as a study's summary records it: ``--note`` and its text left out
    (the note is printed below the command)."""
    shown = [a for a, prev in zip(args, ["", *args]) if a != "--note" and prev != "--note"]
    return f"python -m {module} " + shlex.join(shown)


def as_cli_overrides(overrides: dict[str, Any]) -> tuple[str, ...]:
    """``overrides`` as ``--hyperparams KEY:VALUE`` items (:func:`agents.config.parse_overrides`)."""
    return tuple(f"{k}:{v}" if isinstance(v, str) else f"{k}:{v!r}" for k, v in overrides.items())


# ----------------------------------------------------------------------- settings
def study_name(variant: str, action_mode: str, algo: str = "ppo", sensing: bool = False) -> str:
    """A study's name: ``{variant}-{action_mode}`` for PPO, ``{algo}-{variant}-{action_mode}`` for
    the other algorithms (the studies and their confirmations, :mod:`agents.confirm`); ``-s`` at
    the end for an encoder variant's study through the sensors (``sensing``)."""
    name = f"{variant}-{action_mode}"
    name = name if algo == "ppo" else f"{algo}-{name}"
    return f"{name}-s" if sensing and variant not in SENSOR_ONLY_VARIANTS else name


def sensor_env_kwargs() -> dict[str, Any]:
    """The sensor interface's env kwargs beyond the action mode (``agents.config.SENSOR_INTERFACE``),
    with which a study or a confirmation trains through the sensors."""
    return {k: v for k, v in SENSOR_INTERFACE.items() if k != "action_mode"}


def interface_env_kwargs(variant: str, sensing: bool = False) -> dict[str, Any]:
    """The env kwargs a study or a confirmation of ``variant`` trains with beyond the action mode:
    the sensor interface's (:func:`sensor_env_kwargs`) for a sensor-only variant or ``sensing``,
    else ``{}``."""
    return sensor_env_kwargs() if variant in SENSOR_ONLY_VARIANTS or sensing else {}


@dataclass
class TuneConfig:
    """Settings of ``python -m experiments.tune`` (defaults: a real study; on 2 cores about 35 min
    for pure, 1.5 h for residual-force, less with pruning)."""

    variant: Literal[
        "pure", "residual-independent", "residual-force", "residual-force_heading", "stack", "filter"
    ] = "pure"
    """The variant to tune (``residual-force_heading``, ``stack``, ``filter``: through the
    sensor interface, ``agents.config.SENSOR_INTERFACE``, as the comparison trains them)."""
    algo: str = "ppo"
    """The learning algorithm (:data:`agents.algorithms.ALGORITHMS`, with a search space in
    :data:`SEARCH_SPACES`): ppo, sac, td3, recurrent_ppo, tqc."""
    action_mode: Literal["torque", "motor_driver"] = "torque"
    """What the policy commands (``agents.config.TrainConfig.action_mode``)."""
    trials: int = 50
    """Finished trials (complete, pruned or failed) the study should hold; the missing ones run."""
    timesteps: int = 100_000
    """Environment steps per trial (a quarter of the pure comparison budget)."""
    evaluations: int = 10
    """Evaluations on the validation seeds during each trial (and one untrained), every
    ``timesteps / evaluations`` steps: the values the pruner sees."""
    n_eval_episodes: int = 5
    """Validation episodes per evaluation."""
    env: str = "HermiesRandom-v0"
    """The env the trials train and validate on (the comparison's)."""
    env_kwarg: tuple[str, ...] = ()
    """Env kwargs as KEY=VALUE Python literals, as for ``experiments.train``."""
    hyperparams: tuple[str, ...] = ()
    """Overrides of the table the study starts from, ``KEY:VALUE`` as ``experiments.train
    --hyperparams`` takes them: trial 0 is the table with them, and every trial's parameters go
    on top of them (e.g. another interface's recipe, ``experiments.interface``)."""
    space_mode: Literal["torque", "motor_driver"] | None = None
    """The action mode whose search space the study searches; default ``action_mode``'s own
    (``experiments.interface`` searches both interfaces in one space)."""
    name: str | None = None
    """The study's name (its storage, run directory and summary file); default
    ``{variant}-{action_mode}`` (``{algo}-...`` for the other algorithms)."""
    n_envs: int | None = None
    """Sub-envs per training run; default the table's ``n_envs``."""
    seed: int = 0
    """The sampler's seed and every trial's training seed (0..999)."""
    jobs: int | None = None
    """Trials per batch and at a time (Ray tasks of one CPU each); default min(2, CPU count)."""
    serial: bool = False
    """Run each batch's trials one after another in this process, without Ray (same results)."""
    ray_address: str | None = None
    """Join the Ray cluster at this address (``auto``: the one ``ray start`` runs here); default
    a local Ray on this machine's cores."""
    storage: str | None = None
    """Optuna storage URL; default ``sqlite:///results/tune/{variant}-{action_mode}.db``."""
    out: Path | None = None
    """Directory of the trials' training runs; default ``results/tune/{variant}-{action_mode}``."""
    docs: Path = Path("docs/tuning")
    """Directory of the study's summary, ``{variant}-{action_mode}.md``."""
    write_best: bool = False
    """Write the best trial's overrides into ``agents/tuned_hyperparams.json`` (``--best-path``),
    which ``agents.config`` merges into its tables: later training runs use them."""
    best_path: Path = TUNED_HYPERPARAMS_PATH
    """The tuned-hyperparameters file ``--write-best`` updates."""
    note: str = ""
    """A sentence on the study for its summary and its tuned entry (e.g. why it is small)."""
    vec: Literal["native", "dummy", "subproc"] | None = None
    """Training vector env; default native when hermies_env.vector is available."""
    shape: Literal["search", "table"] = "search"
    """``search``: the rollout's shape (``n_steps``, ``batch_size``) is searched too; ``table``: it
    is held at the table's (the wide batch chosen for throughput, ``agents.config.WIDE_BATCH``),
    and the learning parameters are searched (:func:`search_space`)."""
    objective: str = "reward"
    """What the study maximises (:data:`OBJECTIVES`): ``reward``, the final evaluation's mean
    validation reward; or a validation episode metric (``ratio_error_pct``,
    ``rotation_error_pct``, ``final_position_error_m``, ...), as minus its mean absolute value.
    The pruner and the confirmation score the same way."""
    residual_scales: tuple[float, ...] = ()
    """A residual variant: also search the correction's bound (the residual wrapper's ``scale``,
    a fraction of the Motor Driver's full scale or of the torque limit) among these values."""
    sensing: bool = False
    """Tune an encoder variant through the sensor interface (``agents.config.SENSOR_INTERFACE``),
    as its ``-md-s`` arm trains (``pure``: ``pure-md-s``): the study ``{name}-s``, starting from the
    table that arm trains with, whose best ``--write-best`` puts under
    ``agents.config.SENSING_KEY``, apart from the encoder arm's entry. The sensor-only variants
    always train through the sensors, under entries of their own: for them it changes nothing."""

    def __post_init__(self) -> None:
        # a sensor-only variant always trains through the sensors, under its own entry
        self.sensing = bool(self.sensing) and self.variant in SENSING_VARIANTS
        if self.trials < 0:
            raise ValueError(f"trials must be >= 0, got {self.trials}")
        if self.timesteps < 1:
            raise ValueError(f"timesteps must be >= 1, got {self.timesteps}")
        if self.evaluations < 1:
            raise ValueError(f"evaluations must be >= 1, got {self.evaluations}")
        if self.n_eval_episodes < 1:
            raise ValueError(
                f"n_eval_episodes must be >= 1 (the objective is a validation score), got {self.n_eval_episodes}"
            )
        if self.jobs is not None and self.jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {self.jobs}")
        if self.serial and self.ray_address is not None:
            raise ValueError("serial runs without Ray: do not pass ray_address with it")
        search_space(self.variant, self.action_mode, self.algo, self.shape)  # validates all four
        self.space()
        if self.name is not None and not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", self.name):
            raise ValueError(
                f"name must be letters, digits, '_', '.' and '-' (a file name), got {self.name!r}"
            )
        _check_objective(self.objective)
        bad = [v for v in self.residual_scales if not (math.isfinite(v) and 0 < v <= 2)]
        if bad:
            raise ValueError(f"residual_scales must lie in (0, 2] (the residual's bound), got {bad}")
        if len(set(self.residual_scales)) != len(self.residual_scales):
            raise ValueError(f"residual_scales must differ, got {list(self.residual_scales)}")
        base = self.base_hyperparams()  # the overrides parse and apply, or the error names them
        if self.residual_scales:
            if not self.variant.startswith("residual"):
                raise ValueError(
                    f"residual_scales: the variant {self.variant!r} has no residual bound to search "
                    f"(a residual variant has: {[v for v in TUNABLE_VARIANTS if v.startswith('residual')]})"
                )
            _with_residual_scale(base, self.residual_scales[0])

    @property
    def study_name(self) -> str:
        """``name``, or :func:`study_name` of this study's variant, action mode and algorithm."""
        return self.name or study_name(self.variant, self.action_mode, self.algo, self.sensing)

    @property
    def storage_url(self) -> str:
        return self.storage or f"sqlite:///results/tune/{self.study_name}.db"

    @property
    def out_dir(self) -> Path:
        return Path(self.out) if self.out is not None else Path("results") / "tune" / self.study_name

    @property
    def batch_size(self) -> int:
        return self.jobs or min(2, os.cpu_count() or 1)

    @property
    def eval_freq(self) -> int:
        return max(self.timesteps // self.evaluations, 1)

    def base_hyperparams(self) -> dict[str, Any]:
        """The table entry the trials override (with ``hyperparams`` applied)."""
        return hyperparams_for(
            self.variant, self.env, self.base_overrides(), self.action_mode, self.algo, self.sensing
        )

    def base_overrides(self) -> dict[str, Any]:
        """``hyperparams`` parsed (``{}`` without them)."""
        return parse_overrides(self.hyperparams)

    def trial_overrides(self, params: dict[str, Any]) -> dict[str, Any]:
        """A trial's overrides of the table: ``hyperparams`` with the trial's ``params`` on top
        (:func:`overrides_from_params`; ``policy_kwargs`` entries merge)."""
        base = self.base_overrides()
        trial = overrides_from_params(params, self.base_hyperparams(), self.resolved_n_envs())
        out = {**base, **trial}
        if "policy_kwargs" in base and "policy_kwargs" in trial:
            out["policy_kwargs"] = {**base["policy_kwargs"], **trial["policy_kwargs"]}
        return out

    def resolved_n_envs(self) -> int:
        return int(self.n_envs if self.n_envs is not None else self.base_hyperparams()["n_envs"])

    def space(self) -> dict[str, BaseDistribution]:
        """The study's search space (:func:`search_space`, and the residual's bound among
        ``residual_scales`` when given)."""
        space = search_space(self.variant, self.space_mode or self.action_mode, self.algo, self.shape)
        if self.residual_scales:
            space[RESIDUAL_SCALE] = CategoricalDistribution(sorted(float(v) for v in self.residual_scales))
        return space

    @property
    def sensor_kwargs(self) -> dict[str, Any]:
        """The sensor interface's env kwargs for a sensor-only variant or ``sensing`` (else ``{}``)."""
        return interface_env_kwargs(self.variant, self.sensing)

    def settings(self) -> dict[str, Any]:
        """What makes two calls the same study (stored in it, checked on resume; ``algo`` only
        for the algorithms other than PPO, whose studies predate it)."""
        algo = {} if self.algo == "ppo" else {"algo": self.algo}
        shape = {} if self.shape == "search" else {"shape": self.shape}  # older studies: searched
        base = {"hyperparams": list(self.hyperparams)} if self.hyperparams else {}
        objective = {} if self.objective == "reward" else {"objective": self.objective}
        sensing = {"sensing": True} if self.sensing else {}
        return {
            **algo,
            **sensing,
            **shape,
            **base,
            **objective,
            "variant": self.variant,
            "action_mode": self.action_mode,
            "env": self.env.split(":")[-1],
            "env_kwarg": list(self.env_kwarg),
            "timesteps": self.timesteps,
            "evaluations": self.evaluations,
            "n_eval_episodes": self.n_eval_episodes,
            "n_envs": self.resolved_n_envs(),
            "seed": self.seed,
            "search_space": {
                k: optuna.distributions.distribution_to_json(d) for k, d in self.space().items()
            },
        }

    @property
    def warmup_steps(self) -> int:
        """Evaluations (30 %) before the pruner prunes."""
        return (3 * self.evaluations) // 10

    def pruner(self) -> optuna.pruners.BasePruner:
        """Optuna's median pruner on the evaluation steps (see the module docstring)."""
        return optuna.pruners.MedianPruner(
            n_startup_trials=PRUNER_STARTUP_TRIALS, n_warmup_steps=self.warmup_steps
        )


def _sampler(seed: int, number: int) -> optuna.samplers.TPESampler:
    """TPE seeded for trial ``number``: its suggestion depends on the seed and the trials before it,
    not on how many asks the sampler has served in this process."""
    trial_seed = int(np.random.SeedSequence([seed, number]).generate_state(1)[0])
    return optuna.samplers.TPESampler(
        seed=trial_seed, n_startup_trials=SAMPLER_STARTUP_TRIALS, multivariate=True, constant_liar=True
    )


# ------------------------------------------------------------------------- trials
class PruningCallback(BaseCallback):
    """Report every evaluation of a training run to an Optuna trial; prune when the pruner says so.

    Reads the run's ``evaluations.npz`` (written by :class:`agents.training.HeldOutEvalCallback`, which
    runs before this callback at each rollout start) and reports each new evaluation's score
    (:func:`evaluation_score` of ``objective``: by default the mean validation reward) at step
    ``timesteps // eval_freq`` (one report per step: a later
    evaluation at the same step is skipped). After a report during training it raises
    ``optuna.TrialPruned`` if ``trial.should_prune()``; the final evaluation (training end) is
    reported but never pruned.
    """

    def __init__(self, trial: optuna.Trial, path: Path, eval_freq: int, objective: str = "reward") -> None:
        super().__init__()
        _check_objective(objective)
        self.trial = trial
        self.path = Path(path)
        self.eval_freq = int(eval_freq)
        self.objective = objective
        self.reported: dict[int, float] = {}
        """The values reported, by step."""
        self.timesteps: dict[int, int] = {}
        """The env steps of each reported evaluation, by step."""
        self._seen = 0

    def _report_new(self) -> bool:
        if not self.path.is_file():
            return False
        with np.load(self.path) as data:
            steps = data["timesteps"]
            scores = [evaluation_score(data, i, self.objective) for i in range(self._seen, len(steps))]
        new = False
        for t, value in zip(steps[self._seen :], scores, strict=True):
            self._seen += 1
            step = int(t) // self.eval_freq
            if self.reported and step <= max(self.reported):
                continue
            self.trial.report(value, step)
            self.reported[step], self.timesteps[step] = value, int(t)
            new = True
        return new

    def _on_rollout_start(self) -> None:
        if self._report_new() and self.trial.should_prune():
            step = max(self.reported)
            raise optuna.TrialPruned(f"pruned at step {step} ({self.timesteps[step]} env steps)")

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self._report_new()


@dataclass(frozen=True)
class TrialSpec:
    """One trial for :func:`run_trial`: its training run and what its pruner compares it with."""

    number: int
    params: dict[str, Any]
    config: TrainConfig
    eval_freq: int
    pruner: optuna.pruners.BasePruner
    completed: tuple[FrozenTrial, ...] = ()
    """The study's complete trials when the trial's batch started (the pruner's reference)."""
    objective: str = "reward"
    """What the trial is scored on (:data:`OBJECTIVES`)."""


@dataclass(frozen=True)
class TrialOutcome:
    """What :func:`run_trial` returns: the trial's state, value and reports, for ``study.tell``."""

    number: int
    state: Literal["complete", "pruned", "fail"]
    value: float | None
    intermediate: dict[int, float]
    user_attrs: dict[str, Any] = field(default_factory=dict)


def run_trial(spec: TrialSpec) -> TrialOutcome:
    """Train one trial and return its outcome (a function of ``spec`` alone: serial or a Ray task).

    The pruner sees the trial in an in-memory copy of the study that holds ``spec.completed``.
    The trial's run directory is started afresh (a leftover of an earlier attempt is removed).
    """
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    mirror = optuna.create_study(direction="maximize", pruner=spec.pruner)
    mirror.add_trials(spec.completed)
    trial = mirror.ask()
    out = spec.config.model_dir()
    if out.exists():
        shutil.rmtree(out)
    callback = PruningCallback(trial, out / "evaluations.npz", spec.eval_freq, spec.objective)
    attrs: dict[str, Any] = {"model_dir": str(out), "overrides": _overrides_of(spec.config)}
    t0 = time.perf_counter()
    state: Literal["complete", "pruned", "fail"] = "complete"
    value = None
    try:
        result = train(spec.config, callbacks=[callback])
        attrs["timesteps"] = result.timesteps
        value, attrs["final_metrics"] = final_evaluation(out / "evaluations.npz", spec.objective)
    except optuna.TrialPruned as e:
        state, attrs["pruned"] = "pruned", str(e)
    except Exception as e:  # a diverging run (NaN actions) fails its trial, not the study
        state, attrs["error"] = "fail", f"{type(e).__name__}: {e}"
    attrs["wall_clock_s"] = time.perf_counter() - t0
    if callback.timesteps:
        attrs["timesteps_trained"] = max(callback.timesteps.values())
    return TrialOutcome(spec.number, state, value, dict(callback.reported), attrs)


def _overrides_of(config: TrainConfig) -> dict[str, Any]:
    from agents.config import parse_overrides

    return parse_overrides(config.hyperparams)


def final_evaluation(path: Path, objective: str = "reward") -> tuple[float, dict[str, float]]:
    """The last evaluation's score (:func:`evaluation_score`: by default its mean validation
    reward), and its mean absolute episode metrics."""
    with np.load(path) as data:
        value = evaluation_score(data, -1, objective)
        metrics = {}
        for m in METRICS:
            vals = np.abs(np.asarray(data[f"metric_{m}"][-1], dtype=float))
            metrics[m] = float(np.nanmean(vals)) if np.isfinite(vals).any() else math.nan
    return value, metrics


# -------------------------------------------------------------------------- study
def open_study(cfg: TuneConfig) -> optuna.Study:
    """The study of ``cfg`` in its storage, created or loaded; raises ``ValueError`` if the stored
    study was run with other settings (:meth:`TuneConfig.settings`)."""
    return open_stored_study(cfg.storage_url, cfg.study_name, cfg.seed, cfg.settings(), cfg.pruner())


def open_stored_study(
    url: str,
    name: str,
    seed: int,
    settings: dict[str, Any],
    pruner: optuna.pruners.BasePruner | None = None,
) -> optuna.Study:
    """A maximising study named ``name`` in the storage at ``url`` (a SQLite file's folder is
    made), created or loaded, with ``settings`` stored on creation; raises ``ValueError`` naming
    the settings that differ from the stored ones (this study and ``agents.gains``' alike)."""
    if url.startswith("sqlite:///"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    study = optuna.create_study(
        storage=url,
        study_name=name,
        direction="maximize",
        sampler=_sampler(seed, 0),
        pruner=pruner,
        load_if_exists=True,
    )
    saved = study.user_attrs.get("settings")
    if saved is None:
        study.set_user_attr("settings", settings)
    elif saved != settings:
        diff = {k: (saved.get(k), v) for k, v in settings.items() if saved.get(k) != v}
        raise ValueError(
            f"the study {name!r} in {url} was run with other settings "
            f"(setting: (stored, requested)): {diff}; pass the stored ones, or another --storage"
        )
    return study


def finished_trials(study: optuna.Study) -> list[FrozenTrial]:
    """The trials that count towards ``--trials``: complete, pruned, or failed with a result
    (not the ones an interrupted call left behind)."""
    return [
        t
        for t in study.get_trials(deepcopy=False)
        if t.state in (TrialState.COMPLETE, TrialState.PRUNED)
        or (t.state == TrialState.FAIL and t.user_attrs.get("reported"))
    ]


def _requeue_interrupted(study: optuna.Study, log: Callable[[str], None]) -> None:
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)
        study.enqueue_trial(t.params, user_attrs={"requeued_from": t.number})
        log(
            f"[tune] trial {t.number} was left running by an interrupted call: failed, its parameters queued again"
        )


def trial_spec(cfg: TuneConfig, trial: optuna.Trial, completed: tuple[FrozenTrial, ...] = ()) -> TrialSpec:
    """The :class:`TrialSpec` of an asked ``trial``: its training run (in ``cfg.out_dir / trialNNNN``)
    with the trial's overrides, and ``cfg``'s pruner over the ``completed`` trials."""
    overrides = cfg.trial_overrides(trial.params)
    config = TrainConfig(
        algo=cfg.algo,
        variant=cfg.variant,
        env=cfg.env,
        action_mode=cfg.action_mode,
        timesteps=cfg.timesteps,
        seed=cfg.seed,
        out=cfg.out_dir / f"trial{trial.number:04d}",
        vec=cfg.vec,
        n_envs=cfg.n_envs,
        env_kwarg=cfg.env_kwarg,
        env_kwargs=cfg.sensor_kwargs,
        hyperparams=as_cli_overrides(overrides),
        eval_freq=cfg.eval_freq,
        n_eval_episodes=cfg.n_eval_episodes,
        checkpoint_freq=cfg.timesteps,
        progress_bar=False,
    )
    return TrialSpec(
        trial.number, dict(trial.params), config, cfg.eval_freq, cfg.pruner(), completed, cfg.objective
    )


def _tell(study: optuna.Study, trial: optuna.Trial, outcome: TrialOutcome) -> None:
    for step, value in sorted(outcome.intermediate.items()):
        trial.report(value, step)
    for key, value in outcome.user_attrs.items():
        trial.set_user_attr(key, value)
    trial.set_user_attr("reported", True)
    if outcome.state == "complete" and outcome.value is not None and math.isfinite(outcome.value):
        study.tell(trial, outcome.value)
    elif outcome.state == "pruned":
        study.tell(trial, state=TrialState.PRUNED)
    else:
        study.tell(trial, state=TrialState.FAIL)


def _tell_and_log(
    study: optuna.Study, batch: list[optuna.Trial], log: Callable[[str], None], i: int, outcome: TrialOutcome
) -> None:
    _tell(study, batch[i], outcome)
    log(f"[tune] trial {outcome.number}: {_describe(outcome)}")


def _describe(o: TrialOutcome) -> str:
    wall = o.user_attrs.get("wall_clock_s", math.nan)
    if o.state == "complete":
        return f"value {o.value:.4g} ({wall:.0f} s)"
    if o.state == "pruned":
        return f"{o.user_attrs.get('pruned')} ({wall:.0f} s)"
    return f"failed: {o.user_attrs.get('error')}"


def optimize(cfg: TuneConfig, log: Callable[[str], None] = print) -> optuna.Study:
    """Run the study of ``cfg`` until it holds ``cfg.trials`` finished trials (see the module
    docstring) and return it. Raises ``RuntimeError`` if the first batch of a study fails
    entirely (an error in the setup, not in the hyperparameters)."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = open_study(cfg)
    _requeue_interrupted(study, log)
    space = cfg.space()
    if not study.get_trials(deepcopy=False):
        study.enqueue_trial(
            params_from_hyperparams(cfg.base_hyperparams(), space), user_attrs={"baseline": True}
        )
    while (n_done := len(finished_trials(study))) < cfg.trials:
        completed = tuple(study.get_trials(states=(TrialState.COMPLETE,)))
        trials = []
        for _ in range(min(cfg.batch_size, cfg.trials - n_done)):
            study.sampler = _sampler(cfg.seed, len(study.get_trials(deepcopy=False)))
            trial = study.ask(space)
            trial.set_user_attr("reported", False)
            trials.append(trial)
        specs = [trial_spec(cfg, t, completed) for t in trials]
        log(
            f"[tune] {cfg.study_name}: trials {trials[0].number}..{trials[-1].number} ({n_done} of {cfg.trials} finished)"
        )
        outcomes = run_trials(
            run_trial,
            specs,
            jobs=cfg.batch_size,
            serial=cfg.serial,
            ray_address=cfg.ray_address,
            on_result=partial(_tell_and_log, study, trials, log),  # a finished trial is stored at once
        )
        if n_done == 0 and all(o.state == "fail" for o in outcomes):
            raise RuntimeError(
                "every trial of the study's first batch failed: "
                + "; ".join(f"trial {o.number}: {o.user_attrs.get('error')}" for o in outcomes)
            )
    return study


# ------------------------------------------------------------------------ results
def best_entry(study: optuna.Study, cfg: TuneConfig) -> dict[str, Any]:
    """The tuned-hyperparameters entry of the study's best trial (:func:`write_best`).
    Raises ``ValueError`` if the study has no complete trial."""
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not complete:
        raise ValueError(f"the study {study.study_name!r} has no complete trial yet")
    best = study.best_trial
    return {
        "env_id": cfg.env.split(":")[-1],
        "study": study.study_name,
        "storage": cfg.storage_url,
        "trial": best.number,
        "value": best.value,
        "objective": f"final {objective_text(cfg.objective)}",
        **({} if cfg.objective == "reward" else {"objective_metric": cfg.objective}),
        "date": datetime.now(UTC).strftime("%Y-%m-%d"),
        "timesteps_per_trial": cfg.timesteps,
        "n_trials": len(finished_trials(study)),
        "note": cfg.note,
        "overrides": best.user_attrs["overrides"],
    }


def write_best(study: optuna.Study, cfg: TuneConfig, path: Path | None = None) -> dict[str, Any]:
    """Put the best trial's entry (:func:`best_entry`) into the tuned-hyperparameters file
    (default ``cfg.best_path``), keeping the other variants' and action modes' entries; atomic."""
    path = Path(path or cfg.best_path)
    entry = best_entry(study, cfg)
    tuned = load_tuned_hyperparams(path)
    section = tuned.setdefault(SENSING_KEY, {}) if cfg.sensing else tuned
    where = section if cfg.algo == "ppo" else section.setdefault(cfg.algo, {})  # PPO's: by variant
    where.setdefault(cfg.variant, {})[cfg.action_mode] = entry
    write_json_atomic(path, _sorted(tuned))
    return entry


def _sorted(d: Any) -> Any:
    """``d`` with its nested dicts' keys sorted, down to the entries (whose order is kept)."""
    if isinstance(d, dict) and not {"env_id", "overrides"} <= set(d):
        return {k: _sorted(v) for k, v in sorted(d.items())}
    return d


def relative_path(path: Path) -> Path:
    """``path`` relative to the working directory (the repository's root) when inside it."""
    try:
        return Path(path).resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return Path(path)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if value == 0.0:
            return "0"
        return f"{value:.3g}" if abs(value) < 1e-2 or abs(value) >= 1e4 else f"{value:.4g}"
    return str(value)


def summary_markdown(
    study: optuna.Study,
    cfg: TuneConfig,
    written: Path | None = None,
    command: str | None = None,
    top: int = 15,
) -> str:
    """The study's summary for ``docs/``: settings, best trial, the top trials and parameter
    importances (PED-ANOVA, from 4 complete trials on). ``command``: the command line that wrote it;
    ``written``: the tuned-hyperparameters file the best trial went into, if any."""
    algo = "" if cfg.algo == "ppo" else f" --algo {cfg.algo}"
    command = command or (
        f"python -m experiments.tune{algo} --variant {cfg.variant} --action-mode {cfg.action_mode}"
        + (" --sensing" if cfg.sensing else "")
    )
    finished = finished_trials(study)
    complete = [t for t in finished if t.state == TrialState.COMPLETE]
    lines = [
        f"# Hyperparameter study `{study.study_name}`",
        "",
        f"Written by `{command}` on {datetime.now(UTC):%Y-%m-%d} from the "
        f'Optuna study in `{cfg.storage_url}` (`optuna.load_study(study_name="{study.study_name}", '
        f"storage=...)`). The search space, objective and pruning: `agents/tune.py`.",
        "",
    ]
    if cfg.note:
        lines += [f"**Note:** {cfg.note}", ""]
    lines += _settings_lines(study, cfg, finished)
    if complete:
        lines += _best_lines(study, cfg, complete, written, algo)
    lines += _trial_lines(cfg, finished, top)
    lines += _importance_lines(study, complete)
    return "\n".join(lines)


def _settings_lines(study: optuna.Study, cfg: TuneConfig, finished: list[FrozenTrial]) -> list[str]:
    """The summary's table of settings."""
    n_trials = len(study.get_trials(deepcopy=False))
    counts = {
        s: sum(t.state == s for t in finished)
        for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
    }
    comparison_budget = int(cfg.base_hyperparams()["n_timesteps"])
    wall = sum(t.user_attrs.get("wall_clock_s", 0.0) for t in finished)
    more = (
        f"; {n_trials - len(finished)} more in the storage (interrupted and run again, or running)"
        if n_trials > len(finished)
        else ""
    )
    return [
        "| setting | value |",
        "|---|---|",
        *([f"| algorithm | `{cfg.algo}` |"] if cfg.algo != "ppo" else []),
        f"| env | `{cfg.env}` {' '.join(cfg.env_kwarg)} |",
        *([f"| interface | through the sensors: {_env_kwarg_flags(cfg).strip()} |"] if cfg.sensing else []),
        f"| budget per trial | {cfg.timesteps:,} env steps ({100 * cfg.timesteps / comparison_budget:.1f} % "
        f"of the comparison's {comparison_budget:,}), {cfg.resolved_n_envs()} sub-envs, training seed {cfg.seed} |",
        f"| objective | {objective_text(cfg.objective)} of the final evaluation ({cfg.n_eval_episodes} episodes, "
        f"seeds 1,000,000+), maximised |",
        f"| evaluations per trial | {cfg.evaluations} (every {cfg.eval_freq:,} steps) and one untrained |",
        f"| sampler | TPE (multivariate, constant liar), {SAMPLER_STARTUP_TRIALS} random trials first, seed {cfg.seed} |",
        f"| pruner | median, from {PRUNER_STARTUP_TRIALS} complete trials on and not before "
        f"evaluation {cfg.warmup_steps} |",
        f"| trials | {len(finished)} finished: {counts[TrialState.COMPLETE]} complete, "
        f"{counts[TrialState.PRUNED]} pruned, {counts[TrialState.FAIL]} failed{more} |",
        f"| training time | {wall:,.0f} s summed over the trials |",
        "",
    ]


def _env_kwarg_flags(cfg: TuneConfig) -> str:
    """`` --env-kwarg ...`` of the sensor interface, for a sensor-only variant or a study through
    the sensors (``''`` for the others)."""
    items = [f"{k}={v!r}" for k, v in cfg.sensor_kwargs.items() if k != "wheel_driver_hz"]
    return " --env-kwarg " + " ".join(f'"{i}"' for i in items) if items else ""


def _best_lines(
    study: optuna.Study, cfg: TuneConfig, complete: list[FrozenTrial], written: Path | None, algo: str
) -> list[str]:
    """The summary's best trial: its value, metrics and the command that trains with it."""
    best = study.best_trial
    overrides = best.user_attrs.get("overrides", {})
    baseline = next((t for t in complete if t.user_attrs.get("baseline")), None)
    versus = (
        f" (the table's own hyperparameters, trial {baseline.number}: {baseline.value:.4g})"
        if baseline
        else ""
    )
    metrics = ", ".join(f"{k} {_fmt(v)}" for k, v in best.user_attrs.get("final_metrics", {}).items())
    return [
        "## Best trial",
        "",
        f"Trial {best.number}: final {objective_text(cfg.objective)} **{best.value:.4g}**{versus}. "
        f"Its final episode metrics (mean absolute): {metrics}.",
        "",
        f"Train with it: `python -m experiments.train{algo} --variant "
        f"{cfg.variant} --action-mode {cfg.action_mode}{_env_kwarg_flags(cfg)} --hyperparams "
        + " ".join(f'"{item}"' for item in as_cli_overrides(overrides))
        + "`",
        "",
        _written_line(written),
        "",
    ]


def _written_line(written: Path | None) -> str:
    """Where the best trial went: the tables' file (merged at import), another file (not merged),
    or nowhere."""
    if written is None:
        return "Not written into `agents/tuned_hyperparams.json` (run with `--write-best` to do so)."
    if is_tables_file(written):
        return f"Written into `{relative_path(written)}` (merged into `agents/config.py`'s tables at import)."
    return (
        f"Written into `{relative_path(written)}`, not the tables' `agents/tuned_hyperparams.json`: "
        "the tables do not use it; train with the overrides above (`--hyperparams`)."
    )


def _trial_lines(cfg: TuneConfig, finished: list[FrozenTrial], top: int) -> list[str]:
    """The summary's table of the best ``top`` trials, and the failed trials' errors."""
    names = list(cfg.space())
    order = {TrialState.COMPLETE: 0, TrialState.PRUNED: 1, TrialState.FAIL: 2}
    ranked = sorted(
        finished, key=lambda t: (order[t.state], -(t.value if t.value is not None else -math.inf))
    )
    lines = [
        f"## Trials (the best {min(top, len(ranked))} of {len(ranked)})",
        "",
        f"Value: the final evaluation's {objective_text(cfg.objective)} (pruned: the last reported one).",
        "",
        "| trial | state | value | steps | wall s | " + " | ".join(names) + " |",
        "|" + "---|" * (5 + len(names)),
    ]
    for t in ranked[:top]:
        state = t.state.name.lower() + (" (table)" if t.user_attrs.get("baseline") else "")
        steps = t.user_attrs.get("timesteps", t.user_attrs.get("timesteps_trained", ""))
        cells = [
            str(t.number), state, _fmt(t.value) if t.value is not None else "-",
            f"{steps:,}" if isinstance(steps, int) else "-", f"{t.user_attrs.get('wall_clock_s', math.nan):.0f}",
            *(_fmt(t.params.get(n, "-")) for n in names),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return [*lines, "", *failed_trial_lines(finished)]


def failed_trial_lines(finished: list[FrozenTrial]) -> list[str]:
    """A summary's line naming the failed trials and their errors, and a blank line (none if no
    trial failed)."""
    failed = [t for t in finished if t.state == TrialState.FAIL]
    if not failed:
        return []
    return ["Failed trials: " + "; ".join(f"{t.number}: {t.user_attrs.get('error')}" for t in failed), ""]


def _importance_lines(study: optuna.Study, complete: list[FrozenTrial]) -> list[str]:
    """The summary's parameter importances (PED-ANOVA), from 4 complete trials on."""
    lines = ["## Parameter importances", ""]
    if len(complete) < 4:
        return [*lines, f"Not computed: {len(complete)} complete trials (4 needed).", ""]
    imp = optuna.importance.get_param_importances(study)  # PED-ANOVA: deterministic, no sklearn
    return [
        *lines,
        "PED-ANOVA (Optuna's default evaluator) on the complete trials: how much each parameter's",
        "distribution among the best 10 % differs from its distribution over all (normalised to 1):",
        "",
        "| parameter | importance |",
        "|---|---|",
        *(f"| {k} | {v:.3f} |" for k, v in imp.items()),
        "",
    ]
