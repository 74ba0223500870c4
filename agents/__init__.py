"""Learning and evaluation: PPO policies (pure and residual), rollouts, statistics."""
