"""Sensors beyond the encoders (gyro, pose fix), the steering correction, and the controller that uses them.

Readings are checked against the ground truth the simulation keeps (``env.unwrapped.history``:
the true pose after every control period) and against the noise table it drew
(``simulation.sensor_noise``); the noise's statistics against the datasheet parameters.
"""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controllers import CONTROLLERS, ForcePositionController
from controllers.heading import ForceHeadingController, HeadingGains
from hermies_env import HermiesEnv, Randomization, tasks
from hermies_env.observation import ObservationLayout
from hermies_env.sensors import GyroSpec, PoseFixSpec, SensorSuite, wrap_angle
from hermies_env.vector import HermiesVectorEnv

GYRO = ("gyro",)
BOTH = ("gyro", "pose_fix")
#: noise-free sensors, for the tests of what a reading is
EXACT = {
    "gyro": GyroSpec(noise_density=0.0, bias_initial_std=0.0, bias_random_walk=0.0, lsb=0.0),
    "pose_fix": {"position_std": 0.0, "yaw_std": 0.0},
}
SLOW = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def rotate(**kw):
    """Table 3's rotation (case 3), shortened unless ``angle_deg`` is given."""
    kw.setdefault("angle_deg", 30.0)
    return gym.make("hermies_env:HermiesRotate-v0", **kw)


def drive(env, steps, seed=0, action_seed=None):
    """Reset with ``seed`` and take ``steps`` steps (or until the plan ends) of the force/position
    controller, or of random actions with ``action_seed``; returns the observations."""
    obs, _ = env.reset(seed=seed)
    rng = None if action_seed is None else np.random.default_rng(action_seed)
    policy = ForcePositionController.from_env(env)
    out = [obs]
    for _ in range(steps):
        if rng is None:
            a = policy.predict(obs)[0]
        else:
            a = (rng.uniform(-1, 1, env.action_space.shape) * 0.3).astype(np.float32)
        obs, _, term, _, _ = env.step(a)
        out.append(obs)
        if term:
            break
    return np.array(out)


def true_rates(env):
    """(k,) the true mean yaw rate over each control period since the reset, rad/s."""
    return np.diff(env.unwrapped.history[:, 2]) / env.unwrapped.dt


# ------------------------------------------------------------------ API and spaces
CASES = [
    {"sensors": GYRO},
    {"sensors": BOTH},
    {"steering_correction": 0.05},
    {"sensors": BOTH, "steering_correction": 0.05, "action_mode": "motor_driver", "wheel_driver_hz": 20.0},
]


