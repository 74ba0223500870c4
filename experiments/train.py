"""Train a PPO policy (pure or residual) on a Hermies env.

    python -m experiments.train --variant {pure,residual-independent,residual-force} \\
        --env ID --timesteps N --seed S [--out DIR] [--vec {native,dummy,subproc}] [--resume] \\
        [--env-kwarg KEY=VALUE ...] [--hyperparams KEY:VALUE ...]

Hyperparameters: ``agents.config.PPO_HYPERPARAMS`` (rl-baselines3-zoo layout).
The model directory (default ``results/train/{variant}/{env}/seed{S}``) receives
``model.zip``, ``vecnormalize.pkl``, ``config.json``, ``checkpoints/``,
``evaluations.npz`` and ``tensorboard/`` (``tensorboard --logdir DIR``). An
interrupted run continues from its last checkpoint with ``--resume``. Evaluate the
result like a classical controller::

    python -m experiments.evaluate --policy DIR --env HermiesRotate-v0
"""

from __future__ import annotations

import tyro

from agents.config import TrainConfig
from agents.ppo import TrainResult, train


def main(argv: list[str] | None = None) -> TrainResult:
    config = tyro.cli(TrainConfig, args=argv, description=__doc__)
    result = train(config)
    if result.skipped:
        print(f"{result.model_dir} already holds a finished run of {result.timesteps} steps: nothing to do")
    else:
        print(
            f"trained {result.variant} on {result.env_id} (seed {result.seed}): {result.timesteps} steps in "
            f"{result.wall_clock_s:.1f} s, {result.steps_per_s:.0f} env steps/s end to end "
            f"({result.eval_wall_clock_s:.1f} s of evaluation); model in {result.model_dir}"
        )
    return result


if __name__ == "__main__":
    main()
