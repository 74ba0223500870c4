"""Evaluate a policy on many seeded episodes at once, on a vector env.

:func:`evaluate_batch` is :func:`agents.evaluation.run_episode` for a list of
seeds, ``n_envs`` episodes at a time: episode ``k`` is reset with ``seeds[k]``,
actions are deterministic, and each episode's metrics are its
``info["episode_metrics"]``. The policy sees a batch ``(n_envs, obs_dim)`` with
``episode_start`` marking the sub-envs whose episode has just begun (the
classical controllers and :class:`agents.training.TrainedPolicy` reset those envs'
integrators, and a recurrent model those envs' hidden state) and the ``state`` the policy
returned at the previous step (a recurrent model's hidden state, one row per sub-env). The vector env is the native one of :mod:`hermies_env.vector`
when it is available, else Gymnasium's ``SyncVectorEnv``; both with autoreset
disabled, so every episode starts from the seed given.

:class:`DeterministicActor` is a stable-baselines3 model's deterministic ``predict`` without
SB3's per-call overhead (for the MLP actor-critics of PPO and A2C), which the validation
during training runs at every step of its batch; :func:`lean_forward` is the same for the
forward pass that SB3's rollouts call at every training step, and :func:`lean_evaluate_actions`
and :func:`lean_samples` for the evaluation and the minibatches of PPO's update (installed by
:func:`agents.training.train` while it learns, each only after a probe gives SB3's numbers).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from agents.evaluation import Episode, Policy
from hermies_env import full_env_id

__all__ = [
    "DeterministicActor",
    "evaluate_batch",
    "install_lean_forward",
    "install_lean_update",
    "lean_evaluate_actions",
    "lean_forward",
    "lean_samples",
    "make_eval_vec_env",
    "native_available",
    "remove_lean_forward",
    "remove_lean_update",
]


def native_available() -> bool:
    """True when :mod:`hermies_env.vector` (the native many-vehicles vector env) can be imported."""
    try:
        import hermies_env.vector  # noqa: F401
    except ImportError:
        return False
    return True


def make_eval_vec_env(
    env_id: str, n_envs: int, native: bool | None = None, **env_kwargs: Any
) -> gym.vector.VectorEnv:
    """``n_envs`` copies of ``env_id`` with autoreset disabled (``native=None``: native when available)."""
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    if native is None:
        native = native_available()
    if native:
        return gym.make_vec(
            full_env_id(env_id),
            num_envs=n_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.DISABLED,
            **env_kwargs,
        )
    return gym.make_vec(
        full_env_id(env_id),
        num_envs=n_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED},
        **env_kwargs,
    )


def _metrics_of(info: dict[str, Any], m: int) -> dict[str, float] | None:
    nested = info.get("episode_metrics")
    if nested is None or not info.get("_episode_metrics", np.zeros(m + 1, bool))[m]:
        return None
    return {k: float(v[m]) for k, v in nested.items() if not k.startswith("_")}


def evaluate_batch(policy: Policy, venv: gym.vector.VectorEnv, seeds: Sequence[int]) -> list[Episode]:
    """One deterministic episode of ``policy`` per seed, on ``venv`` (autoreset disabled).

    Returns the episodes in the order of ``seeds``. When fewer seeds remain than
    sub-envs, the idle sub-envs run episodes whose results are discarded.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        return []
    if getattr(venv, "autoreset_mode", None) != AutoresetMode.DISABLED:
        raise ValueError("venv must have autoreset_mode=DISABLED (see make_eval_vec_env)")
    if _native(venv):
        return _evaluate_native(policy, venv, seeds)
    n = venv.num_envs
    queue = list(range(len(seeds)))  # episode indices still to start
    slot = np.full(n, -1)  # episode index of each sub-env, -1 for a discarded one

    def next_seed(m: int) -> int:
        if queue:
            slot[m] = queue.pop(0)
            return seeds[slot[m]]
        slot[m] = -1
        return seeds[m % len(seeds)]

    first = [next_seed(m) for m in range(n)]
    obs, _ = venv.reset(seed=first)
    if hasattr(policy, "reset"):
        policy.reset()
    starts = np.ones(n, dtype=bool)
    state = None  # the policy's (a recurrent model's hidden state), carried from step to step
    totals = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    done_eps: dict[int, Episode] = {}
    while len(done_eps) < len(seeds):
        actions, state = policy.predict(obs, state=state, episode_start=starts, deterministic=True)
        obs, reward, terminated, truncated, info = venv.step(actions)
        starts[:] = False
        totals += reward
        steps += 1
        done = np.asarray(terminated) | np.asarray(truncated)
        if not done.any():
            continue
        fallback = None
        new_seeds: list[int | None] = [None] * n
        for m in np.flatnonzero(done).tolist():
            k = int(slot[m])
            if k >= 0:
                metrics = _metrics_of(info, m)
                if metrics is None:  # truncated: ask the sub-env
                    fallback = fallback if fallback is not None else venv.call("episode_metrics")
                    metrics = {key: float(v) for key, v in fallback[m].items()}
                done_eps[k] = Episode(seeds[k], metrics, float(totals[m]), int(steps[m]))
            new_seeds[m] = next_seed(m)
            totals[m], steps[m] = 0.0, 0
        if len(done_eps) == len(seeds):
            break
        obs, _ = venv.reset(seed=new_seeds, options={"reset_mask": done.copy()})
        starts |= done
    return [done_eps[k] for k in range(len(seeds))]


