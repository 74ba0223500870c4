"""The comparison's cost model (agents.schedule): estimates, list scheduling, progress lines."""

import json

import pytest

from agents.schedule import (
    ARM_COSTS_PATH,
    Progress,
    estimate_lines,
    expected_time,
    format_duration,
    load_costs,
    makespan,
)

COSTS = {
    "train_steps_per_s": {"a": 1000.0, "b": 500.0},
    "validation_s": {"a": 1.0},
    "eval_episode_s": {"a": 0.1},
    "default": {"train_steps_per_s": 250.0, "validation_s": 0.0, "eval_episode_s": 0.2},
    "parallel_slowdown": 1.5,
}


def test_makespan_is_greedy_longest_first():
    assert makespan([3, 3, 2, 2, 2], 2) == 7  # 3+2+2 | 3+2
    assert makespan([5, 1, 1], 1) == 7
    assert makespan([5, 1, 1], 3) == 5
    assert makespan([], 2) == 0
    with pytest.raises(ValueError, match="jobs"):
        makespan([1], 0)


def test_expected_time_one_job():
    train = [("a", 10_000, 5), ("b", 10_000, 0), ("c", 1_000, 3)]
    est = expected_time(train, [("a", 50), ("c", 10)], 1, COSTS)
    assert est.train_s == pytest.approx(10 + 5 * 1.0 + 20 + 4)  # a's 5 validations of 1 s
    assert est.eval_s == pytest.approx(50 * 0.1 + 10 * 0.2)
    assert est.total_s == pytest.approx(39 + 7)
    assert est.unmeasured == ("c",)
    assert est.per_arm["b"]["runs"] == 1 and est.per_arm["b"]["steps_per_s"] == 500
    assert est.per_arm["a"]["steps_per_s"] == pytest.approx(10_000 / 15)


def test_expected_time_two_jobs_scales_by_the_slowdown_and_shares_the_runs():
    est = expected_time([("a", 10_000, 0)] * 4, [], 2, COSTS)
    assert est.train_s == pytest.approx(2 * 10 * 1.5)  # four runs of 15 s, two at a time
    assert est.per_arm["a"]["steps_per_s"] == pytest.approx(1000 / 1.5)
    assert est.per_arm["a"]["train_s"] == pytest.approx(60)


def test_format_duration():
    assert format_duration(12.4) == "12s"
    assert format_duration(245) == "4m05s"
    assert format_duration(3720) == "1h02m"
    with pytest.raises(ValueError, match="seconds"):
        format_duration(-1)


def test_progress_eta_rescales_by_the_pace_so_far():
    now = [0.0]
    p = Progress("train", [10.0, 10.0, 20.0], jobs=1, clock=lambda: now[0])
    now[0] = 20.0  # the first 10-s task took 20 s: twice as slow as expected
    assert p.line(0, "a seed 0") == "[train] 1/3 done (a seed 0), elapsed 20s, ETA 1m00s"
    now[0] = 30.0
    assert p.line(1) == "[train] 2/3 done, elapsed 30s, ETA 30s"
    with pytest.raises(ValueError, match="jobs"):
        Progress("x", [1.0], jobs=0)


def test_estimate_lines_name_every_arm_and_the_unmeasured_ones():
    est = expected_time([("a", 10_000, 0), ("c", 1_000, 0)], [("a", 50)], 1, COSTS)
    lines = estimate_lines(est, 1)
    assert lines[0] == "expected time at --jobs 1: 19s (training 14s, evaluation 5s)"
    assert lines[1].startswith("  a: 1 runs x 10,000 steps at 1,000 steps/s = 10s")
    assert "c" in lines[-1] and "default" in lines[-1]


def test_the_committed_cost_table_loads_and_names_the_default_arms(tmp_path):
    costs = load_costs(ARM_COSTS_PATH)
    for arm in ("pure", "pure-md", "residual-force", "residual-force-md", "pure-md-s"):
        assert costs["train_steps_per_s"][arm] > 0
    bad = tmp_path / "c.json"
    bad.write_text(json.dumps({"train_steps_per_s": {}}))
    with pytest.raises(ValueError, match="validation_s"):
        load_costs(bad)