@pytest.mark.parametrize("kwargs", CASES)
def test_gymnasium_and_sb3_checkers_pass(kwargs):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make("hermies_env:HermiesRotate-v0", **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_checker.check_env(gym.make("hermies_env:HermiesRotate-v0", **kwargs).unwrapped, warn=True)


def test_default_spaces_and_runs_are_unchanged():
    """Off by default; switched on, the sensors add blocks after the existing ones and change
    neither the dynamics nor any existing value (same seed, same actions)."""
    plain = rotate()
    assert plain.observation_space.shape == (17,) and plain.action_space.shape == (2,)
    assert plain.unwrapped.layout == ObservationLayout(2) and plain.unwrapped.layout.blocks == ()
    with_truth = rotate(observe_ground_truth=True, sensors=BOTH)
    assert with_truth.observation_space.shape == (17 + 5 + 1 + 3 + 4,)
    a = drive(plain, 400, action_seed=1)
    b = drive(with_truth, 400, action_seed=1)
    np.testing.assert_array_equal(a, b[:, :17])
    # a zero steering correction drives the same run (torque and Motor Driver modes)
    for mode, n_base in (("torque", 2), ("motor_driver", 4)):
        ref = rotate(action_mode=mode)
        cor = rotate(action_mode=mode, steering_correction=0.05)
        assert cor.action_space.shape == (n_base + 2,)
        ref.reset(seed=0)
        cor.reset(seed=0)
        rng = np.random.default_rng(3)
        for _ in range(300):
            act = rng.uniform(-0.3, 0.3, n_base).astype(np.float32)
            o1 = ref.step(act)[0]
            o2 = cor.step(np.r_[act, 0.0, 0.0].astype(np.float32))[0]
            np.testing.assert_array_equal(o1, o2[:17])
            np.testing.assert_array_equal(o2[17:], 0.0)


def test_layout_blocks_units_and_bounds():
    layout = ObservationLayout(2, ground_truth=True, sensors=BOTH, steering_correction=True)
    assert layout.blocks == ("gyro_rate", "plan_pose", "pose_fix", "pose_fix_age", "steering_correction")
    start = 17 + 5
    widths = {"gyro_rate": 1, "plan_pose": 3, "pose_fix": 3, "pose_fix_age": 1, "steering_correction": 2}
    for name in layout.blocks:
        assert layout.slices[name] == slice(start, start + widths[name])
        start += widths[name]
    assert layout.size == start
    low, high = layout.bounds()
    fix = layout.slices["pose_fix"]
    assert high[fix.stop - 1] == np.float32(np.pi) and low[fix.stop - 1] == -np.float32(np.pi)
    assert low[layout.slices["pose_fix_age"]][0] == 0.0
    env = rotate(sensors=BOTH, steering_correction=0.05)
    obs = drive(env, 100)[-1]
    parts = env.unwrapped.layout.split(obs)
    assert isinstance(parts.gyro_rate, float) and isinstance(parts.pose_fix_age, float)
    assert parts.plan_pose.shape == (3,) and parts.steering_correction.shape == (2,)
    # the plan's pose for the end of the next step, from the plan
    k = env.unwrapped.k
    np.testing.assert_allclose(parts.plan_pose, env.unwrapped.plan.pose[k + 1], atol=1e-6)


def test_vector_env_equals_single_envs_with_sensors_and_correction():
    """Vehicle k of the native vector env is the single env seeded seed + k, sensors' noise and
    steering corrections included, over whole episodes and into the next."""
    kw = {
        "sensors": BOTH,
        "steering_correction": 0.05,
        "randomization": Randomization(),
        "task": lambda v, rng, dt: tasks.rotation(v, float(rng.uniform(0.05, 0.3)), (2.0, 2.0), dt=dt),
        "control_hz": 50.0,
        "physics_hz": 100.0,
    }
    m, seed = 3, 4
    venv = HermiesVectorEnv(m, env_cls=HermiesEnv, **kw)
    singles = [HermiesEnv(**kw) for _ in range(m)]
    obs, _ = venv.reset(seed=seed)
    single_obs = [env.reset(seed=seed + k)[0] for k, env in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.array(single_obs))
    rng = np.random.default_rng(0)
    resets = np.zeros(m, dtype=int)
    for _ in range(700):
        a = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)
        obs, _, term, trunc, _ = venv.step(a)
        for k, env in enumerate(singles):
            if single_obs[k] is None:  # NEXT_STEP autoreset: this step reset vehicle k
                single_obs[k] = env.reset()[0]
                resets[k] += 1
            else:
                single_obs[k], _, t, _, _ = env.step(a[k])
                if t:
                    np.testing.assert_array_equal(obs[k], single_obs[k])
                    single_obs[k] = None
                    continue
            np.testing.assert_array_equal(obs[k], single_obs[k])
    assert resets.min() >= 1  # every vehicle started a second episode


# ------------------------------------------------------------------------- gyro
def test_gyro_reading_is_the_true_mean_rate_plus_its_noise():
    """Without quantisation: reading = true mean rate over the step + bias + white noise of the
    noise table, at the control rate and, with a 20 Hz Wheel Driver, as the mean of the step's samples."""
    spec = GyroSpec(lsb=0.0)
    for hz in (None, 20.0):
        env = rotate(sensors=GYRO, sensor_params={"gyro": spec}, wheel_driver_hz=hz)
        obs = drive(env, 600)
        u = env.unwrapped
        gyro = obs[:, u.layout.slices["gyro_rate"]][:, 0]
        noise = u.simulation.sensor_noise[0]
        samples = true_rates(u) + noise["gyro_bias"][1 : u.k + 1] + noise["gyro_white"][1 : u.k + 1]
        expected = np.r_[
            noise["gyro_bias"][0] + noise["gyro_white"][0], samples.reshape(-1, u.hold).mean(axis=1)
        ]
        np.testing.assert_allclose(gyro, expected, rtol=0, atol=2e-7)
        assert np.ptp(true_rates(u)) > 0.05  # the vehicle did turn


