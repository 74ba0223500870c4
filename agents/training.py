"""Training runs of any algorithm of :data:`agents.algorithms.ALGORITHMS`: checkpoints, exact
resume, the held-out evaluation, ``config.json``, and loading trained models.

:func:`train` runs one :class:`~agents.config.TrainConfig` (``algo``: ``ppo``, ``sac``, ``td3``,
``recurrent_ppo``, ``tqc`` or a registered one); its model directory holds

| file | content |
|---|---|
| ``model.zip`` | the final SB3 model |
| ``vecnormalize.pkl`` | its ``VecNormalize`` statistics (load with ``training=False``) |
| ``config.json`` | algorithm, variant, env id and kwargs, hyperparameters, seed, timesteps, wall-clock, steps/s, library versions |
| ``checkpoints/`` | every ``checkpoint_freq`` steps ``{algo}_{t}_steps.zip``, ``{algo}_vecnormalize_{t}_steps.pkl``, ``{algo}_trainstate_{t}_steps.pkl`` (the envs and generators, :mod:`agents.checkpoint`; the latest only), for off-policy algorithms ``{algo}_replay_buffer.pkl`` (the latest), and ``state.json`` |
| ``evaluations.npz`` | SB3 ``EvalCallback`` format (``timesteps``, ``results``, ``ep_lengths``) plus the episode metrics, on fixed validation seeds |
| ``tensorboard/`` | TensorBoard logs (SB3's ``rollout/``, ``train/`` and this module's ``eval/``) |

A resumed run (``config.resume``) continues from its last checkpoint with the checkpoint's
envs, generators and (off-policy) replay buffer, so that it ends with the model a run that
never stopped ends with; a checkpoint without a training state (a ``SubprocVecEnv`` run, or one
written before) resumes on fresh envs seeded from a new block (:func:`~agents.config.train_env_seed`).

:func:`load_policy` turns such a directory into a :class:`TrainedPolicy`, a policy with
SB3's ``predict`` that normalises observations with the saved statistics, carries a recurrent
model's hidden state and, for a residual variant, adds the correction to its own base
controller; so ``python -m experiments.evaluate --policy DIR`` treats it as the classical
controllers.
"""

from __future__ import annotations

import json
import math
import pickle
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecFrameStack, VecNormalize

from agents import checkpoint as run_state
from agents.algorithms import AlgorithmSpec, get_algorithm
from agents.config import (
    VALIDATION_SEED_BASE,
    TrainConfig,
    residual_spec,
    robot_reward_weights,
    train_env_seed,
)
from agents.features import (
    FeaturesWrapper,
    FilterEstimate,
    ObservationFeatures,
    ObservationMemory,
    VecFeatures,
    VecFilterEstimate,
    features_spec,
    memory_spec,
)
from agents.io import atomic_path, json_default, write_json_atomic
from agents.residual import ResidualAction, ResidualWrapper, VecResidual
from agents.rollouts import (
    DeterministicActor,
    evaluate_batch,
    install_lean_forward,
    install_lean_update,
    make_eval_vec_env,
    native_available,
    remove_lean_forward,
    remove_lean_update,
)
from hermies_env import full_env_id

__all__ = [
    "CheckpointCallback",
    "HeldOutEvalCallback",
    "LinearSchedule",
    "METRICS",
    "TrainResult",
    "TrainedPolicy",
    "is_finished",
    "latest_checkpoint",
    "load_policy",
    "load_vecnormalize",
    "make_train_env",
    "train",
]

METRICS = (
    "ratio_error_pct",
    "rotation_error_pct",
    "final_position_error_m",
    "peak_friction_utilization",
    "rms_torque",
)
_CKPT = re.compile(r"^([a-z0-9_]+?)_(\d+)_steps\.zip$")


# ------------------------------------------------------------------ small helpers
class LinearSchedule:
    """The zoo's ``lin_X``: ``X * progress_remaining`` (1 at the start, 0 at the end)."""

    def __init__(self, initial: float) -> None:
        self.initial = float(initial)

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.initial

    def __repr__(self) -> str:
        return f"lin_{self.initial:g}"


def _schedule(value: Any) -> float | LinearSchedule:
    if isinstance(value, str) and value.startswith("lin_"):
        return LinearSchedule(float(value[4:]))
    return float(value)


_ACTIVATIONS = {
    "tanh": torch.nn.Tanh,
    "relu": torch.nn.ReLU,
    "elu": torch.nn.ELU,
    "leaky_relu": torch.nn.LeakyReLU,
}


def _policy_kwargs(raw: dict[str, Any]) -> dict[str, Any]:
    kw = dict(raw)
    act = kw.get("activation_fn")
    if isinstance(act, str):
        if act not in _ACTIVATIONS:
            raise ValueError(f"activation_fn must be one of {sorted(_ACTIVATIONS)}, got {act!r}")
        kw["activation_fn"] = _ACTIVATIONS[act]
    return kw


def _vec_kind(requested: str | None) -> str:
    if requested is None:
        return "native" if native_available() else "dummy"
    if requested == "native" and not native_available():
        raise ValueError(
            "vec='native' needs hermies_env.vector, which cannot be imported: use dummy or subproc"
        )
    return requested


