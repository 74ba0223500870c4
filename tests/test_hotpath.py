"""The training hot path: lean SB3 infos, the episode draw, batched validation (issue 17, item 2)."""

from __future__ import annotations

import hashlib

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hermies_env  # noqa: F401  (registers the envs)
from agents.vec_env import make_vec_env, to_sb3
from hermies_env.env import HermiesEnv
from hermies_env.randomization import Randomization
from hermies_env.tasks import rotation
from hermies_env.vector import HermiesVectorEnv

pytest.importorskip("stable_baselines3")


def random_rotation(vehicle, rng, dt):
    return rotation(vehicle, float(rng.uniform(0.3, 0.8)), dt=dt)


QUICK = {"task": random_rotation, "randomization": Randomization(), "control_hz": 20.0, "physics_hz": 200.0}
#: What SB3 (on- and off-policy), VecMonitor, VecNormalize and agents.features / agents.residual
#: read of a step's infos: at an episode's end only.
END_KEYS = {"TimeLimit.truncated", "terminal_observation", "episode_metrics"}


def _equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return np.array_equal(np.asarray(a), np.asarray(b))


def _run_pair(info_keys, steps=480, m=3, limit=230):
    """Lean (``info_keys``) and full infos of two identical adapters stepped alike."""
    lean = to_sb3(HermiesVectorEnv(m, env_cls=HermiesEnv, max_episode_steps=limit, **QUICK), info_keys)
    full = to_sb3(HermiesVectorEnv(m, env_cls=HermiesEnv, max_episode_steps=limit, **QUICK), "all")
    for env in (lean, full):
        env.seed(5)
    np.testing.assert_array_equal(lean.reset(), full.reset())
    rng = np.random.default_rng(1)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(steps):
        a = rng.uniform(-1, 1, (m, 2)).astype(np.float32)
        obs, rew, done, infos = lean.step(a)
        obs_f, rew_f, done_f, infos_f = full.step(a)
        np.testing.assert_array_equal(obs, obs_f)
        np.testing.assert_array_equal(rew, rew_f)
        np.testing.assert_array_equal(done, done_f)
        yield infos, infos_f, done, ends
    assert ends["terminated"] > 0 and ends["truncated"] > 0, ends


def test_lean_infos_hold_what_sb3_reads_with_the_full_values():
    for infos, infos_f, done, ends in _run_pair(()):
        for info, info_f, d in zip(infos, infos_f, done.tolist(), strict=True):
            if not d:
                assert info == {}
                continue
            assert {"TimeLimit.truncated", "terminal_observation"} <= info.keys() <= END_KEYS
            assert set(info_f) >= END_KEYS & set(info)
            assert all(_equal(info[k], info_f[k]) for k in info)
            assert ("episode_metrics" in info) == ("episode_metrics" in info_f)
            ends["truncated" if info["TimeLimit.truncated"] else "terminated"] += 1


def test_info_keys_adds_the_keys_asked_for_at_every_step():
    keys = ("ratio_error_pct", "reward_tracking")
    for infos, infos_f, done, ends in _run_pair(keys):
        for info, info_f, d in zip(infos, infos_f, done.tolist(), strict=True):
            assert info.keys() == set(keys) | (END_KEYS & set(info_f) if d else set())
            assert all(_equal(info[k], info_f[k]) for k in info)
            if d:
                ends["truncated" if info["TimeLimit.truncated"] else "terminated"] += 1


def test_info_keys_are_checked():
    venv = HermiesVectorEnv(1, env_cls=HermiesEnv, **QUICK)
    with pytest.raises(ValueError, match="info_keys holds \\['nope'\\]"):
        to_sb3(venv, ("nope",))
    with pytest.raises(ValueError, match="info_keys must be 'all'"):
        to_sb3(venv, "ratio_error_pct")