def test_the_legacy_tables_keep_the_shapes_the_wide_batches_replaced():
    from agents.config import (
        PURE_MOTOR_DRIVER_ENV_KWARGS,
        PURE_MOTOR_DRIVER_EPOCHS,
        TUNED_HYPERPARAMS,
        VARIANTS,
        _with_overrides,
        entry_applies,
        hyperparams_for,
        legacy_hyperparams_for,
    )

    old = legacy_hyperparams_for("pure", "HermiesRandom-v0", "motor_driver")
    assert (old["n_envs"], old["n_steps"], old["batch_size"]) == (16, 256, 256)
    assert (old["learning_rate"], old["n_timesteps"]) == ("lin_3e-4", 2_000_000)
    for mode in ("torque", "motor_driver"):
        for v in VARIANTS:
            new = hyperparams_for(v, "HermiesRandom-v0", action_mode=mode)
            assert (new["n_envs"] * new["n_steps"]) % new["batch_size"] == 0
            legacy = legacy_hyperparams_for(v, "HermiesRandom-v0", mode)
            tuned = TUNED_HYPERPARAMS.get(v, {}).get(mode)  # a study's learning parameters
            if tuned is not None and entry_applies(tuned):  # (unless its confirmation kept the table)
                legacy = _with_overrides(legacy, tuned["overrides"], None)
            if (mode, v) == ("motor_driver", "pure"):  # the reward weights redone on validation seeds,
                assert new["env_kwargs"] == PURE_MOTOR_DRIVER_ENV_KWARGS  # the epochs by time to quality
                assert (legacy["n_epochs"], new["n_epochs"]) == (10, PURE_MOTOR_DRIVER_EPOCHS)
                legacy = {**legacy, "env_kwargs": new["env_kwargs"], "n_epochs": new["n_epochs"]}
            assert new["n_envs"] * new["n_steps"] >= legacy["n_envs"] * legacy["n_steps"]
            assert {k: val for k, val in new.items() if k not in ("n_envs", "n_steps", "batch_size",
                    "learning_rate", "n_timesteps")} == {k: val for k, val in legacy.items() if k not in (
                    "n_envs", "n_steps", "batch_size", "learning_rate", "n_timesteps")}  # fmt: skip
    with pytest.raises(ValueError, match="action_mode"):
        legacy_hyperparams_for("pure", "HermiesRandom-v0", "wheels")


def test_the_benchmarks_legacy_overrides_rebuild_the_legacy_entry():
    from agents.config import hyperparams_for, legacy_hyperparams_for, parse_overrides
    from experiments.benchmark import table_overrides

    assert table_overrides("new") == ()
    rebuilt = hyperparams_for(
        "pure", "HermiesRandom-v0", parse_overrides(table_overrides("legacy")), "motor_driver"
    )
    assert rebuilt == legacy_hyperparams_for("pure", "HermiesRandom-v0", "motor_driver")
    rollout = lambda over: tuple(  # noqa: E731
        hyperparams_for("pure", "HermiesRandom-v0", parse_overrides(over), "motor_driver")[k]
        for k in ("n_envs", "n_steps", "batch_size", "n_timesteps")
    )
    assert rollout(table_overrides("wide")) == (128, 32, 1024, 1_000_000)
    assert rollout(()) == (64, 64, 512, 2_000_000)  # today's: agents.config.LONG_ROLLOUTS
    with pytest.raises(ValueError, match="table must be new, wide or legacy, got 'old'"):
        table_overrides("old")