def _native(venv: Any) -> bool:
    """Whether ``venv`` is the native vector env itself (no wrapper over it)."""
    try:
        from hermies_env.vector import HermiesVectorEnv
    except ImportError:
        return False
    return isinstance(venv, HermiesVectorEnv)


def _evaluate_native(policy: Policy, venv: Any, seeds: list[int]) -> list[Episode]:
    """:func:`evaluate_batch` on the native vector env: only the sub-envs of running episodes step.

    A sub-env whose episode ends with no seed left to start stands still (its row of the
    observations the policy sees stays the episode's last), instead of running an episode to
    discard; steps go through :meth:`~hermies_env.vector.HermiesVectorEnv.step_envs`, without
    the per-step info dicts. Each vehicle steps on its own, and the policy sees a batch of the
    same size at every step, so every episode is the one ``evaluate_batch`` runs on any vector
    env, bit for bit.
    """
    n = venv.num_envs
    queue = list(range(len(seeds)))
    slot = np.full(n, -1)
    first = []
    for m in range(n):  # the sub-envs beyond the seeds run nothing
        slot[m] = queue.pop(0) if queue else -1
        first.append(seeds[slot[m]] if slot[m] >= 0 else seeds[m % len(seeds)])
    venv.reset(seed=first)
    obs = venv.observations()
    if hasattr(policy, "reset"):
        policy.reset()
    live = np.flatnonzero(slot >= 0)
    starts = np.ones(n, dtype=bool)
    state = None
    totals = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    done_eps: dict[int, Episode] = {}
    while live.size:
        actions, state = policy.predict(obs, state=state, episode_start=starts, deterministic=True)
        r = venv.step_envs(venv.check_actions(actions), live)
        obs[live] = r.obs
        starts[:] = False
        totals[live] += r.reward
        steps[live] += 1
        done = r.terminated | r.truncated
        if not done.any():
            continue
        restart = np.zeros(n, dtype=bool)
        for i in np.flatnonzero(done).tolist():
            m = int(live[i])
            metrics = r.metrics.get(m)
            if metrics is None:  # truncated: ask the sub-env
                metrics = {key: float(v) for key, v in venv.envs[m].episode_metrics().items()}
            k = int(slot[m])
            done_eps[k] = Episode(seeds[k], metrics, float(totals[m]), int(steps[m]))
            totals[m], steps[m] = 0.0, 0
            slot[m] = queue.pop(0) if queue else -1
            restart[m] = slot[m] >= 0
        if restart.any():
            venv.reset(
                seed=[seeds[k] if k >= 0 else None for k in slot.tolist()], options={"reset_mask": restart}
            )
            obs[restart] = venv.observations()[restart]
            starts |= restart
        live = np.flatnonzero(slot >= 0)
    return [done_eps[k] for k in range(len(seeds))]


