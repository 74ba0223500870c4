"""Learnable out of the box (PPO's defaults on -v1), the privileged pose terms, and the
asymmetric actor-critic (agents.asymmetric): the actor reads only robot-computable values."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")

from agents.algorithms import get_algorithm  # noqa: E402
from agents.asymmetric import (  # noqa: E402
    ASYM_ENV_KWARGS,
    AsymmetricActorCriticPolicy,
    AsymmetricPPO,
    RobotObservation,
    observation_split,
    privileged_tail,
    robot_blocks,
)
from agents.config import TrainConfig  # noqa: E402
from agents.training import load_policy, train  # noqa: E402
from experiments.evaluate import main as evaluate_main  # noqa: E402
from hermies_env import ENV_VERSIONS, OBSERVATION_TABLE, REWARD_TABLE  # noqa: E402
from hermies_env.observation import ObservationLayout  # noqa: E402

ROTATE = "hermies_env:HermiesRotate-v0"
SHORT = {"angle_deg": 10.0}
MD = {"action_mode": "motor_driver", "wheel_driver_hz": 20.0}
ASYM_OBS = {"observation_blocks": tuple(ASYM_ENV_KWARGS["observation_blocks"])}


# ------------------------------------------------------------ the privileged pose terms
def test_pose_terms_and_block_are_privileged_off_by_default_and_grade_the_true_pose():
    for name in ("true_rotation", "true_position"):
        assert REWARD_TABLE[name].privileged and not REWARD_TABLE[name].builtin
    assert OBSERVATION_TABLE["pose_error"].privileged
    for version in ENV_VERSIONS:  # no version switches them on
        weights = ENV_VERSIONS[version].get("reward_weights", {})
        assert "true_rotation" not in weights and "true_position" not in weights
    env = gym.make(
        ROTATE, **SHORT, **MD, **ASYM_OBS, reward_weights={"true_rotation": 2.0, "true_position": 3.0}
    )
    layout = env.unwrapped.layout
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, reward, term, _, info = env.step(rng.uniform(-1, 1, 4))
        pose_err = layout.split(obs).extra["pose_error"]
        assert info["reward_true_position"] == pytest.approx(-3.0 * np.hypot(*pose_err[:2]), abs=1e-5)
        assert info["reward_true_rotation"] == pytest.approx(-2.0 * abs(pose_err[2]), abs=1e-5)
        built_in = sum(info[f"reward_{k}"] for k in ("ratio", "tracking", "effort", "slip"))
        assert reward == pytest.approx(built_in + info["reward_true_rotation"] + info["reward_true_position"])
    assert info["reward_true_position"] < 0.0  # random setpoints leave the plan
    plain = gym.make(ROTATE, **SHORT, **MD)
    _, info0 = plain.reset(seed=0)
    assert "reward_true_rotation" not in info0


# ---------------------------------------------------------------- the layout's split
def test_privileged_tail_names_the_split_and_refuses_a_mixed_layout():
    layout = ObservationLayout(2, extra=("tracking_error", "pose_error"))
    assert privileged_tail(layout) == 3
    assert robot_blocks(layout)[-1] == "tracking_error" and "pose_error" not in robot_blocks(layout)
    assert all(not OBSERVATION_TABLE[b].privileged for b in robot_blocks(layout))
    with pytest.raises(ValueError, match="must come after"):
        privileged_tail(ObservationLayout(2, ground_truth=True, extra=("tracking_error",)))
    with pytest.raises(ValueError, match="no privileged block"):
        privileged_tail(ObservationLayout(2, extra=("tracking_error",)))
    with pytest.raises(ValueError, match="env's own observation"):
        privileged_tail(layout, layout.size + 4)


def _model(**env_kwargs):
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(ROTATE, n_envs=1, seed=0, env_kwargs={**SHORT, **MD, **ASYM_OBS, **env_kwargs})
    return AsymmetricPPO("AsymmetricPolicy", venv, n_steps=64, batch_size=64, seed=0, device="cpu"), venv


def test_the_actor_ignores_privileged_values_and_the_critic_reads_them():
    model, venv = _model()
    policy = model.policy
    assert isinstance(policy, AsymmetricActorCriticPolicy) and policy.privileged_size == 3
    assert not policy.share_features_extractor
    obs = torch.as_tensor(
        np.random.default_rng(1).normal(size=(16, venv.observation_space.shape[0])), dtype=torch.float32
    )
    changed = obs.clone()
    changed[:, -3:] += torch.as_tensor([0.5, -0.4, 0.3])
    robot_changed = obs.clone()
    robot_changed[:, 0] += 0.5
    with torch.no_grad():
        mean = policy.get_distribution(obs).distribution.mean
        assert torch.equal(mean, policy.get_distribution(changed).distribution.mean)
        assert not torch.equal(mean, policy.get_distribution(robot_changed).distribution.mean)
        v, v_changed = policy.predict_values(obs), policy.predict_values(changed)
    assert (v - v_changed).abs().max() > 1e-4
    a, _ = model.predict(obs.numpy(), deterministic=True)
    b, _ = model.predict(changed.numpy(), deterministic=True)
    np.testing.assert_array_equal(a, b)


def test_asymmetric_ppo_refuses_an_env_that_shows_the_actor_privileged_values():
    with pytest.raises(ValueError, match="must come after"):
        _model(observe_ground_truth=True)


# --------------------------------------------------------- train, load, evaluate
def test_the_asym_learner_trains_saves_loads_and_evaluates(tmp_path):
    out = tmp_path / "asym"
    config = TrainConfig(
        algo="asym", variant="pure", env="HermiesRotate-v0", action_mode="motor_driver", timesteps=1024,
        seed=0, out=out, n_envs=2, env_kwargs=dict(SHORT), n_eval_episodes=1, eval_freq=1024,
        checkpoint_freq=512, progress_bar=False, hyperparams=("n_steps:128", "batch_size:64", "n_epochs:2"),
    )  # fmt: skip
    result = train(config)
    assert result.timesteps == 1024 and not result.skipped
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == "asym" and cfg["finished"]
    assert list(cfg["env_kwargs"]["observation_blocks"]) == ["tracking_error", "pose_error"]
    assert cfg["env_kwargs"]["reward_weights"]["true_rotation"] == 10.0
    env = gym.make(ROTATE, **SHORT, **MD, **ASYM_OBS)
    policy = load_policy(out, env)
    assert policy.model.policy.privileged_size == 3
    obs, _ = env.reset(seed=3)
    layout = env.unwrapped.layout
    for _ in range(20):  # the deployed policy: the same action whatever the privileged values
        action, _ = policy.predict(obs, deterministic=True)
        spoofed = obs.copy()
        spoofed[layout.slices["pose_error"]] = [1.0, -2.0, 0.5]
        np.testing.assert_array_equal(action, policy.predict(spoofed, deterministic=True)[0])
        obs, *_ = env.step(action)
    report = evaluate_main(["--policy", str(out), "--env", "HermiesRotate-v0", "--episodes", "1",
                            "--env-kwarg", "angle_deg=10.0"])  # fmt: skip
    assert np.isfinite(report["per_episode"][0]["reward"])
    assert (
        get_algorithm("asym").tables["motor_driver"]["pure"]["HermiesRandom-v0"]["policy"]
        == "AsymmetricPolicy"
    )


# ------------------------------------- the residual: privileged values between robot values
def test_observation_split_counts_the_values_appended_after_the_layout():
    layout = ObservationLayout(2, extra=("tracking_error", "pose_error"))
    assert observation_split(layout, layout.size) == (3, 0)
    assert observation_split(layout, layout.size + 4) == (3, 4)  # a residual's base action
    for bad in (layout.size - 1, 3.5, True):
        with pytest.raises(ValueError, match="obs_dim must be an integer >= the env's observation size"):
            observation_split(layout, bad)
    space = gym.spaces.Box(-1.0, 1.0, (10,), np.float32)
    extractor = RobotObservation(space, 5, robot_tail=2)
    obs = torch.arange(20.0).reshape(2, 10)
    assert extractor.features_dim == 7
    np.testing.assert_array_equal(extractor(obs).numpy(), obs[:, [0, 1, 2, 3, 4, 8, 9]].numpy())
    with pytest.raises(ValueError, match="robot_tail must be an integer in"):
        RobotObservation(space, 5, robot_tail=10)
    with pytest.raises(ValueError, match="robot_size must lie in"):
        RobotObservation(space, 8, robot_tail=2)


def test_the_residual_asym_learner_reads_the_base_action_and_not_the_pose_error(tmp_path):
    """The residual on force through the asymmetric actor-critic: the privileged block sits between
    the env's robot values and the appended base action; the actor reads both robot parts and
    not the block, the critic all of it; the model saves, loads and evaluates."""
    out = tmp_path / "residual-asym"
    config = TrainConfig(
        algo="asym", variant="residual-force", env="HermiesRotate-v0", action_mode="motor_driver", timesteps=512,
        seed=0, out=out, n_envs=2, env_kwargs=dict(SHORT), n_eval_episodes=1, eval_freq=512,
        progress_bar=False, hyperparams=("n_steps:128", "batch_size:64", "n_epochs:1"),
    )  # fmt: skip
    train(config)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env_kwargs"]["observation_blocks"] == ["pose_error"]
    assert cfg["env_kwargs"]["reward_weights"] == {"true_rotation": 10.0, "true_position": 10.0}
    env = gym.make(ROTATE, **SHORT, **MD, observation_blocks=("pose_error",))
    policy = load_policy(out, env)
    model = policy.model.policy
    n_base = 4  # the base controller's action, appended after the env's observation
    assert (model.privileged_size, model.robot_tail) == (3, n_base)
    size = env.unwrapped.layout.size
    obs = torch.as_tensor(np.random.default_rng(2).normal(size=(8, size + n_base)), dtype=torch.float32)
    pose, base = obs.clone(), obs.clone()
    pose[:, size - 3 : size] += 0.7
    base[:, -1] += 0.7
    with torch.no_grad():
        mean = model.get_distribution(obs).distribution.mean
        torch.testing.assert_close(mean, model.get_distribution(pose).distribution.mean, rtol=0, atol=0)
        # the action layer starts at zero (the residual starts at its base): look at the latent
        latent = model.mlp_extractor.forward_actor(model.pi_features_extractor(obs))
        assert not torch.equal(latent, model.mlp_extractor.forward_actor(model.pi_features_extractor(base)))
        assert (model.predict_values(obs) - model.predict_values(pose)).abs().max() > 0
    report = evaluate_main(["--policy", str(out), "--env", "HermiesRotate-v0", "--episodes", "1",
                            "--env-kwarg", "angle_deg=10.0"])  # fmt: skip
    assert np.isfinite(report["per_episode"][0]["reward"])


# ------------------------------------------------------------ learnable out of the box
def test_ppo_defaults_on_v1_learn_to_follow_the_plan_within_two_updates():
    """SB3's PPO, default hyperparameters, 8 sub-envs and VecNormalize (experiments/learnable.py),
    two updates (32,768 steps) on HermiesRotate-v1 through the Motor Driver: the deterministic
    episode's wheels keep the planned ratio far better than the untrained policy's, and it ends
    closer to the goal. (About 35 s of CPU; the README has the 300k-step figures.)"""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from experiments.learnable import deterministic_episode, train_ppo_defaults

    env_id, kw = "hermies_env:HermiesRotate-v1", {"action_mode": "motor_driver"}
    untrained_venv = VecNormalize(make_vec_env(env_id, n_envs=1, env_kwargs=kw))
    untrained = PPO("MlpPolicy", untrained_venv, seed=0, device="cpu")
    before = deterministic_episode(untrained, untrained_venv, env_id, **kw)
    model, venv = train_ppo_defaults(env_id, 2 * 8 * 2048, seed=0, **kw)
    after = deterministic_episode(model, venv, env_id, **kw)
    # measured here: ratio error -182.7 % -> -13.8 %, 4.90 m -> 4.43 m from the goal
    assert abs(after["ratio_error_pct"]) < 0.2 * abs(before["ratio_error_pct"]), (before, after)
    assert after["final_position_error_m"] < 0.95 * before["final_position_error_m"], (before, after)


def test_an_untrained_policy_on_v2_starts_from_the_plan():
    """On -v2 the Motor Driver's velocity target is measured from the plan's, so PPO's untrained
    policy (its action mean near 0) already follows the plan, as the independent-wheel controller
    does (the report's "force control off": about -5.5 % ratio error on Rotate); on -v1 the same
    policy stands still or drives anywhere (about -180 %)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from experiments.learnable import deterministic_episode

    kw = {"action_mode": "motor_driver"}
    errors = {}
    for version in ("v1", "v2"):
        env_id = f"hermies_env:HermiesRotate-{version}"
        venv = VecNormalize(make_vec_env(env_id, n_envs=1, env_kwargs=kw))
        model = PPO("MlpPolicy", venv, seed=0, device="cpu")
        errors[version] = deterministic_episode(model, venv, env_id, **kw)["ratio_error_pct"]
    assert abs(errors["v2"]) < 8.0 and abs(errors["v1"]) > 50.0, errors


def test_learnable_over_seeds_summarises_and_resumes(tmp_path, monkeypatch):
    """``--seeds`` trains each seed once (its record written atomically to ``--out``), summarises
    the absolute errors over the seeds, and a rerun with the same settings reads the records."""
    import experiments.learnable as learnable

    argv = ["--seeds", "0", "1", "--timesteps", "256", "--n-envs", "2", "--out", str(tmp_path)]
    first = learnable.main(argv)
    s = first["summary"]
    ratio = np.abs([r["metrics"]["ratio_error_pct"] for r in first["runs"]])
    assert s["seeds"] == [0, 1] and s["ratio_error_pct"]["mean"] == pytest.approx(ratio.mean())
    assert s["ratio_error_pct"]["low"] <= s["ratio_error_pct"]["mean"] <= s["ratio_error_pct"]["high"]
    assert s["ratio_error_pct"]["worst"] == pytest.approx(ratio.max())
    assert s["within_threshold"]["seeds"] == int(np.sum(ratio <= 1.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "HermiesRotate-v2_seed0.json", "HermiesRotate-v2_seed1.json", "HermiesRotate-v2_summary.json"
    ]  # fmt: skip

    def no_training(*args, **kwargs):
        raise AssertionError("a finished seed was trained again")

    monkeypatch.setattr(learnable, "train_ppo_defaults", no_training)
    again = learnable.main(argv)
    assert again["summary"] == s
    with pytest.raises(AssertionError, match="trained again"):  # other settings: not the same run
        learnable.main([*argv[:4], "512", *argv[5:]])
    with pytest.raises(ValueError, match="not both"):
        learnable.main(["--seed", "0", "--seeds", "1"])


def test_cleanrl_recipe_trains_with_cleanrls_settings_and_evaluates_on_frozen_statistics():
    """``--recipe cleanrl``: SB3's PPO with CleanRL's continuous PPO settings (one env, 2,048-step
    rollouts in 32 minibatches, the learning rate annealed from 3e-4 to 0, Gymnasium's
    normalisation wrappers with +-10 clips). The evaluation episode reads the observation
    statistics training ended with and does not move them, so it is repeatable."""
    from experiments.learnable import CLEANRL_CLIP, cleanrl_episode, make_cleanrl_env, train_cleanrl

    env_id, kw = "hermies_env:HermiesRotate-v2", {"action_mode": "motor_driver"}
    model, venv = train_cleanrl(env_id, 2048, seed=0, **kw)
    assert (model.n_steps, model.batch_size, model.n_epochs, venv.num_envs) == (2048, 64, 10, 1)
    assert model.lr_schedule(1.0) == pytest.approx(3e-4) and model.lr_schedule(0.5) == pytest.approx(1.5e-4)
    assert model.vf_coef == 0.25 and model.ent_coef == 0.0 and model.max_grad_norm == 0.5

    trained = venv.envs[0]
    while not isinstance(trained, gym.wrappers.NormalizeObservation):
        trained = trained.env
    assert trained.obs_rms.count > 2048  # the statistics were gathered during training
    mean, count = trained.obs_rms.mean.copy(), trained.obs_rms.count
    first = cleanrl_episode(model, venv, env_id, seed=3, **kw)
    assert cleanrl_episode(model, venv, env_id, seed=3, **kw) == first
    assert trained.obs_rms.count == count and np.array_equal(trained.obs_rms.mean, mean)
    assert np.isfinite(first["ratio_error_pct"])

    env = make_cleanrl_env(env_id, **kw)  # observations and rewards within CleanRL's clips
    env.reset(seed=0)
    for _ in range(50):
        obs, reward, *_ = env.step(env.action_space.sample())
        assert np.abs(obs).max() <= CLEANRL_CLIP and abs(reward) <= CLEANRL_CLIP


def test_learnable_recipes_keep_records_apart(tmp_path):
    """A CleanRL-recipe seed has its own record and summary; a record without a recipe (the ones
    written before recipes existed) counts as SB3's."""
    import experiments.learnable as learnable

    argv = ["--seeds", "0", "--timesteps", "64", "--out", str(tmp_path)]
    learnable.main([*argv, "--n-envs", "2"])
    learnable.main([*argv, "--recipe", "cleanrl"])  # a 1-seed run writes no summary
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "HermiesRotate-v2_cleanrl_seed0.json", "HermiesRotate-v2_seed0.json"
    ]  # fmt: skip
    record = json.loads((tmp_path / "HermiesRotate-v2_seed0.json").read_text())
    assert record["recipe"] == "sb3"
    del record["recipe"]
    (tmp_path / "HermiesRotate-v2_seed0.json").write_text(json.dumps(record))
    rec = learnable.run_seed("hermies_env:HermiesRotate-v2", 64, 0, 2, "motor_driver", tmp_path)
    assert rec == record  # read, not trained again
    with pytest.raises(ValueError, match="recipe must be one of"):
        learnable.run_seed("hermies_env:HermiesRotate-v2", 64, 0, 2, "motor_driver", tmp_path, "zoo")
