"""The algorithm table: SAC, TD3, TQC and RecurrentPPO train, save, load and evaluate like PPO;
a recurrent policy's state passes through predict and evaluation; a run resumes exactly;
an algorithm registered from outside the package runs end to end.

Tiny budgets (a few hundred steps on the 10 deg rotation): the tests check the machinery
(files, records, reproduced actions, states, equal weights), not learning.
"""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from agents.algorithms import ALGORITHMS, AlgorithmSpec, get_algorithm, register_algorithm, tables_like  # noqa: E402
from agents.config import VALIDATION_SEED_BASE, TrainConfig, hyperparams_for  # noqa: E402
from agents.evaluation import run_episode  # noqa: E402
from agents.features import ObservationFeatures  # noqa: E402
from agents.rollouts import evaluate_batch, make_eval_vec_env  # noqa: E402
from agents.training import TrainedPolicy, load_policy, load_vecnormalize, train  # noqa: E402
from controllers import ForcePositionController  # noqa: E402
from experiments.evaluate import main as evaluate_main  # noqa: E402
from experiments.train import main as train_main  # noqa: E402

SHORT = {"angle_deg": 10.0}
ROTATE = "hermies_env:HermiesRotate-v0"
#: Tiny settings per algorithm: updates within a few hundred steps, small buffers.
TINY = {
    "ppo": ("n_steps:64", "batch_size:64", "n_epochs:2"),
    "recurrent_ppo": ("n_steps:64", "batch_size:64", "n_epochs:2"),
    "sac": ("learning_starts:128", "batch_size:32", "buffer_size:4000", "gradient_steps:2"),
    "td3": ("learning_starts:128", "batch_size:32", "buffer_size:4000", "gradient_steps:2"),
    "tqc": ("learning_starts:128", "batch_size:32", "buffer_size:4000", "gradient_steps:2"),
}


def _config(tmp_path, algo, name, variant="pure", mode="torque", timesteps=512, **kw):
    defaults = dict(
        algo=algo, variant=variant, env="HermiesRotate-v0", action_mode=mode, timesteps=timesteps,
        seed=0, out=tmp_path / name, n_envs=2, env_kwargs=dict(SHORT), hyperparams=TINY.get(algo, ()),
        n_eval_episodes=1, eval_freq=timesteps, checkpoint_freq=256, progress_bar=False,
    )  # fmt: skip
    defaults.update(kw)
    return TrainConfig(**defaults)


# ------------------------------------------------------------------------- the table
def test_the_table_holds_the_five_algorithms_with_their_tables():
    assert {"ppo", "sac", "td3", "recurrent_ppo", "tqc"} <= set(ALGORITHMS)
    for name in ("sac", "td3", "tqc"):
        spec = get_algorithm(name)
        assert spec.off_policy and not spec.recurrent
        hp = hyperparams_for("pure", "HermiesRandom-v0", None, "motor_driver", name)
        # the learner's own keys, and PPO's interface and budget for the same task
        assert hp["buffer_size"] > 0 and hp["learning_starts"] > 0 and "n_epochs" not in hp
        ppo = hyperparams_for("pure", "HermiesRandom-v0", None, "motor_driver")
        for key in ("env_kwargs", "env_wrapper"):
            assert hp[key] == ppo[key], key
        # PPO's budget, except SAC's and TQC's throughput entries with their own (tests/test_offpolicy.py)
        own = name in ("sac", "tqc")
        assert (hp["n_timesteps"] == ppo["n_timesteps"]) != own
        assert hp["normalize"]["norm_reward"] is False
    assert hyperparams_for("pure", "HermiesRotate-v0", algo="td3")["noise_type"] == "normal"
    rec = hyperparams_for("residual-force", "HermiesRotate-v0", algo="recurrent_ppo")
    assert get_algorithm("recurrent_ppo").recurrent and rec["policy"] == "MlpLstmPolicy"
    assert rec["policy_kwargs"]["lstm_hidden_size"] == 64
    assert rec["env_wrapper"] == hyperparams_for("residual-force", "HermiesRotate-v0")["env_wrapper"]
    with pytest.raises(ValueError, match="unknown hyperparameter 'n_epochs'"):
        hyperparams_for("pure", "HermiesRotate-v0", {"n_epochs": 3}, algo="sac")
    assert hyperparams_for("pure", "HermiesRotate-v0", {"tau": 0.01}, algo="sac")["tau"] == 0.01


