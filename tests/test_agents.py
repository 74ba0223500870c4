"""PPO agents: residual wrappers, save/load, batched evaluation, resume and a learning run.

Short tasks (a 10 deg rotation, 872 control steps) and a few thousand training steps keep
the file fast.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.config import VALIDATION_SEED_BASE, TrainConfig, hyperparams_for, residual_spec, train_env_seed  # noqa: E402
from agents.evaluation import run_episode  # noqa: E402
from agents.ppo import TrainedPolicy, load_policy, load_vecnormalize, make_train_env, train  # noqa: E402
from agents.registry import make_policy  # noqa: E402
from agents.residual import ResidualWrapper, VecResidual  # noqa: E402
from agents.rollouts import evaluate_batch, make_eval_vec_env  # noqa: E402
from controllers import ForcePositionController, IndependentWheelController  # noqa: E402
from hermies_env import FOUR_WHEEL, Randomization  # noqa: E402

SHORT = {"angle_deg": 10.0}
ROTATE = "hermies_env:HermiesRotate-v0"


def _short_env(**kw):
    return gym.make(ROTATE, **SHORT, **kw)


# --------------------------------------------------------------------- residual
@pytest.mark.parametrize(
    "base, cls", [("independent", IndependentWheelController), ("force", ForcePositionController)]
)
def test_residual_wrapper_with_zero_correction_is_its_base_controller(base, cls):
    env = _short_env(randomization=Randomization())
    ref = run_episode(cls.from_env(env), env, seed=3, record=True)

    wrapped = ResidualWrapper(_short_env(randomization=Randomization()), base=base, scale=0.2)
    obs, _ = wrapped.reset(seed=3)
    assert wrapped.observation_space.shape == (17 + 2,)
    assert wrapped.observation_space.contains(obs)
    poses, torques, total, steps = [], [], 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = wrapped.step(np.zeros(2, np.float32))
        poses.append(info["pose"])
        torques.append(info["torque"])
        total += reward
        steps += 1
        if terminated or truncated:
            break
    assert steps == ref.steps
    np.testing.assert_array_equal(np.array(poses), ref.trace["pose"])
    np.testing.assert_array_equal(np.array(torques), ref.trace["torque"])
    assert total == ref.total_reward
    assert info["episode_metrics"] == ref.metrics


def test_residual_correction_is_bounded_and_added():
    wrapped = ResidualWrapper(_short_env(), base="independent", scale=0.2)
    obs, _ = wrapped.reset(seed=0)
    for _ in range(300):  # into the motion, where the base torque is nonzero
        obs, *_, info = wrapped.step(np.zeros(2, np.float32))
    base = obs[-2:]
    _, _, _, _, info = wrapped.step(np.array([5.0, -5.0], np.float32))  # clipped to +-1, times 0.2
    np.testing.assert_allclose(info["base_action"], base)
    expected = np.clip(base + 0.2 * np.array([1.0, -1.0]), -1, 1)
    np.testing.assert_allclose(info["torque"] / wrapped.unwrapped.torque_limit, expected, atol=1e-6)
    with pytest.raises(ValueError, match="scale"):
        ResidualWrapper(_short_env(), base="force", scale=0.0)
    with pytest.raises(ValueError, match="base must be one of"):
        ResidualWrapper(_short_env(), base="pid")


def test_vec_residual_with_zero_correction_is_its_base_controller():
    env = _short_env()
    ref = run_episode(ForcePositionController.from_env(env), env, seed=0)
    venv = VecResidual(make_train_env("HermiesRotate-v0", 2, seed=0, env_kwargs=SHORT), base="force")
    venv.reset()
    total = np.zeros(2)
    for _ in range(ref.steps):
        _, rewards, dones, infos = venv.step(np.zeros((2, 2), np.float32))
        total += rewards
    assert dones.all()
    assert infos[0]["episode_metrics"] == pytest.approx(ref.metrics, rel=0, abs=0)
    np.testing.assert_allclose(total, ref.total_reward, rtol=1e-5)  # SB3 rewards are float32


# ------------------------------------------------------------- batched rollouts
def test_batched_evaluation_equals_run_episode():
    kwargs = {**SHORT, "randomization": Randomization()}
    seeds = [11, 12, 13]
    env = gym.make(ROTATE, **kwargs)
    policy = ForcePositionController.from_env(env)
    ref = [run_episode(policy, env, seed=s) for s in seeds]
    venv = make_eval_vec_env("HermiesRotate-v0", 2, **kwargs)  # 3 episodes on 2 sub-envs
    got = evaluate_batch(ForcePositionController.from_env(env), venv, seeds)
    assert [e.seed for e in got] == seeds
    for a, b in zip(got, ref, strict=True):
        assert a.metrics == b.metrics
        assert a.steps == b.steps
        assert a.total_reward == pytest.approx(b.total_reward, rel=1e-12)


def test_native_evaluation_steps_only_the_running_episodes():
    kwargs = {**SHORT, "randomization": Randomization()}
    seeds = [21, 22, 23]
    env = gym.make(ROTATE, **kwargs)
    ref = [run_episode(ForcePositionController.from_env(env), env, seed=s) for s in seeds]
    venv = make_eval_vec_env("HermiesRotate-v0", 5, **kwargs)  # 3 episodes on 5 sub-envs
    got = evaluate_batch(ForcePositionController.from_env(env), venv, seeds)
    for a, b in zip(got, ref, strict=True):
        assert (a.seed, a.metrics, a.steps) == (b.seed, b.metrics, b.steps)
        assert a.total_reward == pytest.approx(b.total_reward, rel=1e-12)
    k = venv.simulation.episode["k"]
    assert (k[3:] == 0).all() and (k[:3] > 0).all()  # the two spare sub-envs never stepped
    with pytest.raises(RuntimeError, match="reset them"):  # the finished ones ask for a reset
        venv.step(np.zeros(venv.action_space.shape))


# -------------------------------------------------------------- training runs
def _config(tmp_path, name, variant="pure", timesteps=1024, **kw):
    defaults = dict(
        variant=variant,
        env="HermiesRotate-v0",
        timesteps=timesteps,
        seed=0,
        out=tmp_path / name,
        n_envs=2,
        env_kwargs=dict(SHORT),
        hyperparams=("n_steps:256", "batch_size:128", "n_epochs:2"),
        n_eval_episodes=1,
        eval_freq=timesteps,
        checkpoint_freq=512,
        progress_bar=False,
    )
    defaults.update(kw)
    return TrainConfig(**defaults)


@pytest.fixture(scope="module")
def residual_run(tmp_path_factory):
    """A tiny residual-force run (its VecNormalize statistics have moved off their defaults)."""
    tmp = tmp_path_factory.mktemp("runs")
    result = train(_config(tmp, "rf", "residual-force", timesteps=1024))
    return result


def test_model_directory_contents(residual_run):
    d = residual_run.model_dir
    for name in ("model.zip", "vecnormalize.pkl", "config.json", "evaluations.npz"):
        assert (d / name).is_file(), name
    assert any((d / "checkpoints").glob("ppo_*_steps.zip"))
    assert any((d / "tensorboard").rglob("events.out.tfevents.*"))
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["finished"] and cfg["num_timesteps"] == 1024
    assert cfg["variant"] == "residual-force" and cfg["residual"]["base"] == "force"
    assert cfg["steps_per_s"] > 0 and cfg["wall_clock_s"] > 0
    assert cfg["obs_dim"] == 17 and cfg["env_kwargs"] == SHORT
    with np.load(d / "evaluations.npz") as ev:
        assert ev["timesteps"][0] == 0 and ev["timesteps"][-1] == 1024
        assert ev["results"].shape == (len(ev["timesteps"]), 1)


def test_save_and_load_give_identical_actions(residual_run, tmp_path):
    """The loaded policy acts exactly as the trained one, VecNormalize statistics included."""
    from stable_baselines3 import PPO

    d = residual_run.model_dir
    vn = load_vecnormalize(d / "vecnormalize.pkl")
    assert not vn.training and not vn.norm_reward
    assert vn.obs_rms.count > 1000  # statistics were learned, not defaults
    assert not np.allclose(vn.obs_rms.mean, 0)

    env = _short_env()
    loaded = load_policy(d, env)
    # the same model and statistics, held in memory as after training
    model = PPO.load(d / "model.zip", device="cpu")
    again = load_policy(d / "model.zip", env)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    batch = []
    for _ in range(50):
        obs, *_ = env.step(rng.uniform(-0.1, 0.1, 2).astype(np.float32))
        batch.append(obs)
    batch = np.array(batch)
    a1, _ = loaded.predict(batch, episode_start=np.ones(len(batch), bool))
    a2, _ = again.predict(batch, episode_start=np.ones(len(batch), bool))
    np.testing.assert_array_equal(a1, a2)
    # by hand: base controller + 0.2 * model(normalise(obs ++ base))
    base = ForcePositionController.from_env(env)
    b, _ = base.predict(batch, episode_start=np.ones(len(batch), bool))
    x = vn.normalize_obs(np.concatenate([batch, b], axis=1))
    c, _ = model.predict(x, deterministic=True)
    np.testing.assert_array_equal(a1, np.clip(b + np.float32(0.2) * np.clip(c, -1, 1), -1, 1))
    # the normaliser really is applied: raw observations give different actions
    c_raw, _ = model.predict(np.concatenate([batch, b], axis=1), deterministic=True)
    assert not np.allclose(c, c_raw)


def test_trained_model_through_the_registry_and_evaluate(residual_run, tmp_path):
    from experiments.evaluate import main as evaluate_main

    env = _short_env()
    policy = make_policy(str(residual_run.model_dir), env)
    assert isinstance(policy, TrainedPolicy)
    ep = run_episode(policy, env, seed=0)
    assert np.isfinite(ep.metrics["ratio_error_pct"])
    out = tmp_path / "eval.json"
    result = evaluate_main(
        ["--policy", str(residual_run.model_dir), "--env", "HermiesRotate-v0", "--episodes", "1",
         "--env-kwarg", "angle_deg=10.0", "--out", str(out)]
    )  # fmt: skip
    assert result["per_episode"][0]["ratio_error_pct"] == pytest.approx(ep.metrics["ratio_error_pct"])
    assert out.is_file()


def test_a_two_wheel_model_refuses_the_four_wheel_vehicle(residual_run):
    env = gym.make(ROTATE, **SHORT, vehicle=FOUR_WHEEL)
    with pytest.raises(ValueError, match="trained on observations of 17 values"):
        load_policy(residual_run.model_dir, env)


def test_resume_continues_from_the_last_checkpoint(tmp_path):
    first = train(_config(tmp_path, "p", timesteps=512, eval_freq=256, checkpoint_freq=256))
    assert first.timesteps == 512
    with pytest.raises(ValueError, match="--resume"):
        train(_config(tmp_path, "p", timesteps=1024))
    # a longer budget with --resume: continue from the 512-step checkpoint
    second = train(_config(tmp_path, "p", timesteps=1024, eval_freq=256, checkpoint_freq=256, resume=True))
    assert second.timesteps == 1024 and second.resumed and not second.skipped
    cfg = json.loads((second.model_dir / "config.json").read_text())
    assert cfg["resumes"] == 1
    assert cfg["train_env_seed"] == train_env_seed(0, 2, 1) != train_env_seed(0, 2, 0)
    with np.load(second.model_dir / "evaluations.npz") as ev:
        assert list(ev["timesteps"]) == [0, 512, 1024]  # at rollout ends (2 envs x 256 steps)
    # finished: nothing to do
    third = train(_config(tmp_path, "p", timesteps=1024, resume=True))
    assert third.skipped and third.timesteps == 1024


def test_hyperparameters_are_zoo_entries():
    hp = hyperparams_for("residual-force", "hermies_env:HermiesRandom-v0", {"learning_rate": 1e-4})
    assert hp["learning_rate"] == 1e-4 and hp["policy"] == "MlpPolicy" and hp["n_timesteps"] > 0
    assert residual_spec(hp) == {"base": "force", "scale": 0.2}
    assert residual_spec(hyperparams_for("pure", "HermiesRotate-v0")) is None
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        hyperparams_for("pure", "HermiesRotate-v0", {"learnin_rate": 1.0})
    with pytest.raises(ValueError, match="seed"):
        train_env_seed(VALIDATION_SEED_BASE, 8)


def test_short_training_beats_the_untrained_policy(tmp_path):
    """16384 steps of pure PPO through the Motor Driver (the report's 20 Hz Wheel Driver) on the
    10 deg rotation: the mean validation reward closes at least half of the room between the
    untrained policy (row 0 of evaluations.npz, on the same seeds) and the independent-wheel
    controller through the same interface.

    The untrained network asks for about zero wheel speed: the vehicle stands while the plan
    moves on (about -2300). To drive the plan it must map the observed planned speed and its
    tracking error (the table's feature) to the speed target, which a few thousand steps teach
    (seeds 0, 1, 2 reach -480, -670, -855; the independent-wheel controller scores -192). In
    torque mode so short a run learns nothing measurable: the casters' grip makes the
    untrained policy about as good as zero torque.
    """
    env_kwargs = {**SHORT, "wheel_driver_hz": 20.0, "reward_weights": {"tracking": 10.0}}
    cfg = _config(
        tmp_path, "learn", "pure", timesteps=16384, n_envs=4, n_eval_episodes=2, eval_freq=16384,
        action_mode="motor_driver", env_kwargs=env_kwargs,
        hyperparams=("n_steps:256", "batch_size:128", "learning_rate:3e-4", "use_sde:False",
                     "policy_kwargs:{'log_std_init': -1.0}", "gamma:0.99", "gae_lambda:0.95",
                     "normalize:{'norm_obs': True, 'norm_reward': True, 'clip_obs': 10.0, 'gamma': 0.99}"),
    )  # fmt: skip
    result = train(cfg)
    with np.load(result.model_dir / "evaluations.npz") as ev:
        assert list(ev["timesteps"]) == [0, 16384]
        untrained, trained = ev["results"][0].mean(), ev["results"][-1].mean()
    env = _short_env(action_mode="motor_driver", **{k: v for k, v in env_kwargs.items() if k not in SHORT})
    baseline = make_policy("independent", env)
    reference = np.mean(
        [run_episode(baseline, env, seed=VALIDATION_SEED_BASE + k).total_reward for k in range(2)]
    )
    assert reference > untrained + 1000.0, (untrained, reference)  # there is room to learn
    assert trained > untrained + 0.5 * (reference - untrained), (untrained, trained, reference)
    # the saved model, evaluated like a classical controller, scores what the callback saw
    policy = load_policy(result.model_dir, env)
    final = np.mean([run_episode(policy, env, seed=VALIDATION_SEED_BASE + k).total_reward for k in range(2)])
    assert final == pytest.approx(trained, rel=1e-4)


# ------------------------------------------------------------------ comparison
def test_evaluation_sets_use_seeds_never_trained_on():
    from agents.comparison import evaluation_sets
    from agents.config import MAX_TRAIN_SEED, TRAIN_SEED_STRIDE

    sets = {s.name: s for s in evaluation_sets(n_held_out=50, n_stress=15)}
    assert set(sets) == {"table3", "held_out", "stress_mu", "stress_payload", "stress_radius", "stress_4wd"}
    assert sets["table3"].size == 4 and sets["held_out"].size == 50
    train_max = (MAX_TRAIN_SEED + 1) * TRAIN_SEED_STRIDE
    seen: set[int] = set()
    for s in sets.values():
        if s.name == "table3":
            continue
        seeds = [x for g in s.groups for x in g.seeds]
        assert min(seeds) >= train_max + VALIDATION_SEED_BASE  # above training and validation
        assert not seen & set(seeds)  # every set draws its own conditions
        seen |= set(seeds)
    assert sets["stress_4wd"].n_wheels == 4


def test_a_two_wheel_model_is_unsupported_on_the_four_wheel_set(residual_run):
    from agents.comparison import Scores, aggregate, evaluate_on_set, evaluation_sets

    four = next(s for s in evaluation_sets(1, 1) if s.name == "stress_4wd")
    assert evaluate_on_set(lambda env: load_policy(residual_run.model_dir, env), four) is None
    scores = Scores.from_runs("residual-force", four.name, [(0, None)])
    est = aggregate(scores, "ratio_error_pct")
    assert est.n == 0 and np.isnan(est.point)


def test_evaluate_loads_a_model_of_the_sensor_group(tmp_path):
    """A model trained with sensors and the steering correction brings its interface with it:
    experiments.evaluate builds the env it was trained on (its observations and actions)."""
    from agents.registry import policy_env_kwargs
    from experiments.evaluate import main as evaluate_main

    sensing = {"sensors": ("gyro", "pose_fix"), "steering_correction": 0.05, "steering_correction_rate": 0.2}
    cfg = _config(tmp_path, "s", timesteps=256, action_mode="motor_driver", n_eval_episodes=0,
                  env_kwargs={**SHORT, **sensing}, hyperparams=("n_steps:128", "batch_size:64", "n_epochs:1"))  # fmt: skip
    result = train(cfg)
    kwargs = policy_env_kwargs(result.model_dir)
    assert kwargs["sensors"] == ["gyro", "pose_fix"] and kwargs["steering_correction"] == 0.05
    assert kwargs["steering_correction_rate"] == 0.2 and kwargs["action_mode"] == "motor_driver"
    plain = gym.make(ROTATE, **SHORT, action_mode="motor_driver")
    trained_on = gym.make(ROTATE, **SHORT, **kwargs)
    assert trained_on.observation_space.shape[0] > plain.observation_space.shape[0]
    report = evaluate_main(["--policy", str(result.model_dir), "--env", "HermiesRotate-v0", "--episodes", "1",
                            "--env-kwarg", "angle_deg=10.0"])  # fmt: skip
    ep = run_episode(load_policy(result.model_dir, trained_on), trained_on, seed=0)
    assert report["per_episode"][0]["reward"] == pytest.approx(ep.total_reward)