def test_vec_monitor_episodes_are_the_same_with_lean_infos():
    kw = {"control_hz": 20.0, "physics_hz": 200.0}
    a = make_vec_env("HermiesRandom-v0", n_envs=2, seed=3, **kw)
    b = make_vec_env("HermiesRandom-v0", n_envs=2, seed=3, info_keys="all", **kw)
    a.reset(), b.reset()
    rng = np.random.default_rng(0)
    seen = 0
    while seen < 3:
        act = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        _, _, done, ia = a.step(act)
        _, _, _, ib = b.step(act)
        for m in np.flatnonzero(done):
            assert ia[m]["episode"]["r"] == ib[m]["episode"]["r"]
            assert ia[m]["episode"]["l"] == ib[m]["episode"]["l"]
            assert _equal(ia[m]["episode_metrics"], ib[m]["episode_metrics"])
            seen += 1


# ------------------------------------------------------------------ the draw
def episodes_digest(kwargs, seeds, steps):
    """SHA-256 over seeds' episodes of HermiesRandom-v0 through the Motor Driver at 20 Hz: the
    vehicle (its repr), the plan's arrays and fields, the reset's observation and info, ``steps``
    steps' observations and rewards under seeded random actions, and the metrics at an end."""
    env = gym.make(
        "hermies_env:HermiesRandom-v0", action_mode="motor_driver", wheel_driver_hz=20.0, **kwargs
    ).unwrapped
    h = hashlib.sha256()
    for s in seeds:
        obs, info = env.reset(seed=s)
        h.update(repr(env.vehicle).encode())
        p = env.plan
        for a in (p.velocity, p.distance, p.acceleration, p.steering, p.steering_rate, p.pose):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((p.kind, p.icr, p.dt, p.segments)).encode())
        h.update(obs.tobytes())
        h.update(repr(sorted(info.items())).encode())
        rng = np.random.default_rng(s)
        n = 0
        while True:
            action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            obs, r, term, trunc, info = env.step(action)
            h.update(obs.tobytes())
            h.update(np.float64(r).tobytes())
            n += 1
            if term or trunc or (steps and n >= steps):
                break
        h.update(repr(sorted(info.get("episode_metrics", {}).items())).encode())
    return h.hexdigest()


#: Recorded from the tree before the draw was made faster (main at 7bd0fd5), on the machine the
#: faster draw was written on, where the two trees give the same digests; then the second digest
#: of each: this code on an AVX-512 machine (AMD EPYC). There the compiled draw and the tree before
#: it differ from the first machine's in the last bits of the floating-point math (the old tree
#: gives yet other digests there), so bit-for-bit equality holds per machine, not across them:
#: a digest must be one of the recorded ones.
RECORDED = {
    "plain": (
        "a9407a00609012651fa58edb98c8b1be83d95678d16898d0d66ad5e1c91c41cd",
        "34b18bb8082508d68e0192ea93d78f1436fc6d92c48349c7a46808c92a4d53a4",
    ),
    "sensors": (
        "63c4f13003d73eb4b2e9c9abf1504e3573d476a7c23dc3a6b9141b7069d69e7a",
        "9e09dd44862de604652b984570b364943ba3f8efb2a8d703d1834a0cfeb7cecf",
    ),
    "full3": (
        "5b65bb556cf83e16398f4b4abc98ac999d1507d324c9de5d98af47354c42ef2d",
        "0f41ad5da90f315241bf5e99ce6371fe8badc655b82e6b0afc89b3593a5d8352",
    ),
    "builders": (
        "a6bcb12c1edb1b452666d177875393032e4beb66b36a647fabbe94c2538271f8",
        "5a5fded0f208965287c3e6952f08e28fd1cf7f0428b8fe038686f34b0dd6cc57",
    ),
}


def test_episodes_drawn_are_the_recorded_ones_bit_for_bit():
    assert episodes_digest({}, range(20), 40) in RECORDED["plain"]
    assert episodes_digest({"sensors": ("gyro", "pose_fix")}, range(5), 40) in RECORDED["sensors"]
    assert episodes_digest({}, range(3), None) in RECORDED["full3"]


