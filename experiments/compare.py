"""The learning comparison: PPO policies (pure and residual) against the report's controllers.

    python -m experiments.compare [--quick] [--out DIR] [--seeds N] [--jobs J] [--ray-address ADDR]
        [--variants V ...] [--action-modes M ...] [--algo {ppo,sac,td3,recurrent_ppo,tqc}]
        [--robot-rewards] [--publish DIR [--model-cap-mb MB]]
    python -m experiments.compare --from-results DIR [--out DIR2]

``--algo`` picks the learners' algorithm (``agents.algorithms``; default ``ppo``). A learner of
another algorithm carries its name after the variant (``pure-sac``, ``pure-sac-md``,
``pure-sac-md-s``); PPO's names are as below.
``--extra-arms sac`` (or ``tqc``, ...) adds one more learner to the ``-md`` group, the pure
variant through the Motor Driver with that algorithm's table (``pure-sac-md``), beside the
``--algo`` learners; opt-in (its cost: ``agents/offpolicy_config.py``). ``--sensor-arms``
adds the sensor group's memory arms (``stack``, ``filter``, ``recurrent``) beside its default
residual on ``force_heading``. ``--quick`` runs every one of these arms unless told otherwise.

1. Trains (or loads, or resumes) every PPO variant through every action mode for ``--seeds``
   training seeds (default 10; ``--quick``: 2) on ``HermiesRandom-v0`` (``agents.config``: the tables per action mode,
   budget per variant), into ``DIR/runs/{name}/seed{S}``; a finished run there is loaded, not
   retrained. A learner's name is its variant (``pure``, ``residual-independent``,
   ``residual-force``) for torque actions and the variant with ``-md`` for
   ``action_mode="motor_driver"`` (the Wheel Driver's setpoints at 20 Hz to the 100 Hz Motor
   Driver, the report's interface).
2. Evaluates them and the classical controllers on the sets of :mod:`agents.comparison`
   (Table 3, held-out randomised conditions, stress): ``independent`` and ``force`` through
   torque actions every 10 ms, and ``independent-md`` and ``force-md`` through the
   motor-driver interface the ``-md`` learners use, so that learner and controller command
   the same thing. ``--controllers NAME ...`` picks the classical arms from
   :mod:`controllers.registry` (default its ``compared`` ones: ``independent``, ``force`` and,
   in the sensor group, ``force_heading``); a controller registered from outside the package
   runs when named there (from a script that registers it, then calls :func:`main`).
3. Writes into ``DIR``: ``comparison.json`` (one object per policy, set and metric:
   ``policy``, ``set``, ``metric``, ``iqm``, ``ci_low``, ``ci_high``, ``n``, and ``mean``,
   ``cvar10`` with their ``_ci_low``/``_ci_high``), ``comparison.csv``, ``paired.json`` (the paired
   comparisons behind the verdicts and against ``force-md`` and ``force_heading-md-s``:
   ``agents.comparison.paired_rows``), ``conditions.json`` (Table 3 condition by condition over
   the runs), ``comparison.md`` (tables, who wins where and the paired tables, README-ready),
   ``episodes.csv`` (every episode's metrics), ``training.json`` (the runs, their validation
   curves, the reward used: ``reward``), ``profiles.json`` (the performance profiles with their
   bands), ``trajectories.json`` (the example paths), ``requirements-lock.txt`` (the installed
   distributions, ``pip install -r``), and the figures ``iqm.png``,
   ``mean.png`` and ``cvar10.png`` (bars with 95 % CIs per metric), ``performance_profiles.png`` (per error and set, the fraction of
   runs x conditions with an absolute error at most tau, with 95 % bands),
   ``learning_curves.png`` (validation reward: the mean over seeds with a 95 % bootstrap band,
   against steps and against wall-clock time, with the classical controllers' on the same seeds) and ``trajectories.png`` (one example path per policy).

Statistics (``agents.stats``): the interquartile mean, the mean and the mean of the worst 10 %
over seeds x conditions, each with a 95 % two-stage bootstrap interval (whole training runs and
whole conditions resampled); verdicts from paired differences on the shared conditions with
rliable's probability of improvement and a Bonferroni level; rliable's performance profiles of
the errors. Signed errors enter as absolute values. ``--quick`` (2 seeds, a few
thousand steps, small sets, every arm: the opt-in memory arms and SAC too) finishes within 10
minutes and writes every file; its numbers only show that the pipeline works.

``--robot-rewards`` trains every learner on the reward terms the robot could compute (the
privileged terms of ``hermies_env.REWARD_TABLE``, ``slip``, weighted 0); ``comparison.md``'s
``Reward`` section and ``training.json`` say which reward was used and which privileged terms
were on. ``--publish DIR`` copies a finished run's files (``agents.results.publish``: the data
files and figures above, each run's ``config.json`` with its library versions and
``evaluations.npz``, and the models up to ``--model-cap-mb``; ``manifest.json`` lists what was
copied and left out), e.g. into ``docs/results``. ``--from-results DIR`` rebuilds
``comparison.md``, ``comparison.csv`` and every figure from those files alone, without running
an episode or redrawing a bootstrap: the same ``comparison.md`` byte for byte.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tyro

from agents.algorithms import get_algorithm
from agents.comparison import (
    METRICS,
    PROFILE_METRICS,
    EvalSet,
    Scores,
    classical_validation_rewards,
    comparison_rows,
    condition_rows,
    episode_rows,
    error_profile,
    evaluate_on_set,
    evaluation_sets,
    markdown_report,
    paired_rows,
    profile_thresholds,
)
from agents.config import (
    BUDGET_NOTE,
    CONTROLLERS_KEY,
    MOTOR_DRIVER_INTERFACE,
    SENSOR_INTERFACE,
    SENSOR_ONLY_VARIANTS,
    TUNED_HYPERPARAMS,
    VARIANTS,
    TrainConfig,
    entry_applies,
    hyperparams_for,
    parse_overrides,
    privileged_terms,
    sensing_entry,
    tuned_controller_kwargs,
)
from agents.evaluation import run_episode
from agents.io import save_figure_atomic, write_csv_atomic, write_json_atomic, write_text_atomic
from agents.parallel import run_trials
from agents.registry import policy_env_kwargs
from agents.results import load_results, publish, write_lockfile
from agents.schedule import Estimate, Progress, estimate_lines, expected_time, load_costs
from controllers import controller_class, controller_info, controller_names

TRAIN_ENV = "HermiesRandom-v0"

# MOTOR_DRIVER_INTERFACE (``-md``) and SENSOR_INTERFACE (the sensor group's, ``-md-s``: a gyro, pose
# fixes at 2 Hz and a steering correction of up to 0.05 rad) are agents.config's, imported above:
# the tuning of force_heading's gains (agents.gains) runs through the same interface.

#: The learners of the sensor group (a residual learner would need its base controller to read
#: the sensors' observation layout; the classical competitor there is ``force_heading``).
SENSOR_VARIANTS = ("pure",)
#: The sensor group's memory and residual arms (``agents.config.SENSOR_ONLY_VARIANTS``), by the
#: name given to ``--sensor-arms``: ``(variant, algo)``. The residual on ``force_heading``, the
#: pure learner on the last 10 observations and on the pose filter's estimate, and RecurrentPPO's
#: LSTM policy (opt-in: a fifth of ``pure-md-s``'s training speed, ten seeds of it an hour of the
#: 2-core machine; not in :data:`DEFAULT_SENSOR_ARMS`), and the residual on ``force_heading``
#: through the asymmetric actor-critic (``residual-force_heading-asym-md-s``: its critic reads
#: the privileged pose error and its reward grades the true pose; opt-in, docs/residual_asym/).
SENSOR_ARMS: dict[str, tuple[str, str]] = {
    "residual-force_heading": ("residual-force_heading", "ppo"),
    "stack": ("stack", "ppo"),
    "filter": ("filter", "ppo"),
    "recurrent": ("pure", "recurrent_ppo"),
    "residual-asym": ("residual-force_heading", "asym"),
}
#: The residual on ``force_heading`` runs by default (wide table, 150k steps: as cheap per step
#: as the other residuals); the memory arms are opt-in (``--sensor-arms stack filter recurrent``):
#: at 1M steps each, ten seeds of them would double the default run.
DEFAULT_SENSOR_ARMS: tuple[str, ...] = ("residual-force_heading",)
#: ``--quick`` checks the whole pipeline, so by default it runs every opt-in arm too: every
#: :data:`SENSOR_ARMS` entry and these ``--extra-arms`` (``--sensor-arms``/``--extra-arms`` with no
#: names: none).
QUICK_EXTRA_ARMS: tuple[str, ...] = ("sac",)


@dataclass(frozen=True)
class Entry:
    """One compared policy: a classical controller or a PPO learner, and its interface."""

    name: str
    """Its name in the tables (and, for a learner, its run directories)."""
    action_mode: str
    controller: str | None = None
    """The classical controller (:data:`controllers.CONTROLLERS`), or None for a learner."""
    variant: str | None = None
    """The learner's variant, or None for a classical controller."""
    algo: str = "ppo"
    """The learner's algorithm (:data:`agents.algorithms.ALGORITHMS`)."""
    sensing: bool = False
    """In the sensor group: :data:`SENSOR_INTERFACE` (gyro, pose fixes, steering correction)."""

    @property
    def interface(self) -> dict[str, Any]:
        """The env kwargs of its observations and actions (added to every evaluation condition)."""
        if self.sensing:
            return dict(SENSOR_INTERFACE)
        return dict(MOTOR_DRIVER_INTERFACE) if self.action_mode == "motor_driver" else {}

    @property
    def sensor_kwargs(self) -> dict[str, Any]:
        """Its interface's env kwargs beyond its action mode's (the sensor group's sensors)."""
        return (
            {k: v for k, v in SENSOR_INTERFACE.items() if k not in MOTOR_DRIVER_INTERFACE}
            if self.sensing
            else {}
        )

    @property
    def learner(self) -> bool:
        return self.variant is not None