class DeterministicActor:
    """``model.predict(obs, deterministic=True)`` of a stable-baselines3 model, for a batch.

    For an MLP actor-critic (``ActorCriticPolicy`` exactly, of PPO and A2C: a diagonal Gaussian
    on Box spaces, no squashing) it runs what SB3's ``predict`` runs to the action, on the same
    tensors (features, the actor's latent, ``action_net``: the Gaussian's mean, clipped to the
    action space), and skips the rest (the training-mode switch of every module at every call,
    the distribution object), so the actions are SB3's, bit for bit. When the features are
    flattened and the actor is linear layers and Tanh or ReLU (SB3's ``MlpPolicy``), it calls the
    same torch functions on the same parameters without the modules' call overhead. Anything
    else (another policy class, stochastic actions, a hidden state, an unbatched observation)
    goes to ``model.predict``.
    """

    def __init__(self, model: Any) -> None:
        self.model = model
        self._direct = _direct_actor(model.policy)
        self._layers = _actor_layers(model.policy) if self._direct else None
        self._device = model.policy.device  # SB3 finds it by iterating the parameters, at every call
        if self._direct:
            model.policy.set_training_mode(False)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        obs = np.asarray(observation)
        policy = self.model.policy
        if not (self._direct and deterministic and state is None and obs.ndim == 2):
            return self.model.predict(
                observation, state=state, episode_start=episode_start, deterministic=deterministic
            )
        import torch as th
        from stable_baselines3.common.policies import BasePolicy
        from stable_baselines3.common.utils import obs_as_tensor

        with th.no_grad():
            tensor = obs_as_tensor(np.array(obs), self._device)
            if self._layers is not None:  # the float: what SB3's preprocessing does to a Box observation
                mean = _run_layers(tensor.float(), self._layers)
            else:
                features = BasePolicy.extract_features(policy, tensor, policy.pi_features_extractor)
                mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
        space = policy.action_space
        actions = mean.cpu().numpy().reshape((-1, *space.shape))
        return np.clip(actions, space.low, space.high), None


def _actor_layers(policy: Any) -> list[tuple] | None:
    """The actor of an ``MlpPolicy`` as ``(function, *parameters)`` steps, each what its module's
    ``forward`` calls, ending with ``action_net``; None for any other actor."""
    import torch as th

    if not _flat_features(policy):
        return None
    return _plain_layers(th.nn.Sequential(*policy.mlp_extractor.policy_net, policy.action_net))


def _flat_features(policy: Any) -> bool:
    """Whether ``policy``'s features are its one-dimensional observations, flattened."""
    from stable_baselines3.common.torch_layers import FlattenExtractor

    return type(policy.pi_features_extractor) is FlattenExtractor and len(policy.observation_space.shape) == 1


def _plain_layers(net: Any) -> list[tuple] | None:
    """``net`` (a ``Sequential`` of linear layers, Tanh and ReLU) as ``(function, *parameters)`` steps."""
    import torch as th

    functions = {th.nn.Tanh: th.tanh, th.nn.ReLU: th.nn.functional.relu}
    if type(net) is not th.nn.Sequential:
        return None
    steps: list[tuple] = []
    for module in net:
        if type(module) is th.nn.Linear:
            steps.append((th.nn.functional.linear, module.weight, module.bias))
        elif type(module) in functions and not getattr(module, "inplace", False):
            steps.append((functions[type(module)],))
        else:
            return None
    return steps


def _run_layers(x: Any, steps: list[tuple]) -> Any:
    for fn, *params in steps:
        x = fn(x, *params)
    return x


def lean_forward(policy: Any) -> Callable[..., tuple] | None:
    """``policy.forward`` (actions, values, log-probabilities: what SB3's rollouts call at every step)
    of an ``MlpPolicy`` actor-critic as the same torch functions on the same tensors, without
    the modules' and the distribution object's overhead; None for any other policy.

    The steps are SB3's and torch's own, in their order: the float observation, the actor's and
    the critic's layers, ``action_net``, the standard deviation ``ones_like(mean) * exp(log_std)``,
    a reparametrised sample ``mean + eps * std`` with ``eps`` drawn by ``normal_`` (as
    ``Normal.rsample``), and ``Normal.log_prob`` summed over the action's dimensions, so the
    results and the random stream are SB3's bit for bit (:func:`install_lean_forward` checks it
    on a probe before it installs one).
    """
    import math

    import torch as th

    if not _direct_actor(policy) or not policy.share_features_extractor:
        return None
    actor = _actor_layers(policy)
    critic = _plain_layers(policy.mlp_extractor.value_net)
    value = _plain_layers(th.nn.Sequential(policy.value_net))
    if actor is None or critic is None or value is None:
        return None
    log_std = policy.log_std
    shape = policy.action_space.shape
    log_sqrt_2pi = math.log(math.sqrt(2 * math.pi))

    def forward(obs: Any, deterministic: bool = False) -> tuple:
        x = obs.float()
        mean = _run_layers(x, actor)
        values = _run_layers(_run_layers(x, critic), value)
        std = th.ones_like(mean) * log_std.exp()
        if deterministic:
            actions = mean
        else:
            actions = mean + th.empty(mean.shape, dtype=mean.dtype, device=mean.device).normal_() * std
        log_prob = (-((actions - mean) ** 2) / (2 * std**2) - std.log() - log_sqrt_2pi).sum(dim=1)
        return actions.reshape((-1, *shape)), values, log_prob

    return forward


