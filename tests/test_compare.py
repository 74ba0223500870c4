"""The learning comparison end to end, at a size that only checks the pipeline."""

import json

import pytest

from experiments import compare


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    cfg = compare.CompareConfig(
        quick=True, out=out, seeds=1, variants=("pure",), action_modes=("motor_driver",),
        timesteps=1024, held_out=1, stress=1, jobs=1, bootstrap_reps=200, progress_bar=False,
        sensor_arms=(), extra_arms=(),  # the opt-in arms have tests of their own
    )  # fmt: skip
    return out, compare.run(cfg)


def test_entries_name_each_interface():
    default = compare.CompareConfig(variants=("pure", "residual-force")).resolved()
    assert [e.name for e in compare.entries(default)] == [
        "independent", "force",  # the torque learners are opt-in (learner_action_modes)
        "independent-md", "force-md", "pure-md", "residual-force-md", "pure-asym-md",
        "force_heading-md-s", "pure-md-s", "residual-force_heading-md-s",
    ]  # fmt: skip
    cfg = compare.CompareConfig(
        variants=("pure", "residual-force"), learner_action_modes=("torque", "motor_driver")
    ).resolved()
    names = [e.name for e in compare.entries(cfg)]
    assert names == [
        "independent", "force", "pure", "residual-force",
        "independent-md", "force-md", "pure-md", "residual-force-md", "pure-asym-md",
        "force_heading-md-s", "pure-md-s", "residual-force_heading-md-s",  # the sensor group's residual
    ]  # fmt: skip
    by_name = {e.name: e for e in compare.entries(cfg)}
    md = by_name["force-md"]
    assert md.interface == {"action_mode": "motor_driver", "wheel_driver_hz": 20.0} and not md.learner
    sensing = by_name["pure-md-s"]
    assert sensing.learner and sensing.interface == {**md.interface, **sensing.sensor_kwargs}
    assert sensing.sensor_kwargs == {"sensors": ("gyro", "pose_fix"), "steering_correction": 0.05}
    no_sensors = compare.CompareConfig(variants=("pure",), sensor_group=False).resolved()
    assert not any(e.sensing for e in compare.entries(no_sensors))


def test_compare_trains_and_evaluates_through_the_motor_driver(tiny):
    out, training = tiny
    rows = json.loads((out / "comparison.json").read_text())
    policies = {r["policy"] for r in rows}
    assert policies == {
        "independent-md",
        "force-md",
        "pure-md",
        "pure-asym-md",
        "force_heading-md-s",
        "pure-md-s",
    }
    assert [r["policy"] for r in training["runs"]] == ["pure-md", "pure-asym-md", "pure-md-s"]
    assert all(r["action_mode"] == "motor_driver" for r in training["runs"])
    cfg = json.loads((out / "runs" / "pure-md" / "seed0" / "config.json").read_text())
    assert cfg["env_kwargs"]["action_mode"] == "motor_driver" and "sensors" not in cfg["env_kwargs"]
    cfg = json.loads((out / "runs" / "pure-md-s" / "seed0" / "config.json").read_text())
    assert (
        cfg["env_kwargs"]["sensors"] == ["gyro", "pose_fix"]
        and cfg["env_kwargs"]["steering_correction"] == 0.05
    )
    index = {(r["policy"], r["set"], r["metric"]): r for r in rows}
    # the classical controllers through the learners' interface still do what the report says
    assert index[("force-md", "table3", "ratio_error_pct")]["iqm"] < 0.2
    assert index[("independent-md", "table3", "ratio_error_pct")]["iqm"] > 3.0
    assert index[("pure-md", "stress_4wd", "ratio_error_pct")]["n"] == 0  # a 2-wheel policy
    # the sensor group's classical controller sees and closes the rotation error that force leaves
    heading = index[("force_heading-md-s", "table3", "rotation_error_pct")]["iqm"]
    assert heading < 0.5 * index[("force-md", "table3", "rotation_error_pct")]["iqm"]
    assert index[("force_heading-md-s", "table3", "ratio_error_pct")]["iqm"] < 0.2
    for name in ("iqm.png", "performance_profiles.png", "learning_curves.png", "trajectories.png"):
        assert (out / name).stat().st_size > 0
    assert "pure-md" in training["learning_curves"]