@SLOW
@given(
    density=st.floats(1e-4, 1e-2),
    control_hz=st.sampled_from([50.0, 100.0, 200.0]),
    seed=st.integers(0, 10_000),
)
def test_gyro_white_noise_has_the_datasheet_density(density, control_hz, seed):
    spec = GyroSpec(noise_density=density, bias_initial_std=0.0, bias_random_walk=0.0, lsb=0.0)
    env = rotate(sensors=GYRO, sensor_params={"gyro": spec}, control_hz=control_hz, physics_hz=2 * control_hz)
    obs = drive(env, 800, seed=seed)
    u = env.unwrapped
    residual = obs[1:, u.layout.slices["gyro_rate"]][:, 0] - true_rates(u)
    n = residual.size
    sigma = density / math.sqrt(u.dt)
    # the sample standard deviation of n normals: relative error ~ 1/sqrt(2 n); 5 of those
    assert abs(residual.std() / sigma - 1.0) < 5.0 / math.sqrt(2 * n) + 1e-3
    assert abs(residual.mean()) < 5.0 * sigma / math.sqrt(n) + 1e-6


@SLOW
@given(walk=st.floats(1e-5, 1e-3), seed=st.integers(0, 10_000))
def test_gyro_bias_is_a_random_walk_of_the_datasheet_rate(walk, seed):
    spec = GyroSpec(noise_density=0.0, bias_initial_std=0.0, bias_random_walk=walk, lsb=0.0)
    env = rotate(sensors=GYRO, sensor_params={"gyro": spec}, angle_deg=60.0)
    obs = drive(env, 3000, seed=seed)
    u = env.unwrapped
    bias = obs[1:, u.layout.slices["gyro_rate"]][:, 0] - true_rates(u)
    steps = np.diff(bias)
    sigma = walk * math.sqrt(u.dt)
    assert abs(steps.std() / sigma - 1.0) < 5.0 / math.sqrt(2 * steps.size) + 0.01
    assert abs(bias[0]) < 5 * sigma  # it starts at the (zero) initial bias


def test_gyro_initial_bias_spread_across_resets():
    sigma0 = 2e-3
    spec = GyroSpec(noise_density=0.0, bias_initial_std=sigma0, bias_random_walk=0.0, lsb=0.0)
    env = rotate(sensors=GYRO, sensor_params={"gyro": spec})
    slot = env.unwrapped.layout.slices["gyro_rate"]
    first = np.array([env.reset(seed=s)[0][slot][0] for s in range(400)])  # one sample at rest
    assert abs(first.std() / sigma0 - 1.0) < 5.0 / math.sqrt(2 * first.size)
    assert abs(first.mean()) < 5.0 * sigma0 / math.sqrt(first.size)
    # the same seed, the same bias
    assert env.reset(seed=7)[0][slot][0] == first[7]


