"""Gain search for the classical controllers: an Optuna study (TPE sampler, SQLite storage) whose
trials are validation evaluations of one controller with one set of gains, as the learners'
hyperparameters are tuned (:mod:`agents.tune`).

    python -m experiments.tune_gains --controller force_heading --trials 16 [--write-best]

The controllers with a study are those of :data:`GAIN_STUDIES` (``force_heading`` alone). The
report's controller ``force`` has none: it keeps the report's gains.

Search space (:data:`GAIN_STUDIES`)
-----------------------------------
``force_heading`` (:class:`~controllers.heading.HeadingGains`):

| parameter | distribution | default (the first trial) |
|---|---|---|
| ``k_yaw`` | log-uniform [1/4, 4] x default, 1/m | 3.0 |
| ``k_yaw_i`` | log-uniform [1/4, 4] x default, 1/m^2 | 2.25 |
| ``k_position`` | log-uniform [1/4, 4] x default, 1/m | 1.0 |
| ``k_position_i`` | log-uniform [1/4, 4] x default, 1/m^2 | 0.25 |
| ``yaw_length`` | log-uniform [0.25, 4], m | 1.0 |
| ``max_scale_change`` | uniform [0.1, 0.8] | 0.5 |

``min_speed`` and ``odometry_noise`` (the filter's noise model) keep their defaults. The first
trial of a new study is the class defaults (enqueued), so the study ranks the hand-set gains too.

Objective
---------
The mean episode return of the controller on the first ``n_eval_episodes`` validation seeds of
``HermiesRandom-v0`` (1,000,000 + k; never the comparison's held-out 2,000,000+ or stress
3,000,000+ seeds), maximised, all episodes at once on one vector env
(:func:`agents.rollouts.evaluate_batch`). The controller acts through the comparison's sensor
interface (:data:`agents.config.SENSOR_INTERFACE`: Motor Driver at 20 Hz, gyro, pose fixes,
steering correction 0.05 rad) with the env's observation blocks, and the reward is the
asymmetric learner's (:data:`agents.asymmetric.ASYM_ENV_KWARGS`' ``reward_weights``: ratio 0.2,
tracking 10, true rotation 10, true position 10), the reward that grades the true pose, which
is what the heading loop's gains are for. Each trial keeps the mean absolute ratio error,
rotation error and final position error of its episodes as user attributes, and its wall-clock
seconds. A trial is deterministic (the env seeds and the controller are), so no pruning.

Determinism and resume
----------------------
The sampler is re-seeded for every trial from ``(seed, trial number)`` (:func:`agents.tune._sampler`)
and the trials run one after another in this process, so the study is a function of its
settings alone. It lives in ``sqlite:///results/tune/gains-{controller}.db`` (``--storage``);
``--trials N`` is the number of finished trials the study should hold: a second call with the
same ``N`` runs nothing, a larger ``N`` runs the difference, and a call with other settings
(:meth:`GainsConfig.settings`) than the stored ones raises ``ValueError`` naming them.

Outputs
-------
The summary ``docs/tuning/gains-{controller}.md`` (:func:`summary_markdown`) and, with
``--write-best``, the best trial's gains in ``agents/tuned_hyperparams.json``'s ``controllers``
key (:func:`write_best`), with which the comparison, ``experiments.evaluate`` and the residual
bases build the controller (:func:`agents.config.tuned_controller_kwargs`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.distributions import BaseDistribution, FloatDistribution
from optuna.trial import FrozenTrial, TrialState

from agents.asymmetric import ASYM_ENV_KWARGS
from agents.config import (
    CONTROLLER_GAINS,
    CONTROLLERS_KEY,
    SENSOR_INTERFACE,
    TUNED_HYPERPARAMS_PATH,
    VALIDATION_SEED_BASE,
    load_tuned_hyperparams,
)
from agents.io import write_json_atomic
from agents.rollouts import evaluate_batch, make_eval_vec_env
from agents.tune import (
    SAMPLER_STARTUP_TRIALS,
    _fmt,
    _requeue_interrupted,
    _sampler,
    _sorted,
    failed_trial_lines,
    finished_trials,
    open_stored_study,
    relative_path,
)
from controllers import controller_class, controller_names
from controllers.heading import HeadingGains

__all__ = [
    "GAIN_METRICS",
    "GAIN_STUDIES",
    "GainStudy",
    "GainsConfig",
    "best_entry",
    "evaluate_gains",
    "gain_study",
    "open_study",
    "optimize",
    "summary_markdown",
    "write_best",
]

#: The episode metrics kept per trial (mean of their absolute values over the episodes).
GAIN_METRICS: tuple[str, ...] = ("ratio_error_pct", "rotation_error_pct", "final_position_error_m")


def _around(default: float, factor: float = 4.0) -> FloatDistribution:
    """Log-uniform over ``[default / factor, default * factor]``."""
    return FloatDistribution(default / factor, default * factor, log=True)


@dataclass(frozen=True)
class GainStudy:
    """What a controller's gains study searches and how its trials run."""

    controller: str
    """The registered controller (:data:`controllers.CONTROLLERS`)."""
    kwarg: str
    """Its constructor keyword that takes the gains (a key of :data:`agents.config.CONTROLLER_GAINS`)."""
    space: dict[str, BaseDistribution]
    """The search space: fields of the gains dataclass; the others keep their defaults."""
    interface: dict[str, Any] = field(default_factory=lambda: dict(SENSOR_INTERFACE))
    """The env kwargs the controller acts through."""
    reward_weights: dict[str, float] = field(default_factory=lambda: dict(ASYM_ENV_KWARGS["reward_weights"]))
    """The env's reward weights: the objective's reward."""

    @property
    def gains_class(self) -> type:
        return CONTROLLER_GAINS[self.kwarg]

    def defaults(self) -> Any:
        """The gains dataclass's defaults (the first trial's gains)."""
        return self.gains_class()

    def gains(self, params: dict[str, Any]) -> Any:
        """The gains of a trial's ``params``: the defaults with the searched fields replaced."""
        return replace(self.defaults(), **params)

    def default_params(self) -> dict[str, Any]:
        """The defaults' values of the searched fields (the enqueued first trial)."""
        return {k: getattr(self.defaults(), k) for k in self.space}

    def held(self) -> dict[str, Any]:
        """The fields that keep their defaults, with their values."""
        return {
            f.name: getattr(self.defaults(), f.name)
            for f in fields(self.gains_class)
            if f.name not in self.space
        }


