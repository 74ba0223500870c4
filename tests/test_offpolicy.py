"""The off-policy throughput tables (SAC, TQC through the Motor Driver): their shape and checks,
a run on the native vector env saved, loaded and evaluated as PPO's are, and the comparison's
``pure-sac-md`` arm.

Tiny budgets (a few hundred steps on the 10 deg rotation): the tests check the machinery and the
table's values, not learning (agents/offpolicy_config.py has the measured curves).
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

from agents.config import VALIDATION_SEED_BASE, TrainConfig, hyperparams_for, untuned_hyperparams_for  # noqa: E402
from agents.offpolicy_config import (  # noqa: E402
    OFFPOLICY_MOTOR_DRIVER,
    check_offpolicy_hyperparams,
    update_to_data_ratio,
)
from agents.training import load_policy, train  # noqa: E402
from experiments.evaluate import main as evaluate_main  # noqa: E402

SHORT = {"angle_deg": 10.0}
TRAIN = "HermiesRandom-v0"


# --------------------------------------------------------------------------- the tables
@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_the_motor_driver_table_is_wide_with_a_utd_below_one_on_ppos_interface(algo):
    hp = hyperparams_for("pure", TRAIN, action_mode="motor_driver", algo=algo)
    ppo = hyperparams_for("pure", TRAIN, action_mode="motor_driver")
    # the same task and sensors as pure-md PPO: 20 Hz Wheel Driver, reward weights, feature
    assert (
        hp["env_kwargs"]
        == ppo["env_kwargs"]
        == {
            "wheel_driver_hz": 20.0
        }  # the env's default reward weights (agents.config.PURE_MOTOR_DRIVER_ENV_KWARGS)
    )
    assert hp["env_wrapper"] == ppo["env_wrapper"]
    assert not {"n_steps", "n_epochs", "gae_lambda", "clip_range"} & set(hp)
    # many sub-envs, large batches, fewer gradient steps than transitions, the budget fits the buffer
    table = untuned_hyperparams_for("pure", TRAIN, "motor_driver", algo)
    assert table["n_envs"] >= 32 and table["batch_size"] >= 512
    assert update_to_data_ratio(table) == table["gradient_steps"] / table["n_envs"] < 1
    # a tuned entry (docs/tuning: SAC's chose 32 gradient steps a vector step) stays in the study's
    # space: at most one gradient step per transition
    assert hp["n_envs"] == table["n_envs"] and update_to_data_ratio(hp) <= 1
    assert hp["buffer_size"] >= hp["n_timesteps"]
    assert hp["n_timesteps"] == OFFPOLICY_MOTOR_DRIVER[algo]["n_timesteps"]
    assert hp["normalize"]["norm_reward"] is False
    # the other variants and action modes keep the generic entries
    assert hyperparams_for("pure", TRAIN, algo=algo)["n_envs"] == 8
    assert hyperparams_for("residual-force", TRAIN, action_mode="motor_driver", algo=algo)["n_envs"] == 8


def test_update_to_data_ratio_counts_gradient_steps_per_collected_transition():
    assert update_to_data_ratio({"n_envs": 32, "train_freq": 1, "gradient_steps": 2}) == 1 / 16
    assert update_to_data_ratio({"n_envs": 8, "train_freq": [4, "step"], "gradient_steps": 8}) == 0.25


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"gradient_steps": 0}, r"gradient_steps must be an integer >= 1, got 0"),
        ({"gradient_steps": -1}, r"gradient_steps must be an integer >= 1, got -1"),
        ({"batch_size": 2.5}, r"batch_size must be an integer >= 1, got 2.5"),
        ({"train_freq": 0}, r"train_freq must be an integer >= 1, got 0"),
        ({"train_freq": [1, "hour"]}, r"train_freq must be an integer or \[n"),
        ({"learning_starts": -5}, r"learning_starts must be an integer >= 0, got -5"),
        ({"tau": 0.0}, r"tau must lie in \(0, 1\], got 0.0"),
        ({"gamma": 1.0}, r"gamma must lie in \[0, 1\), got 1.0"),
        ({"buffer_size": 100}, r"buffer_size must be >= batch_size \(512\), got 100"),
        ({"gradient_step": 2}, r"unknown hyperparameter 'gradient_step'"),
    ],
)
def test_bad_values_are_refused_naming_the_key_and_what_is_allowed(override, message):
    with pytest.raises(ValueError, match=message):
        hyperparams_for("pure", TRAIN, override, action_mode="motor_driver", algo="sac")


def test_td3_is_checked_too_and_good_entries_pass():
    with pytest.raises(ValueError, match="gradient_steps must be an integer >= 1, got 0"):
        hyperparams_for("pure", TRAIN, {"gradient_steps": 0}, algo="td3")
    for algo in ("sac", "tqc"):
        check_offpolicy_hyperparams(OFFPOLICY_MOTOR_DRIVER[algo])  # no exception
    assert hyperparams_for("pure", TRAIN, {"gradient_steps": 8}, "motor_driver", "sac")["gradient_steps"] == 8


# ------------------------------------------------------- train, save, load, evaluate
def test_the_table_trains_on_the_native_vec_env_and_loads_and_evaluates(tmp_path):
    out = tmp_path / "sac"
    tiny = ("learning_starts:128", "batch_size:64", "buffer_size:2000", "n_envs:4")
    cfg = TrainConfig(
        algo="sac", variant="pure", action_mode="motor_driver", env="HermiesRotate-v0", timesteps=384,
        seed=0, out=out, vec="native", env_kwargs=dict(SHORT), hyperparams=tiny, n_eval_episodes=1,
        eval_freq=384, checkpoint_freq=10_000, progress_bar=False,
    )  # fmt: skip
    result = train(cfg)
    record = json.loads((out / "config.json").read_text())
    assert record["vec"] == "native" and record["n_envs"] == 4 and record["finished"]
    assert record["hyperparams"]["gradient_steps"] == 4 and record["hyperparams"]["train_freq"] == 1
    assert record["env_kwargs"]["wheel_driver_hz"] == 20.0 and record["features"] == ["tracking_error"]
    assert result.timesteps == record["num_timesteps"] == 384  # 96 vector steps of 4 sub-envs
    with np.load(out / "evaluations.npz") as ev:
        assert list(ev["timesteps"]) == [0, 384]
        final = float(ev["results"][-1][0])
        assert np.isfinite(ev["metric_ratio_error_pct"]).all()
    env = gym.make("hermies_env:HermiesRotate-v0", **SHORT, action_mode="motor_driver", wheel_driver_hz=20.0)
    policy = load_policy(out, env)
    obs, _ = env.reset(seed=VALIDATION_SEED_BASE)
    action, _ = policy.predict(obs)
    assert action.shape == env.action_space.shape and np.all(np.abs(action) <= 1)
    # experiments.evaluate scores what the training's last validation saw on the same seed
    report = evaluate_main(["--policy", str(out), "--env", "HermiesRotate-v0", "--episodes", "1",
                            "--seed", str(VALIDATION_SEED_BASE), "--env-kwarg", "angle_deg=10.0",
                            *(["--env-kwarg", f"reward_weights={record['env_kwargs']['reward_weights']!r}"]
                              if "reward_weights" in record["env_kwargs"] else [])])  # fmt: skip
    assert report["per_episode"][0]["reward"] == pytest.approx(final, rel=1e-6)


# ---------------------------------------------------------------------- the comparison
def test_the_comparison_adds_the_sac_arm_in_the_md_group_with_its_algorithm():
    from experiments.compare import CompareConfig, entries, train_configs

    base = CompareConfig(quick=True, seeds=1, extra_arms=()).resolved()
    cfg = CompareConfig(quick=True, seeds=1, extra_arms=("sac",)).resolved()
    names = [e.name for e in entries(base)]
    with_sac = [e.name for e in entries(cfg)]
    last_md_learner = max(i for i, e in enumerate(entries(base)) if e.learner and e.name.endswith("-md"))
    assert with_sac == [*names[: last_md_learner + 1], "pure-sac-md", *names[last_md_learner + 1 :]]
    arm = next(e for e in entries(cfg) if e.name == "pure-sac-md")
    assert (arm.algo, arm.variant, arm.action_mode, arm.sensing) == ("sac", "pure", "motor_driver", False)
    others = ("pure-sac-md", "pure-asym-md", "pure-recurrent_ppo-md-s", "residual-force_heading-asym-md-s")
    assert all(e.algo == "ppo" for e in entries(cfg) if e.learner and e.name not in others)
    tcs = {e.name: tc for e, tc in train_configs(cfg)}
    assert tcs["pure-sac-md"].algo == "sac" and tcs["pure-md"].algo == "ppo"
    assert str(tcs["pure-sac-md"].out).endswith("runs/pure-sac-md/seed0")
    full = {e.name: tc for e, tc in train_configs(CompareConfig(seeds=1, extra_arms=("sac",)).resolved())}
    assert full["pure-sac-md"].timesteps == OFFPOLICY_MOTOR_DRIVER["sac"]["n_timesteps"]
    # --algo sac with --extra-arms sac: the arm is there once
    both = CompareConfig(quick=True, seeds=1, algo="sac", extra_arms=("sac",)).resolved()
    assert [e.name for e in entries(both)].count("pure-sac-md") == 1
    with pytest.raises(ValueError, match=r"algo must be one of \['ppo', 'sac'"):
        CompareConfig(extra_arms=("dqn",)).resolved()
