"""The whole state saves and restores: pickle, deepcopy and get_state/set_state continue bit for bit."""

import copy
import pickle
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pymunk
import pytest

import hermies_env  # noqa: F401  (registers the envs)
from hermies_env.fleet import Fleet
from hermies_env.state import EnvState, constraint_impulse, set_constraint_impulse
from hermies_env.vehicle import HERMIES_III

#: Every option on: the Motor Driver at 20 Hz, sensors, the steering correction.
ALL_ON = {
    "action_mode": "motor_driver",
    "sensors": ("gyro", "pose_fix"),
    "steering_correction": 0.05,
    "wheel_driver_hz": 20,
}
#: And the rest: a Wheel Driver latency (the held action) and the ground-truth blocks.
EVERYTHING = {**ALL_ON, "wheel_driver_latency": 0.02, "observe_ground_truth": True}
STEPS = 1000


def single(**kw):
    return gym.make("HermiesRandom-v0", **kw)


def vector(num_envs=4, **kw):
    return gym.make_vec("HermiesRandom-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", **kw)


def advance(env, rng, steps):
    for _ in range(steps):
        *_, terminated, _, _ = env.step(rng.uniform(-1.0, 1.0, env.action_space.shape))
        if np.any(terminated) and not hasattr(env.unwrapped, "num_envs"):
            env.reset()


def copies(env, make):
    """The three copies of ``env``: unpickled, deep-copied, and a new env given its state."""
    fresh = make()
    fresh.reset(seed=123)  # a different episode: set_state must replace all of it
    fresh.unwrapped.set_state(env.unwrapped.get_state())
    return [pickle.loads(pickle.dumps(env)), copy.deepcopy(env), fresh]


def assert_single_continues(env, clones, steps=STEPS, seed=5):
    """Step ``env`` and its ``clones`` with the same random actions (resetting on termination with
    the same seeds): observations, rewards, true poses and pose histories equal bit for bit."""
    rng = np.random.default_rng(seed)
    resets = 0
    for t in range(steps):
        a = rng.uniform(-1.0, 1.0, env.action_space.shape)
        obs, reward, terminated, _, info = env.step(a)
        for c in clones:
            o, r, term, _, i = c.step(a)
            assert np.array_equal(o, obs), f"observation differs at step {t}"
            assert r == reward, f"reward differs at step {t}"
            assert term == terminated
            assert np.array_equal(i["pose"], info["pose"]), f"pose differs at step {t}"
            assert np.array_equal(c.unwrapped.history, env.unwrapped.history)
        if terminated:
            resets += 1
            first = env.reset(seed=1000 + t)[0]
            for c in clones:
                assert np.array_equal(c.reset(seed=1000 + t)[0], first)
    return resets


@pytest.mark.parametrize("options", [ALL_ON, {}, EVERYTHING], ids=["motor_driver", "torque", "everything"])
def test_single_env_copies_continue_bit_for_bit(options):
    env = single(**options)
    env.reset(seed=3)
    advance(env, np.random.default_rng(0), 40)  # mid-episode: joints loaded, impulses non-zero
    impulses = [constraint_impulse(j) for group in env.unwrapped.simulation.fleet.joints[0] for j in group]
    assert np.abs(np.array(impulses)).max() > 1e-3  # there is solver state to lose
    clones = copies(env, lambda: single(**options))
    resets = assert_single_continues(env, clones)
    # with the Motor Driver a step is 5 control periods: episodes end within the run, and the copies reset alike
    assert resets >= (1 if options else 0)


def test_vector_env_copies_continue_bit_for_bit():
    env = vector(4, **ALL_ON)
    env.reset(seed=11)
    rng = np.random.default_rng(1)
    advance(env, rng, 30)
    clones = copies(env, lambda: vector(4, **ALL_ON))
    autoresets = 0
    for t in range(STEPS):
        a = rng.uniform(-1.0, 1.0, env.action_space.shape)
        obs, reward, terminated, _, info = env.step(a)
        autoresets += int(terminated.sum())
        for c in clones:
            o, r, term, _, i = c.step(a)
            assert np.array_equal(o, obs), f"observations differ at step {t}"
            assert np.array_equal(r, reward), f"rewards differ at step {t}"
            assert np.array_equal(term, terminated)
            assert np.array_equal(i["pose"], info["pose"]), f"poses differ at step {t}"
            for k in range(4):
                assert np.array_equal(c.unwrapped.envs[k].history, env.unwrapped.envs[k].history)
    assert autoresets >= 2  # autoresets draw from the sub-envs' restored generators


