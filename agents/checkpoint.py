"""What a checkpoint holds beyond the model's own zip, so that a resumed run continues exactly.

SB3's ``model.save`` keeps the weights, the optimiser, ``num_timesteps`` and most of the
model's attributes, but neither the training envs nor the random generators, and a
recurrent model's last hidden state is excluded. :func:`capture` takes

* the whole training ``VecEnv`` stack (the native vector env or SB3's ``DummyVecEnv`` and
  every ``VecEnvWrapper`` over it: ``VecMonitor``, :class:`~agents.residual.VecResidual`,
  :class:`~agents.features.VecFeatures`, ``VecNormalize`` with its statistics and the
  running returns that ``VecNormalize.save`` leaves out), pickled layer by layer;
* the model's rollout state (``_last_obs``, ``_last_episode_starts``, ``_last_original_obs``,
  ``_last_lstm_states``, the action noise, episode counters);
* every generator: Python's ``random``, NumPy's global one, torch's, and the model's action
  and observation spaces'.

:func:`restore` puts them back into a model loaded from the checkpoint's zip (after SB3's
``load`` has re-seeded everything with the run's seed). A ``SubprocVecEnv`` cannot be
pickled: its checkpoints hold the generators and the model's state but not the envs
(:func:`capture` returns ``env=None``), and its resume makes fresh envs.
"""

from __future__ import annotations

import copy
import inspect
import pickle
import random
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv, VecEnvWrapper

__all__ = ["MODEL_STATE_KEYS", "capture", "dump_vec_env", "load_vec_env", "restore"]

#: The model attributes a checkpoint carries (those a model has).
MODEL_STATE_KEYS = (
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "_last_lstm_states",
    "action_noise",
    "_episode_num",
    "_n_updates",
    "ep_info_buffer",
    "ep_success_buffer",
)
_WRAPPER_SKIP = ("venv", "class_attributes")


def dump_vec_env(venv: VecEnv) -> bytes | None:
    """The pickled stack ``venv`` (outermost first), or None if a ``SubprocVecEnv`` is in it."""
    layers = []
    while isinstance(venv, VecEnvWrapper):
        layers.append((type(venv), {k: v for k, v in vars(venv).items() if k not in _WRAPPER_SKIP}))
        venv = venv.venv
    if isinstance(venv, SubprocVecEnv):
        return None
    return pickle.dumps((layers, venv), protocol=pickle.HIGHEST_PROTOCOL)


def load_vec_env(data: bytes) -> VecEnv:
    """The stack :func:`dump_vec_env` pickled."""
    layers, venv = pickle.loads(data)
    for cls, attrs in reversed(layers):
        layer = object.__new__(cls)
        layer.__dict__.update(attrs)
        layer.venv = venv
        layer.class_attributes = dict(inspect.getmembers(cls))
        venv = layer
    return venv


def _spaces(model: Any) -> dict[str, Any]:
    return {"action_space": model.action_space, "observation_space": model.observation_space}


def capture(model: Any) -> dict[str, Any]:
    """The training state of ``model`` and its env (see the module docstring), to pickle."""
    env = model.get_env()
    return {
        "env": dump_vec_env(env) if env is not None else None,
        "model": {k: copy.deepcopy(getattr(model, k)) for k in MODEL_STATE_KEYS if hasattr(model, k)},
        "rng": {
            "python": random.getstate(),
            "numpy": np.random.get_state(),  # noqa: NPY002 (SB3 and its action noise draw from it)
            "torch": torch.get_rng_state(),
            "spaces": {name: copy.deepcopy(space._np_random) for name, space in _spaces(model).items()},
        },
    }


def restore(model: Any, state: dict[str, Any]) -> None:
    """Put a :func:`capture`'d state back into ``model`` (loaded from the same checkpoint)."""
    for key, value in state["model"].items():
        setattr(model, key, value)
    rng = state["rng"]
    random.setstate(rng["python"])
    np.random.set_state(rng["numpy"])  # noqa: NPY002
    torch.set_rng_state(rng["torch"])
    for name, space in _spaces(model).items():
        space._np_random = copy.deepcopy(rng["spaces"][name])
