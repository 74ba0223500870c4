"""Train a policy (pure or residual; PPO, SAC, TD3, RecurrentPPO or TQC) on a Hermies env.

    python -m experiments.train --variant {pure,residual-independent,residual-force,residual-force_heading,stack,filter} \\
        --env ID --timesteps N --seed S [--algo {ppo,sac,td3,recurrent_ppo,tqc}] [--out DIR] \\
        [--vec {native,dummy,subproc}] [--resume] [--env-kwarg KEY=VALUE ...] [--hyperparams KEY:VALUE ...]

Hyperparameters: ``agents.config.PPO_HYPERPARAMS`` for PPO, the other algorithms' tables in
``agents.algorithms`` (rl-baselines3-zoo layout). The model directory (default
``results/train/{variant}[-{action_mode}][-{algo}]/{env}/seed{S}``, PPO without the suffix) receives
``model.zip``, ``vecnormalize.pkl``, ``config.json``, ``checkpoints/``,
``evaluations.npz`` and ``tensorboard/`` (``tensorboard --logdir DIR``). An
interrupted run continues from its last checkpoint with ``--resume`` (with the checkpoint's
envs, generators and replay buffer: as if it had not stopped). Evaluate the result like a
classical controller::

    python -m experiments.evaluate --policy DIR --env HermiesRotate-v0
"""

from __future__ import annotations

import tyro

from agents.config import TrainConfig
from agents.training import TrainResult, train


def main(argv: list[str] | None = None) -> TrainResult:
    config = tyro.cli(TrainConfig, args=argv, description=__doc__)
    result = train(config)
    if result.skipped:
        print(f"{result.model_dir} already holds a finished run of {result.timesteps} steps: nothing to do")
    else:
        print(
            f"trained {config.algo} {result.variant} on {result.env_id} (seed {result.seed}): {result.timesteps} steps in "
            f"{result.wall_clock_s:.1f} s, {result.steps_per_s:.0f} env steps/s end to end "
            f"({result.eval_wall_clock_s:.1f} s of evaluation); model in {result.model_dir}"
        )
    return result


if __name__ == "__main__":
    main()
