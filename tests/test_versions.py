"""The env versions: one table (hermies_env.ENV_VERSIONS), -v0 unchanged, -v1's and -v2's defaults
everywhere, and -v2's velocity target measured from the plan's."""

import gymnasium as gym
import numpy as np
import pytest

import hermies_env
from agents.vec_env import make_vec_env
from controllers.registry import controller_class
from hermies_env import (
    ENV_IDS,
    ENV_IDS_V1,
    ENV_IDS_V2,
    ENV_IDS_V3,
    ENV_IDS_V4,
    ENV_VERSIONS,
    LATEST_ENV_IDS,
    HermiesRotateEnv,
    env_ids,
)
from hermies_env.observation import TRACKING_ERROR_SCALE

#: A short rotation (about 90 steps at 20 Hz, 450 at 100 Hz).
SHORT = {"angle_deg": 10.0}
V1 = {"observation_blocks": ("tracking_error",), "reward_weights": {"ratio": 0.2, "tracking": 10.0}}


def run(env, n_steps, seed=0, action_seed=1):
    """Observations, rewards and info values of ``n_steps`` random actions (fixed by ``action_seed``)."""
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    out = [(obs.copy(), 0.0, info)]
    for _ in range(n_steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        out.append((obs.copy(), r, info))
        if term or trunc:
            break
    return out


def assert_same_episode(a, b):
    assert len(a) == len(b)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
        assert ia.keys() == ib.keys()
        for key in ia:
            np.testing.assert_array_equal(np.asarray(ia[key]), np.asarray(ib[key]), err_msg=key)


def test_version_table_and_ids():
    assert ENV_IDS == ("HermiesRotate-v0", "HermiesTranslate-v0", "HermiesRandom-v0")
    assert ENV_IDS_V1 == ("HermiesRotate-v1", "HermiesTranslate-v1", "HermiesRandom-v1")
    assert ENV_IDS_V2 == ("HermiesRotate-v2", "HermiesTranslate-v2", "HermiesRandom-v2")
    assert ENV_IDS_V3 == ("HermiesRotate-v3", "HermiesTranslate-v3", "HermiesRandom-v3")
    assert ENV_IDS_V4 == ("HermiesRotate-v4", "HermiesTranslate-v4", "HermiesRandom-v4")
    assert (
        LATEST_ENV_IDS == ENV_IDS_V4 == env_ids() and env_ids("v1") == ENV_IDS_V1 and env_ids("v0") == ENV_IDS
    )
    assert ENV_VERSIONS["v0"] == {}
    assert ENV_VERSIONS["v3"] == {**ENV_VERSIONS["v2"], "caster_solver": "resolved"}
    assert ENV_VERSIONS["v4"] == {**ENV_VERSIONS["v2"], "caster_solver": "implicit"}
    for env_id in (*ENV_IDS, *ENV_IDS_V1, *ENV_IDS_V2, *ENV_IDS_V3, *ENV_IDS_V4):
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == hermies_env.MAX_EPISODE_STEPS and spec.vector_entry_point
    assert gym.spec("HermiesRotate-v0").entry_point == "hermies_env.env:HermiesRotateEnv"
    assert gym.spec("HermiesRotate-v0").kwargs == {}
    with pytest.raises(ValueError, match="version must be one of"):
        env_ids("v9")


@pytest.mark.parametrize("action_mode", ["torque", "motor_driver"])
def test_v0_episode_is_the_default_env(action_mode):
    made = gym.make("hermies_env:HermiesRotate-v0", action_mode=action_mode, **SHORT)
    direct = HermiesRotateEnv(action_mode=action_mode, **SHORT)
    assert made.unwrapped.wheel_driver_hz == 100.0 and made.unwrapped.observation_blocks == ()
    assert made.unwrapped.reward_weights == direct.reward_weights
    assert_same_episode(run(made, 120), run(direct, 120))


@pytest.mark.parametrize("action_mode", ["torque", "motor_driver"])
def test_v1_has_its_documented_defaults(action_mode):
    env = gym.make("hermies_env:HermiesRotate-v1", action_mode=action_mode, **SHORT)
    u = env.unwrapped
    assert u.observation_blocks == ("tracking_error",)
    assert (u.reward_weights.ratio, u.reward_weights.tracking) == (0.2, 10.0)
    assert (u.reward_weights.effort, u.reward_weights.slip) == (0.05, 1.0)
    assert u.wheel_driver_hz == (20.0 if action_mode == "motor_driver" else 100.0)
    v0 = gym.make("hermies_env:HermiesRotate-v0", action_mode=action_mode)
    assert env.observation_space.shape[0] == v0.observation_space.shape[0] + u.n_wheels
    extra = {"wheel_driver_hz": 20.0} if action_mode == "motor_driver" else {}
    direct = HermiesRotateEnv(action_mode=action_mode, **SHORT, **V1, **extra)
    assert_same_episode(run(env, 60), run(direct, 60))


def test_tracking_error_block_is_plan_minus_encoder_soft_clipped():
    env = gym.make("hermies_env:HermiesRotate-v1", action_mode="motor_driver")
    layout = env.unwrapped.layout
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(3)
    seen = []
    for _ in range(80):
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        parts = layout.split(obs)
        d = parts.plan_distance - parts.encoder_distance
        want = TRACKING_ERROR_SCALE * np.tanh(d / TRACKING_ERROR_SCALE)
        np.testing.assert_allclose(parts.extra["tracking_error"], want, atol=1e-6)
        seen.append(np.abs(d).max())
    assert max(seen) > TRACKING_ERROR_SCALE  # the clip was exercised: the block stays within it
    assert np.abs(parts.extra["tracking_error"]).max() <= TRACKING_ERROR_SCALE
    assert not hermies_env.OBSERVATION_TABLE["tracking_error"].privileged


def test_user_kwargs_override_version_defaults():
    env = gym.make(
        "hermies_env:HermiesRotate-v1", action_mode="motor_driver", wheel_driver_hz=100.0,
        reward_weights={"ratio": 1.0}, observation_blocks=(),
    )  # fmt: skip
    u = env.unwrapped
    assert u.wheel_driver_hz == 100.0 and u.observation_blocks == ()
    assert (u.reward_weights.ratio, u.reward_weights.tracking) == (1.0, 1.0)  # replaced as a whole
    assert_same_episode(
        run(env, 60), run(HermiesRotateEnv(action_mode="motor_driver", reward_weights={"ratio": 1.0}), 60)
    )
    with pytest.raises(ValueError, match="observation_blocks"):
        gym.make("hermies_env:HermiesRotate-v1", observation_blocks=("no_such_block",))


@pytest.mark.parametrize("version", ["v1", "v2"])
@pytest.mark.parametrize("native", [True, False])
def test_vector_vehicle_k_is_the_single_env_of_its_version(native, version):
    m, n_steps = 3, 40
    kw = {"action_mode": "motor_driver", **SHORT}
    reference = "plan" if version == "v2" else "absolute"
    if native:
        venv = gym.make_vec(
            f"hermies_env:HermiesRotate-{version}", num_envs=m, vectorization_mode="vector_entry_point", **kw
        )
        assert venv.unwrapped.envs[0].wheel_driver_hz == 20.0
        assert venv.unwrapped.envs[0].setpoint_reference == reference
        obs, _ = venv.reset(seed=10)
    else:  # the agents' native SB3 vec env
        venv = make_vec_env(f"HermiesRotate-{version}", n_envs=m, seed=10, **kw)
        assert venv.get_attr("wheel_driver_hz") == [20.0] * m
        assert venv.get_attr("setpoint_reference") == [reference] * m
        obs = venv.reset()
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (n_steps, m, 4))
    rows = [obs.copy()]
    for t in range(n_steps):
        out = venv.step(actions[t])
        rows.append(out[0].copy())
    for k in range(m):
        single = gym.make(f"hermies_env:HermiesRotate-{version}", **kw)
        o, _ = single.reset(seed=10 + k)
        np.testing.assert_array_equal(o, rows[0][k])
        for t in range(n_steps):
            o, *_ = single.step(actions[t, k])
            np.testing.assert_array_equal(o, rows[t + 1][k], err_msg=f"vehicle {k}, step {t}")


