"""The native vector env: registration, same dynamics as the single env, autoreset, seeds, SB3."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers import TimeLimit

from agents.vec_env import make_vec_env, to_sb3
from hermies_env import ENV_IDS, HermiesEnv, Randomization, tasks
from hermies_env.core import REWARD_TERMS
from hermies_env.vector import HermiesVectorEnv

#: Tolerance of every comparison with the single env that is not bit-for-bit: the
#: reward terms and infos go through numpy reductions in batch where the single env
#: uses np.dot / np.linalg.norm, which may round the last bit differently on another
#: BLAS. (The dynamics and the observations are compared for exact equality.)
ATOL = 1e-12


def native(env_id, num_envs, **kw):
    return gym.make_vec(
        f"hermies_env:{env_id}", num_envs=num_envs, vectorization_mode="vector_entry_point", **kw
    )


def short_kwargs(env_id):
    """Short tasks so that whole episodes take a fraction of a second."""
    return {"HermiesRotate-v0": {"angle_deg": 10.0}, "HermiesTranslate-v0": {"distance": 0.3}}.get(env_id, {})


def random_rotation(vehicle, rng, dt):
    """Rotations of random size, so that the sub-envs' episodes end at different steps (132 to 222 at 20 Hz)."""
    return tasks.rotation(
        vehicle, float(rng.uniform(0.02, 0.5)) * float(rng.choice([-1.0, 1.0])), (2.0, 2.0), dt=dt
    )


#: A quick randomised env: the plant is rebuilt at every reset, control at 20 Hz.
QUICK = {"task": random_rotation, "randomization": Randomization(), "control_hz": 20.0, "physics_hz": 200.0}


def assert_info_equal(a, b, path="info"):
    """Two vector infos (dicts of arrays with ``_key`` masks) agree in keys, masks, dtypes and values."""
    assert a.keys() == b.keys(), f"{path}: keys {sorted(a)} != {sorted(b)}"
    for key in a:
        x, y = a[key], b[key]
        where = f"{path}[{key!r}]"
        if isinstance(x, dict):
            assert_info_equal(x, y, where)
        elif x.dtype == object:
            assert x.shape == y.shape, where
            for u, v in zip(x, y, strict=True):
                if isinstance(u, np.ndarray):
                    np.testing.assert_array_equal(u, v, err_msg=where)
                else:
                    assert u == v or (u is None and v is None), where
        else:
            assert x.dtype == y.dtype and x.shape == y.shape, (
                f"{where}: {x.dtype}{x.shape} != {y.dtype}{y.shape}"
            )
            np.testing.assert_allclose(x, y, rtol=0, atol=ATOL, err_msg=where)


# ---------------------------------------------------------------- registration
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec_for_every_registered_id(env_id):
    kw = short_kwargs(env_id)
    venv = native(env_id, 3, **kw)
    assert isinstance(venv.unwrapped, HermiesVectorEnv)
    assert type(gym.make_vec(f"hermies_env:{env_id}", num_envs=2, **kw).unwrapped) is type(venv.unwrapped)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.unwrapped.max_episode_steps == gym.spec(env_id).max_episode_steps
    single = gym.make(f"hermies_env:{env_id}", **kw)
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space.shape == (3, *single.observation_space.shape)
    # step for step the same as SyncVectorEnv over the single env
    sync = gym.make_vec(f"hermies_env:{env_id}", num_envs=3, vectorization_mode="sync", **kw)
    obs, info = venv.reset(seed=5)
    obs_s, info_s = sync.reset(seed=5)
    np.testing.assert_array_equal(obs, obs_s)
    assert_info_equal(info, info_s)
    rng = np.random.default_rng(1)
    for _ in range(30):
        a = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)
        out, out_s = venv.step(a), sync.step(a)
        assert out[0].dtype == np.float32 and venv.observation_space.contains(out[0])
        np.testing.assert_array_equal(out[0], out_s[0])
        np.testing.assert_allclose(out[1], out_s[1], rtol=0, atol=ATOL)
        assert_info_equal(out[4], out_s[4])
    venv.close()
    sync.close()


