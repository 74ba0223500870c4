"""Extension from outside the package: a reward term and observation blocks registered here,
in the test module, then computed by the single and the vector env alike.

Also: the built-in terms are entries of the same table (their numpy definitions agree with
the compiled step), an env that names no extra term or block is unchanged, and the
configuration is one record, shared by a vector env's vehicles without throwaway simulations.
"""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import hermies_env
from hermies_env import (
    OBSERVATION_TABLE,
    REWARD_TABLE,
    EnvConfig,
    HermiesEnv,
    StepArrays,
    register_observation_block,
    register_reward_term,
)
from hermies_env.core import REWARD_TERMS
from hermies_env.simulation import Simulation


# ------------------------------------------------------------ the extensions
def heading_error(a: StepArrays) -> np.ndarray:
    """Minus the true yaw's distance from the planned yaw, rad (privileged: the true pose)."""
    return -np.abs(a.pose[:, 2] - a.plan_pose[:, 2])


def encoder_sum(a: StepArrays) -> np.ndarray:
    """The wheels' encoder distances summed, m, as a (S, 1) block."""
    return a.readings["encoder"].sum(axis=1, keepdims=True)


def wheel_lag(a: StepArrays) -> np.ndarray:
    """Each wheel's planned distance now minus its encoder distance, m (one per wheel)."""
    return a.plan["distance"] - a.readings["encoder"]


register_reward_term(
    "heading_error", heading_error, default_weight=0.5, privileged=True, doc="-|yaw - planned yaw|"
)
register_observation_block("encoder_sum", 1, -1e4, 1e4, encoder_sum, unit="m", doc="sum of encoder distances")
register_observation_block("wheel_lag", "per_wheel", -1e4, 1e4, wheel_lag, unit="m", doc="plan minus encoder")

W = 0.7
EXTENDED = {
    "reward_weights": {"tracking": 2.0, "heading_error": W},
    "observation_blocks": ("encoder_sum", "wheel_lag"),
}


def test_the_tables_hold_the_extensions():
    assert (
        REWARD_TABLE["heading_error"].privileged
        and REWARD_TABLE["heading_error"].info_key == "reward_heading_error"
    )
    assert REWARD_TABLE["slip"].privileged and not REWARD_TABLE["ratio"].privileged
    assert tuple(REWARD_TABLE)[:4] == ("ratio", "tracking", "effort", "slip")
    assert REWARD_TERMS == tuple(f"reward_{n}" for n in ("ratio", "tracking", "effort", "slip"))
    assert OBSERVATION_TABLE["wheel_lag"].size is None and OBSERVATION_TABLE["encoder_sum"].size == 1
    with pytest.raises(ValueError, match="built in"):
        register_reward_term("ratio", heading_error)
    with pytest.raises(ValueError, match="built in"):
        register_observation_block("phase", 1, 0, 1, encoder_sum)
    with pytest.raises(ValueError, match="size"):
        register_observation_block("bad_block", 0, 0, 1, encoder_sum)


def test_unknown_names_raise_naming_the_allowed_ones():
    with pytest.raises(ValueError, match="allowed: ratio, tracking, effort, slip, .*heading_error"):
        HermiesEnv(reward_weights={"speed": 1.0})
    with pytest.raises(ValueError, match="observation_blocks.*allowed.*encoder_sum"):
        HermiesEnv(observation_blocks=("nope",))
    with pytest.raises(ValueError, match="heading_error"):
        HermiesEnv(reward_weights={"heading_error": -1.0})


def test_an_env_naming_no_extension_is_unchanged():
    plain, ext = HermiesEnv(), HermiesEnv(**EXTENDED)
    n = plain.n_wheels
    assert ext.observation_space.shape == (plain.observation_space.shape[0] + 1 + n,)
    assert plain.layout.extra == () and plain.config.reward_weights.terms == ()
    assert plain.config.reward_weights.by_name() == {
        "ratio": 0.02,
        "tracking": 1.0,
        "effort": 0.05,
        "slip": 1.0,
    }
    _, info = plain.reset(seed=0)
    _, _, _, _, step_info = plain.step(np.zeros(n))
    assert "reward_heading_error" not in step_info
    assert list(info)[: len(step_info)] == list(step_info)  # the reset info has the step's keys, in order
    # the extended env's default blocks are the plain env's, value for value
    obs_p, _ = plain.reset(seed=1)
    obs_e, _ = ext.reset(seed=1)
    np.testing.assert_array_equal(obs_e[: obs_p.size], obs_p)
    low, high = ext.observation_space.low, ext.observation_space.high
    assert np.all(low[obs_p.size :] == np.float32(-1e4)) and np.all(high[obs_p.size :] == np.float32(1e4))


def _independent(env: HermiesEnv, obs: np.ndarray, info: dict) -> tuple[float, np.ndarray, np.ndarray]:
    """The term and the blocks computed from the env's public state, not from StepArrays."""
    k = env.k
    yaw, planned_yaw = env.history[-1][2], env.plan.pose[k][2]
    q = info["wheel_distance"]
    return -abs(yaw - planned_yaw), np.float32(q.sum()), (env.plan.distance[k] - q).astype(np.float32)