@pytest.mark.parametrize("action_mode", ["torque", "motor_driver"])
def test_v2_is_v1_with_the_setpoint_measured_from_the_plan(action_mode):
    env = gym.make("hermies_env:HermiesRotate-v2", action_mode=action_mode, **SHORT)
    u = env.unwrapped
    assert u.setpoint_reference == ("plan" if action_mode == "motor_driver" else "absolute")
    v1 = gym.make("hermies_env:HermiesRotate-v1", action_mode=action_mode, **SHORT)
    assert env.observation_space == v1.observation_space and env.action_space == v1.action_space
    if action_mode == "torque":  # nothing changes for torques
        assert_same_episode(run(env, 60), run(v1, 60))
    else:
        extra = {"wheel_driver_hz": 20.0, "setpoint_reference": "plan"}
        direct = HermiesRotateEnv(action_mode=action_mode, **SHORT, **V1, **extra)
        assert_same_episode(run(env, 60), run(direct, 60))


def test_a_plan_relative_action_is_the_absolute_one_shifted_by_the_plan():
    """Action ``a`` on -v2 asks for the velocity target that ``a + plan_velocity / full scale`` asks
    for on -v1 (the same steps to float32 rounding of the action), clipped to the full scale."""
    rel = gym.make("hermies_env:HermiesRotate-v2", action_mode="motor_driver", **SHORT)
    ab = gym.make("hermies_env:HermiesRotate-v1", action_mode="motor_driver", **SHORT)
    full = rel.unwrapped.base_vehicle.wheels[0].gains.velocity_full_scale
    n = rel.unwrapped.n_wheels
    o_rel, _ = rel.reset(seed=0)
    o_ab, _ = ab.reset(seed=0)
    rng = np.random.default_rng(2)
    clipped = 0
    for _ in range(60):
        a = rng.uniform(-1, 1, 2 * n).astype(np.float32)
        a[:n] *= 0.3
        plan_v = rel.unwrapped.layout.split(o_rel).plan_velocity
        b = a.copy()
        b[:n] = np.clip(plan_v / full + a[:n], -1.0, 1.0)
        clipped += int(np.any(np.abs(plan_v / full + a[:n]) > 1.0))
        o_rel, r_rel, *_ = rel.step(a)
        o_ab, r_ab, *_ = ab.step(b)
        np.testing.assert_allclose(o_rel, o_ab, rtol=1e-5, atol=1e-5)
        assert r_rel == pytest.approx(r_ab, rel=1e-5, abs=1e-6)
    # the zero action follows the plan: the independent-wheel controller's setpoints exactly
    pol = controller_class("independent").from_env(rel)
    obs, _ = rel.reset(seed=0)
    for _ in range(20):
        action, _ = pol.predict(obs)
        np.testing.assert_array_equal(action[:n], np.zeros(n, np.float32))
        obs, *_ = rel.step(action)