def _suffix(action_mode: str) -> str:
    return "-md" if action_mode == "motor_driver" else ""


def _classical(cfg: CompareConfig, sensors: bool) -> tuple[str, ...]:
    """The classical arms of ``cfg`` (its ``controllers``, default the registry's compared ones)
    that read the sensors (``sensors=True``: the sensor group's) or not (each action mode's)."""
    names = controller_names(compared=True) if cfg.controllers is None else cfg.controllers
    return tuple(c for c in names if controller_info(c).sensors == sensors)


def _learner(variant: str, algo: str) -> str:
    """A learner's name before its interface suffix: the variant, and the algorithm unless PPO."""
    return variant if algo == "ppo" else f"{variant}-{algo}"


def entries(cfg: CompareConfig) -> list[Entry]:
    """Every compared policy, in the order of the tables: per action mode, the classical
    controllers, then the learners; then the sensor group (``--sensor-group``)."""
    out = []
    for mode in cfg.action_modes:
        out += [Entry(f"{c}{_suffix(mode)}", mode, controller=c) for c in _classical(cfg, False)]
        if mode not in cfg.learner_action_modes:
            continue
        out += [
            Entry(f"{_learner(v, cfg.algo)}{_suffix(mode)}", mode, variant=v, algo=cfg.algo)
            for v in cfg.variants
        ]
        if mode == "motor_driver" and cfg.asymmetric and cfg.algo == "ppo" and "pure" in cfg.variants:
            out.append(Entry("pure-asym-md", mode, variant="pure", algo="asym"))
        if mode == "motor_driver":  # the other algorithm families' arms (--extra-arms)
            out += [
                Entry(f"pure-{a}-md", mode, variant="pure", algo=a) for a in _extra_arms(cfg) if a != cfg.algo
            ]
    if cfg.sensor_group:
        out += [Entry(f"{c}-md-s", "motor_driver", controller=c, sensing=True) for c in _classical(cfg, True)]
        out += [
            Entry(f"{_learner(v, cfg.algo)}-md-s", "motor_driver", variant=v, algo=cfg.algo, sensing=True)
            for v in cfg.variants
            if v in SENSOR_VARIANTS
        ]
        arms = [SENSOR_ARMS[a] for a in _sensor_arms(cfg)]  # also for an unresolved config
        names = {e.name for e in out}
        out += [
            Entry(f"{_learner(v, a)}-md-s", "motor_driver", variant=v, algo=a, sensing=True)
            for v, a in arms
            if f"{_learner(v, a)}-md-s" not in names
        ]
    return out


#: Training seeds per learner by default (safe-control-gym's figure scripts use 10): the
#: two-stage bootstrap's intervals need the seed-to-seed spread (``agents.stats``).
DEFAULT_SEEDS = 10


