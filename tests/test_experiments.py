"""A quick version of the report's reproduction, and the evaluation script end to end."""

import json
import math

import numpy as np
import pytest

from experiments import evaluate
from experiments.paper import TABLE3, pulling_fraction, run_case

SHORT = {1: {"angle_deg": 40.0}, 2: {"distance": 1.2}}


@pytest.fixture(scope="module")
def quick_cases():
    wanted = {1, 3, 5, 7}  # one force-off and one force-on case per experiment
    return {c.number: run_case(c, **SHORT[c.experiment]) for c in TABLE3 if c.number in wanted}


@pytest.mark.parametrize("off, on", [(1, 3), (5, 7)])
def test_force_control_removes_the_ratio_error(quick_cases, off, on):
    e_off = abs(quick_cases[off].episode.metrics["ratio_error_pct"])
    e_on = abs(quick_cases[on].episode.metrics["ratio_error_pct"])
    assert e_off > 3.0  # the phenomenon: independent wheels miss the ratio by several percent
    assert e_on < 0.5  # the report's fix
    assert e_off / e_on > 10.0


def test_without_force_control_the_rotation_falls_short(quick_cases):
    # the report's introduction: a planned rotation comes out well short
    assert quick_cases[1].episode.metrics["rotation_error_pct"] < -10.0


def test_with_force_control_the_wheels_pull_against_each_other(quick_cases):
    assert pulling_fraction(quick_cases[3]) > 0.5  # Fig. 5


def test_table_rows_have_the_documented_fields(quick_cases):
    row = quick_cases[1].row()
    for key in (
        "experiment",
        "case",
        "direction",
        "force_control",
        "ratio",
        "goal_ratio",
        "error_pct",
        "rotation_error_pct",
        "final_position_error_m",
    ):
        assert key in row
    assert row["goal_ratio"] == pytest.approx(1.2088, abs=1e-4)


def test_evaluate_script_end_to_end(tmp_path):
    out = tmp_path / "eval.json"
    evaluate.main(
        [
            "--policy",
            "force",
            "--env",
            "HermiesRotate-v0",
            "--episodes",
            "2",
            "--env-kwarg",
            "angle_deg=10.0",
            "--env-kwarg",
            "direction=-1",
            "--out",
            str(out),
        ]
    )
    data = json.loads(out.read_text())
    assert data["episodes"] == 2 and len(data["per_episode"]) == 2
    s = data["summary"]["ratio_error_pct"]
    assert s["ci_low"] <= s["mean"] <= s["ci_high"]
    assert abs(s["mean"]) < 0.5


def test_evaluate_four_wheel_and_bad_policy(tmp_path):
    res = evaluate.evaluate(
        "independent",
        "HermiesRotate-v0",
        1,
        env_kwargs={"vehicle": "four_wheel", "center": (0.0, 3.0), "angle_deg": 10.0},
        progress=False,
    )
    assert res["summary"]["final_position_error_m"]["n"] == 1
    with pytest.raises(ValueError, match="policy must be one of"):
        evaluate.evaluate("nonsense", "HermiesRotate-v0", 1, progress=False)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        evaluate.parse_kwargs(["novalue"])


def test_calibration_coordinates_and_loss():
    from experiments import calibrate
    from hermies_env.vehicle import CALIBRATION_RANGES, HERMIES_III_CALIBRATION, build_hermies_iii

    z = calibrate.to_unit(HERMIES_III_CALIBRATION)
    assert np.all((z >= 0) & (z <= 1))  # the preset lies inside its plausible ranges
    back = calibrate.to_params(z)
    for k, v in HERMIES_III_CALIBRATION.items():
        assert back[k] == pytest.approx(v, rel=1e-12, abs=1e-15)
    # out-of-cube coordinates are clipped onto the ranges, never outside them
    far = calibrate.to_params(np.full(len(z), 3.0))
    assert all(far[k] == pytest.approx(CALIBRATION_RANGES[k][1]) for k in far)
    perfect = {1: -5.49, 2: -5.61, 5: 9.0, 6: -9.0}
    assert calibrate.loss(perfect, calibrate.NOMINAL) == 0.0
    assert calibrate.loss({**perfect, 5: 4.0}, calibrate.NOMINAL) == pytest.approx(4.5**2)
    with pytest.raises(ValueError, match="kp must lie in"):
        build_hermies_iii(kp=1e6)


