"""Learning and evaluation: PPO policies (pure and residual), rollouts, statistics.

* :mod:`agents.evaluation`: one episode of any SB3-style policy; means and CIs.
* :mod:`agents.rollouts`: many seeded episodes at once on a vector env.
* :mod:`agents.config`: PPO hyperparameters (rl-baselines3-zoo layout), seeds, budgets,
  the training run's configuration.
* :mod:`agents.residual`: the residual wrapper (classical action + bounded correction).
* :mod:`agents.ppo`: training with checkpoints and resume; :func:`~agents.ppo.load_policy`.
* :mod:`agents.stats`: interquartile mean and stratified-bootstrap intervals (rliable's method).
* :mod:`agents.comparison`: the comparison's evaluation sets and aggregates.
* :mod:`agents.registry`: a policy by name (a classical controller) or by model directory.
* :mod:`agents.io`: atomic writes of result files (text, JSON, CSV, figures).
* :mod:`agents.parallel`: independent trials serially or as Ray tasks, results in input order.
* :mod:`agents.tune`: the Optuna hyperparameter study (TPE, median pruning, SQLite).

The names below are imported lazily (stable-baselines3 and torch load only when used).
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_LAZY = {
    "ResidualWrapper": "agents.residual",
    "VecResidual": "agents.residual",
    "TrainConfig": "agents.config",
    "PPO_HYPERPARAMS": "agents.config",
    "TrainedPolicy": "agents.ppo",
    "load_policy": "agents.ppo",
    "train": "agents.ppo",
    "iqm": "agents.stats",
    "stratified_bootstrap_ci": "agents.stats",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