@dataclass
class CompareConfig:
    """Settings of ``python -m experiments.compare`` (defaults: the full run, 10 training seeds)."""

    quick: bool = False
    """Smoke-test size: 2 seeds, a few thousand steps per run, small sets (< 10 min)."""
    out: Path | None = None
    """Output directory; default results/compare (results/compare_quick with --quick)."""
    seeds: int | None = None
    """Training seeds per variant (0 .. N-1); default 10 (:data:`DEFAULT_SEEDS`; 2 with --quick)."""
    variants: tuple[Literal["pure", "residual-independent", "residual-force"], ...] = VARIANTS  # type: ignore[assignment]
    """PPO variants to train and compare."""
    action_modes: tuple[Literal["torque", "motor_driver"], ...] = ("torque", "motor_driver")
    """Action interfaces: each gets its classical controllers and every variant (``-md``: motor_driver)."""
    learner_action_modes: tuple[Literal["torque", "motor_driver"], ...] = ("motor_driver",)
    """The action interfaces (of ``action_modes``) whose learners are trained and compared; default
    the Motor Driver only: with the same recipe the torque interface fails to drive in 2 of 10
    seeds where the Motor Driver fails in none (the README's controlled comparison,
    ``experiments.interface``), and its 100 Hz validation and evaluation cost as much as every
    ``-md`` learner together. ``torque motor_driver``: the torque learners too, as before."""
    sensor_group: bool = True
    """The sensor group (``-md-s``): ``force_heading`` and the pure learner through the motor-driver
    interface with a gyro, pose fixes and the steering correction (:data:`SENSOR_INTERFACE`)."""
    controllers: tuple[str, ...] | None = None
    """The classical arms, by their names in :mod:`controllers.registry` (one registered from
    outside the package too); default the registry's ``compared`` ones: ``independent``, ``force``
    (each action mode) and ``force_heading`` (the sensor group). One that reads the sensors runs
    in the sensor group, the others through each action mode, in the order given."""
    timesteps: int | None = None
    """Override every variant's budget (environment steps per run)."""
    held_out: int | None = None
    """Held-out randomised conditions; default 50 (6 with --quick)."""
    stress: int | None = None
    """Conditions per stress set; default 15 (3 with --quick)."""
    jobs: int | None = None
    """Training runs and evaluations at a time, as Ray tasks (``agents.parallel``; 1: one after
    another in this process, without Ray); default min(2, CPU count). Same results either way."""
    ray_address: str | None = None
    """Run the tasks on the Ray cluster at this address (``auto``: the one ``ray start`` runs
    here); default a local Ray on this machine's cores."""
    vec: Literal["native", "dummy", "subproc"] | None = None
    """Training vector env; default native when hermies_env.vector is available."""
    eval_envs: int = 64
    """Episodes evaluated at once (sub-envs of the evaluation vector env; 64: a set's conditions
    in one batch)."""
    bootstrap_reps: int | None = None
    """Bootstrap replicates; default 10,000 (2,000 with --quick)."""
    progress_bar: bool = True
    """SB3's progress bar during training."""
    hyperparams: tuple[str, ...] = ()
    """Hyperparameter overrides for every learner's table, as ``experiments.train --hyperparams``
    takes them (``KEY:VALUE``, Python literals: ``"n_epochs:5"``, ``"env_wrapper:[...]"``,
    ``"env_kwargs:{'reward_weights': {...}}"``); recorded in each run's ``config.json``, and a run
    directory made with others is refused."""
    train_overrides: dict[str, Any] = field(default_factory=dict)
    """(library use) extra TrainConfig fields for every run."""
    algo: str = "ppo"
    """The learners' algorithm (``agents.algorithms``: ppo, sac, td3, recurrent_ppo, tqc)."""
    robot_rewards: bool = False
    """Train every learner on the robot-computable reward terms only (``TrainConfig.robot_rewards``:
    the privileged terms of ``hermies_env.REWARD_TABLE`` weighted 0); comparison.md/training.json
    name the reward used."""
    from_results: Path | None = None
    """Rebuild comparison.md, comparison.csv and every figure from the results recorded in this
    directory (a run's ``--out``, or ``docs/results``), into ``--out`` (default: that directory);
    no episode is run, no bootstrap redrawn."""
    publish: Path | None = None
    """After the run (or with ``--from-results DIR``: of that finished run, without running it
    again), copy its results, figures, run records, lockfile and the models that fit
    ``--model-cap-mb`` into this directory (``agents.results.publish``; e.g. docs/results)."""
    model_cap_mb: float = 5.0
    """``--publish``: the cap on the copied models' total size, MB (seed 0 of every learner first)."""
    extra_arms: tuple[str, ...] | None = None
    """More learner arms in the ``-md`` group, one per algorithm named (``sac`` adds ``pure-sac-md``:
    the pure variant through the Motor Driver with that algorithm's table, beside the ``--algo``
    learners); opt-in (their cost: agents/offpolicy_config.py): default none, and with ``--quick``
    :data:`QUICK_EXTRA_ARMS` (``sac``, when ``variants`` holds ``pure``); ``--extra-arms`` with no
    names: none."""
    asymmetric: bool = True
    """The asymmetric actor-critic PPO learner ``pure-asym-md`` in the ``-md`` group, with ``--algo
    ppo`` and the pure variant (``agents.asymmetric``: its critic also reads the privileged pose
    error and its reward grades the true pose; the deployed actor reads only the robot's values)."""
    sensor_arms: (
        tuple[Literal["residual-force_heading", "stack", "filter", "recurrent", "residual-asym"], ...] | None
    ) = None
    """The sensor group's memory and residual arms (:data:`SENSOR_ARMS`: ``residual-force_heading-md-s``,
    ``stack-md-s``, ``filter-md-s``, ``pure-recurrent_ppo-md-s``, ``residual-force_heading-asym-md-s``);
    default :data:`DEFAULT_SENSOR_ARMS` (``residual-force_heading``, when ``variants`` holds a
    residual and ``algo`` is ppo), and with ``--quick`` all five (the residuals as before);
    ``--sensor-arms`` with no names: none."""

    def resolved(self) -> CompareConfig:
        q = self.quick
        arms = controller_names(compared=True) if self.controllers is None else self.controllers
        parse_overrides(self.hyperparams)  # ValueError naming an override that does not parse
        return CompareConfig(
            quick=q,
            out=self.out or Path("results") / ("compare_quick" if q else "compare"),
            seeds=self.seeds or (2 if q else DEFAULT_SEEDS),
            variants=tuple(self.variants),
            action_modes=tuple(self.action_modes),
            learner_action_modes=_learner_action_modes(self),
            sensor_group=self.sensor_group,
            controllers=tuple(map(_controller_name, arms)),
            timesteps=self.timesteps or (QUICK_TIMESTEPS if q else None),
            held_out=self.held_out or (6 if q else 50),
            stress=self.stress or (3 if q else 15),
            jobs=self.jobs or min(2, os.cpu_count() or 1),
            ray_address=self.ray_address,
            vec=self.vec,
            eval_envs=self.eval_envs,
            bootstrap_reps=self.bootstrap_reps or (2_000 if q else 10_000),
            progress_bar=self.progress_bar,
            hyperparams=tuple(self.hyperparams),
            train_overrides=dict(self.train_overrides),
            algo=self.algo,
            robot_rewards=self.robot_rewards,
            publish=self.publish,
            model_cap_mb=self.model_cap_mb,
            extra_arms=_extra_arms(self),
            asymmetric=self.asymmetric,
            sensor_arms=_sensor_arms(self),
        )


def _learner_action_modes(cfg: CompareConfig) -> tuple[str, ...]:
    """``cfg.learner_action_modes`` checked against the action modes it may choose from."""
    modes = tuple(cfg.learner_action_modes)
    unknown = [m for m in modes if m not in ("torque", "motor_driver")]
    if unknown:
        raise ValueError(f"learner_action_modes holds {unknown}; allowed: ['torque', 'motor_driver']")
    return modes


def _algorithm_name(name: str) -> str:
    get_algorithm(name)  # raises the ValueError naming the registered ones
    return name


def _extra_arms(cfg: CompareConfig) -> tuple[str, ...]:
    """``cfg.extra_arms`` checked, or its default (none; :data:`QUICK_EXTRA_ARMS` with ``quick``)."""
    if cfg.extra_arms is None:  # the extra arms are pure learners
        return QUICK_EXTRA_ARMS if cfg.quick and "pure" in cfg.variants else ()
    return tuple(map(_algorithm_name, cfg.extra_arms))


def _sensor_arms(cfg: CompareConfig) -> tuple[str, ...]:
    """``cfg.sensor_arms`` checked, or its default (:data:`DEFAULT_SENSOR_ARMS`, every
    :data:`SENSOR_ARMS` entry with ``quick``; the residual on ``force_heading`` only when
    ``cfg.variants`` holds a residual variant, as the other groups' residuals, the memory arms
    only when it holds ``pure``, and only when the learners are PPO's)."""
    if cfg.sensor_arms is None:
        if cfg.algo != "ppo":  # the sensor arms are PPO's
            return ()
        residuals = any(v.startswith("residual") for v in cfg.variants)
        default = tuple(SENSOR_ARMS) if cfg.quick else DEFAULT_SENSOR_ARMS
        wanted = {
            v: residuals if v.startswith("residual") else "pure" in cfg.variants
            for v, _ in SENSOR_ARMS.values()
        }
        return tuple(a for a in default if wanted[SENSOR_ARMS[a][0]])
    unknown = [a for a in cfg.sensor_arms if a not in SENSOR_ARMS]
    if unknown:
        raise ValueError(f"sensor_arms holds {unknown}; allowed: {list(SENSOR_ARMS)}")
    return tuple(cfg.sensor_arms)


def _controller_name(name: str) -> str:
    controller_class(name)  # raises the ValueError naming the registered ones
    return name


