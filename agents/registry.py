"""Policies by name: a classical controller of :data:`controllers.CONTROLLERS`, or a trained model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from controllers import CONTROLLERS

#: The env kwargs that make a trained model's interface: what it observes and commands, and how often.
INTERFACE_KWARGS = (
    "action_mode",
    "wheel_driver_hz",
    "wheel_driver_latency",
    "control_hz",
    "observe_ground_truth",
    "sensors",
    "sensor_params",
    "steering_correction",
    "steering_correction_rate",
    "observation_blocks",
)


def policy_env_kwargs(spec: str | Path) -> dict[str, Any]:
    """The env kwargs a policy needs: a trained model's interface (:data:`INTERFACE_KWARGS`, from
    its ``config.json``); nothing for a classical controller, which acts through any env."""
    name = str(spec)
    if name in CONTROLLERS:
        return {}
    path = Path(name)
    config = (path.parent if path.name == "model.zip" else path) / "config.json"
    if config.is_file():
        import json

        cfg = json.loads(config.read_text())
        kwargs = {k: v for k, v in cfg.get("env_kwargs", {}).items() if k in INTERFACE_KWARGS}
        kwargs.setdefault("action_mode", cfg.get("action_mode", "torque"))
        return kwargs
    return {}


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
        from agents.training import load_policy

        return load_policy(path, env)
    raise ValueError(
        f"policy must be one of {sorted(CONTROLLERS)} or the path of a trained model, got {name!r}"
    )