def test_a_state_branches():
    """One state restored twice gives the same future twice, and the original's."""
    env = single(**ALL_ON)
    env.reset(seed=4)
    advance(env, np.random.default_rng(2), 25)
    state = env.unwrapped.get_state()
    assert isinstance(state, EnvState)
    futures = []
    for _ in range(2):
        env.unwrapped.set_state(state)
        rng = np.random.default_rng(9)
        futures.append([env.step(rng.uniform(-1.0, 1.0, env.action_space.shape))[:2] for _ in range(60)])
    other = single(**ALL_ON)
    other.reset(seed=0)
    other.unwrapped.set_state(state)
    rng = np.random.default_rng(9)
    futures.append([other.step(rng.uniform(-1.0, 1.0, other.action_space.shape))[:2] for _ in range(60)])
    for future in futures[1:]:
        for (o1, r1), (o2, r2) in zip(futures[0], future, strict=True):
            assert np.array_equal(o1, o2) and r1 == r2
    # the state is unchanged by its restores and its arrays cannot be written
    assert not state.simulation.arrays["obs"].flags.writeable
    with pytest.raises(ValueError):
        state.simulation.arrays["obs"][0, 0] = 1.0


def test_set_state_of_an_incompatible_env_names_the_difference():
    env = single(**ALL_ON)
    env.reset(seed=0)
    state = env.unwrapped.get_state()
    torque = single()
    torque.reset(seed=0)
    before = torque.unwrapped.get_state()
    with pytest.raises(ValueError, match="action_mode"):
        torque.unwrapped.set_state(state)
    # nothing changed: the env continues as before the failed restore
    after = torque.unwrapped.get_state()
    for name, a in before.simulation.arrays.items():
        assert a.tobytes() == after.simulation.arrays[name].tobytes(), name
    fewer = single(**{**ALL_ON, "sensors": ("gyro",)})
    with pytest.raises(ValueError, match="sensors"):
        fewer.unwrapped.set_state(state)
    with pytest.raises(ValueError, match="HermiesVectorEnv|HermiesRandomVectorEnv"):
        vector(2, **ALL_ON).unwrapped.set_state(state)
    v4 = vector(4, **ALL_ON)
    v4.reset(seed=0)
    with pytest.raises(ValueError, match="num_envs"):
        vector(2, **ALL_ON).unwrapped.set_state(v4.unwrapped.get_state())
    with pytest.raises(ValueError, match="EnvState"):
        env.unwrapped.set_state({"not": "a state"})


def test_fleet_pickle_keeps_the_joint_impulses_and_lagged_forces():
    fleet = Fleet(2, 2, len(HERMIES_III.casters))
    for m in range(2):
        fleet.load(m, HERMIES_III)
    torque = np.array([[3.0, -2.0], [1.0, 4.0]])
    fleet.run(torque, np.zeros((2, 2)), 0.005, 7)
    clone = pickle.loads(pickle.dumps(fleet))
    for m in range(2):
        for g1, g2 in zip(fleet.joints[m], clone.joints[m], strict=True):
            for j1, j2 in zip(g1, g2, strict=True):
                assert np.array_equal(constraint_impulse(j1), constraint_impulse(j2))
    assert np.abs(fleet.body["joint_force"]).max() > 0.0
    assert np.array_equal(clone.body, fleet.body)
    fleet.run(torque, np.zeros((2, 2)), 0.005, 50)
    clone.run(torque, np.zeros((2, 2)), 0.005, 50)
    assert np.array_equal(clone.body, fleet.body)
    assert np.array_equal(clone.wheel_state, fleet.wheel_state)