#: --quick: steps per run, and the hyperparameter changes that let PPO update a few times in them.
QUICK_TIMESTEPS = 6_144
QUICK_HYPERPARAMS = ("n_steps:256", "batch_size:256", "n_epochs:5")
#: --quick's hyperparameter changes per algorithm (PPO's above; off-policy: updates from the
#: 512th step on, a small buffer, and 4 gradient steps per vector step of the 4 sub-envs, an
#: update-to-data ratio of 1: SAC's tuned table takes 32 a vector step, which at 4 sub-envs
#: would be 8 per transition and 4 minutes of the smoke test).
_QUICK_OFFPOLICY = ("learning_starts:512", "batch_size:64", "buffer_size:20000", "gradient_steps:4")
QUICK_HYPERPARAMS_BY_ALGO: dict[str, tuple[str, ...]] = {
    "ppo": QUICK_HYPERPARAMS,
    "recurrent_ppo": QUICK_HYPERPARAMS,
    "asym": QUICK_HYPERPARAMS,
    "sac": _QUICK_OFFPOLICY,
    "td3": _QUICK_OFFPOLICY,
    "tqc": _QUICK_OFFPOLICY,
}
QUICK_N_ENVS = 4
#: Validations during a training run after the untrained one (every budget / 4 steps): a
#: validation costs 2-6 s here whatever the budget (5 episodes of up to 40 s, the 100 Hz ones
#: dearest), a large share of the short runs of the 10-seed default (agents/arm_costs.json).
VALIDATIONS_PER_RUN = 4
QUICK_BUDGET_NOTE = "`--quick`: a smoke test of the pipeline, far too short to learn anything."


def _policy_names(cfg: CompareConfig) -> list[str]:
    """Every compared policy's name, in the order of the tables."""
    return [e.name for e in entries(cfg)]