@given(
    st.lists(st.floats(0.0, 10.0), min_size=2, max_size=5).filter(lambda w: sum(w) > 0),
    st.integers(0, 2**32 - 1),
)
@settings(max_examples=60, deadline=None)
def test_the_task_draw_is_generator_choices(weights, seed):
    from hermies_env.randomization import _choice, _sign

    p = np.asarray(weights, dtype=float)
    cdf = (p / p.sum()).cumsum()
    cdf /= cdf[-1]
    ours, numpys = np.random.default_rng(seed), np.random.default_rng(seed)
    for _ in range(20):
        assert _choice(ours, cdf) == int(numpys.choice(len(p), p=p / p.sum()))
        assert _sign(ours) == float(numpys.choice([-1.0, 1.0]))
    assert ours.random() == numpys.random()  # the same state after them


def builders_digest(n=200):
    """SHA-256 over ``n`` draws of each builder's plan arrays (or its error message) for seeded
    random arguments at three control periods, on the default vehicle."""
    from hermies_env import tasks

    v = gym.make("hermies_env:HermiesRandom-v0").unwrapped.base_vehicle
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    for j in range(n):
        dt = (0.01, 0.05, 0.002)[j % 3]
        length, k0, k1, crab = (
            rng.uniform(0.5, 6),
            rng.uniform(-0.8, 0.8),
            rng.uniform(-0.8, 0.8),
            rng.uniform(-1.3, 1.3),
        )
        ang, c, d, hd = (
            rng.uniform(-3, 3),
            tuple(rng.uniform(-5, 5, 2)),
            rng.uniform(-5, 5),
            rng.uniform(-1.5, 1.5),
        )
        builds = (
            (tasks.moving_icr_path, (v, length, (k0, k1), crab)),
            (tasks.rotation, (v, ang, c)),
            (tasks.translation, (v, d, hd)),
        )
        for build, args in builds:
            try:
                p = build(*args, dt=dt)
            except ValueError as e:
                h.update(str(e).encode())
                continue
            for a in (p.velocity, p.distance, p.acceleration, p.steering, p.steering_rate, p.pose):
                h.update(a.tobytes())
    return h.hexdigest()


def test_the_builders_give_the_recorded_plans_bit_for_bit():
    assert builders_digest() in RECORDED["builders"]


# ------------------------------------------------------------- validation
def test_the_validation_batch_records_what_one_episode_at_a_time_gives(tmp_path):
    """A tiny pure run through the Motor Driver (the table's features and VecNormalize) on one
    sub-env: the callback's batch of all validation episodes records, seed for seed, the
    numbers of each episode run alone on the single env with the saved policy."""
    from agents.config import VALIDATION_SEED_BASE, TrainConfig
    from agents.evaluation import run_episode
    from agents.training import load_policy, train

    short = {"angle_deg": 10.0, "wheel_driver_hz": 20.0, "reward_weights": {"tracking": 10.0}}
    short["randomization"] = Randomization()  # a different vehicle per seed
    cfg = TrainConfig(
        variant="pure", env="HermiesRotate-v0", timesteps=512, seed=0, out=tmp_path / "run",
        n_envs=1, env_kwargs=short, action_mode="motor_driver", n_eval_episodes=3, eval_freq=512,
        hyperparams=("n_steps:256", "batch_size:128", "n_epochs:2"), checkpoint_freq=512,
        progress_bar=False,
    )  # fmt: skip
    result = train(cfg)
    with np.load(result.model_dir / "evaluations.npz") as ev:
        assert list(ev["timesteps"]) == [0, 512]
        results, lengths = ev["results"][-1], ev["ep_lengths"][-1]
        ratio = ev["metric_ratio_error_pct"][-1]
    env = gym.make("hermies_env:HermiesRotate-v0", action_mode="motor_driver", **short)
    policy = load_policy(result.model_dir, env)
    assert policy.normalizer is not None and policy.features is not None
    alone = [run_episode(policy, env, seed=VALIDATION_SEED_BASE + k) for k in range(3)]
    # the same episodes; the network's float32 products in a batch of 3 differ from a batch of
    # 1 in their last bits (torch's GEMM kernels), so the sums agree to ~1e-12, not bit for bit
    np.testing.assert_array_equal(lengths, [e.steps for e in alone])
    np.testing.assert_allclose(results, [e.total_reward for e in alone], rtol=1e-9, atol=0)
    np.testing.assert_allclose(ratio, [e.metrics["ratio_error_pct"] for e in alone], rtol=1e-6, atol=1e-9)
    assert len(set(results.tolist())) == 3  # three different episodes


