"""The vehicles of a step on several threads: bit for bit the serial loop, the setting, pickling, forks."""

import multiprocessing
import pickle
import threading

import gymnasium as gym
import numpy as np
import pytest

from hermies_env import simulation, threads
from hermies_env.vector import HermiesVectorEnv

SENSORS = {"sensors": ("gyro", "pose_fix"), "steering_correction": 0.05}
MODES = {
    "torque": {"action_mode": "torque", "control_hz": 20.0, "physics_hz": 200.0},
    "motor_driver": {"action_mode": "motor_driver", "wheel_driver_hz": 20.0},
}


def make(num_envs, num_threads, mode="motor_driver", version="v0"):
    return gym.make_vec(
        f"hermies_env:HermiesRandom-{version}",
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        num_threads=num_threads,
        **MODES[mode],
        **SENSORS,
    )


def assert_same(a, b, path="info"):
    """Two values of a step (arrays, dicts of them, scalars) are bit for bit equal (NaN equal to NaN)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            assert_same(a[key], b[key], f"{path}[{key!r}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert a.shape == b.shape, path
        for u, v in zip(a, b, strict=True):
            assert_same(u, v, path)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), path
    else:
        assert a == b or (a != a and b != b), path


def run(venv, steps, seed=0):
    """Every step's (obs, reward, terminated, truncated, info, true poses) of random actions from a reset."""
    venv.action_space.seed(seed + 1)
    obs, info = venv.reset(seed=seed)
    out = [(obs, info)]
    fleet = venv.unwrapped.simulation.fleet
    for _ in range(steps):
        out.append((*venv.step(venv.action_space.sample()), fleet.body["pose"].copy()))
    return out


def state_arrays(venv):
    """Every array of the vector env's state, the physics' included, by name."""
    state = venv.unwrapped.get_state()
    arrays = {f"sim.{k}": v for k, v in state.simulation.arrays.items()}
    arrays.update({f"fleet.{k}": v for k, v in state.simulation.fleet.arrays.items()})
    return arrays


@pytest.fixture
def parallel_from_one(monkeypatch):
    """Threads for any batch of two vehicles or more (the simulation keeps small steps on one thread)."""
    monkeypatch.setattr(simulation, "MIN_PARALLEL_WORK", 1)


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.parametrize("num_envs", [1, 7, 64])
def test_threads_give_the_serial_numbers(parallel_from_one, num_envs, mode):
    steps = 300
    serial, parallel = make(num_envs, 1, mode), make(num_envs, 2, mode)
    assert serial.unwrapped.num_threads == 1 and parallel.unwrapped.num_threads == 2
    a, b = run(serial, steps), run(parallel, steps)
    ends = 0
    for t, (x, y) in enumerate(zip(a, b, strict=True)):
        for u, v in zip(x, y, strict=True):
            assert_same(u, v, f"step {t}")
        if t:
            ends += int(np.sum(x[2] | x[3]))
    assert ends > 0 or num_envs == 1  # the autoresets were exercised
    sa, sb = state_arrays(serial), state_arrays(parallel)
    assert sa.keys() == sb.keys()
    for key in sa:
        assert_same(sa[key], sb[key], key)


def test_threads_give_the_serial_numbers_with_the_implicit_casters(parallel_from_one):
    """-v4 (its casters in the contact solve, their per-vehicle scratch rows): two threads give
    the serial numbers bit for bit too."""
    a, b = run(make(7, 1, version="v4"), 200), run(make(7, 2, version="v4"), 200)
    for t, (x, y) in enumerate(zip(a, b, strict=True)):
        for u, v in zip(x, y, strict=True):
            assert_same(u, v, f"step {t}")


def test_the_thread_count_changes_nothing(parallel_from_one):
    """Three counts, more threads than cores included, and more threads than vehicles."""
    runs = [run(make(5, n), 60) for n in (1, 3, 8)]
    for other in runs[1:]:
        for x, y in zip(runs[0], other, strict=True):
            for u, v in zip(x, y, strict=True):
                assert_same(u, v)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_num_threads_is_validated(bad):
    with pytest.raises(ValueError, match=f"num_threads must be None.*got {bad!r}"):
        HermiesVectorEnv(num_envs=2, num_threads=bad)


def test_the_environment_variable(monkeypatch):
    monkeypatch.setenv(threads.ENV_VAR, "3")
    assert HermiesVectorEnv(num_envs=2).num_threads == 3
    assert HermiesVectorEnv(num_envs=2, num_threads=1).num_threads == 1  # the argument wins
    monkeypatch.delenv(threads.ENV_VAR)
    assert HermiesVectorEnv(num_envs=2).num_threads == threads.available_cores()
    for bad in ("0", "two", "-2"):
        monkeypatch.setenv(threads.ENV_VAR, bad)
        with pytest.raises(ValueError, match=f"{threads.ENV_VAR} must be an integer >= 1.*got {bad!r}"):
            HermiesVectorEnv(num_envs=2)


def test_pickle_and_state_across_thread_counts(parallel_from_one):
    venv = make(9, 2)
    run(venv, 40)
    copy = pickle.loads(pickle.dumps(venv))
    assert copy.unwrapped.num_threads == 2
    serial = make(9, 1)
    serial.reset(seed=5)
    serial.unwrapped.set_state(venv.unwrapped.get_state())  # a state carries no thread count
    actions = np.random.default_rng(3).uniform(-1, 1, (30, *venv.action_space.shape))
    results = [[e.step(a) for a in actions] for e in (venv, copy, serial)]
    for other in results[1:]:
        for x, y in zip(results[0], other, strict=True):
            for u, v in zip(x, y, strict=True):
                assert_same(u, v)


def test_concurrent_envs_on_caller_threads(parallel_from_one):
    """Two vector envs stepped at once from two threads of the caller, each on two threads of its own."""
    expected = run(make(6, 1), 80)
    got = [None, None]

    def worker(i):
        got[i] = run(make(6, 2), 80)

    workers = [threading.Thread(target=worker, args=(i,)) for i in range(2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    for result in got:
        for x, y in zip(expected, result, strict=True):
            for u, v in zip(x, y, strict=True):
                assert_same(u, v)


def _child(queue):
    venv = make(8, 2)
    queue.put(run(venv, 20)[-1][0])


def test_a_forked_child_steps_on_threads_of_its_own():
    venv = make(8, 2)
    expected = run(venv, 20)[-1][0]  # the parent's threads are running
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_child, args=(queue,))
    child.start()
    got = queue.get(timeout=120)
    child.join(timeout=60)
    assert child.exitcode == 0
    assert np.array_equal(got, expected)