def test_the_comparisons_estimate_counts_every_run_and_evaluation(tmp_path):
    from agents.comparison import evaluation_sets
    from experiments.compare import CompareConfig, entries, expected

    cfg = CompareConfig(quick=True, out=tmp_path, seeds=2, jobs=1).resolved()
    sets = evaluation_sets(cfg.held_out, cfg.stress)
    est = expected(cfg, sets)
    learners = [e.name for e in entries(cfg) if e.learner]
    assert sorted(a for a, r in est.per_arm.items() if r["runs"]) == sorted(learners)
    assert all(est.per_arm[a]["runs"] == 2 and est.per_arm[a]["steps"] == 2 * cfg.timesteps for a in learners)
    costs = load_costs()
    rate, validation = costs["train_steps_per_s"]["pure-md"], costs["validation_s"]["pure-md"]
    n_val = cfg.timesteps // max(cfg.timesteps // 3, 1) + 1  # --quick validates every third of a run
    assert est.per_arm["pure-md"]["train_s"] == pytest.approx(2 * (cfg.timesteps / rate + n_val * validation))
    assert est.train_s == pytest.approx(sum(r["train_s"] for r in est.per_arm.values()))
    assert est.eval_s == pytest.approx(sum(r["eval_s"] for r in est.per_arm.values()))


def test_a_finished_run_costs_nothing_in_the_progress_eta(tmp_path):
    """A run already finished in ``--out`` is loaded in seconds: counted at its training cost it
    made the ETA after it a few seconds for the whole comparison."""
    from experiments.compare import CompareConfig, train_configs, train_costs

    cfg = CompareConfig(quick=True, out=tmp_path, seeds=2, jobs=1).resolved()
    configs = [(e.name, tc) for e, tc in train_configs(cfg)]
    before = train_costs(configs, load_costs())
    assert all(c > 0 for c in before)
    name, tc = configs[0]
    tc.model_dir().mkdir(parents=True)
    (tc.model_dir() / "model.zip").write_bytes(b"")
    (tc.model_dir() / "config.json").write_text(json.dumps({"finished": True, "num_timesteps": tc.timesteps}))
    after = train_costs(configs, load_costs())
    assert after[0] == 0.0 and after[1:] == before[1:]
    p = Progress("train", after, jobs=1, clock=lambda: 4.0)
    p.start = 0.0
    line = p.line(0, f"{name} seed {tc.seed}")  # the loaded run: the ETA is the rest's expected cost
    assert line.endswith(f"ETA {format_duration(sum(after[1:]))}")


def test_the_cost_split_reads_the_profile_by_function():
    from experiments.benchmark import _split_times

    step_wait = ("/x/agents/vec_env.py", 81, "step_wait")
    stats = {
        ("~", 0, "<built-in method hermies_env.core.control_step>"): (1, 1, 2.0, 2.0, {}),
        ("/x/hermies_env/vector.py", 261, "step_envs"): (1, 1, 0.1, 2.5, {}),
        ("/x/hermies_env/vector.py", 236, "reset_env"): (
            3, 3, 0.2, 0.9, {step_wait: (2, 2, 0.1, 0.6), ("/x/vector.py", 293, "reset"): (1, 1, 0.1, 0.3)},
        ),
        step_wait: (1, 1, 0.1, 3.5, {}),
        ("/x/on_policy_algorithm.py", 1, "collect_rollouts"): (1, 1, 0.1, 4.0, {}),
        ("/x/ppo.py", 1, "train"): (1, 1, 0.1, 5.0, {}),
    }  # fmt: skip
    t = _split_times(stats)
    assert t["physics"] == 2.0 and t["step_envs"] == 2.5 and t["step_wait"] == 3.5
    assert t["reset_env"] == 0.9 and t["resets_in_step"] == pytest.approx(0.6)  # not the first reset
    assert t["rollouts"] == 4.0 and t["update"] == 5.0


def test_the_cost_table_is_the_committed_runs_measured():
    """agents/arm_costs.json's Motor Driver arms are what the committed default run measured
    (docs/results/training.json through costs_from_runs, two runs at a time)."""
    from pathlib import Path

    from agents.schedule import costs_from_runs, load_costs

    root = Path(__file__).resolve().parents[1]
    training = json.loads((root / "docs" / "results" / "training.json").read_text())
    costs = load_costs()
    measured = costs_from_runs(training["runs"], 4, costs["parallel_slowdown"])
    for arm, steps in measured["train_steps_per_s"].items():
        assert abs(costs["train_steps_per_s"][arm] - steps) <= 1, arm
        assert abs(costs["validation_s"][arm] - measured["validation_s"][arm]) <= 0.011, arm
    with pytest.raises(ValueError, match="parallel_slowdown"):
        costs_from_runs([], 4, 0.0)
