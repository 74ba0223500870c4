"""The default physics rate keeps the report's metrics where a much finer rate puts them."""

from dataclasses import replace

import pytest

from agents.convergence import random_runs, run_metrics, table3_runs
from hermies_env.env import DEFAULT_PHYSICS_HZ

#: Largest allowed deviation from 1 kHz physics (the README's study finds 5-100x less at 100 Hz).
TOLERANCE = {
    "ratio_error_pct": 0.02,
    "rotation_error_pct": 0.1,
    "final_position_error_m": 0.02,
    "peak_friction_utilization": 0.03,
    "rms_torque": 1.0,
}


@pytest.mark.parametrize("case", [1, 3, 7])
def test_default_physics_rate_matches_a_fine_one(case):
    run = table3_runs()[case - 1]
    assert run.name == f"case {case}"
    default = run_metrics(run, DEFAULT_PHYSICS_HZ)
    fine = run_metrics(run, 1000.0)
    for metric, tol in TOLERANCE.items():
        assert abs(default[metric] - fine[metric]) <= tol, (metric, default[metric], fine[metric])


#: The random task (seed, controller) on which Coulomb swivel friction moves the true rotation most
#: between 100 Hz and 4 kHz physics (1.3 points; the README's convergence table).
WORST_RANDOM = random_runs(4)[6]


@pytest.mark.parametrize("model, within", [("regularised", True), ("coulomb", False)])
def test_regularised_swivel_converges_at_the_default_rate(model, within):
    """The regularised swivel friction keeps the true rotation within 0.3 points of 4 kHz physics
    at the default rate on the random task where Coulomb friction is 1.3 points off."""
    run = replace(WORST_RANDOM, env_kwargs=(("swivel_model", model),))
    assert run.name == "random 3 independent"
    default = run_metrics(run, DEFAULT_PHYSICS_HZ)["rotation_error_pct"]
    fine = run_metrics(run, 4000.0)["rotation_error_pct"]
    assert (abs(default - fine) <= 0.3) is within, (model, default, fine)


#: The random task whose casters roll steadily with their swivels slipping (seed 1, the
#: independent controller): v0's anchor, ``speed * dt`` behind the contact, put it 1.15 points off.
SMOOTH_RANDOM = random_runs(2)[2]


@pytest.mark.parametrize("solver, within", [("resolved", True), ("v0", False)])
def test_resolved_caster_solver_converges_where_the_casters_roll(solver, within):
    """With the resolved caster solver the rolling casters' true rotation at the default rate lies
    within 0.05 points of 4 kHz physics (v0: 1.15 points; the README's convergence table)."""
    run = replace(SMOOTH_RANDOM, env_kwargs=(("caster_solver", solver),))
    assert run.name == "random 1 independent"
    default = run_metrics(run, DEFAULT_PHYSICS_HZ)["rotation_error_pct"]
    fine = run_metrics(run, 4000.0)["rotation_error_pct"]
    assert (abs(default - fine) <= 0.05) is within, (solver, default, fine)


@pytest.mark.parametrize("solver", ["v0", "resolved"])
def test_a_slipping_swivel_is_balanced_by_its_contact_force(solver):
    """Torque balance of a fork whose swivel slips while its wheel rolls: the groove's sideways force
    times the trail is the swivel friction (the fork's inertia averages out). The resolved solver
    keeps it within 1 % at 100 Hz; v0's anchor lengthens the lever arm by ``speed * dt`` (about
    0.4 m/s x 10 ms on 5 cm: 8 % short)."""
    import gymnasium as gym
    import numpy as np

    from controllers import controller_class, report_controller

    env = gym.make("hermies_env:HermiesRandom-v0", caster_solver=solver)
    policy = controller_class(report_controller(False)).from_env(env)
    obs, _ = env.reset(seed=1)
    fleet, dt = env.unwrapped.simulation.fleet, env.unwrapped.physics_dt
    spec = fleet.specs[0]
    state, ratios, torques = None, [], []
    for k in range(1000):
        action, state = policy.predict(obs, state=state, episode_start=np.array([k == 0]), deterministic=True)
        obs, *_ = env.step(action)
        if k >= 700:  # rolling at about 0.4 m/s, every swivel slipping
            for c, (_, swivel, groove) in zip(spec.casters, fleet.joints[0], strict=True):
                torques.append(swivel.impulse / dt / c.swivel_friction)
                ratios.append(groove.impulse * c.trail / swivel.impulse)
    assert float(np.mean(torques)) == pytest.approx(1.0, abs=0.01)  # slipping: at the friction limit
    balance = float(np.mean(ratios))
    if solver == "resolved":
        assert balance == pytest.approx(1.0, abs=0.01)
    else:
        assert 0.9 < balance < 0.95