# ----------------------------------------------------------------- artefacts (issue 18 item 6)
def test_from_results_rebuilds_comparison_md_byte_for_byte(tiny, tmp_path):
    out, _ = tiny
    rebuilt = tmp_path / "rebuilt"
    compare.main(["--from-results", str(out), "--out", str(rebuilt)])
    assert (rebuilt / "comparison.md").read_bytes() == (out / "comparison.md").read_bytes()
    assert (rebuilt / "comparison.csv").read_bytes() == (out / "comparison.csv").read_bytes()
    for name in ("iqm.png", "mean.png", "cvar10.png", "performance_profiles.png", "learning_curves.png",
                 "trajectories.png"):  # fmt: skip
        assert (rebuilt / name).stat().st_size > 10_000
    training = json.loads((out / "training.json").read_text())
    assert compare.config_from_results(training) == compare.CompareConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in training["config"].items()}
    )
    with pytest.raises(ValueError, match="profiles.json"):
        compare.from_results(tmp_path / "rebuilt")  # has only the rebuilt files


def test_publish_copies_the_records_and_the_models_under_the_cap(tiny, tmp_path):
    from agents.results import MODEL_FILES, publish

    out, training = tiny
    full = publish(out, tmp_path / "all")
    sizes = [m["bytes"] for m in full["models"]]
    assert (
        len(sizes) == len(training["runs"]) == 3
        and full["models_left_out"] == []
        and full["models_bytes"] == sum(sizes)
    )
    for run in training["runs"]:
        d = tmp_path / "all" / "runs" / run["policy"] / f"seed{run['seed']}"
        cfg = json.loads((d / "config.json").read_text())
        assert {"numpy", "torch", "gymnasium", "stable_baselines3", "numba", "python"} <= set(cfg["versions"])
        assert all((d / n).is_file() for n in MODEL_FILES)
    lock = (tmp_path / "all" / "requirements-lock.txt").read_text().splitlines()
    assert any(line.startswith("numpy==") for line in lock) and any(
        line.startswith("torch==") for line in lock
    )
    capped = publish(out, tmp_path / "capped", model_cap_bytes=min(sizes))
    assert len(capped["models"]) == 1 and len(capped["models_left_out"]) == len(sizes) - 1
    left = capped["models_left_out"][0]
    assert not (tmp_path / "capped" / left["dir"] / "model.zip").exists()
    assert (tmp_path / "capped" / left["dir"] / "config.json").is_file()
    # the published directory rebuilds the same comparison.md
    compare.from_results(tmp_path / "capped", tmp_path / "re")
    assert (tmp_path / "re" / "comparison.md").read_bytes() == (out / "comparison.md").read_bytes()


def test_quick_runs_every_arm_and_the_default_run_the_default_ones():
    """``--quick`` checks the whole pipeline: the opt-in memory arms and SAC are in it unless
    named otherwise; the default run keeps them opt-in."""
    quick = [e.name for e in compare.entries(compare.CompareConfig(quick=True).resolved())]
    for arm in (
        "pure-sac-md",
        "residual-force_heading-md-s",
        "stack-md-s",
        "filter-md-s",
        "pure-recurrent_ppo-md-s",
    ):
        assert quick.count(arm) == 1, arm
    full = [e.name for e in compare.entries(compare.CompareConfig().resolved())]
    assert set(quick) - set(full) == {
        "pure-sac-md", "stack-md-s", "filter-md-s", "pure-recurrent_ppo-md-s", "residual-force_heading-asym-md-s"
    }  # fmt: skip
    bare = compare.CompareConfig(quick=True, sensor_arms=(), extra_arms=()).resolved()
    assert (bare.sensor_arms, bare.extra_arms) == ((), ())
    assert "stack-md-s" not in [e.name for e in compare.entries(bare)]
    only_pure = compare.CompareConfig(quick=True, variants=("pure",)).resolved()
    assert only_pure.sensor_arms == ("stack", "filter", "recurrent")  # no residual without residual variants
    residual = compare.CompareConfig(quick=True, variants=("residual-force",)).resolved()
    assert (residual.sensor_arms, residual.extra_arms) == (
        ("residual-force_heading", "residual-asym"),
        (),
    )  # no pure arms
    import tyro

    cli = tyro.cli(compare.CompareConfig, args=["--quick", "--extra-arms", "--sensor-arms", "stack"])
    assert (cli.resolved().extra_arms, cli.resolved().sensor_arms) == ((), ("stack",))