@SLOW
@given(lsb=st.floats(1e-4, 1e-2), hold=st.sampled_from([1, 5]))
def test_gyro_quantisation_step(lsb, hold):
    """Each sample is a whole number of LSB within half an LSB of its unquantised value; a
    Wheel Driver step's reading is the mean of its ``hold`` samples."""
    env = rotate(sensors=GYRO, sensor_params={"gyro": GyroSpec(lsb=lsb)}, wheel_driver_hz=100.0 / hold)
    obs = drive(env, 600 // hold)
    u = env.unwrapped
    gyro = obs[1:, u.layout.slices["gyro_rate"]][:, 0].astype(np.float64)
    counts = gyro * hold / lsb
    assert np.all(np.abs(counts - np.round(counts)) <= 1e-5 * np.abs(counts) + 1e-3)  # float32 readings
    noise = u.simulation.sensor_noise[0]
    raw = (true_rates(u) + noise["gyro_bias"][1 : u.k + 1] + noise["gyro_white"][1 : u.k + 1]).reshape(
        -1, hold
    )
    assert np.all(np.abs(gyro - raw.mean(axis=1)) <= 0.5 * lsb * (1 + 1e-4) + 1e-7)
    assert len(np.unique(np.round(counts))) > 3  # the readings do vary


def test_gyro_saturates_at_full_scale():
    spec = GyroSpec(full_scale=0.05, lsb=0.0, noise_density=0.0, bias_initial_std=0.0)
    env = rotate(sensors=GYRO, sensor_params={"gyro": spec}, angle_deg=60.0)
    u = env.unwrapped
    policy = ForcePositionController.from_env(env)
    obs, _ = env.reset(seed=0)
    readings = []
    for _ in range(1200):
        obs = env.step(policy.predict(obs)[0])[0]
        readings.append(u.layout.split(obs).gyro_rate)
    readings = np.array(readings)
    assert true_rates(u).max() > 0.1  # the vehicle turns faster than the range
    assert readings.max() == pytest.approx(0.05) and readings.min() >= -0.05


# --------------------------------------------------------------------- pose fix
@SLOW
@given(
    rate=st.sampled_from([1.0, 2.0, 4.0, 5.0, 10.0]),
    latency=st.sampled_from([0.0, 0.05, 0.1, 0.3]),
    hold=st.sampled_from([1, 5]),
)
def test_pose_fix_without_noise_is_the_true_pose_latency_ago(rate, latency, hold):
    """Fix f is measured at tick f P (P = control_hz / rate) and arrives L = latency / dt ticks
    later; before the first arrives the block holds the start pose, its age the time since the reset."""
    params = {**EXACT, "pose_fix": {**EXACT["pose_fix"], "rate_hz": rate, "latency": latency}}
    env = rotate(sensors=BOTH, sensor_params=params, wheel_driver_hz=100.0 / hold)
    u = env.unwrapped
    period, lag = int(round(100 / rate)), int(round(latency * 100))
    obs = drive(env, 700 // hold)
    history = u.history
    fix = obs[:, u.layout.slices["pose_fix"]]
    age = obs[:, u.layout.slices["pose_fix_age"]][:, 0]
    for step, (f, a) in enumerate(zip(fix, age, strict=True)):
        k = step * hold
        j = ((k - lag) // period) * period if k >= period + lag else 0
        np.testing.assert_allclose(a, (k - j) * u.dt, rtol=0, atol=1e-6)
        want = history[j].copy()
        want[2] = wrap_angle(want[2])
        np.testing.assert_allclose(f, want, rtol=0, atol=2e-6)
    assert len(np.unique(fix[:, 0])) >= 4  # the fixes do follow the motion


def test_pose_fix_noise_is_the_drawn_noise_with_the_datasheet_spread():
    sig_p, sig_y = 0.03, 0.02
    spec = PoseFixSpec(rate_hz=10.0, latency=0.1, position_std=sig_p, yaw_std=sig_y)
    env = rotate(sensors=("pose_fix",), sensor_params={"pose_fix": spec}, angle_deg=120.0)
    u = env.unwrapped
    obs = drive(env, 3000)
    fix = obs[:, u.layout.slices["pose_fix"]].astype(np.float64)
    noise = u.simulation.sensor_noise[0]["fix"]
    seen = {}
    for step, f in enumerate(fix):
        if step >= 20:  # from the first fix's arrival on: fix f = (k - 10) // 10
            seen[(step - 10) // 10] = f
    err = []
    for f, value in seen.items():
        true = u.history[10 * f]
        d = value - true
        d[2] = wrap_angle(d[2])
        np.testing.assert_allclose(d, noise[f], rtol=0, atol=1e-5)
        err.append(d)
    err = np.array(err)
    n = len(err)
    assert n > 200
    for col, sigma in ((0, sig_p), (1, sig_p), (2, sig_y)):
        assert abs(err[:, col].std() / sigma - 1.0) < 5.0 / math.sqrt(2 * n)


def test_pose_fix_yaw_is_wrapped():
    env = rotate(
        sensors=("pose_fix",),
        sensor_params={"pose_fix": {"yaw_std": 0.0, "position_std": 0.0}},
        angle_deg=300.0,
    )
    u = env.unwrapped
    policy = ForcePositionController.from_env(env)
    obs, _ = env.reset(seed=0)
    yaws = []
    term = False
    while not term:
        obs, _, term, _, _ = env.step(policy.predict(obs)[0])
        yaws.append(u.layout.split(obs).pose_fix[2])
    assert u.history[-1, 2] > np.pi  # the vehicle turned past pi
    assert max(np.abs(yaws)) <= np.pi + 1e-6 and min(yaws) < -2.0


# ------------------------------------------------------------- steering correction
@SLOW
@given(
    c_max=st.floats(0.002, 0.2),
    rate=st.floats(0.02, 2.0),
    mode=st.sampled_from(["torque", "motor_driver"]),
    seed=st.integers(0, 1000),
)
def test_steering_correction_is_bounded_and_rate_limited(c_max, rate, mode, seed):
    env = rotate(steering_correction=c_max, steering_correction_rate=rate, action_mode=mode)
    u = env.unwrapped
    n_base = u.action_size - 2
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(seed)
    corr = [np.zeros(2)]
    wanted = []
    for _ in range(300):
        a = np.r_[rng.uniform(-0.2, 0.2, n_base), rng.uniform(-3.0, 3.0, 2)].astype(np.float32)
        obs = env.step(a)[0]
        corr.append(u.layout.split(obs).steering_correction)
        wanted.append(np.clip(a[n_base:], -1, 1) * c_max)
    corr = np.array(corr)
    assert np.all(np.abs(corr) <= c_max * (1 + 1e-6))
    step = np.abs(np.diff(corr, axis=0))
    assert np.all(step <= rate * u.dt * (1 + 1e-5) + 1e-7)
    # each step moves the correction toward the request by the rate limit or reaches it
    reached = np.abs(corr[1:] - np.array(wanted)) <= 1e-6
    at_limit = np.abs(step - rate * u.dt) <= 1e-6 * max(1.0, rate * u.dt) + 1e-7
    assert np.all(reached | at_limit)


@pytest.mark.parametrize("mode", ["torque", "motor_driver"])
def test_steering_correction_goes_through_the_servo(mode):
    """A constant full correction: after max / rate seconds it is at its limit and the servo
    (quantised, at its own rate limit) reads the plan's angle plus it."""
    c_max, rate = 0.04, 0.1
    env = rotate(steering_correction=c_max, steering_correction_rate=rate, action_mode=mode)
    u = env.unwrapped
    policy = ForcePositionController.from_env(env)
    assert policy.action_space.shape == env.action_space.shape
    obs, _ = env.reset(seed=0)
    n_base = u.action_size - 2
    for _ in range(int(c_max / rate / u.dt) + 60):
        a = policy.predict(obs)[0]
        np.testing.assert_array_equal(a[n_base:], 0.0)  # the force controller does not steer
        a[n_base:] = [1.0, -1.0]
        obs = env.step(a)[0]
    parts = u.layout.split(obs)
    np.testing.assert_allclose(parts.steering_correction, [c_max, -c_max], atol=1e-7)
    q = u.vehicle.steering.resolution
    target = np.round((parts.plan_steering + parts.steering_correction) / q) * q
    np.testing.assert_allclose(parts.steering_measured, target, atol=1e-6)
    assert np.all(np.abs(parts.steering_measured - parts.plan_steering) > 0.5 * c_max)


# -------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"sensors": "gyro"}, "sensors must be a tuple"),
        ({"sensors": ("gyro", "gps")}, "'gps'.*allowed names"),
        ({"sensors": ("gyro", "gyro")}, "repeat"),
        ({"sensors": GYRO, "sensor_params": {"pose_fix": {}}}, "'pose_fix'.*not among sensors"),
        ({"sensors": GYRO, "sensor_params": [1]}, "sensor_params must be a dict"),
        ({"sensors": GYRO, "sensor_params": {"gyro": {"noise": 1.0}}}, r"unknown fields \['noise'\]"),
        ({"sensors": GYRO, "sensor_params": {"gyro": 3.0}}, "must be a GyroSpec"),
        (
            {"sensors": GYRO, "sensor_params": {"gyro": {"noise_density": -1.0}}},
            "GyroSpec.noise_density.*>= 0, got -1.0",
        ),
        ({"sensors": GYRO, "sensor_params": {"gyro": {"lsb": math.nan}}}, "GyroSpec.lsb"),
        ({"sensors": GYRO, "sensor_params": {"gyro": {"full_scale": 0.0}}}, "GyroSpec.full_scale.*> 0"),
        ({"sensors": GYRO, "sensor_params": {"gyro": {"bias_random_walk": True}}}, "must be a number"),
        (
            {"sensors": BOTH, "sensor_params": {"pose_fix": {"rate_hz": 0.1}}},
            r"rate_hz must lie in \[0.5, 10\]",
        ),
        (
            {"sensors": BOTH, "sensor_params": {"pose_fix": {"rate_hz": 3.0}}},
            "rate_hz must divide the control rate",
        ),
        (
            {"sensors": BOTH, "sensor_params": {"pose_fix": {"latency": 0.015}}},
            "latency must be a whole number",
        ),
        ({"sensors": BOTH, "sensor_params": {"pose_fix": {"latency": 2.0}}}, r"latency must lie in \[0, 1\]"),
        ({"sensors": BOTH, "sensor_params": {"pose_fix": {"yaw_std": -0.1}}}, "PoseFixSpec.yaw_std"),
        ({"steering_correction": 0.0}, r"steering_correction must lie in \(0, 0.2\]"),
        ({"steering_correction": -0.05}, "steering_correction must lie in"),
        ({"steering_correction": 0.5}, "got 0.5"),
        ({"steering_correction": math.nan}, "steering_correction must be finite"),
        ({"steering_correction": "0.05"}, "steering_correction must be a number"),
        (
            {"steering_correction": 0.05, "steering_correction_rate": 0.0},
            "steering_correction_rate must be > 0",
        ),
    ],
)
def test_bad_options_raise_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HermiesEnv(**kwargs)


def test_bad_actions_and_controller_options_raise():
    env = rotate(steering_correction=0.05)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0, 0, np.nan, 0], np.float32))
    with pytest.raises(ValueError, match="HeadingGains.k_yaw"):
        HeadingGains(k_yaw=-1.0)
    with pytest.raises(ValueError, match="max_scale_change"):
        HeadingGains(max_scale_change=1.5)
    with pytest.raises(ValueError, match="integer"):
        ForceHeadingController.from_env(rotate(sensors=GYRO), integer=True)
    with pytest.raises(ValueError, match="do not match"):
        ForceHeadingController.from_env(rotate(sensors=GYRO), sensors=SensorSuite.resolve(BOTH, None, 0.01))