def test_an_unknown_algorithm_is_refused_naming_the_known_ones():
    with pytest.raises(
        ValueError, match=r"algo must be one of \['ppo', 'sac', 'td3', 'recurrent_ppo', 'tqc'"
    ):
        TrainConfig(algo="dqn")
    with pytest.raises(ValueError, match="already registered"):
        register_algorithm(get_algorithm("sac"))
    with pytest.raises(ValueError, match="algorithm name"):
        AlgorithmSpec(name="a b", cls="x:Y", policy="MlpPolicy", tables={}, model_keys=())
    from dataclasses import replace

    for name in ("through_sensors", "controllers", "pure"):  # keys of the tuned file's own
        with pytest.raises(ValueError, match=f"algorithm name '{name}' is a key of"):
            register_algorithm(replace(get_algorithm("sac"), name=name))
        assert name not in ALGORITHMS


# ------------------------------------------------------- train, load, evaluate
@pytest.mark.parametrize("algo", ["sac", "recurrent_ppo"])
def test_the_cli_trains_through_the_motor_driver_and_evaluate_reads_it(tmp_path, algo):
    out = tmp_path / algo
    argv = ["--algo", algo, "--variant", "pure", "--action-mode", "motor_driver", "--env", "HermiesRotate-v0",
            "--timesteps", "512", "--n-envs", "2", "--n-eval-episodes", "1", "--checkpoint-freq", "256", "--eval-freq", "512",
            "--out", str(out), "--env-kwarg", "angle_deg=10.0", "--no-progress-bar",
            "--hyperparams", *TINY[algo]]  # fmt: skip
    result = train_main(argv)
    assert result.timesteps == 512 and not result.skipped
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == algo and cfg["finished"] and cfg["action_mode"] == "motor_driver"
    assert cfg["features"] == ["tracking_error"] and "sb3_contrib" in cfg["versions"]
    ckpt = out / "checkpoints"
    assert (ckpt / f"{algo}_256_steps.zip").is_file() and (ckpt / f"{algo}_512_steps.zip").is_file()
    assert (ckpt / f"{algo}_trainstate_512_steps.pkl").is_file()
    assert (ckpt / f"{algo}_replay_buffer.pkl").is_file() == (algo == "sac")
    # experiments.evaluate builds the model's interface from config.json and evaluates it
    report = evaluate_main(["--policy", str(out), "--env", "HermiesRotate-v0", "--episodes", "1",
                            "--seed", str(VALIDATION_SEED_BASE), "--env-kwarg", "angle_deg=10.0",
                            *(["--env-kwarg", f"reward_weights={cfg['env_kwargs']['reward_weights']!r}"]
                              if "reward_weights" in cfg["env_kwargs"] else [])])  # fmt: skip
    # ... and scores what the training's last evaluation saw on the same validation seed
    with np.load(out / "evaluations.npz") as ev:
        assert list(ev["timesteps"]) == [0, 512]
        final = float(ev["results"][-1][0])
    assert report["per_episode"][0]["reward"] == pytest.approx(final, rel=1e-6)
    _check_loaded_actions(out, algo)


