"""The four extension points of ``docs/extending.md``, used from outside the packages.

This module adds, without editing ``hermies_env``, ``controllers`` or ``agents``:

* a reward term, ``yaw_to_plan`` (privileged: the true yaw against the plan's);
* an observation block, ``lag_to_plan`` (each wheel's next planned minus its encoder distance);
* a classical controller, ``soft_force`` (the report's law at half its constraint bandwidth);
* a learning algorithm, ``a2c_ext`` (stable-baselines3's A2C), whose tables train on the
  new term and observe the new block;

and runs each end to end: in an env (single and vector), through ``agents.training.train``,
``experiments.evaluate`` and ``experiments.compare``. Registration is process-wide, so the
fixture takes everything out again afterwards.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import A2C  # noqa: E402

from agents.algorithms import ALGORITHMS, AlgorithmSpec, register_algorithm, tables_like  # noqa: E402
from agents.config import TrainConfig  # noqa: E402
from agents.training import load_policy, train  # noqa: E402
from controllers import (  # noqa: E402
    CONTROLLERS,
    ForceGains,
    ForcePositionController,
    register_controller,
    unregister_controller,
)
from experiments import compare  # noqa: E402
from experiments.evaluate import evaluate  # noqa: E402
from experiments.evaluate import main as evaluate_main  # noqa: E402
from hermies_env import (  # noqa: E402  # noqa: E402
    OBSERVATION_TABLE,
    REWARD_TABLE,
    StepArrays,
    register_observation_block,
    register_reward_term,
)

ROTATE = "hermies_env:HermiesRotate-v0"
SHORT = {"angle_deg": 10.0}
YAW_WEIGHT = 5.0
#: The env kwargs that switch the new term and block on, through the Motor Driver at 20 Hz.
EXTENDED = {
    "action_mode": "motor_driver",
    "wheel_driver_hz": 20.0,
    "reward_weights": {"ratio": 0.2, "tracking": 10.0, "yaw_to_plan": YAW_WEIGHT},
    "observation_blocks": ("lag_to_plan",),
}


# ----------------------------------------------------------------- the extensions
def yaw_to_plan(a: StepArrays) -> np.ndarray:
    """Minus the true yaw's distance from the planned yaw, rad."""
    d = a.pose[:, 2] - a.plan_pose[:, 2]
    return -np.abs(np.arctan2(np.sin(d), np.cos(d)))


def lag_to_plan(a: StepArrays) -> np.ndarray:
    """Each wheel's planned distance for the end of the next step minus its encoder distance, m."""
    return a.plan_next["distance"] - a.readings["encoder"]


class SoftForce(ForcePositionController):
    """The report's force/position law with its constraint loop at 10 rad/s instead of 20."""

    def __init__(self, vehicle, dt, **kwargs):
        kwargs.setdefault("gains", ForceGains(k1=20.0, k2=100.0))
        super().__init__(vehicle, dt, **kwargs)


def _a2c_tables() -> dict:
    tables = tables_like("ppo", {"n_steps": 8, "learning_rate": 7e-4})
    for entry in tables["motor_driver"]["pure"].values():
        kwargs = entry.setdefault("env_kwargs", {})
        kwargs["reward_weights"] = dict(EXTENDED["reward_weights"])
        kwargs["observation_blocks"] = list(EXTENDED["observation_blocks"])
    return tables


@pytest.fixture(scope="module")
def extended():
    register_reward_term("yaw_to_plan", yaw_to_plan, default_weight=1.0, privileged=True, doc="-|yaw - plan|")
    register_observation_block(
        "lag_to_plan", "per_wheel", -1e4, 1e4, lag_to_plan, unit="m", doc="plan - encoder"
    )
    register_controller("soft_force", SoftForce, title="force/position, 10 rad/s")
    register_algorithm(
        AlgorithmSpec(
            name="a2c_ext",
            cls=A2C,
            policy="MlpPolicy",
            tables=_a2c_tables(),
            model_keys=("n_steps", "gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm"),
            action_layers=lambda model: [model.policy.action_net],
        )
    )
    yield
    unregister_controller("soft_force")
    del ALGORITHMS["a2c_ext"]
    del REWARD_TABLE["yaw_to_plan"]
    del OBSERVATION_TABLE["lag_to_plan"]


def _episode(env: gym.Env, policy, seed: int = 0):
    obs, info = env.reset(seed=seed)
    rows = []
    done = False
    while not done:
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        rows.append((obs, reward, info))
        done = terminated or truncated
    return rows, info