# -------------------------------------------------------------- same dynamics
def test_same_dynamics_as_the_single_env_over_whole_episodes():
    """Vehicle k of the vector env against a single env seeded seed + k: a full
    HermiesRandom-v0 episode (random physics and task) and the start of the next
    one (the plant rebuilt in the shared space), for every k."""
    m, seed = 3, 11
    venv = native("HermiesRandom-v0", m)
    singles = [gym.make("hermies_env:HermiesRandom-v0") for _ in range(m)]
    obs, _ = venv.reset(seed=seed)
    for k, env in enumerate(singles):
        np.testing.assert_array_equal(obs[k], env.reset(seed=seed + k)[0])
    rng = np.random.default_rng(0)
    episodes = np.zeros(m, dtype=int)
    after = np.zeros(m, dtype=int)  # steps into the second episode
    steps = 0
    while (after < 50).any():
        a = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)
        obs, reward, term, trunc, info = venv.step(a)
        steps += 1
        for k, env in enumerate(singles):
            if after[k] >= 50:
                continue
            if episodes[k] == 1 and after[k] == 0:  # NEXT_STEP: this step reset vehicle k
                o, i = env.reset()
                np.testing.assert_array_equal(obs[k], o)
                assert reward[k] == 0.0 and not term[k] and not trunc[k] and info["_goal_ratio"][k]
                after[k] = 1
                continue
            o, r, t, tr, i = env.step(a[k])
            np.testing.assert_array_equal(obs[k], o)  # bit-identical
            np.testing.assert_array_equal(info["pose"][k], i["pose"])
            np.testing.assert_array_equal(info["wheel_distance"][k], i["wheel_distance"])
            assert abs(reward[k] - r) <= ATOL
            for key in ("slip_velocity", "tyre_force", "friction_utilization", "reward_ratio", "reward_slip"):
                np.testing.assert_allclose(info[key][k], i[key], rtol=0, atol=ATOL)
            assert (term[k], trunc[k]) == (t, tr)
            if t or tr:
                assert t, "a HermiesRandom-v0 episode should end by completing its plan"
                metrics = {key: v[k] for key, v in info["episode_metrics"].items() if not key.startswith("_")}
                for key, value in i["episode_metrics"].items():
                    assert math.isclose(metrics[key], value, abs_tol=ATOL) or (
                        math.isnan(value) and math.isnan(metrics[key])
                    )
                episodes[k] += 1
            elif episodes[k] == 1:
                after[k] += 1
                if after[k] == 50:
                    # the sub-env's own state is kept in step: what episode_metrics and render read
                    sub, ref = venv.unwrapped.envs[k], env.unwrapped
                    assert sub.k == ref.k == 49
                    np.testing.assert_array_equal(sub.plant.pose, ref.plant.pose)
                    np.testing.assert_array_equal(sub.plant.ws, ref.plant.ws)
                    assert sub.plant.time == ref.plant.time
                    np.testing.assert_array_equal(np.array(sub.history), np.array(ref.history))
    assert steps > 1000, "whole episodes"


# ------------------------------------------------------------------- autoreset
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_autoreset_matches_sync_vector_env(mode):
    """Episodes of different lengths, some terminated, some truncated (TimeLimit), plants
    rebuilt at every reset: everything returned equals SyncVectorEnv's, infos included."""
    m, limit = 4, 190
    venv = HermiesVectorEnv(m, env_cls=HermiesEnv, max_episode_steps=limit, autoreset_mode=mode, **QUICK)
    sync = SyncVectorEnv(
        [lambda: TimeLimit(HermiesEnv(**QUICK), max_episode_steps=limit) for _ in range(m)],
        autoreset_mode=mode,
    )
    obs, info = venv.reset(seed=3)
    obs_s, info_s = sync.reset(seed=3)
    np.testing.assert_array_equal(obs, obs_s)
    assert_info_equal(info, info_s)
    rng = np.random.default_rng(2)
    seen = {"terminated": 0, "truncated": 0, "final_obs": 0, "reset": 0}
    for _ in range(400):
        a = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)
        obs, reward, term, trunc, info = venv.step(a)
        obs_s, reward_s, term_s, trunc_s, info_s = sync.step(a)
        np.testing.assert_array_equal(obs, obs_s)
        np.testing.assert_allclose(reward, reward_s, rtol=0, atol=ATOL)
        np.testing.assert_array_equal(term, term_s)
        np.testing.assert_array_equal(trunc, trunc_s)
        assert_info_equal(info, info_s)
        seen["terminated"] += int(term.sum())
        seen["truncated"] += int((trunc & ~term).sum())
        seen["final_obs"] += int(info.get("_final_obs", np.zeros(m, bool)).sum())
        seen["reset"] += int(info.get("_goal_ratio", np.zeros(m, bool)).sum())
        if mode == AutoresetMode.NEXT_STEP:
            # a reset step: reward 0, not done, the reset info (the step's keys, at the reset's
            # state: time 0, no reward, no wheel moved)
            r = info.get("_goal_ratio", np.zeros(m, bool))
            assert np.all(reward[r] == 0.0) and not term[r].any() and not trunc[r].any()
            assert np.all(info["time"][r] == 0.0) and np.all(info["wheel_distance"][r] == 0.0)
            assert all(np.all(info[key][r] == 0.0) for key in REWARD_TERMS)
    assert seen["terminated"] >= 3 and seen["truncated"] >= 2, seen
    # vehicles rebuilt at every reset: each vehicle's space holds exactly its current bodies
    # (chassis, caster forks, anchors) and its casters' three joints each, nothing left over
    fleet = venv.unwrapped.simulation.fleet
    for k, env in enumerate(venv.envs):
        space = env.plant.space
        assert space is fleet.spaces[k] and env.plant.body in space.bodies
        assert set(space.bodies) == {fleet.bodies[k], *fleet.forks[k], *fleet.anchors[k]}
        assert len(space.constraints) == 3 * len(env.vehicle.casters)
    done = seen["terminated"] + seen["truncated"]
    if mode == AutoresetMode.SAME_STEP:
        assert seen["reset"] == seen["final_obs"] == done
    else:  # each done sub-env is reset at the next step (the last ones may still be pending)
        assert done - m <= seen["reset"] <= done and seen["final_obs"] == 0