def _check_loaded_actions(out, algo):
    """The loaded policy's actions are the saved model's on the same (normalised) observations."""
    env = gym.make(ROTATE, **SHORT, action_mode="motor_driver", wheel_driver_hz=20.0)
    policy = load_policy(out, env)
    model = get_algorithm(algo).load_class().load(out / "model.zip", device="cpu")
    vn = load_vecnormalize(out / "vecnormalize.pkl")
    features = ObservationFeatures(["tracking_error"], 2)
    obs, _ = env.reset(seed=5)
    state, ref_state, start = None, None, True
    for _ in range(30):
        action, state = policy.predict(obs, state=state, episode_start=np.array([start]))
        x = vn.normalize_obs(features.append(obs[None, :].astype(np.float32), obs[None, :]))
        ref, ref_state = model.predict(
            x, state=ref_state, episode_start=np.array([float(start)]), deterministic=True
        )
        np.testing.assert_array_equal(action, np.clip(ref[0], -1, 1))
        start = False
        obs, *_ = env.step(action)
    if algo == "recurrent_ppo":
        for a, b in zip(state, ref_state, strict=True):
            np.testing.assert_array_equal(a, b)
    else:
        assert state is None


@pytest.fixture(scope="module")
def recurrent_run(tmp_path_factory):
    return train(_config(tmp_path_factory.mktemp("rec"), "recurrent_ppo", "rec", timesteps=256))


def test_recurrent_state_changes_between_steps_and_resets_at_an_episode_start(recurrent_run):
    env = gym.make(ROTATE, **SHORT)
    policy = load_policy(recurrent_run.model_dir, env)
    obs, _ = env.reset(seed=1)
    a0, s0 = policy.predict(obs, state=None, episode_start=np.array([True]))
    assert s0 is not None and s0[0].shape == (1, 1, 64) and np.abs(s0[0]).max() > 0
    a1, s1 = policy.predict(obs, state=s0, episode_start=np.array([False]))
    assert not np.array_equal(s0[0], s1[0]) and not np.array_equal(s0[1], s1[1])
    assert not np.array_equal(a0, a1)  # the same observation, another memory: another action
    # an episode start forgets the memory: as from no state at all
    a2, s2 = policy.predict(obs, state=s1, episode_start=np.array([True]))
    np.testing.assert_array_equal(a2, a0)
    for x, y in zip(s2, s0, strict=True):
        np.testing.assert_array_equal(x, y)


def test_batched_evaluation_carries_each_sub_envs_state(recurrent_run):
    """Three episodes on two sub-envs (the third starts on a sub-env mid-run, whose state must
    be reset) equal the one-at-a-time episodes, which carry their state step to step."""
    seeds = [11, 12, 13]
    venv = make_eval_vec_env("HermiesRotate-v0", 2, **SHORT)
    policy = load_policy(recurrent_run.model_dir, gym.make(ROTATE, **SHORT))
    batch = evaluate_batch(policy, venv, seeds)
    env = gym.make(ROTATE, **SHORT)
    single = [run_episode(policy, env, seed=s) for s in seeds]
    for b, s in zip(batch, single, strict=True):
        assert b.steps == s.steps
        assert b.total_reward == pytest.approx(s.total_reward, rel=1e-5)

    class Forgetful:  # the same policy with its state dropped, as evaluate_batch did before
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return policy.predict(obs, None, episode_start, deterministic)[0], None

    dropped = evaluate_batch(Forgetful(), venv, seeds)
    gaps = [
        abs(d.total_reward - b.total_reward) / abs(b.total_reward)
        for d, b in zip(dropped, batch, strict=True)
    ]
    assert min(gaps) > 1e-4, gaps  # the memory matters: 10x the tolerance above


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc", "recurrent_ppo"])
def test_an_untrained_residual_policy_of_any_algorithm_is_its_base_controller(tmp_path, algo):
    """The algorithm's action layers are zeroed: the first evaluation (before any update) scores
    the force/position controller's reward on the same validation episode."""
    hp = (*TINY[algo], "learning_starts:100000") if algo != "recurrent_ppo" else TINY[algo]
    result = train(_config(tmp_path, algo, "res", "residual-force", timesteps=64, hyperparams=hp))
    with np.load(result.model_dir / "evaluations.npz") as ev:
        untrained = float(ev["results"][0][0])
    env = gym.make(ROTATE, **SHORT)
    base = run_episode(ForcePositionController.from_env(env), env, seed=VALIDATION_SEED_BASE)
    assert untrained == pytest.approx(base.total_reward, rel=1e-9)