def test_the_direct_actor_gives_sb3s_deterministic_actions_bit_for_bit():
    import stable_baselines3 as sb3
    import torch

    from agents.rollouts import DeterministicActor

    env = make_vec_env("HermiesRandom-v0", n_envs=2, seed=0, action_mode="motor_driver")
    rng = np.random.default_rng(0)
    for model in (
        sb3.PPO("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32]}),
        sb3.A2C("MlpPolicy", env, seed=1, device="cpu", policy_kwargs={"log_std_init": -1.0}),
        sb3.PPO("MlpPolicy", env, seed=2, device="cpu", policy_kwargs={"activation_fn": torch.nn.ReLU}),
    ):
        with torch.no_grad():  # means beyond the action bounds too
            model.policy.action_net.weight.mul_(300.0)
        actor = DeterministicActor(model)
        assert actor._direct and actor._layers is not None  # the functional path
        for n in (1, 3, 5, 16):
            obs = rng.normal(0, 3, (n, env.observation_space.shape[0])).astype(np.float32)
            a, state = actor.predict(obs, deterministic=True)
            b, _ = model.predict(obs, deterministic=True)
            assert state is None and a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)
        assert np.abs(b).max() == 1.0  # some actions clipped
    elu = sb3.PPO("MlpPolicy", env, seed=3, device="cpu", policy_kwargs={"activation_fn": torch.nn.ELU})
    actor = DeterministicActor(elu)
    assert actor._direct and actor._layers is None  # an activation it does not know: the modules
    obs = rng.normal(0, 3, (4, env.observation_space.shape[0])).astype(np.float32)
    np.testing.assert_array_equal(
        actor.predict(obs, deterministic=True)[0], elu.predict(obs, deterministic=True)[0]
    )
    sde = sb3.PPO("MlpPolicy", env, use_sde=True, seed=0, device="cpu")
    assert not DeterministicActor(sde)._direct  # another distribution: model.predict
    obs = rng.normal(0, 1, (2, env.observation_space.shape[0])).astype(np.float32)
    np.testing.assert_array_equal(
        DeterministicActor(sde).predict(obs, deterministic=True)[0], sde.predict(obs, deterministic=True)[0]
    )


#: The MLP actor-critics the lean forward and update are checked on: SB3's default, ReLU with
#: another initial log-std, and separate layer widths for the actor and the critic.
LEAN_ARCHS = pytest.mark.parametrize(
    "policy_kwargs",
    [{}, {"activation_fn": "relu", "log_std_init": -1.3}, {"net_arch": {"pi": [32], "vf": [16, 16]}}],
    ids=["tanh", "relu", "separate"],
)


def lean_arch_ppo(policy_kwargs):
    """(an SB3 PPO with ``policy_kwargs``, "relu" as torch's ReLU, on two motor-driver sub-envs, the env)."""
    import stable_baselines3 as sb3
    import torch

    kw = dict(policy_kwargs)
    if kw.get("activation_fn") == "relu":
        kw["activation_fn"] = torch.nn.ReLU
    env = make_vec_env("HermiesRandom-v0", n_envs=2, seed=0, action_mode="motor_driver")
    return sb3.PPO("MlpPolicy", env, seed=0, device="cpu", policy_kwargs=kw), env