# -------------------------------------------------------------------- environments
def make_train_env(
    env_id: str,
    n_envs: int,
    seed: int,
    vec: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    residual: dict[str, Any] | None = None,
    features: list[str] | tuple[str, ...] = (),
    memory: dict[str, Any] | None = None,
) -> VecEnv:
    """The training ``VecEnv`` (before ``VecNormalize``): ``n_envs`` sub-envs seeded ``seed + i``.

    ``vec``: ``"native"`` (:func:`agents.vec_env.make_vec_env`; a residual
    variant is a :class:`~agents.residual.VecResidual` over it), ``"dummy"`` or
    ``"subproc"`` (SB3's ``make_vec_env``, a ``Monitor`` and, for a residual
    variant, a :class:`~agents.residual.ResidualWrapper` around each sub-env);
    ``None``: native when available. ``residual``: the wrapper's kwargs, or None.
    ``features``: names from :data:`agents.features.FEATURES`, appended last
    (:class:`~agents.features.VecFeatures`, or a :class:`~agents.features.FeaturesWrapper`
    around each sub-env). ``memory``: :func:`agents.features.memory_spec` (the filter's estimate,
    :class:`~agents.features.VecFilterEstimate`, then SB3's ``VecFrameStack``), over either.
    """
    kind = _vec_kind(vec)
    full_id = full_env_id(env_id)
    env_kwargs = dict(env_kwargs or {})
    if kind == "native":
        from agents.vec_env import make_vec_env as native_make_vec_env

        venv = native_make_vec_env(full_id, n_envs, seed=seed, native=True, **env_kwargs)
        if residual is not None:
            venv = VecResidual(venv, **residual)
        return _with_memory(VecFeatures(venv, features) if features else venv, memory)
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env

    def wrap(env: gym.Env) -> gym.Env:
        if residual is not None:
            env = ResidualWrapper(env, **residual)
        return FeaturesWrapper(env, features) if features else env

    return _with_memory(
        sb3_make_vec_env(
            full_id,
            n_envs=n_envs,
            seed=seed,
            vec_env_cls=SubprocVecEnv if kind == "subproc" else DummyVecEnv,
            env_kwargs=env_kwargs,
            wrapper_class=wrap if (residual is not None or features) else None,
        ),
        memory,
    )


def _with_memory(venv: VecEnv, memory: dict[str, Any] | None) -> VecEnv:
    """``venv`` with the memory of :func:`agents.features.memory_spec` (none for ``None``)."""
    if not memory:
        return venv
    if memory.get("filter"):
        venv = VecFilterEstimate(venv)
    n = int(memory.get("frame_stack", 1))
    return VecFrameStack(venv, n) if n > 1 else venv


# -------------------------------------------------------------------- the policy
class TrainedPolicy:
    """A trained SB3 model as a policy with SB3's ``predict``, on the env's own observations.

    ``predict(observation, state=None, episode_start=None, deterministic=True)``
    takes one observation ``(obs_dim,)`` or a batch ``(n_envs, obs_dim)`` of the
    env, and returns ``(action, state)``: the torque fractions (or Motor Driver setpoints) the
    env takes, and the model's new hidden state (a recurrent model's ``(h, c)``, of shape
    ``(layers, n_envs, units)`` each; ``None`` for the others). In between: the base
    controller's action and the learner's observation (residual variants,
    :class:`~agents.residual.ResidualAction`), the observation features
    (:class:`~agents.features.ObservationFeatures`, if the run had any), the normalisation
    (``normalizer.normalize_obs``, statistics frozen), the model's action (the mean when
    ``deterministic``), and the residual composition. ``episode_start`` (one flag per env)
    resets those envs' hidden state and the base controller's integrators; ``reset()`` resets
    all of the controller's. Pass the returned state back with the next observation.
    """

    def __init__(
        self,
        model: BaseAlgorithm,
        normalizer: VecNormalize | None,
        residual: ResidualAction | None,
        obs_dim: int,
        features: ObservationFeatures | None = None,
        memory: ObservationMemory | None = None,
    ) -> None:
        self.model = model
        self.normalizer = normalizer
        self.residual = residual
        self.obs_dim = int(obs_dim)
        self.features = features
        self.memory = memory

    def reset(self) -> None:
        if self.residual is not None:
            self.residual.controller.reset()
        if self.memory is not None:
            self.memory.reset()

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None, :] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.obs_dim:
            raise ValueError(
                f"observation must have shape ({self.obs_dim},) or (n_envs, {self.obs_dim}), got {obs.shape}"
            )
        if self.residual is not None:
            base = self.residual.base_action(batch, episode_start)
            x = self.residual.observation(batch, base)
        else:
            x = batch
        if self.features is not None:
            x = self.features.append(x, batch)
        if self.memory is not None:
            x = self.memory.apply(x, batch, episode_start)
        if self.normalizer is not None:
            x = self.normalizer.normalize_obs(x)
        starts = None
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool), (batch.shape[0],)).astype(
                np.float32
            )
        out, state = self.model.predict(x, state=state, episode_start=starts, deterministic=deterministic)
        if self.residual is not None:
            action = self.residual.action(base, out)
        else:
            action = np.clip(out, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), state