def test_registered_term_and_blocks_in_the_single_env():
    env = gym.make("hermies_env:HermiesRotate-v0", **EXTENDED)
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    sl = u.layout.slices
    assert info["reward_heading_error"] == 0.0 and obs[sl["encoder_sum"]][0] == 0.0
    np.testing.assert_array_equal(obs[sl["wheel_lag"]], np.zeros(u.n_wheels, np.float32))
    rng = np.random.default_rng(0)
    for _ in range(80):
        obs, reward, terminated, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        terms = [key for key in info if key.startswith("reward_")]
        assert terms == [*REWARD_TERMS, "reward_heading_error"]
        assert reward == pytest.approx(sum(info[key] for key in terms), abs=1e-12)
        term, total, lag = _independent(u, obs, info)
        assert info["reward_heading_error"] == W * term
        parts = u.layout.split(obs)
        assert np.float32(parts.extra["encoder_sum"][0]) == total
        np.testing.assert_array_equal(obs[sl["wheel_lag"]], lag)
        if terminated:
            break
    assert u.k > 50


def test_builtin_terms_are_their_table_entries():
    """At one tick per step the table's numpy definitions give the compiled step's terms."""
    env = HermiesEnv(reward_weights={"ratio": 0.3, "tracking": 2.0, "effort": 0.5, "slip": 1.5})
    env.reset(seed=0)
    sim = env.simulation
    weights = env.reward_weights.by_name()
    rng = np.random.default_rng(3)
    for _ in range(40):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        arrays = sim.step_arrays(np.array([0]))
        for name in ("ratio", "tracking", "effort", "slip"):
            value = weights[name] * REWARD_TABLE[name].fn(arrays)[0]
            assert value == pytest.approx(info[f"reward_{name}"], rel=1e-12, abs=1e-15), name
    assert not np.isclose(info["reward_ratio"], 0.0)


def test_single_equals_vector_vehicle_bit_for_bit():
    """Vehicle k of the vector env (one simulation of M) against single envs seeded seed + k,
    with the extensions on, through a Motor Driver at 20 Hz (5 ticks per step)."""
    kw = {**EXTENDED, "action_mode": "motor_driver", "wheel_driver_hz": 20.0}
    m, seed = 3, 4
    venv = gym.make_vec(
        "hermies_env:HermiesRandom-v0", num_envs=m, vectorization_mode="vector_entry_point", **kw
    )
    singles = [gym.make("hermies_env:HermiesRandom-v0", **kw) for _ in range(m)]
    obs, vinfo = venv.reset(seed=seed)
    for k, env in enumerate(singles):
        o, info = env.reset(seed=seed + k)
        np.testing.assert_array_equal(obs[k], o)
        assert vinfo["reward_heading_error"][k] == info["reward_heading_error"] == 0.0
    rng = np.random.default_rng(1)
    for _ in range(60):
        a = rng.uniform(-1, 1, venv.action_space.shape)
        obs, reward, term, _, vinfo = venv.step(a)
        for k, env in enumerate(singles):
            o, r, t, _, info = env.step(a[k])
            np.testing.assert_array_equal(obs[k], o)
            assert reward[k] == r and term[k] == t
            for key, value in info.items():
                if key != "episode_metrics":
                    np.testing.assert_array_equal(vinfo[key][k], value, err_msg=key)
    assert venv.unwrapped.envs[0].k == 300
    # the per-vehicle info dicts of the vector env's building blocks: the single env's, key order included
    u = venv.unwrapped
    a = rng.uniform(-1, 1, venv.action_space.shape)
    batch = u.step_envs(u.check_actions(a), np.arange(m))
    for k, env in enumerate(singles):
        info = env.step(a[k])[4]
        for built in (batch.env_infos()[k], batch.env_info(k)):
            assert list(built) == list(info)
            for key, value in info.items():
                np.testing.assert_array_equal(built[key], value, err_msg=key)


def test_one_configuration_record_and_no_throwaway_simulations(monkeypatch):
    env = HermiesEnv(**EXTENDED, wheel_driver_hz=20.0, steering_correction=0.05)
    cfg = env.config
    assert isinstance(cfg, EnvConfig) and env.simulation.config is cfg
    assert (env.hold, env.dt, env.step_dt, env.action_size) == (cfg.hold, 0.01, 0.05, 2 * env.n_wheels)
    assert env.layout is cfg.layout and env.steering_correction == 0.05
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.hold = 2
    built = []
    original = Simulation.__init__

    def counting(self, config, num_vehicles):
        built.append(num_vehicles)
        original(self, config, num_vehicles)

    monkeypatch.setattr(Simulation, "__init__", counting)
    venv = hermies_env.vector.HermiesRandomVectorEnv(4, **EXTENDED)
    assert built == [4]
    assert all(e.simulation is venv.simulation and e.config == venv.envs[0].config for e in venv.envs)
    with pytest.raises(ValueError, match="configuration"):
        HermiesEnv().attach(venv.simulation, 0)


def test_new_weights_take_effect_at_the_next_reset():
    """``env.reward_weights`` may change between episodes (as ``set_attr`` does), with the same
    registered terms switched on; other terms raise at the reset."""
    from hermies_env import RewardWeights

    a, b = HermiesEnv(**EXTENDED), HermiesEnv(**EXTENDED)
    b.reward_weights = RewardWeights.resolve({"tracking": 2.0, "heading_error": 3 * W})
    a.reset(seed=0)
    b.reset(seed=0)
    rng = np.random.default_rng(5)
    for _ in range(30):
        action = rng.uniform(-1, 1, a.action_space.shape)
        ia, ib = a.step(action)[4], b.step(action)[4]
        assert ib["reward_heading_error"] == pytest.approx(3 * ia["reward_heading_error"], rel=1e-12, abs=0)
    assert ia["reward_heading_error"] < 0
    b.reward_weights = RewardWeights.resolve({"tracking": 2.0})
    with pytest.raises(ValueError, match="heading_error"):
        b.reset(seed=0)
