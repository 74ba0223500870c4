"""The classical controllers on a batch at once equal the same controllers env by env.

Both see the same observations: a native vector env is driven by the per-env
reference (one controller per env, each predicting on its env's single observation,
a batch of one), and at every step the batched controller predicts on the whole
batch it returns. Actions must agree to one float32 ulp and every Signals field to
1e-9 (measured: the actions are bit for bit equal and the Signals within 1e-12,
the round-off of products summed in another order). The Signals hold every
integrator (``e_pairs``, ``eps``, ``v_sp``, ``d_sp``, the saturation and the step
count through ``t``), so the per-env state is compared at every step.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from controllers import ForcePositionController, IndependentWheelController
from hermies_env import Randomization, tasks
from hermies_env.observation import ObservationLayout
from hermies_env.vector import HermiesVectorEnv
from hermies_env.vehicle import HERMIES_III

#: HERMIES-III with the right wheel's true steering 0.02 rad below its reading, the left's above.
MISALIGNED = HERMIES_III.with_wheel(0, steering_offset=-0.02).with_wheel(1, steering_offset=0.02)

#: Moving-ICR paths only (HermiesRandom-v0 draws them with probability 0.25), short ones.
PATHS = Randomization(task_weights=(0.0, 0.0, 1.0), path_length=(2.0, 3.0))


def _rank_change_plan():
    """Both wheels forward (K' = 0, a differential drive) while moving, steered to 30 deg
    (K' = 1) and back, then a stop."""
    segs = (
        tasks.Segment(0.5, (0.0, 0.0), (0.0, 0.0)),
        tasks.Segment(1.0, (0.3, 0.3), (0.0, 0.0)),
        tasks.Segment(1.0, (0.3, 0.3), (0.5236, 0.5236)),
        tasks.Segment(1.0, (0.3, 0.3), (0.0, 0.0)),
        tasks.Segment(1.0, (0.0, 0.0), (0.0, 0.0)),
    )
    return tasks.from_segments(MISALIGNED, segs, dt=0.01, kind="translation")


def _assert_same_signals(got, want):
    for name in want._fields:
        x, y = getattr(got, name), getattr(want, name)
        if isinstance(y, np.ndarray):
            assert x.shape == y.shape and x.dtype == y.dtype, name
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, err_msg=name)
        else:
            assert x == y, name


def _compare(venv, steps: int, restarts: int = 0, cls=ForcePositionController, **kwargs) -> dict[str, float]:
    """Drive ``venv`` with the per-env controllers ``cls`` for ``steps``, the batched one predicting
    on the same observations; env ``m`` is also restarted (``episode_start``) every ``restarts``
    steps from step ``37 m``. Returns what the run covered."""
    batched = cls.from_env(venv, **kwargs)
    n = venv.num_envs
    reference = [cls.from_env(venv, **kwargs) for _ in range(n)]
    rate = ObservationLayout(venv.n_wheels).slices["plan_steering_rate"]
    obs, _ = venv.reset(seed=5)
    start = np.ones(n, dtype=bool)
    seen = {"moving": 0.0, "ranks": set(), "saturated": 0.0, "stopping": 0.0, "starts": 0}
    for k in range(steps):
        if restarts:
            start = start | ((k - 37 * np.arange(n)) % restarts == 0) & (k > 0)
        a, _ = batched.predict(obs, episode_start=start)
        singles = [r.predict(obs[m], episode_start=start[m]) for m, r in enumerate(reference)]
        b = np.stack([action for action, _ in singles])
        assert a.dtype == b.dtype == np.float32 and a.shape == b.shape
        np.testing.assert_array_max_ulp(a, b, maxulp=1)
        assert isinstance(batched.signals, tuple) and len(batched.signals) == n
        for got, r in zip(batched.signals, reference, strict=True):
            want = r.signals
            _assert_same_signals(got, want)
            seen["ranks"].add(len(want.e))
            seen["saturated"] += bool(want.saturated.any()) / (steps * n)
            seen["stopping"] += want.stopping / (steps * n)
        seen["moving"] += np.mean(np.any(obs[:, rate] != 0.0, axis=1)) / steps
        seen["starts"] += int(start.sum())
        obs, _, terminated, truncated, _ = venv.step(b)
        start = terminated | truncated
    return seen


def _vec(env_id: str, num_envs: int, **kwargs):
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)