def install_lean_forward(policy: Any) -> bool:
    """Make :func:`lean_forward` ``policy``'s ``forward`` (an attribute of the instance, which
    :func:`remove_lean_forward` takes away) if it gives SB3's results on a probe batch, from the
    same random state, bit for bit; True if installed. The probe leaves torch's generator as it was."""
    import torch as th

    fast = lean_forward(policy)
    if fast is None:
        return False
    probe = th.linspace(-2.0, 2.0, 5 * policy.observation_space.shape[0]).reshape(5, -1)
    with th.no_grad(), th.random.fork_rng(devices=[]):
        state = th.random.get_rng_state()
        ref = type(policy).forward(policy, probe)
        th.random.set_rng_state(state)
        got = fast(probe)
    if not _same_tensors(got, ref):
        return False
    policy.forward = fast
    return True


def remove_lean_forward(policy: Any) -> None:
    """Undo :func:`install_lean_forward` (nothing if none is installed)."""
    policy.__dict__.pop("forward", None)


def lean_evaluate_actions(policy: Any) -> Callable[..., tuple] | None:
    """``policy.evaluate_actions`` (values, log-probabilities, entropies: what PPO's update calls
    at every minibatch) of an ``MlpPolicy`` actor-critic as the same torch functions on the same
    tensors, in SB3's and torch's order, without the modules' and the distribution object's
    overhead; None for any other policy.

    The steps are those of ``ActorCriticPolicy.evaluate_actions``: the float observation, the
    actor's and the critic's layers, ``action_net``, the standard deviation
    ``ones_like(mean) * exp(log_std)``, the two broadcast as ``Normal`` does, ``Normal.log_prob``
    (variance, log-scale, then the quadratic term) summed over the action's dimensions, the value
    head, and ``Normal.entropy`` summed. The same operations in the same order make the same
    autograd graph, so the gradients are SB3's bit for bit too (:func:`install_lean_update`
    checks both on a probe batch before it installs one).
    """
    import math

    import torch as th

    if not _direct_actor(policy) or not policy.share_features_extractor or not _flat_features(policy):
        return None
    actor = _plain_layers(policy.mlp_extractor.policy_net)
    critic = _plain_layers(policy.mlp_extractor.value_net)
    head = _plain_layers(th.nn.Sequential(policy.action_net))
    value = _plain_layers(th.nn.Sequential(policy.value_net))
    if actor is None or critic is None or head is None or value is None:
        return None
    log_std = policy.log_std
    log_sqrt_2pi = math.log(math.sqrt(2 * math.pi))
    half_log_2pi_e = 0.5 + 0.5 * math.log(2 * math.pi)

    def evaluate_actions(obs: Any, actions: Any) -> tuple:
        x = obs.float()
        latent_pi = _run_layers(x, actor)
        latent_vf = _run_layers(x, critic)
        mean = _run_layers(latent_pi, head)
        loc, scale = th.broadcast_tensors(mean, th.ones_like(mean) * log_std.exp())
        var = scale**2
        log_scale = scale.log()
        log_prob = (-((actions - loc) ** 2) / (2 * var) - log_scale - log_sqrt_2pi).sum(dim=1)
        values = _run_layers(latent_vf, value)
        entropy = (half_log_2pi_e + th.log(scale)).sum(dim=1)
        return values, log_prob, entropy

    return evaluate_actions