def test_an_n_timesteps_override_sets_the_learners_budget_unless_timesteps_is_given():
    """``--hyperparams n_timesteps:N`` is the budget of every learner's run (it was ignored: the
    budget came from the table without the overrides); ``--timesteps`` still wins."""
    base = dict(seeds=1, variants=(), sensor_arms=("residual-force_heading",), asymmetric=False)
    runs = compare.train_configs(compare.CompareConfig(**base, hyperparams=("n_timesteps:40960",)).resolved())
    assert runs and all(
        tc.timesteps == 40960 and tc.eval_freq == 40960 // compare.VALIDATIONS_PER_RUN for _, tc in runs
    )
    default = compare.train_configs(compare.CompareConfig(**base).resolved())
    assert all(tc.timesteps == 150_000 for _, tc in default)
    both = compare.CompareConfig(**base, hyperparams=("n_timesteps:40960",), timesteps=8192).resolved()
    assert all(tc.timesteps == 8192 for _, tc in compare.train_configs(both))


def test_hyperparams_reach_every_learners_run_after_quicks():
    cfg = compare.CompareConfig(quick=True, seeds=1, hyperparams=("n_epochs:3", "n_steps:32")).resolved()
    runs = compare.train_configs(cfg)
    assert runs and all(tc.hyperparams[-2:] == ("n_epochs:3", "n_steps:32") for _, tc in runs)
    ppo = next(tc for e, tc in runs if e.name == "pure-md")
    assert ppo.hyperparams[:-2] == compare.QUICK_HYPERPARAMS_BY_ALGO["ppo"]  # --quick's come first
    assert all(
        tc.hyperparams == () for _, tc in compare.train_configs(compare.CompareConfig(seeds=1).resolved())
    )
    with pytest.raises(ValueError, match="KEY:VALUE"):
        compare.CompareConfig(hyperparams=("n_epochs=3",)).resolved()
    # the reward record reads the overridden weights
    weights = {"ratio": 0.02, "tracking": 1.0, "effort": 0.05, "slip": 0.0, "true_rotation": 10.0}
    pose = compare.CompareConfig(
        seeds=1, variants=("pure",), action_modes=("motor_driver",), sensor_group=False, asymmetric=False,
        hyperparams=(f"env_kwargs:{{'wheel_driver_hz': 20.0, 'reward_weights': {weights}}}",),
    ).resolved()  # fmt: skip
    assert compare.reward_record(pose)["privileged_terms_on"] == {"pure-md": ["true_rotation"]}


def test_default_seeds_are_ten():
    assert compare.CompareConfig().resolved().seeds == 10
    assert compare.CompareConfig(quick=True).resolved().seeds == 2
    assert compare.CompareConfig(seeds=4).resolved().seeds == 4
    with pytest.raises(ValueError, match="learner_action_modes"):
        compare.CompareConfig(learner_action_modes=("wheels",)).resolved()


# ------------------------------------------------------------ robot rewards (issue 18 item 5)
def test_robot_rewards_zero_the_privileged_terms_and_are_named():
    from agents.config import TrainConfig, privileged_terms, robot_reward_weights
    from hermies_env import REWARD_TABLE

    assert [n for n, t in REWARD_TABLE.items() if t.privileged and t.builtin] == ["slip"]
    assert privileged_terms(None) == ["slip"]
    w = robot_reward_weights({"tracking": 10.0, "ratio": 0.2})
    assert w == {"ratio": 0.2, "tracking": 10.0, "effort": REWARD_TABLE["effort"].default_weight, "slip": 0.0}
    assert privileged_terms(w) == []
    with pytest.raises(ValueError, match=r"robot_rewards=True .* \['slip'\]"):
        TrainConfig(robot_rewards=True, env_kwargs={"reward_weights": {"slip": 0.5}})
    TrainConfig(robot_rewards=True, env_kwargs={"reward_weights": {"slip": 0.0, "ratio": 1.0}})  # allowed
    cfg = compare.CompareConfig(
        quick=True, variants=("pure",), action_modes=("motor_driver",), sensor_arms=(), extra_arms=()
    )
    full = compare.reward_record(cfg.resolved())
    assert full == {
        "robot_rewards": False,
        "privileged_terms_on": {
            "pure-md": ["slip"],
            "pure-asym-md": ["slip", "true_rotation", "true_position"],
            "pure-md-s": ["slip"],
        },  # fmt: skip
    }
    assert "`slip`" in compare.reward_markdown(full)
    cfg.robot_rewards = True
    robot = compare.reward_record(cfg.resolved())
    assert robot["robot_rewards"] and robot["privileged_terms_on"] == {
        "pure-md": [],
        "pure-asym-md": [],
        "pure-md-s": [],
    }
    assert all(tc.robot_rewards for _, tc in compare.train_configs(cfg.resolved()))


