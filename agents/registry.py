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
    """A registered controller's name (for ``env``'s nominal vehicle), a path to a trained model,
    or ``"pkg.module:factory"`` (:func:`policy_from_import`).

    A controller gets its tuned gains (:func:`agents.config.tuned_controller_kwargs`: the ones the
    comparison runs) and ``kwargs`` (e.g. ``integer=True``; they win over the tuned ones). Raises
    ``ValueError`` for anything else, naming what is allowed.
    """
    name = str(spec)
    if name in CONTROLLERS:
        from agents.config import tuned_controller_kwargs

        return CONTROLLERS[name].from_env(env, **{**tuned_controller_kwargs(name), **kwargs})
    path = Path(name)
    if path.exists():
        from agents.training import load_policy

        return load_policy(path, env)
    if is_import_spec(name):
        return policy_from_import(name, env)
    raise ValueError(
        f"policy must be one of {sorted(CONTROLLERS)}, the path of a trained model or "
        f"'pkg.module:factory', got {name!r}"
    )


def is_import_spec(spec: str | Path) -> bool:
    """``pkg.module:attr`` (dotted identifiers on both sides of one colon), not an existing path."""
    module, sep, attr = str(spec).partition(":")
    names = module.split(".") + attr.split(".")
    return bool(sep) and all(n.isidentifier() for n in names) and not Path(str(spec)).exists()


def import_factory(spec: str):
    """The callable ``factory`` named by ``spec = "pkg.module:factory"`` (``ValueError`` when the
    module does not import or has no such callable)."""
    import importlib

    module_name, _, attr = spec.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"policy {spec!r}: cannot import module {module_name!r} ({exc})") from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"policy {spec!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"policy {spec!r}: {attr!r} must be callable as factory(env), got {obj!r}")
    return obj


def policy_from_import(spec: str, env: gym.Env):
    """The policy ``factory(env)`` of ``spec = "pkg.module:factory"`` returns (a function or a
    class; the module importable from ``sys.path``): any object with SB3's
    ``predict(obs, state, episode_start, deterministic) -> (actions, state)`` on a batch of
    observations, its recurrent ``state`` carried from step to step. ``ValueError`` otherwise."""
    obj = import_factory(spec)
    policy = obj(env)
    if not callable(getattr(policy, "predict", None)):
        raise ValueError(
            f"policy {spec!r}: factory(env) returned {type(policy).__name__}, which has no "
            "predict(obs, state, episode_start, deterministic) method"
        )
    return policy