# ---------------------------------------------------------------------------- resume
class _StopAt(BaseCallback):
    """Stops a run at the first rollout start at or after ``t`` steps (after its checkpoint)."""

    def __init__(self, t):
        super().__init__()
        self.t = t

    def _on_rollout_start(self):
        if self.num_timesteps >= self.t:
            raise RuntimeError("stopped")

    def _on_step(self):
        return True


def _params(path, algo):
    return get_algorithm(algo).load_class().load(path, device="cpu").policy.state_dict()


@pytest.mark.parametrize(
    "algo, variant, mode",
    [
        ("ppo", "pure", "torque"),
        ("ppo", "pure", "motor_driver"),
        ("sac", "pure", "motor_driver"),
        ("td3", "residual-force", "torque"),
        ("recurrent_ppo", "pure", "torque"),
    ],
)
def test_a_resumed_run_ends_with_the_weights_of_one_that_never_stopped(tmp_path, algo, variant, mode):
    """512 steps, stopped after the 256-step checkpoint and resumed: the final policy's
    parameters equal, bit for bit, those of the run that went straight through (the checkpoint
    holds the training envs, the model's last observations and LSTM state, the replay buffer
    and every generator, including TD3's action noise)."""
    straight = train(_config(tmp_path, algo, "straight", variant, mode))
    with pytest.raises(RuntimeError, match="stopped"):
        train(_config(tmp_path, algo, "resumed", variant, mode), callbacks=[_StopAt(256)])
    resumed = train(_config(tmp_path, algo, "resumed", variant, mode, resume=True))
    cfg = json.loads((resumed.model_dir / "config.json").read_text())
    assert resumed.resumed and cfg["envs_restored"] and cfg["num_timesteps"] == 512
    a, b = _params(straight.model_dir / "model.zip", algo), _params(resumed.model_dir / "model.zip", algo)
    assert a.keys() == b.keys()
    worst = max(float((a[k].double() - b[k].double()).abs().max()) for k in a)
    assert all(torch.equal(a[k], b[k]) for k in a), f"largest weight difference {worst:g}"


