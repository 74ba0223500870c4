"""Observation features for the learners (agents.features): what they compute, the wrappers that
append them, and a trained model that carries them to evaluation."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from agents.config import TrainConfig, hyperparams_for, residual_spec  # noqa: E402
from agents.evaluation import run_episode  # noqa: E402
from agents.features import FEATURES, FeaturesWrapper, ObservationFeatures, VecFeatures, features_spec  # noqa: E402
from agents.ppo import load_policy, make_train_env, train  # noqa: E402
from hermies_env.observation import ObservationLayout  # noqa: E402

ROTATE = "hermies_env:HermiesRotate-v0"
SHORT = {"angle_deg": 10.0}


@settings(max_examples=25, deadline=None)
@given(n_wheels=st.integers(2, 6), rows=st.integers(1, 5), seed=st.integers(0, 2**31 - 1))
def test_features_are_the_differences_of_their_blocks(n_wheels, rows, seed):
    layout = ObservationLayout(n_wheels)
    obs = np.random.default_rng(seed).normal(size=(rows, layout.size + 3)).astype(np.float32)
    f = ObservationFeatures(["velocity_error", "tracking_error"], n_wheels)
    out = f.compute(obs)
    assert out.shape == (rows, 2 * n_wheels) and f.size == 2 * n_wheels
    s = layout.slices
    dv = obs[:, s["plan_velocity"]] - obs[:, s["encoder_velocity"]]
    dx = obs[:, s["plan_distance"]] - obs[:, s["encoder_distance"]]
    np.testing.assert_allclose(out[:, :n_wheels], 0.2 * np.tanh(dv / 0.2), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(out[:, n_wheels:], 0.1 * np.tanh(dx / 0.1), rtol=1e-6, atol=1e-7)
    assert np.all(np.abs(out[:, :n_wheels]) <= 0.2) and np.all(np.abs(out[:, n_wheels:]) <= 0.1)
    np.testing.assert_array_equal(f.append(obs, obs)[:, : obs.shape[1]], obs)


def test_the_wrapper_passes_the_checker_and_its_bounds_hold_the_features():
    env = FeaturesWrapper(gym.make(ROTATE, **SHORT, action_mode="motor_driver"), ["tracking_error"])
    check_env(env.unwrapped, skip_render_check=True)  # the base env, as the checker asks
    check_env(env, skip_render_check=True)
    n = env.unwrapped.n_wheels
    assert env.observation_space.shape == (env.unwrapped.observation_space.shape[0] + n,)
    obs, _ = env.reset(seed=1)
    for _ in range(300):
        obs, *_ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
    s = ObservationLayout(n).slices
    d = obs[s["plan_distance"]] - obs[s["encoder_distance"]]
    np.testing.assert_allclose(obs[-n:], 0.1 * np.tanh(d / 0.1), atol=1e-6)
    small = np.zeros((1, obs.size - n), np.float32)
    small[0, s["plan_distance"]] = 0.004  # 4 mm behind: the feature is the error itself, to 0.2 %
    feature = ObservationFeatures(["tracking_error"], n).compute(small)
    np.testing.assert_allclose(feature, 0.004, rtol=2e-3)


def test_the_vec_wrapper_equals_the_gym_wrapper_and_fixes_terminal_observations():
    names = ["tracking_error"]
    native = make_train_env("HermiesRotate-v0", 2, seed=5, vec="native", env_kwargs=SHORT, features=names)
    dummy = make_train_env("HermiesRotate-v0", 2, seed=5, vec="dummy", env_kwargs=SHORT, features=names)
    assert isinstance(native, VecFeatures)
    assert native.observation_space == dummy.observation_space
    a, b = native.reset(), dummy.reset()
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    terminal_seen = False
    for _ in range(900):  # past the 10 deg rotation's end: both envs reset once
        act = rng.uniform(-1, 1, (2, native.action_space.shape[0])).astype(np.float32)
        a, _, da, ia = native.step(act)
        b, _, db, ib = dummy.step(act)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(da, db)
        for m in range(2):
            if da[m]:
                terminal_seen = True
                t = ia[m]["terminal_observation"]
                assert t.shape == native.observation_space.shape
                np.testing.assert_array_equal(t, ib[m]["terminal_observation"])
                np.testing.assert_array_equal(t[-2:], ObservationFeatures(names, 2).compute(t[None])[0])
    assert terminal_seen


@pytest.mark.parametrize(
    "names, match",
    [(["speed"], "allowed names"), ("tracking_error", "list of names"), (["tracking_error"] * 2, "once")],
)
def test_bad_feature_names_raise(names, match):
    with pytest.raises(ValueError, match=match):
        ObservationFeatures(names, 2)
    with pytest.raises(ValueError, match=match):
        features_spec({"env_wrapper": [{"agents.features.FeaturesWrapper": {"names": names}}]})


def test_feature_entries_in_the_tables():
    hp = hyperparams_for("pure", "HermiesRandom-v0", action_mode="motor_driver")
    assert features_spec(hp) == ["tracking_error"] and residual_spec(hp) is None
    assert features_spec(hyperparams_for("pure", "HermiesRandom-v0")) == []
    both = {"env_wrapper": [{"agents.residual.ResidualWrapper": {"base": "force"}},
                            {"agents.features.FeaturesWrapper": {"names": ["velocity_error"]}}]}  # fmt: skip
    assert residual_spec(both) == {"base": "force"} and features_spec(both) == ["velocity_error"]
    with pytest.raises(ValueError, match="unsupported env_wrapper"):
        residual_spec({"env_wrapper": ["gymnasium.wrappers.FlattenObservation"]})
    assert set(FEATURES) == {"tracking_error", "velocity_error"}


@pytest.mark.parametrize("variant", ["pure", "residual-force"])
def test_a_model_trained_with_features_evaluates_as_its_callback_saw_it(tmp_path, variant):
    """The features follow the model into config.json and load_policy applies them (a residual
    variant: after its base action); the saved model then scores what the callback saw."""
    wrapper = [{"agents.features.FeaturesWrapper": {"names": ["tracking_error", "velocity_error"]}}]
    if variant != "pure":
        wrapper.insert(0, {"agents.residual.ResidualWrapper": {"base": "force", "scale": 0.05}})
    cfg = TrainConfig(
        variant=variant, env="HermiesRotate-v0", timesteps=512, seed=0, out=tmp_path / variant, n_envs=2,
        action_mode="motor_driver", env_kwargs=dict(SHORT),
        hyperparams=("n_steps:256", "batch_size:128", "n_epochs:2", f"env_wrapper:{wrapper!r}"),
        n_eval_episodes=1, eval_freq=512, checkpoint_freq=512, progress_bar=False,
    )  # fmt: skip
    result = train(cfg)
    record = json.loads((result.model_dir / "config.json").read_text())
    assert record["features"] == ["tracking_error", "velocity_error"]
    env = gym.make(ROTATE, **record["env_kwargs"])  # the table's interface and reward
    assert record["obs_dim"] == env.observation_space.shape[0]
    policy = load_policy(result.model_dir, env)
    assert policy.features is not None and policy.features.size == 4
    with np.load(result.model_dir / "evaluations.npz") as ev:
        seen = ev["results"][-1].mean()
    assert run_episode(policy, env, seed=1_000_000).total_reward == pytest.approx(seen, rel=1e-4)