# ------------------------------------------------------------------------ training
def train_configs(cfg: CompareConfig) -> list[tuple[Entry, TrainConfig]]:
    out = []
    for e in (e for e in entries(cfg) if e.learner):
        for seed in range(cfg.seeds):
            hp = hyperparams_for(
                e.variant, TRAIN_ENV, action_mode=e.action_mode, algo=e.algo, sensing=e.sensing
            )
            # the budget: --timesteps, else an n_timesteps of --hyperparams, else the table's
            budget = cfg.timesteps or int(
                parse_overrides(cfg.hyperparams).get("n_timesteps", hp["n_timesteps"])
            )
            extra: dict[str, Any] = {
                "n_eval_episodes": 5 if not cfg.quick else 2,
                "eval_freq": max(budget // VALIDATIONS_PER_RUN, 1),
                "checkpoint_freq": max(budget // 5, 1),
            }
            if cfg.quick:
                extra.update(
                    hyperparams=QUICK_HYPERPARAMS_BY_ALGO.get(e.algo, ()),
                    n_envs=QUICK_N_ENVS,
                    eval_freq=max(budget // 3, 1),
                )
            if cfg.hyperparams:  # after --quick's, so that they win
                extra["hyperparams"] = (*extra.get("hyperparams", ()), *cfg.hyperparams)
            if e.sensing:
                extra["env_kwargs"] = e.sensor_kwargs
            if cfg.robot_rewards:
                extra["robot_rewards"] = True
            extra.update(cfg.train_overrides)
            out.append((e, TrainConfig(
                variant=e.variant, action_mode=e.action_mode, env=TRAIN_ENV, timesteps=budget, seed=seed, algo=e.algo,
                out=Path(cfg.out) / "runs" / e.name / f"seed{seed}", vec=cfg.vec, resume=True,
                progress_bar=cfg.progress_bar and cfg.jobs == 1, **extra,
            )))  # fmt: skip
    return out


def reward_record(cfg: CompareConfig) -> dict[str, Any]:
    """Which reward the learners trained on (``training.json``'s ``reward``): ``robot_rewards`` and,
    per learner, the privileged reward terms that were on (none with ``--robot-rewards``)."""
    on: dict[str, list[str]] = {}
    for e, tc in train_configs(cfg)[:: max(cfg.seeds, 1)]:
        hp = tc.resolved_hyperparams()
        weights = tc.env_kwargs.get("reward_weights", hp.get("env_kwargs", {}).get("reward_weights"))
        on[e.name] = [] if tc.robot_rewards else privileged_terms(weights)
    return {"robot_rewards": cfg.robot_rewards, "privileged_terms_on": on}


def reward_markdown(record: dict[str, Any] | None) -> str:
    """The ``## Reward`` section of comparison.md from :func:`reward_record` ('' for an older run)."""
    if record is None:
        return ""
    if record["robot_rewards"]:
        text = ("The learners trained on the robot-computable reward terms only (`--robot-rewards`: "
                "every privileged term of `hermies_env.REWARD_TABLE` weighted 0).")  # fmt: skip
    else:
        used = sorted({t for terms in record["privileged_terms_on"].values() for t in terms})
        text = ("The learners trained on the full reward, privileged terms included (the robot cannot "
                f"compute them): {', '.join(f'`{t}`' for t in used) or 'none'}; "
                "`--robot-rewards` trains without them.")  # fmt: skip
        text += "".join(
            f"\n- `{p}`: {', '.join(t) or 'none'}" for p, t in record["privileged_terms_on"].items()
        )
    return "\n## Reward\n\n" + text + "\n"


def tuning_record(cfg: CompareConfig) -> dict[str, Any]:
    """Where each compared policy's table or gains came from (``training.json``'s ``tuning``): per
    policy ``learner`` and the study entry of ``agents/tuned_hyperparams.json`` it ran with (study,
    trial, value, trials, steps per trial, date; none of these for a table or gains as written);
    ``shared_with`` names the arm whose table a learner through the sensors trains with when it has
    no entry of its own there (``agents.config.SENSING_KEY``) or that entry lost its confirmation
    (``pure-md-s``: ``pure-md``'s)."""
    tuned = TUNED_HYPERPARAMS
    keys = ("study", "trial", "value", "n_trials", "timesteps_per_trial", "n_eval_episodes", "date")
    out: dict[str, Any] = {}
    for e in entries(cfg):
        shares = e.learner and e.sensing and e.variant not in SENSOR_ONLY_VARIANTS
        own = sensing_entry(e.variant, e.action_mode, e.algo, tuned) if shares else None
        if own is not None:
            entry = own
            shares = not entry_applies(own)
        elif e.learner:
            where = tuned if e.algo == "ppo" else tuned.get(e.algo, {})
            entry = where.get(e.variant, {}).get(e.action_mode)
        else:
            entry = tuned.get(CONTROLLERS_KEY, {}).get(e.controller)
        record = {"learner": e.learner, **{k: entry[k] for k in keys if k in (entry or {})}}
        if entry is not None and "confirmation" in entry:  # agents.confirm: the final-budget test
            c = entry["confirmation"]
            record["confirmation"] = {
                "kept": c["kept"], "timesteps": c["timesteps"], "seeds": c["seeds"],
                "table_mean": c["table"]["mean"], "tuned_mean": c["tuned"]["mean"],
            }  # fmt: skip
        if not e.learner:
            record["controller"] = e.controller
        if entry is not None and shares:
            record["shared_with"] = e.name[: -len("-s")]  # the same table through the encoders
        out[e.name] = record
    return out


def tuning_markdown(record: dict[str, Any] | None) -> str:
    """The ``## Tuning`` section of comparison.md from :func:`tuning_record` ('' for an older run)."""
    if record is None:
        return ""
    lines = [
        "",
        "## Tuning",
        "",
        "The table or gains each policy ran with: an Optuna study's best trial, scored on the validation "
        "seeds (1,000,000+) only, from `agents/tuned_hyperparams.json` (the studies: `docs/tuning/`), "
        "or as written. A learner's best trial was then confirmed at the final budget against the table "
        "as written (`agents/confirm.py`: mean final validation reward over the seeds shown); where the "
        "table won, the policy ran with the table.",
        "",
        "| policy | source | trials | steps per trial | confirmation: table / tuned (steps, seeds) |",
        "|---|---|---|---|---|",
    ]
    for name, r in record.items():
        c = r.get("confirmation")
        confirmation = (
            f"{c['table_mean']:.4g} / {c['tuned_mean']:.4g} ({c['timesteps']:,}, {len(c['seeds'])}): "
            f"kept the {c['kept']}"
            if c
            else "-"
        )
        if "study" not in r:
            report = r.get("controller") in ("force", "independent")
            source = (
                "the table as written" if r["learner"] else "the report's gains" if report else "its defaults"
            )
            lines.append(f"| `{name}` | {source} | - | - | - |")
            continue
        shared = f" (the table of `{r['shared_with']}`)" if "shared_with" in r else ""
        steps = f"{r['timesteps_per_trial']:,}" if "timesteps_per_trial" in r else "-"
        source = f"study `{r['study']}`, trial {r['trial']}{shared}"
        if c and c["kept"] == "table":
            of = f", `{r['shared_with']}`'s" if "shared_with" in r else ""
            source = (
                f"the table as written{of} (study `{r['study']}`'s trial {r['trial']} lost its confirmation)"
            )
        lines.append(f"| `{name}` | {source} | {r.get('n_trials', '-')} | {steps} | {confirmation} |")
    return "\n".join(lines) + "\n"


def _check_existing(tc: TrainConfig) -> None:
    """Refuse to resume a run directory made with other hyperparameters (e.g. a --quick run)."""
    path = tc.model_dir() / "config.json"
    if not path.is_file():
        return
    saved = json.loads(path.read_text())
    wanted = tc.resolved_hyperparams()
    if json.loads(json.dumps(saved.get("hyperparams"))) != json.loads(json.dumps(wanted)):
        raise ValueError(
            f"{tc.model_dir()} holds a run with other hyperparameters (a --quick run?): use another --out"
        )


def _train_one(task: tuple[str, TrainConfig]) -> dict[str, Any]:
    from agents.training import train

    name, tc = task
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    r = train(tc)
    return {
        "policy": name, "variant": r.variant, "action_mode": tc.action_mode, "seed": r.seed,
        "model_dir": str(r.model_dir), "timesteps": r.timesteps, "wall_clock_s": r.wall_clock_s,
        "eval_wall_clock_s": r.eval_wall_clock_s, "steps_per_s": r.steps_per_s, "skipped": r.skipped,
        "resumed": r.resumed, **({"algo": tc.algo} if tc.algo != "ppo" else {}),
    }  # fmt: skip


def train_all(cfg: CompareConfig) -> list[dict[str, Any]]:
    configs = [(e.name, tc) for e, tc in train_configs(cfg)]
    for _, tc in configs:
        _check_existing(tc)
    costs = load_costs()
    if cfg.jobs <= 1 and cfg.ray_address is None:
        progress = Progress("train", train_costs(configs, costs))
        results = []
        for name, tc in configs:
            print(f"[train] {name} seed {tc.seed} ({tc.timesteps} steps) -> {tc.model_dir()}", flush=True)
            results.append(_train_one((name, tc)))
            print(progress.line(len(results) - 1, f"{name} seed {tc.seed}"), flush=True)
        return results
    # the longest first, so that the last runs end together
    expected_s = train_costs(configs, costs)
    order = sorted(range(len(configs)), key=lambda i: (-expected_s[i], i))
    ordered_configs = [configs[i] for i in order]
    progress = Progress("train", [expected_s[i] for i in order], cfg.jobs)

    def report(k: int, r: dict[str, Any]) -> None:
        print(progress.line(k, f"{r['policy']} seed {r['seed']}"), flush=True)

    ordered = run_trials(_train_one, ordered_configs, jobs=cfg.jobs, ray_address=cfg.ray_address,
                         cpus_per_task=_cpus_per_task(cfg), on_result=report)  # fmt: skip
    done = dict(zip(order, ordered, strict=True))
    return [done[i] for i in range(len(configs))]


def _run_cost(name: str, tc: TrainConfig) -> tuple[str, int, int]:
    """A training run as :func:`agents.schedule.expected_time` takes it: arm, steps, validations."""
    validations = tc.timesteps // tc.eval_freq + 1 if tc.n_eval_episodes and tc.eval_freq else 0
    return name, tc.timesteps, validations


def _train_cost(config: tuple[str, TrainConfig], costs: dict[str, Any]) -> float:
    """The expected seconds of one training run alone (agents.schedule's cost table)."""
    return expected_time([_run_cost(*config)], [], 1, costs).train_s


def train_costs(configs: list[tuple[str, TrainConfig]], costs: dict[str, Any]) -> list[float]:
    """Each run's expected seconds for the progress line's ETA: 0 for a run already finished in
    its directory (it is loaded, not trained), as :func:`expected` counts it."""
    from agents.training import is_finished

    return [0.0 if is_finished(tc.model_dir(), tc.timesteps) else _train_cost((name, tc), costs)
            for name, tc in configs]  # fmt: skip


def _cpus_per_task(cfg: CompareConfig) -> float:
    """CPUs each Ray task reserves: a local Ray's cores shared by the jobs (each run's vector env
    steps on that many threads); on a cluster, one per task."""
    if cfg.ray_address is not None:
        return 1.0
    return float(max(1, (os.cpu_count() or 1) // cfg.jobs))


def expected(cfg: CompareConfig, sets: list[EvalSet]) -> Estimate:
    """The comparison's expected wall-clock time (agents.schedule) before it starts: its training
    runs and evaluation tasks at ``cfg.jobs`` (runs already finished in ``cfg.out`` cost nothing)."""
    from agents.training import is_finished

    train = [(e.name, 0, 0) if is_finished(tc.model_dir(), tc.timesteps) else _run_cost(e.name, tc)
             for e, tc in train_configs(cfg)]  # fmt: skip
    evaluations = [(e.name, s.size) for s in sets for e in entries(cfg) if not e.learner]
    evaluations += [(e.name, s.size) for s in sets for e, _ in train_configs(cfg)]
    return expected_time(train, evaluations, cfg.jobs, load_costs())


# ---------------------------------------------------------------------- evaluation
def _policy_factory(controller: str | None, model_dir: str | None):
    if model_dir is None:
        cls, kwargs = controller_class(controller), tuned_controller_kwargs(controller)
        return lambda env: cls.from_env(env, **kwargs)  # the tuned gains of agents/tuned_hyperparams.json

    def make(env):
        from agents.training import load_policy

        return load_policy(model_dir, env)

    return make


def _run_interface(e: Entry, model_dir: str | None) -> dict[str, Any]:
    """The env kwargs ``e`` acts through: its interface, and for a trained model the registered
    observation blocks it was trained on (``observation_blocks`` of its training env)."""
    blocks = policy_env_kwargs(model_dir).get("observation_blocks") if model_dir else None
    return {**e.interface, "observation_blocks": tuple(blocks)} if blocks else e.interface


def _evaluate_one(
    task: tuple[str, str | None, int, str | None, dict[str, Any], EvalSet, int, bool | None],
) -> tuple[str, int, str, list | None]:
    name, controller, run, model_dir, interface, eval_set, n_envs, native = task
    import torch

    torch.set_num_threads(1)
    make = _policy_factory(controller, model_dir)
    episodes = evaluate_on_set(make, eval_set, n_envs=n_envs, native=native, interface=interface)
    return name, run, eval_set.name, episodes


#: The evaluation's progress line every this many tasks (there are hundreds).
_EVAL_REPORT_EVERY = 20


def evaluate_all(
    cfg: CompareConfig, runs: list[dict[str, Any]], sets: list[EvalSet]
) -> dict[tuple[str, str], Scores]:
    native = None if cfg.vec is None else cfg.vec == "native"
    by_name = {e.name: e for e in entries(cfg)}
    tasks = []
    for s in sets:
        for e in by_name.values():
            if not e.learner:
                tasks.append((e.name, e.controller, 0, None, e.interface, s, cfg.eval_envs, native))
        for r in runs:
            e = by_name[r["policy"]]
            interface = _run_interface(e, r["model_dir"])
            tasks.append((e.name, None, r["seed"], r["model_dir"], interface, s, cfg.eval_envs, native))
    costs = load_costs()
    serial = cfg.jobs <= 1 and cfg.ray_address is None
    expected_s = [expected_time([], [(t[0], t[5].size)], 1, costs).eval_s for t in tasks]
    progress = Progress("eval", expected_s, 1 if serial else cfg.jobs)

    def report(k: int, _: Any) -> None:  # a progress line every _EVAL_REPORT_EVERY tasks
        progress.done.add(k)
        if len(progress.done) % _EVAL_REPORT_EVERY == 0 or len(progress.done) == len(tasks):
            print(progress.line(k), flush=True)

    if serial:
        results = []
        for k, t in enumerate(tasks):
            t0 = time.perf_counter()
            results.append(_evaluate_one(t))
            print(f"[eval] {t[0]} run {t[2]} on {t[5].name}: {time.perf_counter() - t0:.1f} s", flush=True)
            report(k, results[-1])
    else:
        results = run_trials(
            _evaluate_one, tasks, jobs=cfg.jobs, ray_address=cfg.ray_address, on_result=report
        )
    grouped: dict[tuple[str, str], list] = {}
    for name, run, set_name, episodes in results:
        grouped.setdefault((name, set_name), []).append((run, episodes))
    return {
        key: Scores.from_runs(key[0], key[1], sorted(v, key=lambda x: x[0])) for key, v in grouped.items()
    }


# ------------------------------------------------------------------------- figures
#: The figures of the aggregates: file stem, row keys (point, low, high) and the title's name.
AGGREGATE_FIGURES = {
    "iqm": (("iqm", "ci_low", "ci_high"), "IQM"),
    "mean": (("mean", "mean_ci_low", "mean_ci_high"), "Mean"),
    "cvar10": (("cvar10", "cvar10_ci_low", "cvar10_ci_high"), "Mean of the worst 10 % (CVaR)"),
}


def figure_iqm(cfg: CompareConfig, rows, sets, path: Path, statistic: str = "iqm") -> None:
    """Bars of one aggregate (:data:`AGGREGATE_FIGURES`: ``iqm``, ``mean``, ``cvar10``) per metric,
    set and policy, with its 95 % two-stage bootstrap CI."""
    (key, low_key, high_key), title = AGGREGATE_FIGURES[statistic]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    policies = _policy_names(cfg)
    idx = {(r["policy"], r["set"], r["metric"]): r for r in rows}
    fig, axes = plt.subplots(len(METRICS), 1, figsize=(11, 2.6 * len(METRICS)), constrained_layout=True)
    width = 0.8 / len(policies)
    x = np.arange(len(sets))
    for ax, m in zip(axes, METRICS, strict=True):
        for k, p in enumerate(policies):
            vals = [idx[(p, s.name, m.key)] for s in sets]
            y, lo, hi = (
                np.array([np.nan if v[k] is None else v[k] for v in vals]) for k in (key, low_key, high_key)
            )
            ax.bar(x + (k - (len(policies) - 1) / 2) * width, y, width, label=p,
                   yerr=np.vstack([y - lo, hi - y]), capsize=2)  # fmt: skip
        ax.set_xticks(x, [s.name for s in sets])
        ax.set_ylabel(f"{m.label}\n{m.unit}".strip())
        if m.absolute or m.key == "final_position_error_m":
            ax.set_yscale("symlog", linthresh=0.1 if m.absolute else 0.01)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(ncol=len(policies), fontsize=8, loc="upper left")
    axes[0].set_title(
        f"{title} with 95 % CI, training runs and conditions resampled (missing bar: unsupported)"
    )
    save_figure_atomic(fig, path, dpi=120)
    plt.close(fig)


#: Bootstrap replicates of a performance profile: rliable's default for profiles, at most
#: ``--bootstrap-reps`` (the bands are drawn, not tabulated).
PROFILE_REPS = 2_000


def profile_records(cfg: CompareConfig, scores: dict[tuple[str, str], Scores], sets) -> list[dict[str, Any]]:
    """rliable's performance profiles of the errors (:data:`PROFILE_METRICS`) per error, set and
    policy (``profiles.json``): the thresholds tau (one log axis per error), the fraction of runs x
    conditions with an absolute error at most tau and its 95 % stratified-bootstrap band."""
    reps = min(cfg.bootstrap_reps, PROFILE_REPS)
    out = []
    for key in PROFILE_METRICS:
        tau = profile_thresholds(scores.values(), key)
        for s in sets:
            for p in _policy_names(cfg):
                prof = error_profile(scores[(p, s.name)], key, tau, reps=reps)
                if prof is not None:
                    out.append({"metric": key, "set": s.name, "policy": p, "tau": tau.tolist(),
                                "fraction": _rounded(prof.fraction), "low": _rounded(prof.low),
                                "high": _rounded(prof.high)})  # fmt: skip
    return out


def _rounded(x: np.ndarray) -> list[float]:
    """``x`` to :data:`PROFILE_DECIMALS` decimals, as a list (``profiles.json`` stays small)."""
    return np.round(np.asarray(x, dtype=float), PROFILE_DECIMALS).tolist()


#: Decimals of the profiles' fractions kept in ``profiles.json`` (the figure cannot show more).
PROFILE_DECIMALS = 4


def figure_performance_profiles(cfg: CompareConfig, profiles: list[dict[str, Any]], sets, path: Path) -> None:
    """The performance profiles of :func:`profile_records`, a row per error and a column per set
    (higher is better), with their 95 % bands; tau on one log axis per error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from rliable import plot_utils

    policies = _policy_names(cfg)
    colors = {p: f"C{k}" for k, p in enumerate(policies)}  # the colours of iqm.png
    styles = {e.name: "--" if e.learner else "-" for e in entries(cfg)}
    errors = [m for m in METRICS if m.key in PROFILE_METRICS]
    by_key = {(d["metric"], d["set"], d["policy"]): d for d in profiles}
    fig, axes = plt.subplots(len(errors), len(sets), figsize=(3.2 * len(sets), 2.8 * len(errors) + 0.8),
                             squeeze=False, sharey=True, constrained_layout=True)  # fmt: skip
    for row, m in zip(axes, errors, strict=True):
        for k, (ax, s) in enumerate(zip(row, sets, strict=True)):
            drawn = {p: by_key[(m.key, s.name, p)] for p in policies if (m.key, s.name, p) in by_key}
            tau = np.array(next(iter(drawn.values()))["tau"]) if drawn else np.linspace(0.0, 1.0, 2)
            plot_utils.plot_performance_profiles(
                {p: np.array(d["fraction"]) for p, d in drawn.items()}, tau,
                performance_profile_cis={p: (np.array(d["low"]), np.array(d["high"])) for p, d in drawn.items()},
                ax=ax, colors=colors, linestyles=styles, alpha=0.15,
                xlabel=f"tau: {m.label} ({m.unit})", ylabel="fraction with |error| <= tau" if k == 0 else "",
                labelsize="small", ticklabelsize="small", wrect=2, hrect=2,
            )  # fmt: skip
            ax.set_xscale("log")
            ax.set_title(s.name, fontsize="medium")
    handles = [Line2D([], [], color=colors[p], ls=styles[p], lw=2, label=p) for p in policies]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(policies), fontsize="small")
    fig.suptitle("Performance profiles of the errors: fraction of runs x conditions with |error| <= tau "
                 "(higher is better)\n95 % stratified-bootstrap bands, conditions resampled too; "
                 "missing curve: unsupported policy", fontsize="medium")  # fmt: skip
    save_figure_atomic(fig, path, dpi=120)
    plt.close(fig)


def validation_references(cfg: CompareConfig) -> dict[str, dict[str, float]]:
    """Per learner, the classical controllers' validation reward with that learner's training env
    kwargs (its interface and reward weights): the lines drawn beside its curves."""
    n_val = 2 if cfg.quick else 5
    out: dict[str, dict[str, float]] = {}
    cache: dict[str, dict[str, float]] = {}
    for e in (e for e in entries(cfg) if e.learner):
        kwargs = hyperparams_for(
            e.variant, TRAIN_ENV, action_mode=e.action_mode, algo=e.algo, sensing=e.sensing
        ).get("env_kwargs", {})
        kwargs = {**kwargs, "action_mode": e.action_mode, **e.sensor_kwargs}
        names = _classical(cfg, False) + (_classical(cfg, True) if e.sensing else ())
        key = json.dumps(kwargs, sort_keys=True, default=str)
        if key not in cache:
            cache[key] = classical_validation_rewards(TRAIN_ENV, n_val, kwargs, names)
        out[e.name] = cache[key]
    return out


#: The line styles of the classical controllers' reference lines, in the order of the arms.
_REFERENCE_STYLES = (":", "--", "-.", (0, (1, 4)), (0, (5, 2, 1, 2, 1, 2)), (0, (8, 3)))


def _seed_curves(runs, name: str) -> list[dict[str, Any]]:
    """Each training run's validation curve of learner ``name``: steps, wall-clock (s) and reward."""
    out = []
    for r in (r for r in runs if r["policy"] == name):
        with np.load(Path(r["model_dir"]) / "evaluations.npz") as ev:
            t, y = ev["timesteps"], ev["results"].mean(axis=1)
            wall = ev["wall_clock"] if "wall_clock" in ev.files else np.full(len(t), np.nan)
        out.append({"seed": r["seed"], "timesteps": t.tolist(), "wall_clock_s": wall.tolist(),
                    "mean_reward": y.tolist()})  # fmt: skip
    return out


def _draw_band(ax, curves: list[dict[str, Any]], x_key: str) -> None:
    """The mean over the seeds and its 95 % bootstrap band (agents.stats.mean_band), against
    ``x_key``: on the shared evaluation steps, or on a common grid of wall-clock times (each
    seed's curve interpolated; up to the shortest run)."""
    from agents.stats import mean_band

    n = min(len(c["mean_reward"]) for c in curves)
    ys = np.array([c["mean_reward"][:n] for c in curves], dtype=float)
    xs = np.array([c[x_key][:n] for c in curves], dtype=float)
    if x_key == "wall_clock_s":
        if not np.all(np.isfinite(xs)):
            return
        grid = np.linspace(xs[:, 0].max(), xs[:, -1].min(), 50) if n > 1 else xs[:1, 0]
        ys = np.array([np.interp(grid, x, y) for x, y in zip(xs, ys, strict=True)])
        x = grid
    else:
        x = xs[0]
    for xi, yi in zip(xs, np.array([c["mean_reward"][:n] for c in curves]), strict=True):
        ax.plot(xi, yi, lw=0.6, alpha=0.35, color="C0")
    band = mean_band(ys)
    ax.fill_between(x, band.low, band.high, color="C0", alpha=0.25, lw=0, label="95 % band over seeds")
    ax.plot(x, band.mean, color="C0", lw=1.8, label=f"mean of {band.n} seeds")


def learning_curve_records(cfg: CompareConfig, runs) -> dict[str, list[dict[str, Any]]]:
    """Per learner, each training run's validation curve (``training.json``'s ``learning_curves``)."""
    return {e.name: _seed_curves(runs, e.name) for e in entries(cfg) if e.learner}


def figure_learning_curves(
    cfg: CompareConfig,
    curves: dict[str, list[dict[str, Any]]],
    references: dict[str, dict[str, float]],
    path: Path,
) -> None:
    """Validation reward (log-like scale) over the training seeds: the mean and its 95 % bootstrap
    band over seeds (faint: each seed), against environment steps (top) and against training
    wall-clock time (bottom), with the classical controllers' on the same seeds and reward."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    learners = [e.name for e in entries(cfg) if e.learner]
    n = len(learners)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(2 * rows, cols, figsize=(4.6 * cols, 6.4 * rows), squeeze=False,
                             constrained_layout=True)  # fmt: skip
    for k, name in enumerate(learners):
        top, bottom = axes[2 * (k // cols)][k % cols], axes[2 * (k // cols) + 1][k % cols]
        for ax, x_key in ((top, "timesteps"), (bottom, "wall_clock_s")):
            if curves.get(name):
                _draw_band(ax, curves[name], x_key)
            for j, ref in enumerate(references.get(name, {})):
                style = _REFERENCE_STYLES[j % len(_REFERENCE_STYLES)]
                ax.axhline(references[name][ref], color="k", ls=style, lw=1, label=ref)
            ax.set_yscale("symlog", linthresh=10)
            ax.set_ylabel("validation reward (episode mean)")
            ax.grid(alpha=0.3)
        top.set_title(name)
        top.set_xlabel("environment steps")
        top.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:.0f}k"))
        bottom.set_xlabel("training wall-clock (s)")
        top.legend(fontsize=7)
    for k in range(n, rows * cols):
        axes[2 * (k // cols)][k % cols].set_visible(False)
        axes[2 * (k // cols) + 1][k % cols].set_visible(False)
    save_figure_atomic(fig, path, dpi=120)
    plt.close(fig)


#: Decimals of the paths kept in ``trajectories.json`` (1 mm).
PATH_DECIMALS = 3


def trajectory_records(cfg: CompareConfig, runs) -> list[dict[str, Any]]:
    """Each policy on experiment 1 (120 deg about (2 m, 2 m), positive), a learner's seed 0
    (``trajectories.json``): planned and driven path (x, y in m) and the episode's errors."""
    import gymnasium as gym

    out = []
    for e in entries(cfg):
        model_dir = next((r["model_dir"] for r in runs if r["policy"] == e.name and r["seed"] == 0), None)
        if e.learner and model_dir is None:
            continue
        env = gym.make("hermies_env:HermiesRotate-v0", direction=1, **_run_interface(e, model_dir))
        policy = _policy_factory(e.controller, model_dir)(env)
        ep = run_episode(policy, env, seed=0, record=True)
        m = ep.metrics
        out.append({"policy": e.name, "seed0": model_dir is not None,
                    "plan": np.round(env.unwrapped.plan.pose[:, :2], PATH_DECIMALS).tolist(),
                    "pose": np.round(ep.trace["pose"][:, :2], PATH_DECIMALS).tolist(),
                    "ratio_error_pct": float(m["ratio_error_pct"]),
                    "rotation_error_pct": float(m["rotation_error_pct"])})  # fmt: skip
        env.close()
    return out


def figure_trajectories(cfg: CompareConfig, trajectories: list[dict[str, Any]], path: Path) -> None:
    """The paths of :func:`trajectory_records`, a panel per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    listed = {t["policy"]: t for t in trajectories}
    names = [e.name for e in entries(cfg) if e.name in listed]
    cols = min(max(len(names), 1), 5)
    n_rows = -(-max(len(names), 1) // cols)
    fig, axes = plt.subplots(n_rows, cols, figsize=(3.4 * cols, 3.6 * n_rows), squeeze=False,
                             constrained_layout=True)  # fmt: skip
    flat = [ax for row in axes for ax in row]
    for ax in flat[len(names) :]:
        ax.set_visible(False)
    for ax, name in zip(flat, names, strict=False):
        t = listed[name]
        plan, pose = np.array(t["plan"]), np.array(t["pose"])
        ax.plot(plan[:, 0], plan[:, 1], "k--", lw=1, label="plan")
        ax.plot(pose[:, 0], pose[:, 1], lw=1.5, label="driven")
        ax.plot(*plan[-1, :2], "kx")
        ax.plot(*pose[-1, :2], "o", ms=4)
        ax.set_aspect("equal")
        ax.set_title(f"{name}{' (seed 0)' if t['seed0'] else ''}\nratio err {t['ratio_error_pct']:.2f} %, "
                     f"rot. err {t['rotation_error_pct']:.1f} %", fontsize=8)  # fmt: skip
        ax.set_xlabel("x (m)")
        ax.grid(alpha=0.3)
    for row in axes:
        row[0].set_ylabel("y (m)")
    axes[0][0].legend(fontsize=7)
    save_figure_atomic(fig, path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------- main
def run(cfg: CompareConfig) -> dict[str, Any]:
    if cfg.from_results is not None:
        training = from_results(cfg.from_results, cfg.out)
        if cfg.publish is not None:
            _publish(Path(cfg.out or cfg.from_results), cfg.publish, cfg.model_cap_mb)
        return training
    cfg = cfg.resolved()
    out = Path(cfg.out)
    t0 = time.perf_counter()
    sets = evaluation_sets(cfg.held_out, cfg.stress)
    for line in estimate_lines(expected(cfg, sets), cfg.jobs):
        print(line, flush=True)

    t_train = time.perf_counter()
    runs = train_all(cfg)
    train_wall = time.perf_counter() - t_train
    t_eval = time.perf_counter()
    scores = evaluate_all(cfg, runs, sets)
    eval_wall = time.perf_counter() - t_eval

    rows = comparison_rows(_policy_names(cfg), scores, sets, runs, reps=cfg.bootstrap_reps)
    write_json_atomic(out / "comparison.json", rows)
    write_csv_atomic(out / "episodes.csv", episode_rows(scores, sets))
    paired = paired_rows(rows, scores, sets, reps=cfg.bootstrap_reps)
    write_json_atomic(out / "paired.json", paired)
    table3 = [s for s in sets if s.name == "table3"]
    conditions = condition_rows(scores, table3[0], reps=cfg.bootstrap_reps) if table3 else []
    write_json_atomic(out / "conditions.json", conditions)
    write_json_atomic(out / "profiles.json", profile_records(cfg, scores, sets))
    write_json_atomic(out / "trajectories.json", trajectory_records(cfg, runs))
    write_lockfile(out / "requirements-lock.txt")

    references = validation_references(cfg)
    total_steps = sum(r["timesteps"] for r in runs)
    total_run_wall = sum(r["wall_clock_s"] for r in runs)
    training = {
        "runs": runs,
        "steps_per_s_end_to_end": total_steps / max(total_run_wall, 1e-9),
        "training_phase_wall_s": train_wall,
        "evaluation_phase_wall_s": eval_wall,
        "total_wall_s": time.perf_counter() - t0,
        "validation_reference_rewards": references,
        "learning_curves": learning_curve_records(cfg, runs),
        "reward": reward_record(cfg),
        "tuning": tuning_record(cfg),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(cfg).items()},
        "argv": sys.argv[1:],
    }
    write_json_atomic(out / "training.json", training)
    render(cfg, out, load_results(out))
    print(f"wrote {out}/comparison.{{json,csv,md}}, paired.json, conditions.json, episodes.csv, training.json, "
          f"profiles.json, trajectories.json, requirements-lock.txt, {{iqm,mean,cvar10}}.png, "
          f"performance_profiles.png, learning_curves.png, trajectories.png in {training['total_wall_s']:.0f} s "
          f"(training {train_wall:.0f} s, evaluation {eval_wall:.0f} s)")  # fmt: skip
    if cfg.publish is not None:
        _publish(out, cfg.publish, cfg.model_cap_mb)
    return training


def _publish(source: Path, dest: Path, cap_mb: float) -> None:
    manifest = publish(source, dest, int(cap_mb * 1e6))
    print(f"published into {dest}: {len(manifest['files'])} files, {len(manifest['models'])} models "
          f"({manifest['models_bytes'] / 1e6:.2f} MB), {len(manifest['models_left_out'])} left out")  # fmt: skip


def render(cfg: CompareConfig, out: Path, results: dict[str, Any]) -> str:
    """``comparison.md``, ``comparison.csv`` and every figure from a comparison's recorded results
    (:func:`agents.results.load_results`), into ``out``; returns the Markdown (also printed)."""
    sets = evaluation_sets(cfg.held_out, cfg.stress)
    rows, training = results["comparison"], results["training"]
    write_csv_atomic(out / "comparison.csv", rows)
    for statistic in AGGREGATE_FIGURES:  # iqm.png, mean.png, cvar10.png
        figure_iqm(cfg, rows, sets, out / f"{statistic}.png", statistic)
    figure_performance_profiles(cfg, results["profiles"], sets, out / "performance_profiles.png")
    figure_learning_curves(cfg, training["learning_curves"], training["validation_reference_rewards"],
                           out / "learning_curves.png")  # fmt: skip
    figure_trajectories(cfg, results["trajectories"], out / "trajectories.png")
    budget = QUICK_BUDGET_NOTE if cfg.quick else BUDGET_NOTE.strip()
    if cfg.timesteps and not cfg.quick:
        budget += f" Every run here had `--timesteps {cfg.timesteps:,}` instead."
    if cfg.hyperparams:
        budget += (
            " Every learner's table with `--hyperparams` "
            + ", ".join(f"`{h}`" for h in cfg.hyperparams)
            + "."
        )
    md = markdown_report(_policy_names(cfg), rows, sets, training["runs"], cfg.seeds, training["total_wall_s"],
                         budget, results["paired"], results["conditions"])  # fmt: skip
    md += reward_markdown(training.get("reward"))
    md += tuning_markdown(training.get("tuning"))
    write_text_atomic(out / "comparison.md", md)
    print(md)
    return md


def config_from_results(training: dict[str, Any]) -> CompareConfig:
    """The resolved :class:`CompareConfig` a comparison ran with (``training.json``'s ``config``)."""
    names = {f.name for f in fields(CompareConfig)} - {"from_results", "publish"}
    saved = {k: tuple(v) if isinstance(v, list) else v for k, v in training["config"].items() if k in names}
    return CompareConfig(**saved)


def from_results(directory: str | Path, out: str | Path | None = None) -> dict[str, Any]:
    """Rebuild ``comparison.md``, ``comparison.csv`` and the figures of the comparison recorded in
    ``directory`` (into ``out``, default ``directory``), running no episode and no bootstrap."""
    results = load_results(directory)
    cfg = config_from_results(results["training"])
    target = Path(out) if out is not None else Path(directory)
    render(cfg, target, results)
    print(f"rebuilt {target}/comparison.{{md,csv}} and the figures from {directory}")
    return results["training"]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    return run(tyro.cli(CompareConfig, args=argv, description=__doc__))


if __name__ == "__main__":
    main()