def lean_case(policy_kwargs, lean):
    """(``lean_arch_ppo``'s model, its policy, ``lean(policy)`` asserted to apply, a generator, 64
    observations drawn from it, the env): the opening of the lean calls' bitwise tests."""
    import torch

    model, env = lean_arch_ppo(policy_kwargs)
    fast = lean(model.policy)
    assert fast is not None
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.normal(0, 3, (64, env.observation_space.shape[0]))).float()
    return model, model.policy, fast, rng, obs, env


def assert_same_tensors(got, ref):
    """Each tensor of ``got`` is ``ref``'s, bit for bit, with its dtype and shape."""
    import torch

    for a, b in zip(got, ref, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)


@LEAN_ARCHS
def test_the_lean_forward_gives_sb3s_rollout_step_bit_for_bit(policy_kwargs):
    import torch

    from agents.rollouts import install_lean_forward, lean_forward, remove_lean_forward

    _, policy, fast, _, obs, _ = lean_case(policy_kwargs, lean_forward)
    for deterministic in (False, True):
        with torch.no_grad():
            torch.manual_seed(5)
            ref = (*type(policy).forward(policy, obs, deterministic), torch.rand(3))  # and the stream after
            torch.manual_seed(5)
            got = (*fast(obs, deterministic), torch.rand(3))
        assert_same_tensors(got, ref)
    assert install_lean_forward(policy) and policy.forward is not type(policy).forward
    with torch.no_grad():
        torch.manual_seed(5)
        a = policy(obs)[0]  # the module call goes to the lean forward
        torch.manual_seed(5)
        assert torch.equal(a, type(policy).forward(policy, obs)[0])
    remove_lean_forward(policy)
    assert "forward" not in vars(policy)