def test_an_off_policy_resume_continues_its_replay_buffer(tmp_path):
    seen = {}

    class Look(BaseCallback):
        def _on_training_start(self):
            seen["size"], seen["t"] = self.model.replay_buffer.size(), self.num_timesteps

        def _on_step(self):
            return True

    with pytest.raises(RuntimeError, match="stopped"):
        train(_config(tmp_path, "sac", "run"), callbacks=[_StopAt(256)])
    train(_config(tmp_path, "sac", "run", resume=True), callbacks=[Look()])
    assert seen == {"size": 256 // 2, "t": 256}  # 2 sub-envs: 128 rows of 2 transitions


def test_a_directory_of_another_algorithm_is_not_resumed(tmp_path):
    train(_config(tmp_path, "ppo", "run", timesteps=128, n_eval_episodes=0))
    with pytest.raises(ValueError, match="holds a run of algo 'ppo', not 'sac'"):
        train(_config(tmp_path, "sac", "run", timesteps=256, resume=True))


def test_a_directory_of_another_configuration_is_neither_resumed_nor_reused(tmp_path):
    """A finished run is returned as it is on resume only if it is the run asked for: other
    hyperparameters, another seed or other env kwargs raise, naming what differs (a
    confirmation of a second study in the same directory would otherwise score the first
    study's model); a longer budget is a resume of the same run."""
    first = train(_config(tmp_path, "ppo", "run", timesteps=128, n_eval_episodes=0))
    again = train(_config(tmp_path, "ppo", "run", timesteps=128, n_eval_episodes=0, resume=True))
    assert again.skipped and again.model_dir == first.model_dir
    other_lr = (*TINY.get("ppo", ()), "learning_rate:0.000123")
    with pytest.raises(ValueError, match=r"holds another run.*hyperparams\['learning_rate'\].*0.000123"):
        train(
            _config(
                tmp_path, "ppo", "run", timesteps=128, n_eval_episodes=0, hyperparams=other_lr, resume=True
            )
        )
    with pytest.raises(ValueError, match="seed: 0 there, 1 asked"):
        train(_config(tmp_path, "ppo", "run", timesteps=128, n_eval_episodes=0, seed=1, resume=True))
    kwargs = {**SHORT, "angle_deg": 12.0}
    with pytest.raises(ValueError, match="env_kwargs"):
        train(
            _config(tmp_path, "ppo", "run", timesteps=128, n_eval_episodes=0, env_kwargs=kwargs, resume=True)
        )
    longer = train(_config(tmp_path, "ppo", "run", timesteps=256, n_eval_episodes=0, resume=True))
    assert longer.resumed and longer.timesteps >= 256


# ------------------------------------------------------------- a new algorithm from outside
def test_an_algorithm_registered_from_outside_trains_loads_and_evaluates(tmp_path):
    from stable_baselines3 import A2C

    spec = AlgorithmSpec(
        name="a2c_test", cls=A2C, policy="MlpPolicy",
        tables=tables_like("ppo", {"n_steps": 8, "learning_rate": 7e-4}),
        model_keys=("n_steps", "gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm"),
        action_layers=lambda model: [model.policy.action_net],
    )  # fmt: skip
    register_algorithm(spec)
    try:
        hp = ("n_steps:16",)
        result = train(_config(tmp_path, "a2c_test", "a2c", "residual-force", timesteps=256, hyperparams=hp))
        cfg = json.loads((result.model_dir / "config.json").read_text())
        assert cfg["algo"] == "a2c_test" and cfg["hyperparams"]["n_steps"] == 16
        assert (result.model_dir / "checkpoints" / "a2c_test_256_steps.zip").is_file()
        policy = load_policy(result.model_dir, gym.make(ROTATE, **SHORT))
        assert isinstance(policy, TrainedPolicy) and isinstance(policy.model, A2C)
        report = evaluate_main(["--policy", str(result.model_dir), "--env", "HermiesRotate-v0",
                                "--episodes", "1", "--env-kwarg", "angle_deg=10.0"])  # fmt: skip
        assert np.isfinite(report["per_episode"][0]["ratio_error_pct"])
    finally:
        del ALGORITHMS["a2c_test"]
    with pytest.raises(ValueError, match="algo must be one of"):
        load_policy(result.model_dir, gym.make(ROTATE, **SHORT))
    shutil.rmtree(result.model_dir)


# ---------------------------------------------------------------------- the comparison
def test_the_comparison_names_and_trains_its_learners_with_the_algorithm():
    from experiments.compare import CompareConfig, entries, train_configs

    both = ("torque", "motor_driver")  # the torque learners too (opt-in)
    ppo = CompareConfig(
        quick=True, seeds=1, learner_action_modes=both, sensor_arms=("residual-force_heading",), extra_arms=()
    ).resolved()
    sac = CompareConfig(quick=True, seeds=1, algo="sac", learner_action_modes=both).resolved()
    names = [
        e.name for e in entries(ppo) if e.learner and e.algo == "ppo" and "heading" not in e.name
    ]  # PPO only:
    assert "residual-force_heading-md-s" in [
        e.name for e in entries(ppo)
    ]  # pure-asym-md and the sensor residual
    assert "residual-force_heading-md-s" not in [e.name for e in entries(sac)]
    assert "pure" in names and "pure-md" in names and "pure-md-s" in names  # PPO's names kept
    sac_names = [e.name for e in entries(sac) if e.learner]
    assert sac_names == [n.replace("pure", "pure-sac").replace("residual-force", "residual-force-sac")
                         .replace("residual-independent", "residual-independent-sac") for n in names]  # fmt: skip
    for e, tc in train_configs(sac):
        assert tc.algo == "sac" and e.algo == "sac"
        assert "learning_starts:512" in tc.hyperparams
        assert str(tc.out).endswith(f"runs/{e.name}/seed0")
    assert all(tc.algo == ("asym" if e.name == "pure-asym-md" else "ppo") for e, tc in train_configs(ppo))