_HG = HeadingGains()
#: The controllers with a gains study, by name (add one with an entry: its ``kwarg`` must be a key
#: of :data:`agents.config.CONTROLLER_GAINS`, for ``agents/tuned_hyperparams.json`` to hold it).
GAIN_STUDIES: dict[str, GainStudy] = {
    "force_heading": GainStudy(
        controller="force_heading",
        kwarg="heading_gains",
        space={
            "k_yaw": _around(_HG.k_yaw),
            "k_yaw_i": _around(_HG.k_yaw_i),
            "k_position": _around(_HG.k_position),
            "k_position_i": _around(_HG.k_position_i),
            "yaw_length": FloatDistribution(0.25, 4.0, log=True),
            "max_scale_change": FloatDistribution(0.1, 0.8),
        },
    ),
}


def gain_study(controller: str) -> GainStudy:
    """The study of ``controller``; raises ``ValueError`` naming the controllers that have one."""
    if controller not in GAIN_STUDIES:
        others = [n for n in controller_names() if n not in GAIN_STUDIES]
        raise ValueError(
            f"controller must be one of {list(GAIN_STUDIES)} (the controllers with a gains study), got "
            f"{controller!r}; {others} have none (the report's controller 'force' keeps the report's gains)"
        )
    return GAIN_STUDIES[controller]