def test_moving_icr_paths():
    """HermiesRandom-v0's moving-ICR paths: F_dot and B_dot from the planned steering rate."""
    seen = _compare(_vec("hermies_env:HermiesRandom-v0", 6, randomization=PATHS), 650, restarts=300)
    assert seen["moving"] > 0.25 and seen["ranks"] == {1}
    assert seen["starts"] > 6


def test_random_tasks_in_motor_driver_mode_with_measured_steering():
    """The default task mix, commanding the env's Motor Driver, geometry from the measured angles."""
    venv = _vec("hermies_env:HermiesRandom-v0", 5, action_mode="motor_driver")
    seen = _compare(venv, 450, restarts=200, steering="measured")
    assert seen["moving"] > 0.0


def test_rank_changes_and_the_stop():
    """K' = 0 <-> 1 mid-motion (per-pair errors across the change of basis), then Eq. 53's decay."""
    venv = HermiesVectorEnv(2, task=_rank_change_plan(), vehicle=MISALIGNED)
    seen = _compare(venv, 450, restarts=170)
    assert seen["ranks"] == {0, 1} and seen["stopping"] > 0.1


@pytest.mark.parametrize("anti_windup", [True, False])
def test_saturating_torques(anti_windup):
    """A torque limit the motion cannot do with: the anti-windup holds (or, off, does not)."""
    weak = MISALIGNED.with_wheels(torque_limit=5.0)
    venv = _vec("hermies_env:HermiesRotate-v0", 2, vehicle=weak, angle_deg=30, direction=-1)
    seen = _compare(venv, 400, anti_windup=anti_windup)
    assert seen["saturated"] > 0.3


def test_four_wheels():
    """N = 4, K' = 3: the per-env geometry (pivoted-QR selection) in the batched law."""
    venv = _vec("hermies_env:HermiesRotate-v0", 3, vehicle="four_wheel", center=(0.0, 3.0))
    seen = _compare(venv, 400, restarts=150)
    assert seen["ranks"] == {3}


def test_four_wheel_moving_icr_paths():
    venv = _vec("hermies_env:HermiesRandom-v0", 2, vehicle="four_wheel", randomization=PATHS)
    seen = _compare(venv, 600)
    assert seen["moving"] > 0.1


@pytest.mark.parametrize("action_mode", ["torque", "motor_driver"])
def test_independent_controller(action_mode):
    venv = _vec("hermies_env:HermiesRandom-v0", 4, randomization=PATHS, action_mode=action_mode)
    seen = _compare(venv, 500, restarts=200, cls=IndependentWheelController)
    assert seen["moving"] > 0.05 and seen["ranks"] == {0}


@pytest.mark.parametrize("cls", [ForcePositionController, IndependentWheelController])
def test_integer_motor_driver_on_a_batch(cls):
    """``integer=True`` on a batch: one int32 Motor Driver per env, each as on its own."""
    venv = HermiesVectorEnv(2, task=_rank_change_plan(), vehicle=MISALIGNED)
    seen = _compare(venv, 450, restarts=170, cls=cls, integer=True)
    assert seen["ranks"] == ({0, 1} if cls is ForcePositionController else {0})
    assert seen["stopping"] > 0.1 or cls is IndependentWheelController


def test_changing_the_batch_size_restarts_the_integrators():
    """A batch of another size starts every env afresh."""
    venv = _vec("hermies_env:HermiesRotate-v0", 2)
    obs, _ = venv.reset(seed=0)
    policy = ForcePositionController.from_env(venv)
    fresh = ForcePositionController.from_env(venv)
    for _ in range(300):
        obs = venv.step(policy.predict(obs)[0])[0]
    assert np.abs(policy.signals[0].v_sp).max() > 0.1  # moving, integrators loaded
    np.testing.assert_array_equal(policy.predict(obs[:1])[0], fresh.predict(obs[:1])[0])
