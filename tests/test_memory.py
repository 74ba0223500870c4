"""Memory for the learners and the residual on force_heading (issue 19 items 1, 3).

- a recurrent model's batched evaluation equals a step-by-step rollout with its LSTM state
  carried by hand, and differs from one whose state is reset at every step;
- the frame stack of evaluation (:class:`agents.features.ObservationMemory`) equals SB3's
  ``VecFrameStack`` of training, episode ends included;
- the filter estimate is force_heading's own filter error, bit for bit;
- ``residual-force_heading`` at zero correction reproduces force_heading's episode exactly;
- the memory arms train, save, load and evaluate through the sensor interface.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("sb3_contrib")

from stable_baselines3.common.vec_env import VecFrameStack  # noqa: E402

from agents.config import TrainConfig, hyperparams_for, tuned_controller_kwargs  # noqa: E402
from agents.evaluation import run_episode  # noqa: E402
from agents.features import FilterEstimate, ObservationMemory, VecFilterEstimate  # noqa: E402
from agents.residual import ResidualWrapper  # noqa: E402
from agents.rollouts import evaluate_batch, make_eval_vec_env  # noqa: E402
from agents.training import TrainedPolicy, load_policy, make_train_env, train  # noqa: E402
from agents.vec_env import make_vec_env  # noqa: E402
from controllers.heading import ForceHeadingController  # noqa: E402
from experiments.compare import MOTOR_DRIVER_INTERFACE, SENSOR_INTERFACE, CompareConfig, entries  # noqa: E402

ROTATE = "hermies_env:HermiesRotate-v0"
SENSED = {**SENSOR_INTERFACE, "angle_deg": 10.0}
SENSOR_KWARGS = {k: v for k, v in SENSOR_INTERFACE.items() if k not in MOTOR_DRIVER_INTERFACE}


# ------------------------------------------------------------------ recurrent state
@pytest.fixture(scope="module")
def lstm():
    from sb3_contrib import RecurrentPPO

    env = gym.make(ROTATE, **SENSED)
    model = RecurrentPPO("MlpLstmPolicy", env, seed=3, policy_kwargs={"lstm_hidden_size": 16}, device="cpu")
    return TrainedPolicy(model, None, None, env.observation_space.shape[0])


def _by_hand(policy, seed: int, reset_every_step: bool) -> float:
    env = gym.make(ROTATE, **SENSED)
    obs, _ = env.reset(seed=seed)
    state, start, total = None, True, 0.0
    while True:
        action, state = policy.model.predict(
            obs[None, :], state=state, episode_start=np.array([start or reset_every_step]), deterministic=True
        )
        obs, reward, terminated, truncated, _ = env.step(np.clip(action[0], -1, 1))
        total += float(reward)
        start = False
        if terminated or truncated:
            return total


def test_recurrent_evaluation_carries_the_state_of_each_sub_env(lstm):
    seeds = [5, 6, 7]  # three episodes on two sub-envs: the third starts mid-run on one of them
    batch = evaluate_batch(lstm, make_eval_vec_env("HermiesRotate-v0", 2, **SENSED), seeds)
    carried = [_by_hand(lstm, s, reset_every_step=False) for s in seeds]
    forgetful = [_by_hand(lstm, s, reset_every_step=True) for s in seeds]
    single = [run_episode(lstm, gym.make(ROTATE, **SENSED), seed=s).total_reward for s in seeds]
    np.testing.assert_allclose([e.total_reward for e in batch], carried, rtol=1e-5)
    np.testing.assert_allclose(single, carried, rtol=1e-5)
    gaps = np.abs(np.subtract(forgetful, carried)) / np.abs(carried)
    assert gaps.min() > 1e-3, gaps  # the state matters: 100x the tolerance above


# ------------------------------------------------------------------------ frame stack
def test_the_evaluation_frame_stack_is_sb3s_vec_frame_stack_across_episode_ends():
    kw = {**SENSED, "angle_deg": 2.0}
    venv = VecFrameStack(make_vec_env(ROTATE, 2, seed=4, native=True, **kw), 4)
    memory = ObservationMemory({"filter": False, "frame_stack": 4}, gym.make(ROTATE, **kw))
    inner = venv.venv
    raw = inner.reset()
    stacked = venv.stacked_obs.reset(raw)  # what VecFrameStack.reset returns for these observations
    np.testing.assert_array_equal(memory.apply(raw, raw, None), stacked)
    rng = np.random.default_rng(0)
    dones_seen = 0
    for _ in range(400):
        inner.step_async(rng.uniform(-0.2, 0.2, (2, inner.action_space.shape[0])).astype(np.float32))
        raw, _, dones, infos = inner.step_wait()
        ours = memory.apply(raw, raw, dones)
        theirs, _ = venv.stacked_obs.update(raw, dones, infos)
        np.testing.assert_array_equal(ours, theirs)
        dones_seen += int(np.sum(dones))
        if dones.any():
            assert np.all(ours[dones][:, : 3 * raw.shape[1]] == 0.0)  # a new episode's stack is empty
    assert dones_seen >= 2


# --------------------------------------------------------------------- filter estimate
def test_the_filter_estimate_is_force_headings_own_filter_error():
    venv = make_eval_vec_env("HermiesRotate-v0", 2, **SENSED)
    controller = ForceHeadingController.from_env(venv)
    probe = FilterEstimate(venv)
    obs, _ = venv.reset(seed=[1, 2])
    starts = np.ones(2, bool)
    errors = []
    for _ in range(120):
        action, _ = controller.predict(obs, episode_start=starts, deterministic=True)
        estimate = probe.compute(obs, starts)
        want = np.array([h.error for h in controller.heading], np.float32)
        np.testing.assert_array_equal(estimate, want)
        errors.append(estimate)
        obs, *_ = venv.step(action)
        starts[:] = False
    errors = np.array(errors)
    assert np.abs(errors[:, :, 2]).max() > 1e-4  # yaw error estimated, not zeros
    assert np.abs(errors[:, :, :2]).max() > 1e-4  # and the position error (pose fixes)


def test_the_filter_estimate_wrapper_appends_three_values_and_restarts_at_episode_ends():
    kw = {**SENSED, "angle_deg": 2.0}
    base = make_vec_env(ROTATE, 2, seed=4, native=True, **kw)
    venv = VecFilterEstimate(base)
    assert venv.observation_space.shape[0] == base.observation_space.shape[0] + 3
    obs = venv.reset()
    np.testing.assert_array_equal(obs[:, -3:], 0.0)  # at the start the estimate is the plan's pose
    for _ in range(400):
        obs, _, dones, infos = venv.step(np.zeros((2, venv.action_space.shape[0]), np.float32))
        if dones.any():
            np.testing.assert_array_equal(obs[dones][:, -3:], 0.0)
            assert infos[int(np.flatnonzero(dones)[0])]["terminal_observation"].shape == obs.shape[1:]
            return
    pytest.fail("no episode ended")


# ------------------------------------------------------------- residual on force_heading
def test_residual_force_heading_at_zero_correction_is_force_heading():
    env = gym.make(ROTATE, **SENSED)
    reference = run_episode(
        ForceHeadingController.from_env(env, **tuned_controller_kwargs("force_heading")), env, seed=9
    )  # as the residual builds it
    wrapped = ResidualWrapper(gym.make(ROTATE, **SENSED), base="force_heading", scale=0.05)

    class Zero:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(wrapped.action_space.shape, np.float32), None

    episode = run_episode(Zero(), wrapped, seed=9)
    assert episode.steps == reference.steps
    assert episode.total_reward == reference.total_reward
    assert episode.metrics == reference.metrics
    # the native training stack: its base actions are force_heading's on the batch
    venv = make_train_env("HermiesRotate-v0", 2, 0, "native", {**SENSED},
                          {"base": "force_heading", "scale": 0.05})  # fmt: skip
    n_act = venv.action_space.shape[0]
    obs = venv.reset()
    controller = ForceHeadingController.from_env(
        make_eval_vec_env("HermiesRotate-v0", 2, **SENSED), **tuned_controller_kwargs("force_heading")
    )
    want, _ = controller.predict(obs[:, :-n_act], episode_start=np.ones(2, bool))
    np.testing.assert_array_equal(obs[:, -n_act:], want)


# ------------------------------------------------------------ the arms, end to end
def test_the_sensor_group_holds_the_residual_by_default_and_the_memory_arms_when_asked():
    arms = ["residual-force_heading-md-s", "stack-md-s", "filter-md-s"]
    names = [e.name for e in entries(CompareConfig().resolved())]
    assert names[-3:] == ["force_heading-md-s", "pure-md-s", "residual-force_heading-md-s"]  # default
    assert not any(a in names for a in [*arms[1:], "pure-recurrent_ppo-md-s"])  # opt-in
    none = [e.name for e in entries(CompareConfig(sensor_arms=()).resolved())]
    assert none[-2:] == ["force_heading-md-s", "pure-md-s"]
    asked = CompareConfig(sensor_arms=("residual-force_heading", "stack", "filter")).resolved()
    by_name = {e.name: e for e in entries(asked)}
    assert [e.name for e in entries(asked)][-5:] == ["force_heading-md-s", "pure-md-s", *arms]
    assert all(by_name[a].sensing and by_name[a].learner for a in arms)
    opt_in = CompareConfig(variants=("pure",), sensor_arms=("recurrent", "stack")).resolved()
    assert [e.name for e in entries(opt_in)][-3:] == ["pure-md-s", "pure-recurrent_ppo-md-s", "stack-md-s"]
    with pytest.raises(ValueError, match="sensor_arms holds"):
        CompareConfig(sensor_arms=("lstm",)).resolved()


@pytest.mark.parametrize("variant", ["stack", "filter", "residual-force_heading"])
def test_a_memory_arm_trains_and_its_loaded_policy_reproduces_its_validation(tmp_path, variant):
    cfg = TrainConfig(
        variant=variant, action_mode="motor_driver", env="HermiesRotate-v0", timesteps=128, seed=0,
        out=tmp_path / variant, n_envs=2, env_kwargs={**SENSOR_KWARGS, "angle_deg": 10.0},
        hyperparams=("n_steps:64", "batch_size:64", "n_epochs:1"), n_eval_episodes=2, eval_freq=128,
        checkpoint_freq=128, progress_bar=False,
    )  # fmt: skip
    run = train(cfg)
    with np.load(run.model_dir / "evaluations.npz") as ev:
        last = ev["results"][-1]
    kw = {**SENSED, **hyperparams_for(variant, "HermiesRotate-v0", action_mode="motor_driver")["env_kwargs"]}
    policy = load_policy(run.model_dir, gym.make(ROTATE, **kw))
    assert (policy.memory is not None) == (variant != "residual-force_heading")
    venv = make_eval_vec_env("HermiesRotate-v0", 2, **kw)
    from agents.config import VALIDATION_SEED_BASE

    episodes = evaluate_batch(policy, venv, [VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + 1])
    np.testing.assert_allclose([e.total_reward for e in episodes], last, rtol=1e-4)


# ------------------------------------------------------------------ observability
def test_observability_with_memory_adds_its_table_and_a_history_finds_a_lagged_signal(tmp_path):
    from experiments import observability as ob

    x = np.arange(12.0)[:, None]
    np.testing.assert_array_equal(ob.lagged(x, 3)[:3], [[0, 0, 0], [1, 0, 0], [2, 1, 0]])
    # a target that is the input two steps ago: invisible in one step, found with a history of 3
    rng = np.random.default_rng(1)
    xs = [rng.normal(size=(300, 2)) for _ in range(6)]
    ys = [ob.lagged(v, 3)[:, [4]] + 0.05 * rng.normal(size=(300, 1)) for v in xs]
    one, _ = ob.ridge_r2(xs[:4], ys[:4], np.concatenate(xs[4:]), np.concatenate(ys[4:]))
    hist = [ob.lagged(v, 3) for v in xs]
    three, _ = ob.ridge_r2(hist[:4], ys[:4], np.concatenate(hist[4:]), np.concatenate(ys[4:]), width=2)
    assert one[0] < 0.05 and three[0] > 0.95
    res = ob.run(ob.Args(episodes=4, histories=(5,), out=tmp_path))
    assert list(res["r2_memory"]) == ["last 5 observations", "+ filter estimate"]
    for row in res["r2_memory"].values():
        assert all(np.isfinite(v) and v <= 1.0 for v in row.values())
    assert "+ filter estimate" in ob.markdown(res)


def test_the_memory_of_training_is_the_same_on_the_native_and_on_sb3s_vector_env():
    kw = {**SENSED, "angle_deg": 5.0}
    memory = {"filter": True, "frame_stack": 3}
    envs = [make_train_env("HermiesRotate-v0", 2, 0, vec, kw, None, ("tracking_error",), memory)
            for vec in ("native", "dummy")]  # fmt: skip
    obs = [v.reset() for v in envs]
    for _ in range(30):
        np.testing.assert_allclose(obs[0], obs[1], rtol=1e-5, atol=1e-6)
        zero = np.zeros((2, envs[0].action_space.shape[0]), np.float32)
        obs = [v.step(zero)[0] for v in envs]
    assert obs[0].shape == (2, 3 * (envs[0].unwrapped.observation_space.shape[0] + 2 + 3))
    assert np.abs(obs[0][:, -3:]).max() > 0  # the filter's estimate moves