def test_disabled_autoreset_needs_reset_mask():
    venv = HermiesVectorEnv(
        2, env_cls=HermiesEnv, max_episode_steps=3, autoreset_mode=AutoresetMode.DISABLED, **QUICK
    )
    venv.reset(seed=0)
    a = np.zeros(venv.action_space.shape, dtype=np.float32)
    for _ in range(3):
        _, _, _, trunc, _ = venv.step(a)
    assert trunc.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(a)
    reference = HermiesEnv(**QUICK)
    obs, info = venv.reset(seed=[None, 7], options={"reset_mask": np.array([False, True])})
    np.testing.assert_array_equal(obs[1], reference.reset(seed=7)[0])
    assert info["_goal_ratio"].tolist() == [False, True]
    with pytest.raises(RuntimeError):
        venv.step(a)  # sub-env 0 is still finished
    venv.reset(options={"reset_mask": np.array([True, False])})
    venv.step(a)


# ----------------------------------------------------------------------- seeds
def test_per_vehicle_seeds():
    venv = HermiesVectorEnv(3, env_cls=HermiesEnv, **QUICK)
    obs, _ = venv.reset(seed=40)
    mus = [env.vehicle.tyre.mu for env in venv.envs]
    assert len(set(mus)) == 3, "each vehicle draws its own physics"
    for k in range(3):
        ref = HermiesEnv(**QUICK)
        np.testing.assert_array_equal(obs[k], ref.reset(seed=40 + k)[0])
        assert ref.vehicle.tyre.mu == mus[k]
    obs_list, _ = venv.reset(seed=[42, 40, 41])
    np.testing.assert_array_equal(obs_list, obs[[2, 0, 1]])
    assert [env.vehicle.tyre.mu for env in venv.envs] == [mus[2], mus[0], mus[1]]
    with pytest.raises(ValueError, match="3 seeds"):
        venv.reset(seed=[1, 2])
    # the same seed gives the same trajectories
    runs = []
    for _ in range(2):
        v = HermiesVectorEnv(3, env_cls=HermiesEnv, **QUICK)
        v.reset(seed=9)
        runs.append([v.step(np.full(v.action_space.shape, 0.3, dtype=np.float32))[0] for _ in range(20)])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


