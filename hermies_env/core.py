"""The step of ``M`` vehicles, written once: readings, observation, reward terms, info and metrics.

Pure functions on arrays with a leading ``M`` axis (compiled by Numba). The
single env is the batch of one and the vector env the batch of many; both run
:func:`control_step` and build their infos from the arrays it writes. The
functions per vehicle are the definitions:

* :func:`read_encoders`: whole encoder clicks times the *nominal* metres per click;
* :func:`observe`: the observation of :mod:`hermies_env.observation`;
* :func:`reward_terms`: the four terms of ``HermiesEnv``'s reward;
* :func:`rotation_ratio` and :func:`wheel_ratio_errors`: the report's metric;
* :func:`episode_metrics`: the episode's summary.

The state of ``M`` episodes is :data:`EPISODE` (M,) (step count, plan
constants, running sums, reward weights), :data:`WHEEL_READINGS` (M, N) (each
wheel's last command, steering correction and encoder readings) and the plans as
padded tables of :data:`PLAN_SAMPLE` (M, R, N) and :data:`PLAN_POSE` (M, R), with
the driven poses in ``history`` (M, R, 3) and the sensors' noise in a table of
:data:`~hermies_env.sensors.SENSOR_NOISE` (M, R). What the env's options switch on
(sensors, steering correction) is one :data:`STEP_OPTIONS` record shared by all
vehicles. Each step's info values go into one float row per vehicle, its slots
named by :data:`INFO_SCALARS`, :data:`INFO_WHEEL_BLOCKS` and :func:`info_slices`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hermies_env._kernels import physics_period, quantize
from hermies_env.motor_driver import motor_torque, setpoint_step
from hermies_env.observation import ObservationLayout
from hermies_env.sensors import SensorSuite, gyro_sample, wrap_angle
from hermies_env.tasks import Plan

#: The reward's named terms, in the order of ``EPISODE["terms"]``.
REWARD_TERMS = ("reward_ratio", "reward_tracking", "reward_effort", "reward_slip")
#: The ratio term's distance floor, m (``max(|p|, 0.1 m)``).
RATIO_DISTANCE_FLOOR = 0.1

#: Per vehicle: its episode so far.
EPISODE = np.dtype(
    [
        ("k", np.int64),  # Motor Driver ticks (plan samples) since the reset
        ("steps", np.int64),  # env steps since the reset (k / hold)
        ("n_steps", np.int64),  # the plan's length T
        ("goal_ratio", np.float64),  # the plan's rotation-ratio goal (NaN: undefined)
        ("rotation", np.bool_),  # progress measured as rotation (else as distance)
        ("min_metres_per_click", np.float64),  # the ratio is undefined below one click of wheel 2
        ("start_yaw", np.float64),  # yaw at the reset, rad
        ("path_length", np.float64),  # reference-point path length driven so far, m
        ("torque_sq", np.float64),  # sum of squared commanded torques, (N m)^2
        ("weights", np.float64, (4,)),  # reward weights (ratio, tracking, effort, slip)
        ("gyro_sum", np.float64),  # sum of the gyro's samples over the env step so far, rad/s
    ],
    align=True,
)
#: Per drive wheel: the last step's command and encoder readings.
WHEEL_READINGS = np.dtype(
    [
        ("action", np.float64),  # the commanded torque as a fraction of the limit, in [-1, 1]
        ("encoder", np.float64),  # encoder distance, m
        ("encoder_velocity", np.float64),  # from the last two encoder readings, m/s (the Motor Driver's)
        ("encoder_at_step", np.float64),  # encoder distance at the start of the env step, m
        # the Motor Driver's state (action_mode="motor_driver")
        ("v_set", np.float64),  # setpoint velocity, m/s
        ("d_set", np.float64),  # setpoint distance, m
        ("saturated", np.float64),  # +1/-1 where the last torque command was clipped, else 0
        ("correction", np.float64),  # steering correction added to the plan's angle, rad
    ],
    align=True,
)

#: What the env's options switch on, shared by every vehicle of a simulation (one record):
#: the gyro's quantisation, the pose fix's timing, the steering correction's limits and the
#: offsets of the optional observation blocks (-1: absent; :class:`~hermies_env.observation.ObservationLayout`).
STEP_OPTIONS = np.dtype(
    [
        ("gyro_lsb", np.float64),  # rad/s, 0: no quantisation
        ("gyro_full_scale", np.float64),  # rad/s
        ("fix_period", np.int64),  # control periods between pose fixes (0: no fix)
        ("fix_latency", np.int64),  # control periods from a fix's measurement to its arrival
        ("correction_max", np.float64),  # largest steering correction, rad (0: none)
        ("correction_rate", np.float64),  # the correction's rate limit, rad/s
        ("o_gyro", np.int64),  # observation offsets of the optional blocks
        ("o_plan_pose", np.int64),
        ("o_fix", np.int64),
        ("o_fix_age", np.int64),
        ("o_correction", np.int64),
    ],
    align=True,
)


def step_options(
    layout: ObservationLayout,
    sensors: SensorSuite,
    correction_max: float = 0.0,
    correction_rate: float = 0.0,
) -> np.ndarray:
    """The (1,) :data:`STEP_OPTIONS` record of a simulation with this observation ``layout``,
    these ``sensors`` and a steering correction of at most ``correction_max`` rad moving at
    ``correction_rate`` rad/s (0: none)."""
    opts = np.zeros(1, STEP_OPTIONS)
    o = opts[0]
    if sensors.gyro is not None:
        o["gyro_lsb"] = sensors.gyro.lsb
        o["gyro_full_scale"] = sensors.gyro.full_scale
    o["fix_period"] = sensors.fix_period
    o["fix_latency"] = sensors.fix_latency
    o["correction_max"] = correction_max
    o["correction_rate"] = correction_rate
    for field, block in (
        ("o_gyro", "gyro_rate"),
        ("o_plan_pose", "plan_pose"),
        ("o_fix", "pose_fix"),
        ("o_fix_age", "pose_fix_age"),
        ("o_correction", "steering_correction"),
    ):
        o[field] = layout.offset(block)
    return opts


#: What an action commands (``HermiesEnv(action_mode=...)``): per wheel a torque fraction, or the
#: Wheel Driver's velocity target and setpoint rate for the Motor Driver.
ACTION_MODES = ("torque", "motor_driver")
TORQUE, MOTOR_DRIVER = range(len(ACTION_MODES))

# --- the per-step info of one vehicle: one float row -------------------------------------
#: Scalar slots of an info row (``Simulation.info_rows``): the names are the info keys.
INFO_SCALARS = (
    "time",
    "rotation_ratio",
    "ratio_error_pct",
    "reward_ratio",
    "reward_tracking",
    "reward_effort",
    "reward_slip",
    "reward",
    "terminated",
)
I_TIME, I_RATIO, I_RATIO_ERROR, I_TERMS, _, _, _, I_REWARD, I_TERMINATED = range(len(INFO_SCALARS))
#: Then the pose (x, y, yaw), then one block of N values per name of :data:`INFO_WHEEL_BLOCKS`.
I_POSE = len(INFO_SCALARS)
I_WHEELS = I_POSE + 3
INFO_WHEEL_BLOCKS = (
    "wheel_distance",
    "slip_velocity",
    "tyre_force",
    "normal_load",
    "friction_utilization",
    "torque",
    "wheel_ratio_error_pct",
)
W_DISTANCE, W_SLIP, W_FORCE, W_LOAD, W_UTILIZATION, W_TORQUE, W_RATIO_ERROR = range(len(INFO_WHEEL_BLOCKS))


def info_size(n_wheels: int) -> int:
    """Length of an info row of a vehicle with ``n_wheels`` drive wheels."""
    return I_WHEELS + len(INFO_WHEEL_BLOCKS) * n_wheels


def info_slices(n_wheels: int) -> dict[str, int | slice]:
    """Info key -> its slot (an int, for a scalar) or slice in an info row, in the order the envs
    report them (the private ``reward`` and ``terminated`` slots are left out;
    ``wheel_ratio_error_pct`` only for more than two wheels)."""
    n = n_wheels

    def block(b: int) -> slice:
        return slice(I_WHEELS + b * n, I_WHEELS + (b + 1) * n)

    out: dict[str, int | slice] = {
        "time": I_TIME,
        "wheel_distance": block(W_DISTANCE),
        "rotation_ratio": I_RATIO,
        "ratio_error_pct": I_RATIO_ERROR,
        "pose": slice(I_POSE, I_POSE + 3),
        "slip_velocity": block(W_SLIP),
        "tyre_force": block(W_FORCE),
        "normal_load": block(W_LOAD),
        "friction_utilization": block(W_UTILIZATION),
        "torque": block(W_TORQUE),
    }
    for j, name in enumerate(REWARD_TERMS):
        out[name] = I_TERMS + j
    if n > 2:
        out["wheel_ratio_error_pct"] = block(W_RATIO_ERROR)
    return out


#: A plan's per-wheel sample ``k``.
PLAN_SAMPLE = np.dtype(
    [
        ("velocity", np.float64),  # m/s
        ("distance", np.float64),  # m
        ("steering", np.float64),  # rad
        ("acceleration", np.float64),  # over the interval from sample k, m/s^2
        ("steering_rate", np.float64),  # over the interval from sample k, rad/s
    ],
    align=True,
)
#: A plan's pose at sample ``k``.
PLAN_POSE = np.dtype(
    [
        ("pose", np.float64, (3,)),  # planned (x, y, yaw) of the reference point
        ("path", np.float64),  # planned reference-point path length up to sample k, m
    ],
    align=True,
)


def load_plan(plan: Plan, samples: np.ndarray, poses: np.ndarray) -> None:
    """Write ``plan`` into one vehicle's padded tables (``samples`` (R, N), ``poses`` (R,));
    rows past its end repeat its last sample."""
    t = plan.n_steps + 1
    for name in PLAN_SAMPLE.names:
        samples[name][:t] = getattr(plan, name)
        samples[name][t:] = samples[name][t - 1]
    poses["pose"][:t] = plan.pose
    poses["pose"][t:] = plan.pose[-1]
    path = poses["path"]
    path[0] = 0.0
    path[1:t] = np.cumsum(np.hypot(*np.diff(plan.pose[:, :2], axis=0).T))
    path[t:] = path[t - 1]


# ------------------------------------------------------------------------ readings
@njit(cache=True)
def read_encoders(wheel_state, wheel, out):
    """Encoder wheel distances of one vehicle, m: whole clicks times the nominal metres per click."""
    for i in range(out.shape[0]):
        out[i] = math.floor(wheel_state[i].angle * wheel[i].clicks_per_rad) * wheel[i].metres_per_click


# --------------------------------------------------------------------- observation
@njit(cache=True)
def observe(readings, wheel_state, steering_step, plan, k, n_steps, hold, dt, pose, ground_truth, out):
    """The observation of one vehicle at tick ``k`` (layout of :mod:`hermies_env.observation`),
    for env steps of ``hold`` Motor Driver ticks of ``dt`` seconds.

    ``readings`` (N,) :data:`WHEEL_READINGS`, ``plan`` (R, N) :data:`PLAN_SAMPLE`. The encoder
    velocity is the click difference over the last env step; the plan's targets are those
    for the end of the next step, its rates the mean rates over it (for ``hold = 1``: the
    plan's own rates over the next tick).
    """
    n = readings.shape[0]
    nxt = min(k + hold, n_steps)
    for i in range(n):
        out[i] = readings[i].encoder
        out[n + i] = (
            readings[i].encoder_velocity
            if hold == 1
            else (readings[i].encoder - readings[i].encoder_at_step) / (hold * dt)
        )
        out[2 * n + i] = quantize(wheel_state[i].servo, steering_step)
        out[3 * n + i] = plan[nxt, i].velocity
        out[4 * n + i] = plan[nxt, i].distance
        out[5 * n + i] = plan[nxt, i].steering
        if hold == 1:
            out[6 * n + i] = plan[k, i].acceleration
            out[7 * n + i] = plan[k, i].steering_rate
        else:
            out[6 * n + i] = (plan[nxt, i].velocity - plan[k, i].velocity) / (hold * dt)
            out[7 * n + i] = (plan[nxt, i].steering - plan[k, i].steering) / (hold * dt)
    out[8 * n] = k / n_steps
    if ground_truth:
        base = 8 * n + 1
        for j in range(3):
            out[base + j] = pose[j]
        for i in range(n):
            out[base + 3 + i] = wheel_state[i].ground_speed


@njit(cache=True)
def observe_options(opts, readings, poses, history, noise, k, n_steps, hold, dt, gyro, out):
    """The optional blocks of one vehicle's observation at tick ``k``
    (:mod:`hermies_env.observation`, offsets in ``opts``, a :data:`STEP_OPTIONS` record):

    * ``gyro_rate``: ``gyro``, the step's mean gyro sample (rad/s);
    * ``plan_pose``: the plan's pose for the end of the next step (``poses`` (R,) :data:`PLAN_POSE`);
    * ``pose_fix``, ``pose_fix_age``: fix ``f = (k - L) // P`` (P, L: the fix's period and
      latency in ticks), measured at tick ``j = f P``: the true pose ``history[j]`` plus the
      noise ``noise[f].fix`` (yaw wrapped), and its age ``(k - j) dt``; before the first
      fix has arrived (``k < P + L``), the start pose ``history[0]`` and ``k dt``;
    * ``steering_correction``: each wheel's correction (rad).
    """
    if opts.o_gyro >= 0:
        out[opts.o_gyro] = gyro
    if opts.o_plan_pose >= 0:
        nxt = min(k + hold, n_steps)
        for j in range(3):
            out[opts.o_plan_pose + j] = poses[nxt].pose[j]
    if opts.o_fix >= 0:
        p = opts.fix_period
        if k >= p + opts.fix_latency:
            f = (k - opts.fix_latency) // p
            j = f * p
            out[opts.o_fix] = history[j, 0] + noise[f].fix[0]
            out[opts.o_fix + 1] = history[j, 1] + noise[f].fix[1]
            out[opts.o_fix + 2] = wrap_angle(history[j, 2] + noise[f].fix[2])
        else:
            j = 0
            out[opts.o_fix] = history[0, 0]
            out[opts.o_fix + 1] = history[0, 1]
            out[opts.o_fix + 2] = wrap_angle(history[0, 2])
        out[opts.o_fix_age] = (k - j) * dt
    if opts.o_correction >= 0:
        for i in range(readings.shape[0]):
            out[opts.o_correction + i] = readings[i].correction


# ------------------------------------------------------------------------- rewards
@njit(cache=True)
def reward_terms(readings, slip_speed, plan_k, weights):
    """The reward's four terms (each <= 0) of one vehicle after a step:

    * ratio: ``-w.ratio * 100 * |q - (q.p) p / |p|^2| / max(|p|, 0.1 m)``;
    * tracking: ``-w.tracking * mean_i |q_i - p_i|``;
    * effort: ``-w.effort * mean_i a_i^2``;
    * slip: ``-w.slip * mean_i |s_i|``

    with ``q`` the encoder distances, ``p`` the planned distances (``plan_k``:
    the plan's sample at the step), ``a`` the action and ``s`` the true slip speeds
    (``slip_speed``, m/s).
    """
    n = readings.shape[0]
    pp = 0.0
    qp = 0.0
    for i in range(n):
        pp += plan_k[i].distance * plan_k[i].distance
        qp += readings[i].encoder * plan_k[i].distance
    pn = math.sqrt(pp)
    orth2 = 0.0
    track = 0.0
    effort = 0.0
    slip = 0.0
    for i in range(n):
        q = readings[i].encoder
        p = plan_k[i].distance
        o = q - qp / pp * p if pn > 0.0 else q
        orth2 += o * o
        track += abs(q - p)
        effort += readings[i].action * readings[i].action
        slip += slip_speed[i]
    return (
        -weights[0] * 100.0 * math.sqrt(orth2) / max(pn, RATIO_DISTANCE_FLOOR),
        -weights[1] * (track / n),
        -weights[2] * (effort / n),
        -weights[3] * (slip / n),
    )


# ---------------------------------------------------------------- the report's metric
@njit(cache=True)
def rotation_ratio(enc0, enc1, min_metres_per_click, goal):
    """(total encoder movement of wheel 1 over wheel 2, its error against ``goal`` in percent).

    NaN until wheel 2 has moved one click; the error is NaN when the goal is undefined.
    """
    if abs(enc1) < min_metres_per_click:
        return math.nan, math.nan
    ratio = enc0 / enc1
    if not math.isfinite(goal):
        return ratio, math.nan
    return ratio, 100.0 * (ratio - goal) / goal


@njit(cache=True)
def wheel_ratio_errors(readings, plan_k, min_metres_per_click, out):
    """Each wheel's movement relative to wheel 1, against the plan's, in percent (NaN before
    wheel 1 moves), into ``out``."""
    q0 = readings[0].encoder
    p0 = plan_k[0].distance
    ok = abs(q0) >= min_metres_per_click and abs(p0) > 1e-9
    for i in range(readings.shape[0]):
        out[i] = 100.0 * ((readings[i].encoder / q0) / (plan_k[i].distance / p0) - 1.0) if ok else math.nan


# ------------------------------------------------------------------------ one step
@njit(cache=True)
def _clip1(a):
    return 1.0 if a > 1.0 else (-1.0 if a < -1.0 else a)


@njit(cache=True)
def motor_driver_tick(wp, r, sp, rate, dt):
    """One tick of wheel ``r``'s Motor Driver (:mod:`hermies_env.motor_driver`) toward velocity
    target ``sp`` (m/s) at setpoint rate ``rate`` (m/s^2); returns the saturated torque, N m."""
    v_prev = r.v_set
    v_new = setpoint_step(v_prev, sp, rate, dt)
    if r.saturated * (v_new - r.encoder_velocity) > 0.0:
        r.d_set += r.encoder_velocity * dt  # saturated and pushing: keep the distance error
    else:
        r.d_set += 0.5 * (v_prev + v_new) * dt
    r.v_set = v_new
    cmd = motor_torque(
        wp.kp, wp.ki, wp.kff, v_new, r.d_set, (v_new - v_prev) / dt, r.encoder_velocity, r.encoder
    )
    lim = wp.torque_limit
    if cmd > lim:
        r.saturated = 1.0
        return lim
    if cmd < -lim:
        r.saturated = -1.0
        return -lim
    r.saturated = 0.0
    return cmd


@njit(cache=True)
def command(mode, action, active, wheel, episode, plan, readings, torque, target, dt, opts):
    """The commands of one control step: the motor torques ``torque`` (M, N), their fractions of
    the limits (``readings.action``) and the servos' targets ``target`` (M, N): each vehicle's plan
    steering at the end of the step, plus its steering correction.

    ``mode`` :data:`TORQUE`: ``action`` (M, N) are torque fractions, clipped to [-1, 1] (the
    motor saturates). :data:`MOTOR_DRIVER`: ``action`` (M, 2N), clipped to [-1, 1], holds per
    wheel the velocity target ``a_i * velocity_full_scale`` and then the setpoint rate
    ``(a_{N+i} + 1) / 2 * rate_full_scale``, which one tick of the Motor Driver turns into torques.

    With a steering correction (``opts.correction_max`` c > 0, a :data:`STEP_OPTIONS` record)
    the action has N more values ``a_{B+i}`` (B = N or 2N): wheel ``i``'s correction moves
    toward ``clip(a_{B+i}, -1, 1) c`` by at most ``opts.correction_rate * dt`` per tick and is
    added to its planned angle; the servo then aims at that sum (quantised, at its rate limit).
    """
    last = plan.shape[1] - 1
    n = readings.shape[1]
    base = n if mode == TORQUE else 2 * n
    c_max = opts.correction_max
    c_step = opts.correction_rate * dt
    for m in range(readings.shape[0]):
        if not active[m]:
            continue
        row = min(episode[m].k + 1, last)
        for i in range(n):
            wp = wheel[m, i]
            r = readings[m, i]
            if mode == TORQUE:
                a = _clip1(action[m, i])
                tq = a * wp.torque_limit
            else:
                sp = _clip1(action[m, i]) * wp.velocity_full_scale
                rate = 0.5 * (_clip1(action[m, n + i]) + 1.0) * wp.rate_full_scale
                tq = motor_driver_tick(wp, r, sp, rate, dt)
                a = tq / wp.torque_limit
            r.action = a
            torque[m, i] = tq
            if c_max > 0.0:
                d = _clip1(action[m, base + i]) * c_max - r.correction
                r.correction += c_step if d > c_step else (-c_step if d < -c_step else d)
            target[m, i] = plan[m, row, i].steering + r.correction


@njit(cache=True)
def finish_tick(wheel_state, wheel, body, ep, readings, torque, plan, history, dt, info, first, opts, noise):
    """After the physics of one Motor Driver tick: one vehicle's encoder readings, episode sums,
    pose history, gyro sample (with a gyro: summed over the env step, ``noise`` (R,)
    :data:`~hermies_env.sensors.SENSOR_NOISE`) and reward terms (summed into its info row over
    the env step; ``first``: the step's first tick) and its contact summary (``torque``: its
    commanded torques)."""
    n = readings.shape[0]
    ep.k += 1
    k = ep.k
    slip = info[I_WHEELS + W_SLIP * n : I_WHEELS + (W_SLIP + 1) * n]
    tsq = 0.0
    for i in range(n):
        st = wheel_state[i]
        r = readings[i]
        q = math.floor(st.angle * wheel[i].clicks_per_rad) * wheel[i].metres_per_click
        r.encoder_velocity = (q - r.encoder) / dt
        r.encoder = q
        force = math.hypot(st.force_x, st.force_y)
        slip[i] = math.hypot(st.slip_x, st.slip_y)
        info[I_WHEELS + W_DISTANCE * n + i] = q
        info[I_WHEELS + W_FORCE * n + i] = force
        info[I_WHEELS + W_LOAD * n + i] = wheel[i].normal_load
        info[I_WHEELS + W_UTILIZATION * n + i] = force / wheel[i].mu_n
        info[I_WHEELS + W_TORQUE * n + i] = torque[i]
        tsq += torque[i] * torque[i]
    ep.torque_sq += tsq
    pose = body.pose
    last = history[k - 1]
    ep.path_length += math.hypot(pose[0] - last[0], pose[1] - last[1])
    for j in range(3):
        history[k, j] = pose[j]
        info[I_POSE + j] = pose[j]
    if opts.o_gyro >= 0:
        g = gyro_sample((pose[2] - last[2]) / dt, noise[k], opts.gyro_lsb, opts.gyro_full_scale)
        ep.gyro_sum = g if first else ep.gyro_sum + g
    r0, r1, r2, r3 = reward_terms(readings, slip, plan[k], ep.weights)
    if first:
        info[I_TERMS] = r0
        info[I_TERMS + 1] = r1
        info[I_TERMS + 2] = r2
        info[I_TERMS + 3] = r3
    else:
        info[I_TERMS] += r0
        info[I_TERMS + 1] += r1
        info[I_TERMS + 2] += r2
        info[I_TERMS + 3] += r3


@njit(cache=True)
def finish_step(
    wheel_state, veh, body, ep, readings, plan, hold, dt, ground_truth, obs, info, opts, poses, history, noise
):  # fmt: skip
    """At the end of an env step: one vehicle's reward, metric, end flag and observation
    (its optional blocks by :func:`observe_options`)."""
    n = readings.shape[0]
    k = ep.k
    ep.steps += 1
    info[I_REWARD] = info[I_TERMS] + info[I_TERMS + 1] + info[I_TERMS + 2] + info[I_TERMS + 3]
    info[I_TIME] = k * dt
    info[I_RATIO], info[I_RATIO_ERROR] = rotation_ratio(
        readings[0].encoder, readings[1].encoder, ep.min_metres_per_click, ep.goal_ratio
    )
    if n > 2:
        wheel_ratio_errors(readings, plan[k], ep.min_metres_per_click, info[I_WHEELS + W_RATIO_ERROR * n :])
    info[I_TERMINATED] = 1.0 if k >= ep.n_steps else 0.0
    observe(
        readings, wheel_state, veh.steering_step, plan, k, ep.n_steps, hold, dt, body.pose, ground_truth, obs
    )
    observe_options(opts, readings, poses, history, noise, k, ep.n_steps, hold, dt, ep.gyro_sum / hold, obs)
    for i in range(n):
        readings[i].encoder_at_step = readings[i].encoder


@njit(cache=True)
def finish_ticks(
    active, wheel_state, wheel, body, episode, readings, torque, plan, history, dt, info, first, opts, noise
):  # fmt: skip
    """:func:`finish_tick` of every active vehicle."""
    for m in range(active.shape[0]):
        if active[m]:
            finish_tick(
                wheel_state[m], wheel[m], body[m], episode[m], readings[m], torque[m], plan[m], history[m],
                dt, info[m], first, opts, noise[m],
            )  # fmt: skip


@njit(cache=True)
def finish_steps(
    active, wheel_state, veh, body, episode, readings, plan, hold, dt, ground_truth, obs, info,
    opts, plan_pose, history, noise,
):  # fmt: skip
    """:func:`finish_step` of every active vehicle."""
    for m in range(active.shape[0]):
        if active[m]:
            finish_step(
                wheel_state[m], veh[m], body[m], episode[m], readings[m], plan[m], hold, dt, ground_truth,
                obs[m], info[m], opts, plan_pose[m], history[m], noise[m],
            )  # fmt: skip


@njit(cache=True)
def control_step(
    mode, action, held, active, handles, pointers, counts, state, out, records,
    wheel, caster, wheel_state, veh, scratch, body, caster_state,
    episode, readings, torque, target, plan, history, obs, info, dt, substeps, hold, latency, ground_truth,
    options, plan_pose, noise,
):  # fmt: skip
    """One env step of every active vehicle, in one call: ``hold`` Motor Driver ticks, each
    :func:`command`, ``substeps`` physics steps (:func:`~hermies_env._kernels.physics_period`)
    and :func:`finish_tick`; then :func:`finish_step`.

    ``options``: the (1,) :data:`STEP_OPTIONS` record; ``plan_pose`` (M, R) :data:`PLAN_POSE`;
    ``noise`` (M, R) :data:`~hermies_env.sensors.SENSOR_NOISE`.

    ``mode`` and ``action``: see :func:`command` (finite values; clipped there). The first
    ``latency`` ticks of the step still apply the previous step's action, ``held``, which
    then becomes ``action`` (a command takes ``latency`` ticks to arrive). The caller makes
    sure no active vehicle's plan ends within the step. Returns False if the physics'
    buffers went wrong (see ``physics_period``).
    """
    ok = True
    opts = options[0]
    for t in range(hold):
        command(
            mode, held if t < latency else action, active, wheel, episode, plan, readings, torque, target, dt,
            opts,
        )  # fmt: skip
        ok &= physics_period(
            handles, pointers, counts, state, out, records, active, torque, target,
            wheel, caster, wheel_state, veh, scratch, body, caster_state, dt / substeps, substeps,
        )  # fmt: skip
        finish_ticks(
            active, wheel_state, wheel, body, episode, readings, torque, plan, history, dt, info, t == 0,
            opts, noise,
        )  # fmt: skip
    finish_steps(
        active, wheel_state, veh, body, episode, readings, plan, hold, dt, ground_truth, obs, info,
        opts, plan_pose, history, noise,
    )  # fmt: skip
    for m in range(active.shape[0]):
        if active[m]:
            held[m, :] = action[m, :]
    return ok


def episode_metrics(
    ep: np.void, readings: np.ndarray, pose: np.ndarray, poses: np.ndarray, peak: np.ndarray
) -> dict[str, float]:
    """The summary of one vehicle's episode so far (complete once its plan has terminated).

    ``ep``: its :data:`EPISODE` record; ``readings``: its (N,) :data:`WHEEL_READINGS`;
    ``pose``: its current pose; ``poses``: its (R,) :data:`PLAN_POSE` table;
    ``peak``: its wheels' peak friction utilisation.

    * ``ratio_error_pct``: the rotation-ratio error (:func:`rotation_ratio`);
    * ``rotation_error_pct``: the true rotation about the planned centre (or the
      true path length, for a plan whose progress is a distance) against the plan so far;
    * ``final_position_error_m``: distance of the reference point from its planned position;
    * ``peak_friction_utilization``: the largest ``|F| / (mu N)`` of any wheel;
    * ``rms_torque``: RMS commanded torque over steps and wheels, N m.
    """
    k = int(ep["k"])
    row = min(k, int(ep["n_steps"]))
    planned_end = poses["pose"][row]
    if ep["rotation"]:
        planned = float(planned_end[2])
        achieved = float(pose[2] - ep["start_yaw"])
    else:
        planned = float(poses["path"][row])
        achieved = float(ep["path_length"])
    progress = 100.0 * (achieved - planned) / planned if abs(planned) > 1e-9 else math.nan
    enc = readings["encoder"]
    _, ratio_err = rotation_ratio(enc[0], enc[1], float(ep["min_metres_per_click"]), float(ep["goal_ratio"]))
    return {
        "ratio_error_pct": float(ratio_err),
        "rotation_error_pct": progress,
        "final_position_error_m": float(math.hypot(pose[0] - planned_end[0], pose[1] - planned_end[1])),
        "peak_friction_utilization": float(peak.max()),
        "rms_torque": math.sqrt(float(ep["torque_sq"]) / (max(k, 1) * enc.shape[0])),
    }
