"""action_mode="motor_driver": the robot's Motor Driver inside the env, and the controllers through it."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agents.evaluation import run_episode
from controllers import CONTROLLERS
from hermies_env import ENV_IDS
from hermies_env.motor_driver import MotorDriver, setpoint_step


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_motor_driver_mode_passes_the_checkers(env_id):
    env = gym.make(f"hermies_env:{env_id}", action_mode="motor_driver")
    assert env.action_space.shape == (4,)
    check_env(env.unwrapped, skip_render_check=True)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3.check_env(gym.make(f"hermies_env:{env_id}", action_mode="motor_driver"), warn=True)


@pytest.mark.parametrize("name", ["independent", "force"])
@pytest.mark.parametrize("env_id", ["HermiesRotate-v0", "HermiesRandom-v0"])
def test_controllers_through_the_motor_driver_drive_the_same_run(name, env_id):
    """The same controller commanding torques or commanding the env's Motor Driver: the same
    trajectory up to the float32 rounding of the actions and observations."""
    runs = {}
    for mode in ("torque", "motor_driver"):
        env = gym.make(f"hermies_env:{env_id}", action_mode=mode)
        policy = CONTROLLERS[name].from_env(env)
        assert policy.action_mode == mode
        runs[mode] = run_episode(policy, env, seed=3, record=True)
    a, b = runs["torque"], runs["motor_driver"]
    assert a.steps == b.steps
    # the casters' friction-limited contacts (stick or slip) let the float32 differences grow a
    # little over an episode: a millimetre where the vehicle drives metres
    atol = 2e-3
    np.testing.assert_allclose(a.trace["pose"], b.trace["pose"], rtol=0, atol=atol)
    np.testing.assert_allclose(a.trace["wheel_distance"], b.trace["wheel_distance"], rtol=0, atol=atol)
    for metric, tol in (
        ("ratio_error_pct", 0.01),
        ("rotation_error_pct", 0.05),
        ("final_position_error_m", 5e-3),
    ):
        assert abs(a.metrics[metric] - b.metrics[metric]) <= tol, metric
    # the RMS torque is mostly the velocity loop's response to encoder clicks: within 3 %
    assert b.metrics["rms_torque"] == pytest.approx(a.metrics["rms_torque"], rel=0.03)


def test_setpoint_moves_at_its_rate_and_reaches_the_target():
    v, dt = 0.0, 0.01
    path = []
    for _ in range(30):
        v = setpoint_step(v, 0.45, 2.0, dt)  # 0.02 m/s per tick
        path.append(v)
    np.testing.assert_allclose(np.diff(path)[:21], 0.02, atol=1e-12)
    assert path[-1] == 0.45  # reached exactly, then held
    assert setpoint_step(0.3, 0.31, 2.0, dt) == 0.31
    assert setpoint_step(0.3, -1.0, 0.0, dt) == 0.3  # zero rate: the setpoint stays


def test_motor_driver_mode_torques_follow_the_motor_driver_law():
    """One tick from rest: v_set reaches sp (rate large enough), a_set = sp / dt, d_set the trapezoid."""
    env = gym.make("hermies_env:HermiesRotate-v0", action_mode="motor_driver").unwrapped
    env.reset(seed=0)
    md = MotorDriver.from_vehicle(env.vehicle)
    sp = np.array([0.01, -0.02])
    action = md.setpoint_action(sp, np.full(2, 4.0))
    info = env.step(action)[4]
    v_set = action[:2].astype(np.float64) * md.velocity_full_scale
    expected = md.torque(v_set, 0.5 * v_set * env.dt, v_set / env.dt, np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(info["torque"], md.saturate(expected)[0], rtol=1e-9)


def test_motor_driver_mode_rejects_integer_and_bad_modes():
    env = gym.make("hermies_env:HermiesRotate-v0", action_mode="motor_driver")
    with pytest.raises(ValueError, match="integer"):
        CONTROLLERS["force"].from_env(env, integer=True)
    with pytest.raises(ValueError, match="action_mode"):
        gym.make("hermies_env:HermiesRotate-v0", action_mode="velocity")
    with pytest.raises(ValueError, match="shape"):
        env.reset(seed=0)
        env.step(np.zeros(2, np.float32))