def test_reproduce_paper_runs_the_reports_loops_and_prints_the_bands(tmp_path, capsys):
    from experiments import reproduce_paper
    from experiments.hypotheses import PREDICTIONS, calibration_bands

    results = reproduce_paper.main(["--out", str(tmp_path), "--no-figures"])
    out = capsys.readouterr().out
    assert "Wheel Driver at 20 Hz, 10 ms late" in out
    by = {r.case.number: r for r in results}
    # the default preset keeps the force-off cases within a point of -5.5 % and above 8 %
    for n in (1, 2):
        assert abs(by[n].episode.metrics["ratio_error_pct"] + 5.5) <= 1.0
    for n in (5, 6):
        assert abs(by[n].episode.metrics["ratio_error_pct"]) > 8.0
    rows = json.loads((tmp_path / "table3.json").read_text())
    assert {"heading_change_deg"} <= set(rows[0])
    found = calibration_bands()
    assert found is not None  # the package data holds the last calibration's bands
    bands, default = found
    lo, hi = bands["case3_ratio_error_pct"]
    assert lo <= hi
    assert f"default preset: the {default} hypothesis" in out
    assert ("lies inside" in out) == (lo <= -0.20 <= hi)
    # this run is the default preset's fit at the calibration's loops: inside its own band
    case3 = by[3].episode.metrics["ratio_error_pct"]
    assert lo - 1e-6 <= case3 <= hi + 1e-6
    # every printed prediction is written with its band (predictions.json)
    predictions = {p["key"]: p for p in json.loads((tmp_path / "predictions.json").read_text())}
    assert set(predictions) == {key for key, _ in PREDICTIONS}
    p3 = predictions["case3_ratio_error_pct"]
    assert (p3["band_low"], p3["band_high"]) == (lo, hi) and p3["in_band"] is True
    assert math.isclose(p3["this_run"], case3)
    for p in predictions.values():
        assert p["band_low"] is None or p["in_band"] == (p["band_low"] <= p["this_run"] <= p["band_high"])


def test_reproduce_paper_rejects_the_integer_driver_with_the_slow_loop(capsys):
    from experiments import reproduce_paper

    with pytest.raises(SystemExit):
        reproduce_paper.main(["--integer", "--no-figures"])
    assert "--wheel-driver-hz 100" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        reproduce_paper.main(["--wheel-driver-hz", "0", "--no-figures"])


def test_observability_regression_finds_a_signal_and_not_noise():
    from experiments.observability import ridge_r2

    rng = np.random.default_rng(0)
    xs = [rng.normal(size=(200, 4)) for _ in range(8)]
    signal = [np.stack([x[:, 0] * x[:, 1] + 0.5 * x[:, 2], rng.normal(size=len(x))], 1) for x in xs]
    x_test = rng.normal(size=(400, 4))
    y_test = np.stack([x_test[:, 0] * x_test[:, 1] + 0.5 * x_test[:, 2], rng.normal(size=400)], 1)
    r2, lam = ridge_r2(xs, signal, x_test, y_test)
    assert r2[0] > 0.99  # a quadratic function of the inputs is found
    assert r2[1] < 0.02  # noise is not
    assert lam.shape == (2,)


def test_observability_runs_end_to_end(tmp_path):
    from experiments import observability

    res = observability.run(observability.Args(episodes=4, out=tmp_path))
    assert list(res["r2"]) == list(observability.OBSERVATION_SETS)
    assert res["steps_fit"] > 100 and res["steps_scored"] > 100
    assert "R^2 yaw_error_deg" in observability.markdown(res)
    with pytest.raises(ValueError, match="episodes"):
        observability.run(observability.Args(episodes=1))


