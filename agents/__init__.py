"""Learning and evaluation: learned policies (pure and residual), rollouts, statistics.

* :mod:`agents.evaluation`: one episode of any SB3-style policy; means and CIs.
* :mod:`agents.rollouts`: many seeded episodes at once on a vector env.
* :mod:`agents.config`: PPO hyperparameters (rl-baselines3-zoo layout), seeds, budgets,
  the training run's configuration.
* :mod:`agents.residual`: the residual wrapper (classical action + bounded correction).
* :mod:`agents.algorithms`: the learning algorithms by name (PPO, SAC, TD3, RecurrentPPO, TQC;
  :func:`~agents.algorithms.register_algorithm` adds one).
* :mod:`agents.training`: training any of them with checkpoints and exact resume;
  :func:`~agents.training.load_policy`. :mod:`agents.checkpoint`: what a checkpoint holds
  beyond the model. :mod:`agents.ppo`: the same names, kept for older imports.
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
    "TrainedPolicy": "agents.training",
    "load_policy": "agents.training",
    "train": "agents.training",
    "ALGORITHMS": "agents.algorithms",
    "AlgorithmSpec": "agents.algorithms",
    "register_algorithm": "agents.algorithms",
    "iqm": "agents.stats",
    "stratified_bootstrap_ci": "agents.stats",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