@pytest.mark.parametrize(
    "solver", [{}, {"solver_iterations": 40, "anchor_lead": 1.0}], ids=["v0", "resolved"]
)
def test_a_reset_vehicle_keeps_its_joints_and_runs_as_a_new_one(solver):
    """Resetting a vehicle keeps its caster joints (their anchors and limits set from the new
    spec, their impulses zeroed) and it then runs bit for bit as a new fleet's vehicle: Chipmunk
    carries nothing else of a joint from step to step."""
    other = replace(
        HERMIES_III, casters=tuple(replace(c, trail=0.04, swivel_friction=0.8) for c in HERMIES_III.casters)
    )
    torque, target = np.array([[30.0, -20.0]]), np.array([[0.3, -0.2]])
    used = Fleet(1, 2, len(HERMIES_III.casters), **solver)
    used.load(0, HERMIES_III)
    used.run(torque, target, 0.01, 40)
    joints = [j for group in used.joints[0] for j in group]
    assert any(np.abs(constraint_impulse(j)).max() > 0.0 for j in joints)
    used.load(0, other)  # another spec, at rest: the same joint objects
    assert [j for group in used.joints[0] for j in group] == joints
    new = Fleet(1, 2, len(HERMIES_III.casters), **solver)
    new.load(0, other)
    for fleet in (used, new):
        fleet.run(-torque, target, 0.01, 60)
    assert np.array_equal(used.body, new.body) and np.array_equal(used.caster_state, new.caster_state)
    assert np.array_equal(used.wheel_state, new.wheel_state)


def test_constraint_impulse_round_trips_through_chipmunk():
    space = pymunk.Space()
    space.gravity = (0.0, -9.81)
    body = pymunk.Body(2.0, 1.0)
    pivot = pymunk.PivotJoint(space.static_body, body, (0.0, 0.0), (0.0, 0.0))
    space.add(body, pivot)
    space.step(0.01)
    # Chipmunk's own reading of the impulse: its length
    assert np.hypot(*constraint_impulse(pivot)) == pytest.approx(pivot.impulse, rel=1e-15)
    set_constraint_impulse(pivot, np.array([0.3, -0.4]))
    assert pivot.impulse == pytest.approx(0.5, rel=1e-15)
    with pytest.raises(ValueError, match="DampedSpring"):
        constraint_impulse(pymunk.DampedSpring(space.static_body, body, (0, 0), (0, 0), 1.0, 1.0, 1.0))


@pytest.mark.parametrize(
    "clone", [copy.deepcopy, lambda s: pickle.loads(pickle.dumps(s))], ids=["deepcopy", "pickle"]
)
def test_simulation_copies_continue_bit_for_bit(clone):
    env = vector(3, **ALL_ON)
    env.reset(seed=2)
    advance(env, np.random.default_rng(4), 10)
    sim = env.unwrapped.simulation
    copied = clone(sim)
    rng = np.random.default_rng(6)
    for _ in range(100):
        a = rng.uniform(-1.0, 1.0, (3, sim.config.action_size))
        active = sim.episode["k"] < sim.episode["n_steps"]
        sim.step(a, active)
        copied.step(a, active)
        assert np.array_equal(copied.obs, sim.obs)
        assert np.array_equal(copied.info_rows, sim.info_rows, equal_nan=True)
        assert copied.fleet.body.tobytes() == sim.fleet.body.tobytes()


@pytest.mark.parametrize("kw", [{}, ALL_ON], ids=["bare", "sensors"])
def test_a_pickled_simulation_leaves_out_what_its_plans_hold(kw):
    env = vector(6, **kw)
    env.reset(seed=3)  # six plans of different lengths: the tables grew while they were loaded
    sim = env.unwrapped.simulation
    lengths = [p.n_steps for p in sim.plans]
    assert len(set(lengths)) > 1
    grown = {name: getattr(sim, name).copy() for name in ("plan", "plan_pose", "sensor_noise", "history")}
    sim._write_plans(sim.plan.shape[1])  # every plan written at today's size: what a grow leaves
    assert sim.plan.tobytes() == grown["plan"].tobytes()
    assert sim.plan_pose.tobytes() == grown["plan_pose"].tobytes()
    data = pickle.dumps(sim)
    copied = pickle.loads(data)
    for name, value in grown.items():
        assert getattr(copied, name).tobytes() == value.tobytes(), name
    tables = sum(grown[name].nbytes for name in ("plan", "plan_pose"))
    noise = 0 if kw else grown["sensor_noise"].nbytes  # the noise of the sensors stays
    assert len(data) < len(pickle.dumps(sim.__dict__)) - tables - noise + 4096