# ----------------------------------------------------------------- validation
def test_invalid_actions_raise_and_change_nothing():
    venv = native("HermiesRotate-v0", 3, angle_deg=10.0)
    venv.reset(seed=0)
    good = np.full(venv.action_space.shape, 0.5, dtype=np.float32)
    bad = good.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"finite.*\[1\]"):
        venv.step(bad)
    bad[1, 0] = np.inf
    with pytest.raises(ValueError, match="finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="shape"):
        venv.step(good[:2])
    obs = venv.step(good)[0]
    fresh = native("HermiesRotate-v0", 3, angle_deg=10.0)
    fresh.reset(seed=0)
    np.testing.assert_array_equal(obs, fresh.step(good)[0])


def test_construction_errors():
    with pytest.raises(gym.error.ResetNeeded):
        HermiesVectorEnv(2).step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="num_envs"):
        HermiesVectorEnv(0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        HermiesVectorEnv(1, autoreset_mode="sometimes")

    class Custom(HermiesEnv):
        def step(self, action):
            return super().step(action)

    with pytest.raises(TypeError, match="SyncVectorEnv"):
        HermiesVectorEnv(1, env_cls=Custom)


# ------------------------------------------------------------------------- SB3
def test_sb3_adapter_matches_dummy_vec_env():
    """SB3 semantics (same-step reset, terminal_observation, TimeLimit.truncated) against DummyVecEnv."""
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    m, limit = 3, 40
    ours = to_sb3(HermiesVectorEnv(m, env_cls=HermiesEnv, max_episode_steps=limit, **QUICK), info_keys="all")
    ref = vec_env.DummyVecEnv(
        [lambda: TimeLimit(HermiesEnv(**QUICK), max_episode_steps=limit) for _ in range(m)]
    )
    ours.seed(8)
    ref.seed(8)
    np.testing.assert_array_equal(ours.reset(), ref.reset())
    rng = np.random.default_rng(3)
    dones_seen = 0
    for _ in range(2 * limit + 5):
        a = rng.uniform(-1, 1, (m, 2)).astype(np.float32)
        obs, rew, done, infos = ours.step(a)
        obs_r, rew_r, done_r, infos_r = ref.step(a)
        np.testing.assert_array_equal(obs, obs_r)
        np.testing.assert_allclose(rew, rew_r, rtol=0, atol=1e-6)  # float32
        np.testing.assert_array_equal(done, done_r)
        for i, i_r in zip(infos, infos_r, strict=True):
            assert i.keys() == i_r.keys()
            assert i["TimeLimit.truncated"] == i_r["TimeLimit.truncated"]
            np.testing.assert_allclose(i["reward_tracking"], i_r["reward_tracking"], rtol=0, atol=ATOL)
            if "terminal_observation" in i:
                np.testing.assert_array_equal(i["terminal_observation"], i_r["terminal_observation"])
        dones_seen += int(done.sum())
    assert dones_seen == 2 * m
    assert ours.get_attr("n_wheels") == [2] * m
    assert (
        ours.env_method("episode_metrics", indices=[0])[0].keys()
        == ref.env_method("episode_metrics")[0].keys()
    )


def test_ppo_learns_on_the_native_vector_env():
    ppo = pytest.importorskip("stable_baselines3")
    env = make_vec_env("HermiesRandom-v0", n_envs=4, seed=0)
    model = ppo.PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=512)
    assert model.num_timesteps == 512
    changed = [
        not np.array_equal(b.numpy(), p.detach().numpy())
        for b, p in zip(before, model.policy.parameters(), strict=True)
    ]
    assert any(changed), "PPO updated the policy"
    env.close()


def test_make_vec_env_backends_agree():
    pytest.importorskip("stable_baselines3")
    kw = {"angle_deg": 10.0}
    a = make_vec_env("HermiesRotate-v0", n_envs=2, seed=4, **kw)
    b = make_vec_env("HermiesRotate-v0", n_envs=2, seed=4, native=False, **kw)
    np.testing.assert_array_equal(a.reset(), b.reset())
    act = np.full((2, 2), 0.2, dtype=np.float32)
    for _ in range(5):
        np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])
    with pytest.raises(ValueError, match="native=False"):
        make_vec_env("HermiesRotate-v0", n_envs=2, subprocess=True)


def test_a_steps_info_masks_are_separate_arrays():
    env = HermiesVectorEnv(3, env_cls=HermiesEnv, **QUICK)
    env.reset(seed=0)
    *_, infos = env.step(np.zeros(env.action_space.shape))
    masks = [infos[k] for k in infos if k.startswith("_") and k != "_episode_metrics"]
    assert len(masks) > 2 and all(m.dtype == np.bool_ and m.shape == (3,) and m.all() for m in masks)
    masks[0][:] = False  # a caller may change one mask in place: the others stay
    assert all(m.all() for m in masks[1:])
    assert not any(np.shares_memory(a, b) for i, a in enumerate(masks) for b in masks[i + 1 :])
