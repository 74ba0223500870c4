"""PPO's names of the training machinery, kept for the imports that use them.

The run machinery (checkpoints, exact resume, the held-out evaluation, ``config.json``,
loading) is :mod:`agents.training` and works for every algorithm of
:data:`agents.algorithms.ALGORITHMS`; PPO is ``TrainConfig(algo="ppo")``, the default. The
names below are that module's.
"""

from __future__ import annotations

from agents.training import *  # noqa: F403 (every name of agents.training.__all__)
from agents.training import __all__  # noqa: F401