# ------------------------------------------------------------------------- config
@dataclass
class GainsConfig:
    """A controller's gains study (``python -m experiments.tune_gains``)."""

    controller: str = "force_heading"
    """The controller to tune: one of :data:`GAIN_STUDIES` (``force_heading``)."""
    trials: int = 16
    """Finished trials the study should hold (the learners' studies' count); the missing ones run."""
    n_eval_episodes: int = 16
    """Validation episodes per trial (seeds 1,000,000 + k), one batch."""
    env: str = "HermiesRandom-v0"
    """The env the trials run on (the comparison's)."""
    seed: int = 0
    """The sampler's seed."""
    storage: str | None = None
    """Optuna storage URL; default ``sqlite:///results/tune/gains-{controller}.db``."""
    docs: Path = Path("docs/tuning")
    """Directory of the study's summary, ``gains-{controller}.md``."""
    write_best: bool = False
    """Write the best trial's gains into ``agents/tuned_hyperparams.json`` (``--best-path``), with
    which the comparison, ``experiments.evaluate`` and the residual bases build the controller."""
    best_path: Path = TUNED_HYPERPARAMS_PATH
    """The tuned-hyperparameters file ``--write-best`` updates."""
    note: str = ""
    """A sentence on the study for its summary and its tuned entry."""

    def __post_init__(self) -> None:
        gain_study(self.controller)  # ValueError naming the allowed ones
        if self.trials < 0:
            raise ValueError(f"trials must be >= 0, got {self.trials}")
        if self.n_eval_episodes < 1:
            raise ValueError(
                f"n_eval_episodes must be >= 1 (the objective is a validation score), got {self.n_eval_episodes}"
            )

    @property
    def study(self) -> GainStudy:
        return gain_study(self.controller)

    @property
    def study_name(self) -> str:
        return f"gains-{self.controller}"

    @property
    def storage_url(self) -> str:
        return self.storage or f"sqlite:///results/tune/{self.study_name}.db"

    def seeds(self) -> list[int]:
        """The validation seeds of a trial."""
        return [VALIDATION_SEED_BASE + k for k in range(self.n_eval_episodes)]

    def settings(self) -> dict[str, Any]:
        """What makes two calls the same study (stored in it, checked on resume)."""
        s = self.study
        return {
            "controller": self.controller,
            "env": self.env.split(":")[-1],
            "n_eval_episodes": self.n_eval_episodes,
            "seed": self.seed,
            "interface": {k: list(v) if isinstance(v, tuple) else v for k, v in s.interface.items()},
            "reward_weights": dict(s.reward_weights),
            "held": s.held(),
            "search_space": {k: optuna.distributions.distribution_to_json(d) for k, d in s.space.items()},
        }


# ------------------------------------------------------------------------- trials
def evaluate_gains(cfg: GainsConfig, gains: Any) -> tuple[float, dict[str, float]]:
    """The objective of ``gains`` (the study's gains dataclass): the controller's mean episode
    return on ``cfg``'s validation seeds, and its mean absolute :data:`GAIN_METRICS`."""
    s = cfg.study
    seeds = cfg.seeds()
    venv = make_eval_vec_env(cfg.env, len(seeds), **s.interface, reward_weights=dict(s.reward_weights))
    try:
        policy = controller_class(s.controller).from_env(venv, **{s.kwarg: gains})
        episodes = evaluate_batch(policy, venv, seeds)
    finally:
        venv.close()
    metrics = {}
    for m in GAIN_METRICS:
        vals = np.abs(np.array([e.metrics.get(m, math.nan) for e in episodes], dtype=float))
        metrics[m] = float(np.nanmean(vals)) if np.isfinite(vals).any() else math.nan
    return float(np.mean([e.total_reward for e in episodes])), metrics


def _run(cfg: GainsConfig, study: optuna.Study, trial: optuna.Trial) -> None:
    """Evaluate an asked trial and tell the study its value (or its failure) and attributes."""
    t0 = time.perf_counter()
    try:
        value, metrics = evaluate_gains(cfg, cfg.study.gains(trial.params))
    except Exception as e:  # a setting the controller refuses fails its trial, not the study
        trial.set_user_attr("error", f"{type(e).__name__}: {e}")
        value, metrics = None, {}
    for key, v in metrics.items():
        trial.set_user_attr(key, v)
    trial.set_user_attr("wall_clock_s", time.perf_counter() - t0)
    trial.set_user_attr("reported", True)
    if value is not None and math.isfinite(value):
        study.tell(trial, value)
    else:
        study.tell(trial, state=TrialState.FAIL)


# -------------------------------------------------------------------------- study
def open_study(cfg: GainsConfig) -> optuna.Study:
    """The study of ``cfg`` in its storage, created or loaded; raises ``ValueError`` if the stored
    study was run with other settings (:meth:`GainsConfig.settings`), naming them."""
    return open_stored_study(cfg.storage_url, cfg.study_name, cfg.seed, cfg.settings())


