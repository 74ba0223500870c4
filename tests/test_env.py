"""The Gymnasium environments: API checks, determinism, reward, info, validation."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hermies_env
from hermies_env import ENV_IDS, FOUR_WHEEL, HermiesEnv, tasks

PER_STEP_KEYS = {
    "wheel_distance",
    "rotation_ratio",
    "ratio_error_pct",
    "pose",
    "slip_velocity",
    "tyre_force",
    "normal_load",
    "friction_utilization",
}
METRIC_KEYS = {
    "ratio_error_pct",
    "rotation_error_pct",
    "final_position_error_m",
    "peak_friction_utilization",
    "rms_torque",
}


def short(env_id, **kw):
    """A quick version of each env: a short task so whole episodes run in a fraction of a second."""
    if env_id == "HermiesRotate-v0":
        kw.setdefault("angle_deg", 10.0)
    if env_id == "HermiesTranslate-v0":
        kw.setdefault("distance", 0.3)
    return gym.make(f"hermies_env:{env_id}", **kw)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    env = gym.make(f"hermies_env:{env_id}")
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(f"hermies_env:{env_id}")
    sb3_checker.check_env(env.unwrapped, warn=True)


def test_registered_without_explicit_import():
    assert all(i in gym.registry for i in ENV_IDS)
    assert gym.spec("HermiesRotate-v0").max_episode_steps == hermies_env.MAX_EPISODE_STEPS


def rollout(env, seed, n=300, action_seed=7):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    out = [obs]
    infos = []
    for _ in range(n):
        obs, r, term, trunc, info = env.step(
            rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32)
        )
        out.append(obs)
        infos.append(info)
        if term or trunc:
            break
    return np.array(out), infos


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_actions_same_everything(env_id):
    o1, i1 = rollout(short(env_id), 3)
    o2, i2 = rollout(short(env_id), 3)
    np.testing.assert_array_equal(o1, o2)
    assert all(same(a, b) for a, b in zip(i1, i2))


def test_random_env_draws_differ_by_seed():
    env = gym.make("hermies_env:HermiesRandom-v0")
    env.reset(seed=1)
    v1, p1 = env.unwrapped.vehicle, env.unwrapped.plan
    env.reset(seed=2)
    v2, p2 = env.unwrapped.vehicle, env.unwrapped.plan
    assert v1 != v2
    assert p1.n_steps != p2.n_steps or not np.array_equal(p1.velocity, p2.velocity)
    env.reset(seed=1)
    assert env.unwrapped.vehicle == v1


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_envs_pickle(env_id):
    env = short(env_id)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.full(env.action_space.shape, 0.1, np.float32))
    clone = pickle.loads(pickle.dumps(env))
    a = np.full(env.action_space.shape, 0.2, np.float32)
    o1 = env.step(a)[0]
    o2 = clone.step(a)[0]
    np.testing.assert_array_equal(o1, o2)


def test_reward_is_the_sum_of_its_terms_and_info_is_complete():
    env = short("HermiesRotate-v0")
    env.reset(seed=0)
    term = False
    while not term:
        obs, r, term, trunc, info = env.step(np.array([0.05, 0.04], np.float32))
        parts = [v for k, v in info.items() if k.startswith("reward_")]
        assert len(parts) == 4
        assert r == pytest.approx(sum(parts), abs=1e-12)
        assert PER_STEP_KEYS <= info.keys()
        assert np.all(info["friction_utilization"] < 1.0)
        assert not trunc
    assert set(info["episode_metrics"]) == METRIC_KEYS
    assert all(np.isfinite(v) for v in info["episode_metrics"].values())


def test_reward_weights_scale_the_terms():
    base = short("HermiesRotate-v0")
    double = short("HermiesRotate-v0", reward_weights={"tracking": 2.0})
    for env in (base, double):
        env.reset(seed=0)
    a = np.array([0.05, 0.04], np.float32)
    for _ in range(300):
        i1 = base.step(a)[4]
        i2 = double.step(a)[4]
    assert i2["reward_tracking"] == pytest.approx(2.0 * i1["reward_tracking"])
    with pytest.raises(ValueError, match="effort"):
        HermiesEnv(reward_weights={"effort": -1.0})


def test_four_wheel_env_reports_wheel_ratio_errors():
    env = short("HermiesRotate-v0", vehicle=FOUR_WHEEL, center=(0.0, 3.0))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8 * 4 + 1,)
    for _ in range(400):
        info = env.step(np.full(4, 0.05, np.float32))[4]
    assert info["wheel_ratio_error_pct"].shape == (4,)
    assert info["wheel_ratio_error_pct"][0] == pytest.approx(0.0)


@pytest.mark.parametrize(
    "action, match",
    [
        (np.array([np.nan, 0.0], np.float32), "finite"),
        (np.array([np.inf, 0.0], np.float32), "finite"),
        (np.zeros(3, np.float32), "shape"),
    ],
)
def test_bad_actions_raise(action, match):
    env = short("HermiesRotate-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


def test_out_of_range_actions_saturate_the_motor():
    env = short("HermiesRotate-v0")
    env.reset(seed=0)
    info = env.step(np.array([5.0, -5.0], np.float32))[4]
    limit = env.unwrapped.vehicle.wheels[0].torque_limit
    np.testing.assert_allclose(info["torque"], [limit, -limit])


def test_rate_validation():
    with pytest.raises(ValueError, match="physics_hz must be a whole multiple"):
        HermiesEnv(control_hz=100, physics_hz=250)
    with pytest.raises(ValueError, match="control_hz"):
        HermiesEnv(control_hz=-1)
    env = HermiesEnv(
        task=tasks.rotation(hermies_env.HERMIES_III, 0.3, dt=0.005), control_hz=200, physics_hz=2000
    )
    assert env.substeps == 10


def test_ground_truth_only_on_request():
    plain = short("HermiesRotate-v0")
    gt = short("HermiesRotate-v0", observe_ground_truth=True)
    o1, _ = plain.reset(seed=0)
    o2, _ = gt.reset(seed=0)
    assert o2.shape[0] == o1.shape[0] + 3 + 2
    np.testing.assert_array_equal(o1, o2[: o1.shape[0]])
    layout = gt.unwrapped.layout
    for _ in range(400):
        o2 = gt.step(np.array([0.1, 0.08], np.float32))[0]
    parts = layout.split(o2)
    np.testing.assert_allclose(parts.true_pose, gt.unwrapped.plant.pose, atol=1e-5)


def test_episode_terminates_when_the_plan_ends():
    env = short("HermiesTranslate-v0")
    env.reset(seed=0)
    n = 0
    term = False
    while not term:
        term = env.step(np.zeros(2, np.float32))[2]
        n += 1
    assert n == env.unwrapped.plan.n_steps
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))


def test_rgb_render_draws_the_vehicle():
    pytest.importorskip("matplotlib")
    env = short("HermiesRotate-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(50):
        env.step(np.array([0.1, 0.08], np.float32))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 10  # not a blank canvas
    env.close()