# ------------------------------------------------------------ the sensor controller
def episode(policy_name, **kwargs):
    env = gym.make("hermies_env:HermiesRotate-v0", **kwargs)
    policy = CONTROLLERS[policy_name].from_env(env)
    obs, _ = env.reset(seed=0)
    term = False
    while not term:
        obs, _, term, _, info = env.step(policy.predict(obs)[0])
    return info["episode_metrics"], policy


@pytest.fixture(scope="module")
def force_case_3():
    return episode("force")[0]


@pytest.mark.parametrize(
    "kwargs",
    [{"sensors": GYRO}, {"sensors": BOTH}, {"sensors": GYRO, "steering_correction": 0.05},
     {"sensors": BOTH, "steering_correction": 0.05}],
)  # fmt: skip
def test_force_heading_beats_force_on_table_3_rotation(kwargs, force_case_3):
    """Case 3: the report's controller misses about a sixth of the planned rotation (measured:
    -15.8 %, 0.93 m from the planned end, ratio error 0.01 %); force_heading's rotation error is
    under 0.1 % with every sensor set (measured 0.06-0.09 %), within the ratio error's 0.2 %;
    with the steering correction the final position error falls to a few centimetres (measured
    0.06 m with the gyro, 0.01 m with the fixes too)."""
    metrics, policy = episode("force_heading", **kwargs)
    assert abs(force_case_3["rotation_error_pct"]) > 10.0
    assert abs(metrics["ratio_error_pct"]) <= 0.2
    assert abs(metrics["rotation_error_pct"]) < 0.05 * abs(force_case_3["rotation_error_pct"])
    if "steering_correction" in kwargs:
        assert metrics["final_position_error_m"] < 0.15 * force_case_3["final_position_error_m"]
        # the wheels no longer fight: the torque the force controller spends on it is gone
        assert metrics["rms_torque"] < 0.5 * force_case_3["rms_torque"]
        assert np.all(np.abs(policy.heading.correction) > 0.01)  # it learned a toe correction
    else:
        assert metrics["final_position_error_m"] < 1.2 * force_case_3["final_position_error_m"]