def _model_dir(path: str | Path) -> Path:
    p = Path(path)
    if p.is_file() and p.name == "model.zip":
        p = p.parent
    if not (p / "config.json").is_file() or not (p / "model.zip").is_file():
        raise ValueError(f"{path} is not a trained model directory (it needs model.zip and config.json)")
    return p


def load_vecnormalize(path: str | Path) -> VecNormalize:
    """Saved ``VecNormalize`` statistics, frozen for evaluation (``training=False``, rewards raw).

    Unpickled as ``VecNormalize.load`` does, without attaching a venv: only
    ``normalize_obs`` is used, which needs none.
    """
    with open(path, "rb") as f:
        vn = pickle.load(f)
    if not isinstance(vn, VecNormalize):
        raise ValueError(f"{path} does not hold VecNormalize statistics")
    vn.training = False
    vn.norm_reward = False
    return vn


def load_policy(path: str | Path, env: gym.Env) -> TrainedPolicy:
    """The trained model in directory ``path`` (or its ``model.zip``) as a policy for ``env``.

    Raises ``ValueError`` when ``env``'s observations do not fit the model (e.g. a
    two-wheel model on the four-wheel vehicle).
    """
    d = _model_dir(path)
    cfg = json.loads((d / "config.json").read_text())
    obs_dim = int(cfg["obs_dim"])
    shape = env.observation_space.shape
    if shape != (obs_dim,):
        raise ValueError(
            f"the model in {d} was trained on observations of {obs_dim} values "
            f"({cfg.get('n_wheels', '?')} wheels); this env's have shape {shape}"
        )
    model = get_algorithm(cfg.get("algo", "ppo")).load_class().load(d / "model.zip", device="cpu")
    normalizer = load_vecnormalize(d / "vecnormalize.pkl") if (d / "vecnormalize.pkl").is_file() else None
    residual = None
    spec = cfg.get("residual")
    if spec is not None:
        residual = ResidualAction.for_env(spec, env)
    names = cfg.get("features") or []
    features = ObservationFeatures(names, int(env.unwrapped.n_wheels)) if names else None
    memory = cfg.get("memory")
    memory = ObservationMemory(memory, env) if memory and memory != _NO_MEMORY else None
    return TrainedPolicy(model, normalizer, residual, obs_dim, features, memory)


#: :func:`agents.features.memory_spec` of a run without memory.
_NO_MEMORY = {"filter": False, "frame_stack": 1}