def test_observability_errors_are_the_true_pose_against_the_plan_at_the_end_of_each_step():
    """The recorded error after step i is the simulation's pose at its end against the plan's pose
    for that tick (the observation's ``plan_pose`` is already the next step's)."""
    import gymnasium as gym

    from controllers import CONTROLLERS
    from experiments import observability as ob

    seed = 1_000_003
    obs, errors, layout, _ = ob.record("force", seed)
    env = gym.make(ob.ENV_ID, **ob.ENV_KWARGS)
    sim = env.unwrapped.simulation
    o, _ = env.reset(seed=seed)
    policy, start, done = CONTROLLERS["force"].from_env(env), True, False
    while not done:
        o, _, terminated, truncated, _ = env.step(policy.predict(o, episode_start=np.array([start]))[0])
        start, done = False, terminated or truncated
    k = int(sim.episode[0]["k"])
    hold = k // len(errors)
    assert hold * len(errors) == k and hold == 5  # 20 Hz steps of the 100 Hz ticks
    direct = ob.pose_errors(
        sim.history[0, hold : k + 1 : hold], sim.plan_pose[0, hold : k + 1 : hold]["pose"]
    )
    np.testing.assert_allclose(errors, direct, atol=1e-4)  # the observation is float32
    stale = ob.pose_errors(obs[1:, layout.slices["true_pose"]], obs[1:, layout.slices["plan_pose"]])
    assert np.abs(stale[:, 1] - direct[:-1, 1]).max() > 0.005  # a step's planned motion apart


def test_observability_probes_a_recurrent_policys_memory_on_runs_it_drives(tmp_path):
    pytest.importorskip("sb3_contrib")
    from agents.config import SENSOR_INTERFACE, TrainConfig
    from agents.training import train
    from experiments import observability

    run = train(TrainConfig(
        algo="recurrent_ppo", variant="pure", env="HermiesRandom-v0", action_mode="motor_driver",
        timesteps=128, seed=0, out=tmp_path / "rec", n_envs=2, env_kwargs=dict(SENSOR_INTERFACE),
        hyperparams=("n_steps:64", "batch_size:64", "n_epochs:1"), n_eval_episodes=1, eval_freq=128,
        progress_bar=False,
    ))  # fmt: skip
    obs, errors, layout, states = observability.record_recurrent(run.model_dir, 1_000_001)
    assert len(obs) == len(errors) == len(states) > 20
    recorded = json.loads((run.model_dir / "config.json").read_text())["hyperparams"]["policy_kwargs"]
    hidden = recorded["lstm_hidden_size"]  # the table's: 128 through the sensors since its confirmation
    assert obs.shape[1] == layout.size and states.shape[1] == 2 * hidden  # h and c of one LSTM layer
    assert not np.allclose(states[1:], states[:-1])  # the state moves: the policy remembers
    assert np.abs(errors[:, 0]).max() < 180.0 and np.isfinite(errors).all()
    res = observability.run(observability.Args(episodes=4, out=None, probe=run.model_dir))
    probe = res["probe"]["r2"]
    assert list(probe) == [
        "one step (what the policy observes)",
        "the last 5 observations",
        "the LSTM state (linear probe)",
    ]
    assert all(np.isfinite(v) and v <= 1.0 for row in probe.values() for v in row.values())
    assert "linear probe" in observability.markdown(res)


def test_benchmark_measures_each_classical_controller_at_both_batch_sizes():
    from experiments.benchmark import controller_costs

    costs = controller_costs("HermiesRandom-v0", 3, seconds=0.05)
    assert set(costs) == {"independent", "force"}
    for row in costs.values():
        assert set(row) == {"1", "3"} and all(us > 0 for us in row.values())


def test_benchmark_measures_what_the_cores_give_independent_processes():
    from experiments.benchmark import processes_speedup
    from hermies_env import full_env_id
    from hermies_env.threads import available_cores

    row = processes_speedup(full_env_id("HermiesRandom-v0"), 4, 0.05, 2)
    if available_cores() < 2:
        assert row is None
        return
    alone, together = row["alone_rounds"], row["together_rounds"]
    assert row["processes"] == available_cores() and row["num_envs"] == 4
    assert len(alone) == len(together) == 2 and all(x > 0 for x in alone + together)
    assert row["alone"] == float(np.median(alone)) and row["together"] == float(np.median(together))
    assert row["processes_speedup"] == float(np.median([b / a for a, b in zip(alone, together)]))


def test_benchmark_measures_one_core_and_every_core_in_turn():
    from experiments.benchmark import threads_speedup
    from hermies_env import full_env_id

    row = threads_speedup(full_env_id("HermiesRandom-v0"), 4, 0.05, 3)
    one, every = row["native_rounds"], row["native_all_cores_rounds"]
    assert len(one) == len(every) == 3 and all(x > 0 for x in one + every)
    assert row["native"] == float(np.median(one)) and row["native_all_cores"] == float(np.median(every))
    assert row["all_cores_speedup"] == float(np.median([b / a for a, b in zip(one, every)]))