# ------------------------------------------------------------------------ the env
def test_the_term_and_the_block_in_an_episode_of_the_new_controller(extended):
    env = gym.make(ROTATE, **SHORT, **EXTENDED)
    layout = env.unwrapped.layout
    n = env.unwrapped.n_wheels
    assert env.observation_space.shape == (gym.make(ROTATE, **SHORT).observation_space.shape[0] + n,)
    s = layout.slices
    rows, last = _episode(env, SoftForce.from_env(env))
    terms = [k for k in last if k.startswith("reward_")]
    assert terms == ["reward_ratio", "reward_tracking", "reward_effort", "reward_slip", "reward_yaw_to_plan"]
    yaw_terms = []
    for obs, reward, info in rows:
        assert reward == pytest.approx(sum(info[k] for k in terms), abs=1e-9)
        # the block is the observation's own plan and encoder blocks, differenced (float32)
        lag = obs[s["plan_distance"]].astype(np.float64) - obs[s["encoder_distance"]]
        np.testing.assert_allclose(obs[s["lag_to_plan"]], lag, atol=1e-5)
        yaw_terms.append(info["reward_yaw_to_plan"])
    assert max(yaw_terms) <= 0.0 and min(yaw_terms) < -1e-4  # the misaligned wheels turn it off the plan
    soft = last["episode_metrics"]
    _, force = _episode(gym.make(ROTATE, **SHORT, **EXTENDED), ForcePositionController.from_env(env))
    assert soft["ratio_error_pct"] != force["episode_metrics"]["ratio_error_pct"]
    assert abs(soft["ratio_error_pct"]) < 1.0  # still closes the encoder loop


def test_the_vector_env_computes_them_as_the_single_env(extended):
    venv = gym.make_vec(ROTATE, num_envs=2, vectorization_mode="vector_entry_point", **SHORT, **EXTENDED)
    env = gym.make(ROTATE, **SHORT, **EXTENDED)
    obs_v, _ = venv.reset(seed=[3, 4])
    obs_s, _ = env.reset(seed=3)
    assert np.array_equal(obs_v[0], obs_s)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, venv.action_space.shape)
        obs_v, r_v, _, _, info_v = venv.step(a)
        obs_s, r_s, _, _, info_s = env.step(a[0])
        assert np.array_equal(obs_v[0], obs_s) and r_v[0] == r_s
        assert info_v["reward_yaw_to_plan"][0] == info_s["reward_yaw_to_plan"]


# ---------------------------------------------------------- train, evaluate, compare
def test_the_new_algorithm_trains_on_them_and_evaluate_loads_it(extended, tmp_path):
    config = TrainConfig(
        algo="a2c_ext", variant="pure", env="HermiesRotate-v0", action_mode="motor_driver", timesteps=256,
        seed=0, out=tmp_path / "a2c", n_envs=2, env_kwargs=dict(SHORT), hyperparams=("n_steps:16",),
        n_eval_episodes=1, eval_freq=256, checkpoint_freq=256, progress_bar=False,
    )  # fmt: skip
    result = train(config)
    record = json.loads((result.model_dir / "config.json").read_text())
    assert record["algo"] == "a2c_ext"
    assert record["env_kwargs"]["observation_blocks"] == ["lag_to_plan"]
    assert record["env_kwargs"]["reward_weights"]["yaw_to_plan"] == YAW_WEIGHT
    env = gym.make(ROTATE, **SHORT, **EXTENDED)
    policy = load_policy(result.model_dir, env)
    assert isinstance(policy.model, A2C)
    report = evaluate_main(
        ["--policy", str(result.model_dir), "--env", "HermiesRotate-v0", "--episodes", "1"]
        + ["--env-kwarg", "angle_deg=10.0"]
    )
    metrics = report["per_episode"][0]
    assert np.isfinite(metrics["ratio_error_pct"]) and np.isfinite(metrics["final_position_error_m"])
    # the new controller through the same script, by its registered name
    by_name = evaluate("soft_force", "HermiesRotate-v0", episodes=1, env_kwargs=dict(SHORT, **EXTENDED))
    assert abs(by_name["per_episode"][0]["ratio_error_pct"]) < 1.0


def test_the_comparison_runs_the_new_controller_and_algorithm(extended, tmp_path):
    out = tmp_path / "compare"
    compare.main(
        ["--quick", "--algo", "a2c_ext", "--variants", "pure", "--action-modes", "motor_driver"]
        + ["--controllers", "independent", "soft_force", "--no-sensor-group", "--extra-arms", "--seeds", "1"]
        + ["--jobs", "1", "--timesteps", "256", "--held-out", "2", "--stress", "1"]
        + ["--bootstrap-reps", "200", "--out", str(out)]
    )
    rows = json.loads((out / "comparison.json").read_text())
    policies = {row["policy"] for row in rows}
    assert {"independent-md", "soft_force-md", "pure-a2c_ext-md"} <= policies
    soft = [r for r in rows if r["policy"] == "soft_force-md" and r["metric"] == "ratio_error_pct"]
    indep = [r for r in rows if r["policy"] == "independent-md" and r["metric"] == "ratio_error_pct"]
    assert soft and indep and all(r["iqm"] is not None and np.isfinite(r["iqm"]) for r in soft)
    assert {r["iqm"] for r in soft} != {r["iqm"] for r in indep}
    run_config = next(out.rglob("config.json"))
    assert json.loads(run_config.read_text())["env_kwargs"]["observation_blocks"] == ["lag_to_plan"]
    assert "soft_force" in CONTROLLERS