def optimize(cfg: GainsConfig, log: Callable[[str], None] = print) -> optuna.Study:
    """Run the study of ``cfg`` until it holds ``cfg.trials`` finished trials, one after another
    in this process, and return it. Raises ``RuntimeError`` if the study's first trial (the
    defaults) fails: an error in the setup, not in the gains."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = open_study(cfg)
    _requeue_interrupted(study, log)
    space = cfg.study.space
    if not study.get_trials(deepcopy=False):
        study.enqueue_trial(cfg.study.default_params(), user_attrs={"baseline": True})
    while (n_done := len(finished_trials(study))) < cfg.trials:
        study.sampler = _sampler(cfg.seed, len(study.get_trials(deepcopy=False)))
        trial = study.ask(space)
        trial.set_user_attr("reported", False)
        _run(cfg, study, trial)
        frozen = study.get_trials(deepcopy=False)[trial.number]
        if frozen.state == TrialState.FAIL:
            if n_done == 0:
                raise RuntimeError(f"the study's first trial failed: {frozen.user_attrs.get('error')}")
            log(f"[tune_gains] trial {trial.number} failed: {frozen.user_attrs.get('error')}")
        else:
            log(
                f"[tune_gains] {cfg.study_name}: trial {trial.number} ({n_done + 1} of {cfg.trials}): "
                f"value {frozen.value:.4g} ({frozen.user_attrs['wall_clock_s']:.1f} s)"
            )
    return study


# ------------------------------------------------------------------------ results
def _baseline(trials: list[FrozenTrial], cfg: GainsConfig) -> FrozenTrial | None:
    """The trial of the defaults (the enqueued first one, or its rerun after an interruption)."""
    defaults = cfg.study.default_params()
    return next((t for t in trials if t.user_attrs.get("baseline") or t.params == defaults), None)


def best_entry(study: optuna.Study, cfg: GainsConfig) -> dict[str, Any]:
    """The ``controllers`` entry of the study's best trial (:func:`write_best`): all the gains'
    fields and the study's record. Raises ``ValueError`` if the study has no complete trial."""
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not complete:
        raise ValueError(f"the study {study.study_name!r} has no complete trial yet")
    best, baseline = study.best_trial, _baseline(complete, cfg)
    return {
        cfg.study.kwarg: asdict(cfg.study.gains(best.params)),
        "study": study.study_name,
        "storage": cfg.storage_url,
        "trial": best.number,
        "value": best.value,
        "default_value": baseline.value if baseline is not None else None,
        "objective": "mean validation episode return (the asymmetric learner's reward weights)",
        "env_id": cfg.env.split(":")[-1],
        "n_eval_episodes": cfg.n_eval_episodes,
        "n_trials": len(finished_trials(study)),
        "date": datetime.now(UTC).strftime("%Y-%m-%d"),
        "note": cfg.note,
    }


def write_best(study: optuna.Study, cfg: GainsConfig, path: Path | None = None) -> dict[str, Any]:
    """Put the best trial's entry (:func:`best_entry`) into the tuned-hyperparameters file (default
    ``cfg.best_path``) under ``controllers``, keeping the file's other entries; atomic."""
    path = Path(path or cfg.best_path)
    entry = best_entry(study, cfg)
    tuned = load_tuned_hyperparams(path)
    tuned.setdefault(CONTROLLERS_KEY, {})[cfg.controller] = entry
    write_json_atomic(path, _sorted(tuned))
    return entry


def summary_markdown(
    study: optuna.Study,
    cfg: GainsConfig,
    written: Path | None = None,
    command: str | None = None,
    call_seconds: float | None = None,
) -> str:
    """The study's summary for ``docs/``: settings and compute, the best trial against the defaults,
    and every trial with its metrics. ``command``: the command line that wrote it; ``written``:
    the tuned-hyperparameters file the best trial went into, if any; ``call_seconds``: the
    wall-clock time of the call that wrote it."""
    command = (
        command or f"python -m experiments.tune_gains --controller {cfg.controller} --trials {cfg.trials}"
    )
    finished = finished_trials(study)
    complete = [t for t in finished if t.state == TrialState.COMPLETE]
    lines = [
        f"# Gains study `{study.study_name}`",
        "",
        f"Written by `{command}` on {datetime.now(UTC):%Y-%m-%d} from the Optuna study in "
        f'`{cfg.storage_url}` (`optuna.load_study(study_name="{study.study_name}", storage=...)`). '
        "The search space and objective: `agents/gains.py`.",
        "",
    ]
    if cfg.note:
        lines += [f"**Note:** {cfg.note}", ""]
    lines += _settings_lines(study, cfg, finished, call_seconds)
    if complete:
        lines += _best_lines(study, cfg, complete, written)
    lines += _trial_lines(cfg, finished)
    return "\n".join(lines)