def test_robot_rewards_train_without_slip(tmp_path):
    from agents.config import TrainConfig, robot_reward_weights
    from agents.training import train

    tc = TrainConfig(variant="pure", action_mode="motor_driver", timesteps=256, n_envs=2, robot_rewards=True,
                     hyperparams=("n_steps:128", "batch_size:64", "n_epochs:1"), n_eval_episodes=0,
                     out=tmp_path / "run", progress_bar=False)  # fmt: skip
    train(tc)
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["config"]["robot_rewards"] is True
    assert cfg["env_kwargs"]["reward_weights"] == {  # the env's default weights, slip off
        **robot_reward_weights(None),
        "slip": 0.0,
    }
    assert cfg["env_kwargs"]["reward_weights"]["slip"] == 0.0


# ------------------------------------------- a benchmark anyone can score (issue 18 item 7)
POLICY_FILE = '''
from controllers import controller_class


class Wrapped:
    """The report's force controller behind a user-written predict, with a recurrent counter."""

    def __init__(self, env):
        self.base = controller_class("force").from_env(env)
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        actions, _ = self.base.predict(obs, None, episode_start, deterministic)
        state = (0 if state is None else state) + 1
        Wrapped.last_state = state
        return actions, state
'''


def test_suite_scores_a_policy_from_outside_the_package(tiny, tmp_path, monkeypatch, capsys):
    from experiments import evaluate

    out, _ = tiny
    (tmp_path / "outside_policy.py").write_text(POLICY_FILE)
    monkeypatch.syspath_prepend(str(tmp_path))
    result = evaluate.main(["--suite", "held_out", "--policy", "outside_policy:Wrapped", "--results", str(out),
                            "--bootstrap-reps", "200"])  # fmt: skip
    import outside_policy

    assert outside_policy.Wrapped.last_state > 10  # its state was handed back every step
    committed = {(r["policy"], r["metric"]): r for r in json.loads((out / "comparison.json").read_text())
                 if r["set"] == "held_out"}  # fmt: skip
    for row in result["rows"]:  # the force controller through force-md's interface: force-md's row
        assert row["iqm"] == pytest.approx(committed[("force-md", row["metric"])]["iqm"], abs=1e-12)
    baselines = {(p["baseline"], p["metric"]) for p in result["paired"]}
    assert {b for b, _ in baselines} == {"force-md", "force_heading-md-s"}
    assert all(
        p["diff"] == pytest.approx(0.0, abs=1e-12) for p in result["paired"] if p["baseline"] == "force-md"
    )
    printed = capsys.readouterr().out
    assert "**outside_policy:Wrapped** (this policy)" in printed and "vs `force_heading-md-s`" in printed
    with pytest.raises(ValueError, match="no attribute"):
        evaluate.evaluate_suite("outside_policy:Missing", "table3", results=out)
    nothing = evaluate.evaluate_suite("outside_policy:Wrapped", "table3", results=tmp_path / "none", reps=100)
    assert "No committed results" in nothing["markdown"] and nothing["paired"] == []


def test_evaluate_loads_a_sensor_group_model(tiny):
    from experiments import evaluate

    out, _ = tiny
    model = out / "runs" / "pure-md-s" / "seed0"
    result = evaluate.main(["--policy", str(model), "--env", "HermiesRotate-v0", "--episodes", "1"])
    assert result["env_kwargs"]["sensors"] == repr(["gyro", "pose_fix"])
    assert result["env_kwargs"]["steering_correction"] == "0.05"
    suite = evaluate.evaluate_suite(str(model), "table3", results=out, reps=100)
    committed = {r["metric"]: r for r in json.loads((out / "comparison.json").read_text())
                 if r["policy"] == "pure-md-s" and r["set"] == "table3"}  # fmt: skip
    # one run of the committed two... here one seed: the same four episodes, the same IQM
    for row in suite["rows"]:
        assert row["iqm"] == pytest.approx(committed[row["metric"]]["iqm"], rel=1e-9, abs=1e-12)


def test_the_example_policy_file_scores_as_force_md(tiny, monkeypatch):
    from pathlib import Path

    from experiments import evaluate

    out, _ = tiny
    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "docs" / "examples"))
    assert (
        len(Path(__file__).parents[1].joinpath("docs/examples/my_policy.py").read_text().splitlines()) <= 20
    )
    result = evaluate.evaluate_suite("my_policy:make", "table3", results=out, reps=100)
    committed = {r["metric"]: r for r in json.loads((out / "comparison.json").read_text())
                 if r["policy"] == "force-md" and r["set"] == "table3"}  # fmt: skip
    for row in result["rows"]:
        assert row["iqm"] == pytest.approx(committed[row["metric"]]["iqm"], abs=1e-12)