@pytest.mark.parametrize(
    "kw", [{"swivel_model": "regularised"}, {"caster_solver": "resolved"}, {"caster_solver": "implicit"}]
)
def test_swivel_options_save_restore_and_batch_bit_for_bit(kw):
    """With the regularised swivel or the resolved or implicit caster solver: a copy of an env (pickle,
    a new env given its state) continues as the env does, and vehicle k of the vector env is the
    single env with the same seed."""
    import pickle

    import gymnasium as gym
    import numpy as np

    env = gym.make("HermiesRandom-v0", **kw)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(150):
        env.step(rng.uniform(-1.0, 1.0, env.action_space.shape))
    fresh = gym.make("HermiesRandom-v0", **kw)
    fresh.reset(seed=9)
    fresh.unwrapped.set_state(env.unwrapped.get_state())
    clones = [pickle.loads(pickle.dumps(env)), fresh]
    fleets = (env.unwrapped.simulation.fleet, clones[0].unwrapped.simulation.fleet)
    if "swivel_model" in kw:
        assert env.unwrapped.config.swivel_slip > 0 and fleets[1].swivel_slip > 0
    elif kw["caster_solver"] == "implicit":
        assert all(f.implicit_casters and not f.joints[0] for f in fleets)
        assert np.any(fleets[0].caster_state["held_force"] != 0.0)  # the casters hold a force
    else:
        assert all(
            f.anchor_lead == 1.0 and f.spaces[0].iterations == f.solver_iterations > 10 for f in fleets
        )
    for _ in range(150):
        a = rng.uniform(-1.0, 1.0, env.action_space.shape)
        obs, *_ = env.step(a)
        for c in clones:
            assert np.array_equal(c.step(a)[0], obs)
    venv = gym.make_vec("HermiesRandom-v0", num_envs=2, vectorization_mode="vector_entry_point", **kw)
    vobs, _ = venv.reset(seed=[4, 2])
    obs, _ = env.reset(seed=2)
    assert np.array_equal(vobs[1], obs)
    for _ in range(200):
        a = rng.uniform(-1.0, 1.0, env.action_space.shape)
        obs, *_ = env.step(a)
        vobs, *_ = venv.step(np.stack([a, a]))
        assert np.array_equal(vobs[1], obs)
    ends = []
    for e in (gym.make("HermiesRandom-v0", observe_ground_truth=True, **m) for m in ({}, kw)):
        e.reset(seed=2)
        for _ in range(200):
            obs, *_ = e.step(np.ones(e.action_space.shape))
        ends.append(obs)
    assert not np.array_equal(ends[0], ends[1])  # the model is in effect


def test_the_conditioning_of_the_reference_is_the_spread_under_a_tiny_toe_shift():
    """``conditioning``: each run again at the finest rate with the toe shifted both ways; the
    spread is >= 0, its group maximum is the largest run's, and a real shift moves the episode."""
    from agents.convergence import conditioning, convergence_study, markdown

    runs = table3_runs()[:1]
    study = convergence_study([100.0, 200.0], runs)
    conditioning(study, runs, 1e-7)
    spread = study["conditioning"]["runs"]["case 1"]
    assert all(v >= 0.0 for v in spread.values())
    assert study["conditioning"]["spread"]["table3"] == spread
    assert "toe +-1e-07 rad (spread)" in markdown(study)
    moved = run_metrics(runs[0], 200.0, 0.01)  # 10 mrad: a real misalignment moves the ratio
    assert moved["ratio_error_pct"] != study["runs"]["case 1"][200.0]["ratio_error_pct"]
    with pytest.raises(ValueError, match="shift must be > 0"):
        conditioning(study, runs, 0.0)


def test_plot_draws_earlier_studies_into_one_figure(tmp_path):
    """``--plot``: the ``convergence.json`` files of earlier runs in one figure; labels must match
    the files, and a missing file is named."""
    import json

    from agents.convergence import convergence_study
    from experiments.convergence import main

    study = convergence_study([100.0, 200.0], table3_runs()[:1])
    path = tmp_path / "convergence.json"
    path.write_text(json.dumps(study))
    out = tmp_path / "compared.png"
    studies = main(["--plot", str(path), str(path), "--labels", "a", "b", "--figure", str(out)])
    assert list(studies) == ["a", "b"] and out.stat().st_size > 10_000
    with pytest.raises(SystemExit, match="2 --plot files"):
        main(["--plot", str(path), str(path), "--labels", "a", "--figure", str(out)])
    with pytest.raises(SystemExit, match="no file"):
        main(["--plot", str(tmp_path / "missing.json"), "--figure", str(out)])