def _settings_lines(
    study: optuna.Study, cfg: GainsConfig, finished: list[FrozenTrial], call_seconds: float | None
) -> list[str]:
    s = cfg.study
    counts = {st: sum(t.state == st for t in finished) for st in (TrialState.COMPLETE, TrialState.FAIL)}
    wall = sum(t.user_attrs.get("wall_clock_s", 0.0) for t in finished)
    this_call = f"; this call {call_seconds:,.0f} s" if call_seconds is not None else ""
    interface = ", ".join(f"{k}={v!r}" for k, v in s.interface.items())
    weights = ", ".join(f"{k} {v:g}" for k, v in s.reward_weights.items())
    held = ", ".join(f"{k} {_fmt(v)}" for k, v in s.held().items())
    return [
        "| setting | value |",
        "|---|---|",
        f"| controller | `{cfg.controller}` (`{s.kwarg}`: `{s.gains_class.__name__}`) |",
        f"| env | `{cfg.env}`, {interface} |",
        f"| reward weights | {weights} (the asymmetric learner's) |",
        f"| objective | mean validation episode return ({cfg.n_eval_episodes} episodes, seeds "
        f"{VALIDATION_SEED_BASE:,}+, one batch), maximised |",
        "| searched | " + ", ".join(f"`{k}`" for k in s.space) + f"; held: {held} |",
        f"| sampler | TPE (multivariate, constant liar), {SAMPLER_STARTUP_TRIALS} random trials first, "
        f"seed {cfg.seed}; the first trial is the defaults |",
        f"| trials | {len(finished)} finished: {counts[TrialState.COMPLETE]} complete, "
        f"{counts[TrialState.FAIL]} failed |",
        f"| compute | {wall:,.1f} s summed over the trials (one process, one core){this_call} |",
        "",
    ]


def _best_lines(
    study: optuna.Study, cfg: GainsConfig, complete: list[FrozenTrial], written: Path | None
) -> list[str]:
    best, baseline = study.best_trial, _baseline(complete, cfg)
    names = list(cfg.study.space)

    def row(label: str, t: FrozenTrial) -> str:
        cells = [label, str(t.number), _fmt(t.value), *(_fmt(t.user_attrs.get(m, math.nan)) for m in GAIN_METRICS),
                 *(_fmt(t.params[n]) for n in names)]  # fmt: skip
        return "| " + " | ".join(cells) + " |"

    lines = [
        "## Best trial against the defaults",
        "",
        "Metrics: mean absolute value over the episodes.",
        "",
        "| | trial | value | " + " | ".join(GAIN_METRICS) + " | " + " | ".join(names) + " |",
        "|" + "---|" * (3 + len(GAIN_METRICS) + len(names)),
        row("best", best),
    ]
    if baseline is not None:
        lines.append(row("defaults", baseline))
    lines += [
        "",
        (
            f"Written into `{relative_path(written)}` (`{CONTROLLERS_KEY}.{cfg.controller}`): the comparison, "
            "`experiments.evaluate` and the residual bases build the controller with these gains."
            if written
            else "Not written into `agents/tuned_hyperparams.json` (run with `--write-best` to do so)."
        ),
        "",
    ]
    return lines


def _trial_lines(cfg: GainsConfig, finished: list[FrozenTrial]) -> list[str]:
    names = list(cfg.study.space)
    ranked = sorted(finished, key=lambda t: -(t.value if t.value is not None else -math.inf))
    lines = [
        f"## Trials ({len(ranked)}, best first)",
        "",
        "| trial | state | value | " + " | ".join(GAIN_METRICS) + " | wall s | " + " | ".join(names) + " |",
        "|" + "---|" * (4 + len(GAIN_METRICS) + len(names)),
    ]
    for t in ranked:
        state = t.state.name.lower() + (" (defaults)" if t.user_attrs.get("baseline") else "")
        cells = [
            str(t.number), state, _fmt(t.value) if t.value is not None else "-",
            *(_fmt(t.user_attrs.get(m, math.nan)) for m in GAIN_METRICS),
            f"{t.user_attrs.get('wall_clock_s', math.nan):.1f}", *(_fmt(t.params.get(n, "-")) for n in names),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return [*lines, "", *failed_trial_lines(finished)]