def lean_samples(buffer: Any) -> Callable[..., Any] | None:
    """``buffer._get_samples`` (a minibatch of PPO's update) of an SB3 ``RolloutBuffer`` that
    makes each array of the flattened buffer a tensor once (sharing its memory) and indexes the
    tensors, instead of copying every minibatch's rows into new tensors; the same values, dtypes
    and shapes. None for any other buffer (dict observations, recurrent, on a GPU)."""
    import torch as th
    from stable_baselines3.common.buffers import RolloutBuffer, RolloutBufferSamples

    if type(buffer) is not RolloutBuffer or th.device(buffer.device).type != "cpu":
        return None
    names = ("observations", "actions", "values", "log_probs", "advantages", "returns")
    held: dict[str, tuple[Any, Any]] = {}  # name: (the array, its tensor); the array kept alive

    def _get_samples(batch_inds: np.ndarray, env: Any = None) -> Any:
        index = th.from_numpy(np.ascontiguousarray(batch_inds))
        out = []
        for name in names:
            array = getattr(buffer, name)
            pair = held.get(name)
            if pair is None or pair[0] is not array:  # the buffer's arrays are new after each swap
                pair = held[name] = (array, th.as_tensor(array))
            rows = pair[1][index]
            out.append(rows if name in ("observations", "actions") else rows.flatten())
        return RolloutBufferSamples(*out)

    return _get_samples


def install_lean_update(model: Any) -> bool:
    """Make :func:`lean_evaluate_actions` ``model.policy``'s ``evaluate_actions`` and
    :func:`lean_samples` ``model.rollout_buffer``'s ``_get_samples`` (attributes of the
    instances, which :func:`remove_lean_update` takes away), each only where it applies and the
    former only if it gives SB3's results and gradients on a probe batch bit for bit; True if
    either was installed."""
    installed = False
    policy = model.policy
    fast = lean_evaluate_actions(policy)
    if fast is not None and _same_evaluation(policy, fast):
        policy.evaluate_actions = fast
        installed = True
    buffer = getattr(model, "rollout_buffer", None)
    samples = lean_samples(buffer) if buffer is not None else None
    if samples is not None:
        buffer._get_samples = samples
        installed = True
    return installed


def remove_lean_update(model: Any) -> None:
    """Undo :func:`install_lean_update` (nothing where none is installed)."""
    model.policy.__dict__.pop("evaluate_actions", None)
    buffer = getattr(model, "rollout_buffer", None)
    if buffer is not None:
        buffer.__dict__.pop("_get_samples", None)


def _same_evaluation(policy: Any, fast: Callable[..., tuple]) -> bool:
    """Whether ``fast`` gives ``policy``'s own ``evaluate_actions`` results and the gradients of
    their sum on a probe batch, bit for bit (the parameters' gradients are left as they were)."""
    import torch as th

    n_obs, n_act = policy.observation_space.shape[0], policy.action_space.shape[0]
    obs = th.linspace(-2.0, 2.0, 5 * n_obs).reshape(5, n_obs)
    actions = th.linspace(-1.5, 1.5, 5 * n_act).reshape(5, n_act)
    params = list(policy.parameters())
    saved = [p.grad for p in params]
    try:
        results = []
        for fn in (lambda o, a: type(policy).evaluate_actions(policy, o, a), fast):
            out = fn(obs, actions)
            grads = th.autograd.grad(sum(t.sum() for t in out), params, allow_unused=True)
            results.append(([t.detach() for t in out], grads))
    finally:
        for p, g in zip(params, saved, strict=True):
            p.grad = g
    (ref, ref_grads), (got, got_grads) = results
    return _same_tensors(got, ref) and _same_tensors(got_grads, ref_grads)


def _same_tensors(got: Sequence[Any], ref: Sequence[Any]) -> bool:
    """Whether two sequences of tensors (or Nones, as unused gradients) are equal element by
    element, bit for bit, with the same dtypes and shapes."""
    import torch as th

    return len(got) == len(ref) and all(
        (a is None and b is None)
        or (a is not None and b is not None and a.dtype == b.dtype and a.shape == b.shape and th.equal(a, b))
        for a, b in zip(got, ref, strict=True)
    )


def _direct_actor(policy: Any) -> bool:
    """Whether :class:`DeterministicActor` may run ``policy``'s actor itself."""
    try:
        from gymnasium import spaces
        from stable_baselines3.common.distributions import DiagGaussianDistribution
        from stable_baselines3.common.policies import ActorCriticPolicy
        from stable_baselines3.common.preprocessing import is_image_space
    except ImportError:
        return False
    return (
        type(policy) is ActorCriticPolicy
        and type(policy.action_dist) is DiagGaussianDistribution
        and isinstance(policy.action_space, spaces.Box)
        and type(policy.observation_space) is spaces.Box
        and not is_image_space(policy.observation_space)
        and not policy.squash_output
    )