def test_force_heading_filter_tracks_the_true_pose():
    env = rotate(sensors=BOTH, steering_correction=0.05, observe_ground_truth=True, angle_deg=120.0)
    policy = CONTROLLERS["force_heading"].from_env(env)
    obs, _ = env.reset(seed=3)
    layout = env.unwrapped.layout
    worst = np.zeros(3)
    term = False
    while not term:
        obs, _, term, _, _ = env.step(policy.predict(obs)[0])
        d = np.abs(policy.heading.pose - layout.split(obs).true_pose)
        worst = np.maximum(worst, d)
    assert worst[2] < 0.01  # rad
    assert worst[:2].max() < 0.06  # m, where the fixes have 2 cm of noise
    bias = env.unwrapped.simulation.sensor_noise[0]["gyro_bias"][env.unwrapped.k]
    assert abs(policy.heading.bias - bias) < 5e-4  # rad/s, of a 1.7e-3 rad/s turn-on spread


def test_force_heading_without_sensors_is_force():
    env_a, env_b = rotate(), rotate()
    a = CONTROLLERS["force_heading"].from_env(env_a)
    b = CONTROLLERS["force"].from_env(env_b)
    oa, _ = env_a.reset(seed=0)
    ob, _ = env_b.reset(seed=0)
    for _ in range(500):
        xa, xb = a.predict(oa)[0], b.predict(ob)[0]
        np.testing.assert_array_equal(xa, xb)
        oa, ob = env_a.step(xa)[0], env_b.step(xb)[0]


def test_force_heading_on_a_batch_is_force_heading_on_each_env():
    kw = {"sensors": BOTH, "steering_correction": 0.05}
    m = 3
    venv = gym.make_vec(
        "hermies_env:HermiesRandom-v0", num_envs=m, vectorization_mode="vector_entry_point", **kw
    )
    singles = [gym.make("hermies_env:HermiesRandom-v0", **kw) for _ in range(m)]
    batch = CONTROLLERS["force_heading"].from_env(venv)
    each = [CONTROLLERS["force_heading"].from_env(e) for e in singles]
    obs, _ = venv.reset(seed=21)
    single_obs = [e.reset(seed=21 + k)[0] for k, e in enumerate(singles)]
    for _ in range(500):
        actions = batch.predict(obs)[0]
        for k in range(m):
            ak = each[k].predict(single_obs[k])[0]
            np.testing.assert_allclose(actions[k], ak, rtol=0, atol=1e-6)
            single_obs[k] = singles[k].step(actions[k])[0]
        obs = venv.step(actions)[0]
        np.testing.assert_array_equal(obs, np.array(single_obs))
    assert np.abs(actions[:, 2:]).max() > 0  # it steers
