"""Policies by name: a classical controller of :data:`controllers.CONTROLLERS`, or a trained model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from controllers import CONTROLLERS


def make_policy(spec: str | Path, env: gym.Env, **kwargs: Any):
    """``"independent"``, ``"force"`` (for ``env``'s nominal vehicle), or a path to a trained model.

    ``kwargs`` go to the controller (e.g. ``integer=True``). Raises ``ValueError``
    for anything else, naming what is allowed.
    """
    name = str(spec)
    if name in CONTROLLERS:
        return CONTROLLERS[name].from_env(env, **kwargs)
    path = Path(name)
    if path.exists():
        from agents.ppo import load_policy

        return load_policy(path, env)
    raise ValueError(
        f"policy must be one of {sorted(CONTROLLERS)} or the path of a trained model, got {name!r}"
    )