def test_implicit_casters_converge_on_every_random_task():
    """The implicit caster solver (``-v4``'s) keeps every random task's true rotation within 0.3
    points of 4 kHz physics at the default rate, both controllers (the resolved solver: 0.75 points
    on random task 3; the README's convergence table), its ratio error within 0.1 points and its
    final position within 3 cm."""
    from agents.convergence import convergence_study

    runs = random_runs(10, env_kwargs=(("caster_solver", "implicit"),))
    worst = convergence_study([DEFAULT_PHYSICS_HZ, 4000.0], runs)["deviation"]["random"][DEFAULT_PHYSICS_HZ]
    assert worst["rotation_error_pct"] <= 0.3, worst
    assert worst["ratio_error_pct"] <= 0.1, worst
    assert worst["final_position_error_m"] <= 0.03, worst


def test_an_implicit_caster_holds_at_most_its_swivel_friction_and_slips_at_it():
    """The implicit caster's sideways force times the trail never exceeds the swivel's friction
    torque (its limit here: the wheel's grip is larger), and while the casters roll with their
    swivels turning (random task 1, independent controller) it sits at that limit."""
    import gymnasium as gym
    import numpy as np

    from controllers import controller_class, report_controller

    env = gym.make("hermies_env:HermiesRandom-v0", caster_solver="implicit")
    policy = controller_class(report_controller(False)).from_env(env)
    obs, _ = env.reset(seed=1)
    fleet = env.unwrapped.simulation.fleet
    spec = fleet.specs[0]
    limit = np.array([min(c.swivel_friction, c.mu * n * c.trail) for c, n in zip(
        spec.casters, spec.normal_loads_all()[spec.n_wheels:], strict=True)])  # fmt: skip
    trail = np.array([c.trail for c in spec.casters])
    state, at_limit = None, []
    for k in range(1000):
        action, state = policy.predict(obs, state=state, episode_start=np.array([k == 0]), deterministic=True)
        obs, *_ = env.step(action)
        moment = np.abs(fleet.caster_state[0]["held_force"]) * trail
        assert np.all(moment <= limit * (1 + 1e-12)), (k, moment, limit)
        if k >= 700:
            at_limit.append(moment / limit)
    assert float(np.mean(at_limit)) == pytest.approx(1.0, abs=1e-3)


def test_a_free_implicit_caster_swings_round_to_trail():
    """A caster with a frictionless swivel trails its axis' motion: straight behind while the vehicle
    drives forward, turned round (swivel angle +-pi) after it reverses, and it never pulls on the
    chassis."""
    import numpy as np

    from hermies_env.fleet import Fleet
    from hermies_env.plant import VehiclePlant
    from hermies_env.vehicle import HERMIES_III

    spec = replace(HERMIES_III, casters=tuple(replace(c, swivel_friction=0.0) for c in HERMIES_III.casters))
    plant = VehiclePlant(spec, fleet=Fleet(1, spec.n_wheels, len(spec.casters), implicit_casters=True))
    tau = np.full(2, 0.3 * spec.wheels[0].torque_limit)
    fleet = plant.fleet
    for k in range(400):
        plant.step(tau if k < 100 else -tau, np.zeros(2), 0.01)
        if k == 99:  # the vehicle turns a little (0.02 rad/s): its casters trail a slight curve
            assert np.all(np.abs(fleet.caster_state[0]["swivel"]) < 0.05), fleet.caster_state[0]["swivel"]
        assert np.all(fleet.caster_state[0]["held_force"] == 0.0)
    np.testing.assert_allclose(np.abs(fleet.caster_state[0]["swivel"]), np.pi, atol=0.05)


def test_the_study_defaults_to_the_latest_versions_casters(tmp_path):
    """``python -m experiments.convergence`` studies -v4's implicit casters unless told otherwise;
    with the regularised swivel it falls back to v0's joints, and refuses the implicit solver for it
    by name."""
    from experiments.convergence import main

    args = ["--random", "0", "--rates", "100", "200"]
    assert main([*args, "--out", str(tmp_path / "a")])["caster_solver"] == "implicit"
    regularised = main([*args, "--swivel-model", "regularised", "--out", str(tmp_path / "b")])
    assert regularised["caster_solver"] == "v0" and (tmp_path / "b" / "convergence.md").is_file()
    with pytest.raises(SystemExit, match="implicit solves the Coulomb swivel"):
        main(
            [
                *args,
                "--swivel-model",
                "regularised",
                "--caster-solver",
                "implicit",
                "--out",
                str(tmp_path / "c"),
            ]
        )