def other_ppos(env):
    """PPOs on ``env`` whose policies the lean forward and evaluation leave to SB3: an activation
    other than tanh and ReLU, a state-dependent exploration, separate feature extractors."""
    import stable_baselines3 as sb3
    import torch

    return (
        sb3.PPO("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"activation_fn": torch.nn.ELU}),
        sb3.PPO("MlpPolicy", env, seed=0, device="cpu", use_sde=True),
        sb3.PPO("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"share_features_extractor": False}),
    )


def test_the_lean_forward_leaves_other_policies_to_sb3():
    from agents.rollouts import install_lean_forward, lean_forward

    env = make_vec_env("HermiesRandom-v0", n_envs=2, seed=0, action_mode="motor_driver")
    for model in other_ppos(env):
        assert lean_forward(model.policy) is None
        assert not install_lean_forward(model.policy) and "forward" not in vars(model.policy)


@LEAN_ARCHS
def test_the_lean_update_gives_sb3s_evaluation_and_gradients_bit_for_bit(policy_kwargs):
    import torch

    from agents.rollouts import install_lean_update, lean_evaluate_actions, remove_lean_update

    model, policy, fast, rng, obs, env = lean_case(policy_kwargs, lean_evaluate_actions)
    actions = torch.as_tensor(rng.normal(0, 2, (64, env.action_space.shape[0]))).float()
    params = list(policy.parameters())
    results = []
    for fn in (lambda o, a: type(policy).evaluate_actions(policy, o, a), fast):
        out = fn(obs, actions)
        # a loss of PPO's form, so that every output's gradient reaches every parameter
        loss = out[0].square().mean() - (out[1].exp() * 0.3).mean() - 0.01 * out[2].mean()
        results.append((out, torch.autograd.grad(loss, params)))
    (ref, ref_grads), (got, got_grads) = results
    assert_same_tensors(got, ref)
    for a, b in zip(got_grads, ref_grads, strict=True):
        assert torch.equal(a, b)
    assert install_lean_update(model)
    assert "evaluate_actions" in vars(policy) and "_get_samples" in vars(model.rollout_buffer)
    remove_lean_update(model)
    assert "evaluate_actions" not in vars(policy) and "_get_samples" not in vars(model.rollout_buffer)


def test_the_lean_minibatches_are_sb3s():
    import stable_baselines3 as sb3

    from agents.rollouts import lean_samples

    env = make_vec_env("HermiesRandom-v0", n_envs=4, seed=0, action_mode="motor_driver")
    model = sb3.PPO("MlpPolicy", env, seed=0, device="cpu", n_steps=16, batch_size=24)
    buffer = model.rollout_buffer
    rng = np.random.default_rng(1)
    for _ in range(2):  # a second rollout: new arrays, which the lean minibatches must follow
        buffer.reset()
        for name in ("observations", "actions", "rewards", "values", "log_probs", "advantages", "returns"):
            getattr(buffer, name)[:] = rng.normal(size=getattr(buffer, name).shape)
        buffer.full = True
        batches = {}
        for lean in (False, True):
            buffer.__dict__.pop("_get_samples", None)
            if lean:
                buffer._get_samples = lean_samples(buffer)
            np.random.seed(3)  # noqa: NPY002 (SB3's get() draws its permutation from the global generator)
            batches[lean] = [list(b) for _ in range(2) for b in buffer.get(24)]
        assert len(batches[True]) == 2 * 3  # 64 rows: two of 24 and one of 16, twice
        for ours, theirs in zip(batches[True], batches[False], strict=True):
            assert_same_tensors(ours, theirs)
    buffer.__dict__.pop("_get_samples", None)
    assert lean_samples(sb3.SAC("MlpPolicy", env, device="cpu", buffer_size=100).replay_buffer) is None


def test_the_lean_update_leaves_other_policies_to_sb3():
    import stable_baselines3 as sb3

    from agents.rollouts import install_lean_update, lean_evaluate_actions

    env = make_vec_env("HermiesRandom-v0", n_envs=2, seed=0, action_mode="motor_driver")
    for model in other_ppos(env):
        assert lean_evaluate_actions(model.policy) is None
        install_lean_update(model)  # the minibatches only
        assert "evaluate_actions" not in vars(model.policy) and "_get_samples" in vars(model.rollout_buffer)
    sac = sb3.SAC("MlpPolicy", env, device="cpu", buffer_size=100)
    assert not install_lean_update(sac)


def test_training_with_the_lean_forward_and_update_learns_the_same_weights(tmp_path, monkeypatch):
    import stable_baselines3 as sb3
    import torch

    import agents.training as training
    from agents.config import TrainConfig

    def run(name):
        cfg = TrainConfig(variant="pure", env="HermiesRotate-v0", timesteps=1024, seed=0, out=tmp_path / name,
                          n_envs=4, env_kwargs={"angle_deg": 10.0}, n_eval_episodes=0, checkpoint_freq=10**9,
                          hyperparams=("n_steps:128", "batch_size:128", "n_epochs:2"), progress_bar=False)  # fmt: skip
        training.train(cfg)
        return sb3.PPO.load(tmp_path / name / "model.zip", device="cpu").policy.state_dict()

    installed = []
    real, real_update = training.install_lean_forward, training.install_lean_update
    monkeypatch.setattr(
        training, "install_lean_forward", lambda p: installed.append(real(p)) or installed[-1]
    )
    monkeypatch.setattr(
        training, "install_lean_update",
        lambda m: installed.append(real_update(m) and "evaluate_actions" in vars(m.policy)) or installed[-1],
    )  # fmt: skip
    lean = run("lean")
    monkeypatch.setattr(training, "install_lean_forward", lambda p: False)
    monkeypatch.setattr(training, "install_lean_update", lambda m: False)
    plain = run("plain")
    assert installed == [True, True]
    assert lean.keys() == plain.keys()
    for key in lean:
        assert torch.equal(lean[key], plain[key]), key