@pytest.mark.parametrize("name", ["independent", "force"])
def test_controllers_act_the_same_through_either_reference(name):
    """A controller built from a -v2 env sends the setpoint minus the plan's: its episode is its
    -v1 episode (to the float32 rounding of the actions)."""
    metrics = []
    for version in ("v1", "v2"):
        env = gym.make(f"hermies_env:HermiesRotate-{version}", action_mode="motor_driver", **SHORT)
        pol = controller_class(name).from_env(env)
        assert pol.setpoint_reference == ("plan" if version == "v2" else "absolute")
        obs, _ = env.reset(seed=0)
        while True:
            action, _ = pol.predict(obs)
            obs, _, term, trunc, info = env.step(action)
            if term or trunc:
                break
        metrics.append(info["episode_metrics"])
    for key in ("ratio_error_pct", "rotation_error_pct", "final_position_error_m"):
        assert metrics[1][key] == pytest.approx(metrics[0][key], abs=0.02), key


def test_setpoint_reference_is_checked():
    with pytest.raises(ValueError, match="setpoint_reference must be one of"):
        HermiesRotateEnv(action_mode="motor_driver", setpoint_reference="relative")
    with pytest.raises(ValueError, match="needs action_mode='motor_driver'"):
        HermiesRotateEnv(action_mode="torque", setpoint_reference="plan")
    env = HermiesRotateEnv(action_mode="motor_driver", setpoint_reference="plan")
    with pytest.raises(ValueError, match="setpoint_reference must be one of"):
        controller_class("force").from_env(env, setpoint_reference="zero")


@pytest.mark.parametrize("action_mode", ["torque", "motor_driver"])
@pytest.mark.parametrize("version, solver", [("v3", "resolved"), ("v4", "implicit")])
def test_v3_and_v4_are_v2_with_their_caster_solver(version, solver, action_mode):
    """-v3 and -v4: -v2's spaces and defaults, their casters solved as ``caster_solver="resolved"``
    (Chipmunk's joints) and ``"implicit"`` (in the contact solve, no joints) do; the same episode as
    -v2 given that kwarg, and another one than the version before's."""
    env = gym.make(f"hermies_env:HermiesRandom-{version}", action_mode=action_mode)
    before = gym.make(f"hermies_env:HermiesRandom-v{int(version[1]) - 1}", action_mode=action_mode)
    assert env.unwrapped.caster_solver == solver and before.unwrapped.caster_solver != solver
    assert bool(env.unwrapped.simulation.fleet.joints[0]) == (solver != "implicit")
    assert env.observation_space == before.observation_space and env.action_space == before.action_space
    assert env.unwrapped.setpoint_reference == before.unwrapped.setpoint_reference
    same = gym.make("hermies_env:HermiesRandom-v2", action_mode=action_mode, caster_solver=solver)
    assert_same_episode(run(env, 150, seed=1), run(same, 150, seed=1))
    ends = [run(e, 150, seed=1)[-1][2]["pose"] for e in (env, before)]
    assert not np.array_equal(ends[0], ends[1])
    with pytest.raises(ValueError, match="caster_solver must be one of"):
        gym.make(f"hermies_env:HermiesRandom-{version}", caster_solver="exact")
    with pytest.raises(ValueError, match="swivel_model must be 'coulomb'"):
        gym.make("hermies_env:HermiesRandom-v4", swivel_model="regularised")