def test_the_tuning_record_names_each_policys_study_or_its_source(monkeypatch):
    tuned = {
        "pure": {"motor_driver": {"env_id": "HermiesRandom-v0", "overrides": {}, "study": "pure-motor_driver",
                                  "trial": 3, "value": -1.0, "n_trials": 16, "timesteps_per_trial": 250_000}},
        "controllers": {"force_heading": {"heading_gains": {}, "study": "gains-force_heading", "trial": 15,
                                          "value": -2.0, "n_trials": 16}},
    }  # fmt: skip
    monkeypatch.setattr(compare, "TUNED_HYPERPARAMS", tuned)
    record = compare.tuning_record(compare.CompareConfig().resolved())
    assert record["pure-md"]["study"] == "pure-motor_driver" and record["pure-md"]["trial"] == 3
    assert record["pure-md-s"]["shared_with"] == "pure-md"  # the same table, tuned through the encoders
    assert record["force_heading-md-s"]["study"] == "gains-force_heading"
    assert "study" not in record["residual-force-md"] and "study" not in record["force-md"]
    md = compare.tuning_markdown(record)
    assert "| `force-md` | the report's gains | - | - | - |" in md
    assert "| `pure-md` | study `pure-motor_driver`, trial 3 | 16 | 250,000 | - |" in md
    assert "| `residual-force-md` | the table as written | - | - | - |" in md
    assert compare.tuning_markdown(None) == ""
    # with an entry of its own through the sensors, pure-md-s names its own study
    own = {"env_id": "HermiesRandom-v0", "overrides": {"gamma": 0.99}, "study": "pure-motor_driver-s",
           "trial": 14, "value": -441.0, "n_trials": 16, "timesteps_per_trial": 250_000}  # fmt: skip
    monkeypatch.setattr(
        compare, "TUNED_HYPERPARAMS", {**tuned, "through_sensors": {"pure": {"motor_driver": own}}}
    )
    record = compare.tuning_record(compare.CompareConfig().resolved())
    assert record["pure-md-s"]["study"] == "pure-motor_driver-s" and "shared_with" not in record["pure-md-s"]
    assert record["pure-md"]["study"] == "pure-motor_driver"
    assert (
        "| `pure-md-s` | study `pure-motor_driver-s`, trial 14 | 16 | 250,000 | - |"
        in compare.tuning_markdown(record)
    )
    own["confirmation"] = {"kept": "table", "timesteps": 1_000_000, "seeds": [100, 101, 102],
                           "table": {"mean": -90.0}, "tuned": {"mean": -95.0}}  # fmt: skip
    record = compare.tuning_record(compare.CompareConfig().resolved())
    assert record["pure-md-s"]["shared_with"] == "pure-md"  # it lost: the encoder arm's table
    assert (
        "| `pure-md-s` | the table as written, `pure-md`'s (study `pure-motor_driver-s`'s trial 14 lost its "
        "confirmation) | 16 | 250,000 | -90 / -95 (1,000,000, 3): kept the table |"
    ) in compare.tuning_markdown(record)


def test_the_tuning_record_says_when_a_confirmation_kept_the_table(monkeypatch):
    confirmation = {"kept": "table", "timesteps": 1_000_000, "seeds": [100, 101, 102],
                    "table": {"mean": -120.0}, "tuned": {"mean": -150.0}}  # fmt: skip
    tuned = {
        "pure": {"motor_driver": {"env_id": "HermiesRandom-v0", "overrides": {}, "study": "pure-motor_driver",
                                  "trial": 3, "value": -1.0, "n_trials": 16, "timesteps_per_trial": 250_000,
                                  "confirmation": confirmation}},
    }  # fmt: skip
    monkeypatch.setattr(compare, "TUNED_HYPERPARAMS", tuned)
    record = compare.tuning_record(compare.CompareConfig().resolved())
    assert record["pure-md"]["confirmation"]["kept"] == "table"
    md = compare.tuning_markdown(record)
    assert (
        "| `pure-md` | the table as written (study `pure-motor_driver`'s trial 3 lost its confirmation) | 16 | "
        "250,000 | -120 / -150 (1,000,000, 3): kept the table |"
    ) in md