# --------------------------------------------------------------------- callbacks
class _PeriodicCallback(BaseCallback):
    """Calls :meth:`fire` at the first rollout start ``every`` env steps after the last call (after
    an update: a resumed run loses none), and at the training end unless it just did."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = int(every)
        self._last = 0

    def fire(self) -> None:
        raise NotImplementedError

    def _on_rollout_start(self) -> None:
        if self.num_timesteps - max(self._last, 0) >= self.every:
            self.fire()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self._last != self.num_timesteps:
            self.fire()


class HeldOutEvalCallback(_PeriodicCallback):
    """Evaluate the current policy every ``eval_freq`` env steps on fixed validation seeds.

    Deterministic actions, observations normalised with the training statistics
    (frozen during the evaluation), on a separate vector env with autoreset
    disabled (:func:`agents.rollouts.evaluate_batch`). Writes ``evaluations.npz``
    (SB3 ``EvalCallback`` format plus ``metric_*`` arrays, and the cumulative
    ``wall_clock``) and logs ``eval/*`` to TensorBoard. The untrained policy is
    evaluated at the start of a fresh run.
    """

    def __init__(
        self,
        eval_env: gym.vector.VectorEnv,
        seeds: list[int],
        eval_freq: int,
        path: Path,
        make_policy: Callable[[], TrainedPolicy],
        clock: Callable[[], float],
    ) -> None:
        super().__init__(eval_freq)
        self.eval_env = eval_env
        self.seeds = list(seeds)
        self.eval_freq = int(eval_freq)
        self.path = Path(path)
        self.make_policy = make_policy
        self.clock = clock
        self.eval_seconds = 0.0
        self.history: dict[str, list] = {"timesteps": [], "results": [], "ep_lengths": [], "wall_clock": []}
        for m in METRICS:
            self.history[f"metric_{m}"] = []
        self._last = -1

    def load(self, up_to: int) -> None:
        """Keep the evaluations of an earlier session up to timestep ``up_to`` (resume)."""
        if not self.path.is_file():
            return
        with np.load(self.path) as data:
            keep = data["timesteps"] <= up_to
            for key in self.history:
                if key in data:
                    self.history[key] = list(data[key][keep])
        if self.history["timesteps"]:
            self._last = int(self.history["timesteps"][-1])

    # Evaluations happen at the start of a rollout, i.e. after the update that ended the
    # previous one, so that the policy evaluated at ``t`` steps is the one trained on them
    # (SB3's EvalCallback evaluates in ``on_step``, before the last rollout's update).
    def _on_training_start(self) -> None:
        if not self.history["timesteps"]:
            self.fire()

    def fire(self) -> None:
        t0 = time.perf_counter()
        episodes = evaluate_batch(self.make_policy(), self.eval_env, self.seeds)
        self.eval_seconds += time.perf_counter() - t0
        h = self.history
        h["timesteps"].append(self.num_timesteps)
        h["results"].append([e.total_reward for e in episodes])
        h["ep_lengths"].append([e.steps for e in episodes])
        h["wall_clock"].append(self.clock())
        for m in METRICS:
            h[f"metric_{m}"].append([e.metrics.get(m, math.nan) for e in episodes])
        self._last = self.num_timesteps
        with atomic_path(self.path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **{k: np.asarray(v) for k, v in h.items()})
        self.logger.record("eval/mean_reward", float(np.mean(h["results"][-1])))
        self.logger.record("eval/mean_ep_length", float(np.mean(h["ep_lengths"][-1])))
        for m in METRICS:
            vals = np.abs(np.asarray(h[f"metric_{m}"][-1], dtype=float))
            self.logger.record(
                f"eval/abs_{m}", float(np.nanmean(vals)) if np.isfinite(vals).any() else math.nan
            )
        self.logger.dump(self.num_timesteps)


class CheckpointCallback(_PeriodicCallback):
    """Save the model and the run's training state every ``save_freq`` env steps.

    Files as SB3's ``CheckpointCallback(save_vecnormalize=True, save_replay_buffer=True)``
    names them, with the algorithm's name as prefix (``ppo_{t}_steps.zip``,
    ``ppo_vecnormalize_{t}_steps.pkl``; an off-policy algorithm's replay buffer as
    ``{algo}_replay_buffer.pkl``, the latest only), plus ``{algo}_trainstate_{t}_steps.pkl``
    (the envs, generators and rollout state, :func:`agents.checkpoint.capture`; the latest
    only) and
    ``state.json`` (timesteps, wall-clock so far) for resume; each written atomically.
    A checkpoint is taken at a rollout start (after an update), where a resumed run continues
    as if it never stopped.
    """

    def __init__(
        self,
        save_freq: int,
        directory: Path,
        state: Callable[[], dict[str, Any]],
        prefix: str = "ppo",
        replay_buffer: bool = False,
    ) -> None:
        super().__init__(save_freq)
        self.save_freq = int(save_freq)
        self.directory = Path(directory)
        self.state = state
        self.prefix = prefix
        self.replay_buffer = bool(replay_buffer)

    def _init_callback(self) -> None:
        self._last = self.num_timesteps

    def fire(self) -> None:
        self.save()

    def save(self) -> None:
        t, d, prefix = self.num_timesteps, self.directory, self.prefix
        d.mkdir(parents=True, exist_ok=True)
        with atomic_path(d / f"{prefix}_trainstate_{t}_steps.pkl") as tmp:
            with open(tmp, "wb") as f:
                pickle.dump(run_state.capture(self.model), f, protocol=pickle.HIGHEST_PROTOCOL)
        if self.replay_buffer:
            with atomic_path(d / f"{prefix}_replay_buffer.pkl") as tmp:
                self.model.save_replay_buffer(tmp)
        vn = self.model.get_vec_normalize_env()
        if vn is not None:
            with atomic_path(d / f"{prefix}_vecnormalize_{t}_steps.pkl") as tmp:
                vn.save(str(tmp))
        with atomic_path(d / f"{prefix}_{t}_steps.zip") as tmp:  # last: it marks the checkpoint
            self.model.save(tmp)
        write_json_atomic(d / "state.json", {"num_timesteps": t, "replay_buffer_steps": t, **self.state()})
        for old in d.glob(f"{prefix}_trainstate_*_steps.pkl"):  # the envs' pickles are large: keep the latest
            if old.name != f"{prefix}_trainstate_{t}_steps.pkl":
                old.unlink()
        self._last = t


def latest_checkpoint(model_dir: Path, prefix: str | None = None) -> tuple[int, Path, Path | None] | None:
    """(timesteps, model zip, vecnormalize pkl or None) of the newest checkpoint (of the
    algorithm ``prefix``, if given), or None."""
    d = Path(model_dir) / "checkpoints"
    if not d.is_dir():
        return None
    found = [
        (int(m.group(2)), m.group(1), p)
        for p in d.iterdir()
        if (m := _CKPT.search(p.name)) and (prefix is None or m.group(1) == prefix)
    ]
    if not found:
        return None
    t, name, zip_path = max(found)
    vn = d / f"{name}_vecnormalize_{t}_steps.pkl"
    return t, zip_path, vn if vn.is_file() else None


def _checkpoint_state(ckpt: tuple[int, Path, Path | None]) -> dict[str, Any] | None:
    """The training state saved with checkpoint ``ckpt`` (:func:`agents.checkpoint.capture`), if any."""
    t, zip_path, _ = ckpt
    prefix = _CKPT.search(zip_path.name).group(1)
    path = zip_path.with_name(f"{prefix}_trainstate_{t}_steps.pkl")
    if not path.is_file():
        return None
    with open(path, "rb") as f:
        return pickle.load(f)


# ----------------------------------------------------------------------- training
@dataclass
class TrainResult:
    """What a training run produced (also in its ``config.json``)."""

    model_dir: Path
    variant: str
    env_id: str
    seed: int
    timesteps: int
    wall_clock_s: float
    eval_wall_clock_s: float
    steps_per_s: float
    resumed: bool
    skipped: bool


def _env_kwargs_json(kwargs: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in kwargs.items():
        try:
            json.dumps(v)
            out[k] = v
        except TypeError:
            out[k] = repr(v)
    return out


def is_finished(model_dir: Path, timesteps: int | None = None) -> bool:
    """True when ``model_dir`` holds a finished run (of at least ``timesteps`` steps, if given)."""
    cfg_path = Path(model_dir) / "config.json"
    if not cfg_path.is_file() or not (Path(model_dir) / "model.zip").is_file():
        return False
    cfg = json.loads(cfg_path.read_text())
    return bool(cfg.get("finished")) and (timesteps is None or cfg.get("num_timesteps", 0) >= timesteps)


def _result_from_config(d: Path, skipped: bool) -> TrainResult:
    cfg = json.loads((d / "config.json").read_text())
    return TrainResult(
        d, cfg["variant"], cfg["env_id"], cfg["seed"], cfg["num_timesteps"], cfg["wall_clock_s"],
        cfg["eval_wall_clock_s"], cfg["steps_per_s"], cfg["resumes"] > 0, skipped,
    )  # fmt: skip


def train(config: TrainConfig, verbose: int = 0, callbacks: Sequence[BaseCallback] = ()) -> TrainResult:
    """Train (or, with ``config.resume``, continue) one run of ``config.algo``; see the module docstring.

    A run that is already finished in its directory is returned as it is
    (``skipped=True``) when ``resume`` is set; without ``resume`` an existing run
    directory raises ``ValueError`` instead of being overwritten.

    ``callbacks``: more SB3 callbacks, called after the evaluation and checkpoint callbacks, so
    at a rollout start (or the training end) they find that moment's evaluation already in
    ``evaluations.npz``. An exception raised in one stops the training and propagates (the
    training env is closed; the run directory keeps its last checkpoint).
    """
    out = config.model_dir()
    hp = config.resolved_hyperparams()
    timesteps = int(config.timesteps if config.timesteps is not None else hp["n_timesteps"])
    for key, value in hp.get("env_kwargs", {}).items():  # the zoo's env_kwargs; the config's win
        config.env_kwargs.setdefault(key, value)
    if config.robot_rewards:  # the privileged terms off, the table's other weights kept
        config.env_kwargs["reward_weights"] = robot_reward_weights(config.env_kwargs.get("reward_weights"))
    _check_same_run(out, config, hp)
    if is_finished(out, timesteps) and config.resume:
        return _result_from_config(out, skipped=True)
    run = _resolve_run(config, out, hp, timesteps)
    torch.set_num_threads(config.torch_threads)
    if not run.envs_restored:
        set_random_seed(run.run_seed)
    venv = _normalized_train_env(run)
    model = _build_model(run, venv, verbose)
    done_steps = int(model.num_timesteps) if run.checkpoint is not None else 0
    obs_dim = _env_obs_dim(venv, run.residual, run.features, run.memory)
    clock = _RunClock(run.prior_wall_clock_s, run.prior_eval_wall_clock_s)
    eval_cb = clock.eval_callback = _eval_callback(run, model, obs_dim, clock, done_steps)
    ckpt_cb = CheckpointCallback(
        config.checkpoint_freq or max(timesteps // 10, 1),
        out / "checkpoints",
        lambda: {**clock.state(), "resume_index": run.resume_index},
        prefix=run.spec.checkpoint_prefix,
        replay_buffer=run.spec.off_policy,
    )
    record = _run_record(run, obs_dim, int(venv.get_attr("n_wheels", indices=[0])[0]))
    write_json_atomic(out / "config.json", {**record, "num_timesteps": done_steps, **run.prior_state()})

    try:
        own = [cb for cb in (eval_cb, ckpt_cb) if cb is not None]
        _learn(model, run, [*own, *callbacks], timesteps - done_steps)
    except KeyboardInterrupt:
        ckpt_cb.save()  # resume loses nothing but the partial rollout
        raise
    finally:
        venv.close()
    wall = clock.wall()
    _save_final(model, out)
    write_json_atomic(
        out / "config.json", _finished_record(record, int(model.num_timesteps), wall, clock.eval())
    )
    return _result_from_config(out, skipped=False)


@dataclass(frozen=True)
class _Run:
    """A training run resolved from its config and its directory: what to build, where to resume."""

    config: TrainConfig
    spec: AlgorithmSpec
    out: Path
    hp: dict[str, Any]
    timesteps: int
    n_envs: int
    vec: str
    residual: dict[str, Any] | None
    """The residual wrapper's kwargs (:func:`~agents.config.residual_spec`), None for ``pure``."""
    features: tuple[str, ...]
    """The observation features (:func:`~agents.features.features_spec`), () for none."""
    memory: dict[str, Any]
    """The learner's memory (:func:`~agents.features.memory_spec`)."""
    checkpoint: tuple[int, Path, Path | None] | None
    """The checkpoint to continue from (:func:`latest_checkpoint`); None for a fresh run."""
    resume_index: int
    """0 for a fresh run, +1 at every resume."""
    prior_wall_clock_s: float
    prior_eval_wall_clock_s: float
    saved_state: dict[str, Any] | None = None
    """The checkpoint's training state (:func:`agents.checkpoint.capture`), if it has one."""
    replay_buffer: Path | None = None
    """The replay buffer saved with the checkpoint (off-policy algorithms), if any."""

    @property
    def envs_restored(self) -> bool:
        """True when the session continues the checkpoint's envs and generators (exact resume)."""
        return self.saved_state is not None and self.saved_state.get("env") is not None

    @property
    def run_seed(self) -> int:
        """torch/numpy/model seed of this session: a fresh stream after each resume (used when the
        checkpoint holds no training state)."""
        return self.config.seed + 7919 * self.resume_index

    @property
    def env_seed(self) -> int:
        """Seed of training sub-env 0 in this session's fresh envs (:func:`~agents.config.train_env_seed`;
        a session with :attr:`envs_restored` continues the earlier session's envs instead)."""
        return train_env_seed(self.config.seed, self.n_envs, self.resume_index)

    def prior_state(self) -> dict[str, Any]:
        """The clocks and resume count the run starts this session with (``config.json`` fields)."""
        return {
            "wall_clock_s": self.prior_wall_clock_s,
            "eval_wall_clock_s": self.prior_eval_wall_clock_s,
            "resume_index": self.resume_index,
        }


def _resolve_run(config: TrainConfig, out: Path, hp: dict[str, Any], timesteps: int) -> _Run:
    """The run in ``out``: fresh, or resumed from its last checkpoint (its clocks carried on).

    Raises ``ValueError`` if ``out`` already holds a run and ``config.resume`` is not set (a run
    of another configuration :func:`train` refuses before, :func:`_check_same_run`).
    """
    spec = get_algorithm(config.algo)
    ckpt = latest_checkpoint(out, spec.checkpoint_prefix)
    if not config.resume and (ckpt is not None or (out / "model.zip").exists()):
        raise ValueError(
            f"{out} already holds a training run: pass --resume to continue it, or another --out"
        )
    wall, eval_wall, resume_index, saved, buffer = 0.0, 0.0, 0, None, None
    if ckpt is not None:
        prior = json.loads((out / "checkpoints" / "state.json").read_text())
        wall = prior.get("wall_clock_s", wall)
        eval_wall = prior.get("eval_wall_clock_s", eval_wall)
        resume_index = int(prior.get("resume_index", 0)) + 1
        saved = _checkpoint_state(ckpt)
        path = out / "checkpoints" / f"{spec.checkpoint_prefix}_replay_buffer.pkl"
        if spec.off_policy and path.is_file() and prior.get("replay_buffer_steps") == ckpt[0]:
            buffer = path
    return _Run(
        config=config,
        spec=spec,
        out=out,
        hp=hp,
        timesteps=timesteps,
        n_envs=_n_envs(config, hp),
        vec=_vec_kind(config.vec),
        residual=residual_spec(hp),
        features=tuple(features_spec(hp)),
        memory=memory_spec(hp),
        checkpoint=ckpt,
        resume_index=resume_index,
        prior_wall_clock_s=wall,
        prior_eval_wall_clock_s=eval_wall,
        saved_state=saved,
        replay_buffer=buffer,
    )


def _check_same_run(out: Path, config: TrainConfig, hp: dict[str, Any]) -> None:
    """Raise ``ValueError`` if ``out`` holds a run other than the one asked for: another algorithm,
    variant, action mode, env, seed, sub-env count, env kwargs or hyperparameters (the budget,
    ``n_timesteps``, aside: a resume may extend it). Resuming such a run would continue, and
    reusing a finished one would return, another configuration's model under this one's name."""
    path = out / "config.json"
    if not path.is_file():
        return
    saved = json.loads(path.read_text())
    if saved.get("algo", "ppo") != config.algo:
        raise ValueError(
            f"{out} holds a run of algo {saved.get('algo', 'ppo')!r}, not {config.algo!r}: pass another --out"
        )
    wanted = {
        "variant": config.variant,
        "action_mode": config.action_mode,
        "env_id": config.env_id,
        "seed": config.seed,
        "n_envs": _n_envs(config, hp),
        "env_kwargs": _env_kwargs_json(config.env_kwargs),
    }
    differ = [
        f"{key}: {saved.get(key)!r} there, {value!r} asked"
        for key, value in wanted.items()
        if _as_json(saved.get(key)) != _as_json(value)
    ]
    have_hp, want_hp = saved.get("hyperparams") or {}, _as_json(hp)
    differ += [
        f"hyperparams[{key!r}]: {have_hp.get(key)!r} there, {want_hp.get(key)!r} asked"
        for key in sorted((set(have_hp) | set(want_hp)) - {"n_timesteps"})
        if have_hp.get(key) != want_hp.get(key)
    ]
    if differ:
        raise ValueError(
            f"{out} holds another run than the one asked for ({'; '.join(differ)}): resuming or reusing it "
            "would continue or return that run's model; pass another --out, or remove the directory"
        )


def _n_envs(config: TrainConfig, hp: dict[str, Any]) -> int:
    """The run's sub-env count: the config's, else the table's."""
    return int(config.n_envs if config.n_envs is not None else hp["n_envs"])


def _as_json(value: Any) -> Any:
    """``value`` as ``config.json`` holds it (tuples as lists, numpy values as Python's)."""
    return json.loads(json.dumps(value, default=json_default))


def _normalized_train_env(run: _Run) -> VecEnv:
    """The training env inside ``VecNormalize``: on resume the checkpoint's whole env stack (or,
    without one, fresh envs with the checkpoint's statistics), else fresh."""
    config = run.config
    if run.envs_restored:
        return run_state.load_vec_env(run.saved_state["env"])
    venv = make_train_env(
        config.env_id,
        run.n_envs,
        run.env_seed,
        run.vec,
        config.env_kwargs,
        run.residual,
        run.features,
        run.memory,
    )
    if run.checkpoint is not None and run.checkpoint[2] is not None:
        venv = VecNormalize.load(str(run.checkpoint[2]), venv)
        venv.training = True
        return venv
    norm = run.hp.get("normalize")
    if norm:
        venv = VecNormalize(venv, **(norm if isinstance(norm, dict) else {}))
    return venv


def _build_model(run: _Run, venv: VecEnv, verbose: int) -> BaseAlgorithm:
    """The checkpoint's model on resume (with its replay buffer, generators and rollout state
    when saved); else a new model of the run's algorithm from the hyperparameters (a residual
    variant's action layer zeroed, so that it starts as its base controller)."""
    tb_dir = str(run.out / "tensorboard")
    cls = run.spec.load_class()
    if run.checkpoint is not None:
        model = cls.load(run.checkpoint[1], env=venv, device="cpu", tensorboard_log=tb_dir)
        if run.replay_buffer is not None:
            model.load_replay_buffer(run.replay_buffer)
        if run.envs_restored:
            run_state.restore(model, run.saved_state)
        else:
            model.set_random_seed(run.run_seed)
        return model
    hp, spec = run.hp, run.spec
    kwargs = {k: hp[k] for k in spec.model_keys if k in hp}
    kwargs.update({k: _schedule(hp[k]) for k in spec.schedule_keys if k in hp})
    if isinstance(kwargs.get("train_freq"), list):  # the zoo's [1, "episode"]
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    noise = _action_noise(hp, venv.action_space)
    if noise is not None:
        kwargs["action_noise"] = noise
    model = cls(
        hp.get("policy", spec.policy),
        venv,
        policy_kwargs=_policy_kwargs(hp.get("policy_kwargs", {})),
        tensorboard_log=tb_dir,
        seed=run.run_seed,
        device="cpu",
        verbose=verbose,
        **kwargs,
    )
    if run.residual is not None and spec.action_layers is not None:
        _zero_layers(spec.action_layers(model))
    return model


def _action_noise(hp: dict[str, Any], space: gym.spaces.Box):
    """The zoo's ``noise_type`` (``normal`` or ``ornstein-uhlenbeck``) of std ``noise_std``, or None."""
    kind = hp.get("noise_type")
    if kind is None:
        return None
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    n = int(np.prod(space.shape))
    mean, sigma = np.zeros(n), float(hp.get("noise_std", 0.1)) * np.ones(n)
    if kind == "normal":
        return NormalActionNoise(mean, sigma)
    if kind == "ornstein-uhlenbeck":
        return OrnsteinUhlenbeckActionNoise(mean, sigma)
    raise ValueError(f"noise_type must be normal or ornstein-uhlenbeck, got {kind!r}")


def _env_obs_dim(
    venv: VecEnv,
    residual: dict[str, Any] | None,
    features: tuple[str, ...] = (),
    memory: dict[str, Any] | None = None,
) -> int:
    """Size of the env's own observation: the learner's minus the base action it may observe and
    minus the features (and the memory: one frame of a stack, without the filter's estimate)."""
    n = int(venv.observation_space.shape[0])
    memory = memory or _NO_MEMORY
    n //= int(memory.get("frame_stack", 1))
    if memory.get("filter"):
        n -= FilterEstimate.size
    if features:
        n -= ObservationFeatures(features, int(venv.get_attr("n_wheels", indices=[0])[0])).size
    if residual is not None and residual.get("observe_base_action", True):
        n -= int(venv.get_attr("action_size", indices=[0])[0])
    return n


class _RunClock:
    """Wall-clock seconds of a run across its sessions: the earlier sessions' plus this one's."""

    def __init__(self, prior_wall_s: float, prior_eval_s: float) -> None:
        self.prior_wall_s = float(prior_wall_s)
        self.prior_eval_s = float(prior_eval_s)
        self.eval_callback: HeldOutEvalCallback | None = None
        self._t0 = time.perf_counter()

    def wall(self) -> float:
        return self.prior_wall_s + time.perf_counter() - self._t0

    def eval(self) -> float:
        """Of :meth:`wall`, the seconds spent in the evaluations during training."""
        return self.prior_eval_s + (
            self.eval_callback.eval_seconds if self.eval_callback is not None else 0.0
        )

    def state(self) -> dict[str, float]:
        return {"wall_clock_s": self.wall(), "eval_wall_clock_s": self.eval()}


def _eval_callback(
    run: _Run, model: BaseAlgorithm, obs_dim: int, clock: _RunClock, done_steps: int
) -> HeldOutEvalCallback | None:
    """The evaluation on the validation seeds (None with ``n_eval_episodes=0``), all episodes as
    one batch (one sub-env per seed, whatever the training's sub-env count); on resume it keeps
    the evaluations up to the checkpoint."""
    config = run.config
    if config.n_eval_episodes <= 0:
        return None
    eval_env = make_eval_vec_env(
        config.env_id, config.n_eval_episodes, native=(run.vec == "native"), **config.env_kwargs
    )
    vehicle = eval_env.unwrapped.get_attr("base_vehicle")[0]
    features = ObservationFeatures(run.features, vehicle.n_wheels) if run.features else None

    def current_policy() -> TrainedPolicy:
        res = None if run.residual is None else ResidualAction.for_env(run.residual, eval_env)
        actor = DeterministicActor(model)  # model.predict's actions, without its overhead
        memory = ObservationMemory(run.memory, eval_env) if run.memory != _NO_MEMORY else None
        return TrainedPolicy(actor, model.get_vec_normalize_env(), res, obs_dim, features, memory)

    callback = HeldOutEvalCallback(
        eval_env,
        [VALIDATION_SEED_BASE + k for k in range(config.n_eval_episodes)],
        config.eval_freq or max(run.timesteps // 10, 1),
        run.out / "evaluations.npz",
        current_policy,
        clock.wall,
    )
    if config.resume:
        callback.load(done_steps)
    return callback


def _run_record(run: _Run, obs_dim: int, n_wheels: int) -> dict[str, Any]:
    """The fields of ``config.json`` that do not change during the run."""
    config = run.config
    return {
        "algo": config.algo,
        "variant": config.variant,
        "action_mode": config.action_mode,
        "env_id": config.env_id,
        "env_kwargs": _env_kwargs_json(config.env_kwargs),
        "seed": config.seed,
        "timesteps": run.timesteps,
        "n_envs": run.n_envs,
        "vec": run.vec,
        "hyperparams": run.hp,
        "residual": run.residual,
        "features": list(run.features),
        **({"memory": run.memory} if run.memory != _NO_MEMORY else {}),
        "obs_dim": obs_dim,
        "n_wheels": n_wheels,
        "validation_seeds": [VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + config.n_eval_episodes],
        "train_env_seed": run.env_seed,
        "envs_restored": run.envs_restored,
        "versions": _versions(),
        "finished": False,
        "resumes": run.resume_index,
        "config": {
            k: str(v) if isinstance(v, Path) else v for k, v in asdict(config).items() if k != "env_kwargs"
        },
    }


def _learn(model: BaseAlgorithm, run: _Run, callbacks: list[BaseCallback], remaining: int) -> None:
    """``remaining`` more steps of training (none if the run already has them), with the callbacks."""
    if remaining <= 0:
        return
    # the rollouts' forward pass and the update's evaluation and minibatches without SB3's per-call
    # overhead, the same numbers (agents.rollouts)
    lean = install_lean_forward(model.policy)
    lean_update = install_lean_update(model)
    try:
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(callbacks),
            tb_log_name=run.spec.log_name,
            reset_num_timesteps=run.checkpoint is None,
            progress_bar=run.config.progress_bar,
        )
    finally:
        if lean:
            remove_lean_forward(model.policy)
        if lean_update:
            remove_lean_update(model)


def _finished_record(record: dict[str, Any], steps: int, wall: float, eval_wall: float) -> dict[str, Any]:
    """``config.json`` of the finished run: ``record`` with the steps, clocks and throughputs."""
    return {
        **record,
        "num_timesteps": steps,
        "wall_clock_s": wall,
        "eval_wall_clock_s": eval_wall,
        "steps_per_s": steps / wall if wall > 0 else math.nan,
        "train_steps_per_s": steps / max(wall - eval_wall, 1e-9),
        "finished": True,
    }


def _save_final(model: BaseAlgorithm, out: Path) -> None:
    """``model.zip`` and ``vecnormalize.pkl`` (if the env is normalised), each atomically."""
    with atomic_path(out / "model.zip") as tmp:
        model.save(tmp)
    vn = model.get_vec_normalize_env()
    if vn is not None:
        with atomic_path(out / "vecnormalize.pkl") as tmp:
            vn.save(str(tmp))


def _zero_layers(layers: list[Any]) -> None:
    """Zero the last layer(s) of the policy mean: an untrained residual policy's mean correction is
    exactly 0, so it starts as its base controller (the layer still learns: its gradient
    is the hidden features times the advantage-weighted score)."""
    with torch.no_grad():
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()


def _versions() -> dict[str, str]:
    import stable_baselines3

    out = {
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
    }
    try:
        import sb3_contrib

        out["sb3_contrib"] = sb3_contrib.__version__
    except ImportError:
        pass
    import platform
    from importlib import metadata

    out["python"] = platform.python_version()
    for dist in _SIMULATOR_DISTRIBUTIONS:  # what the simulator's numbers depend on
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out


#: The distributions beside the learning libraries whose versions ``config.json`` records.
_SIMULATOR_DISTRIBUTIONS = ("numba", "pymunk", "scipy")
