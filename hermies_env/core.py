"""The step of ``M`` vehicles, written once: readings, observation, reward terms, info and metrics.

Pure functions on arrays with a leading ``M`` axis (compiled by Numba). The
single env is the batch of one and the vector env the batch of many; both run
:func:`control_step` (or :func:`control_chunks`, the same :func:`vehicle_step` of
each vehicle shared among threads: :mod:`hermies_env.threads`) and build their infos
from the arrays it writes (:func:`build_infos`). The functions per vehicle are the
definitions:

* :func:`read_encoders`: whole encoder clicks times the *nominal* metres per click;
* :func:`observe` and :func:`observe_options`: the built-in blocks of
  :mod:`hermies_env.observation`, at the offsets of the env's layout;
* :func:`reward_terms`: the four built-in terms of :data:`hermies_env.rewards.REWARD_TABLE`;
* :func:`rotation_ratio` and :func:`wheel_ratio_errors`: the report's metric;
* :func:`episode_metrics`: the episode's summary.

:func:`control_step` takes three records built by the
:class:`~hermies_env.simulation.Simulation`: :class:`Physics` (the fleet's arrays),
:class:`Episodes` (the episode arrays below) and the (1,) :data:`STEP_OPTIONS` (what
the env's configuration switches on, shared by all vehicles). The episode state is
:data:`EPISODE` (M,) (step count, plan constants, running sums, reward weights),
:data:`WHEEL_READINGS` (M, N) (each wheel's last command, steering correction and
encoder readings) and the plans as padded tables of :data:`PLAN_SAMPLE` (M, R, N) and
:data:`PLAN_POSE` (M, R), with the driven poses in ``history`` (M, R, 3) and the
sensors' noise in a table of :data:`~hermies_env.sensors.SENSOR_NOISE` (M, R). Each
step's info values go into one float row per vehicle, its slots named by
:func:`info_slices`; the reward and the end flag into arrays of their own.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from hermies_env._kernels import claim, physics_vehicle, quantize
from hermies_env.config import ACTION_MODES, EnvConfig
from hermies_env.motor_driver import motor_torque, setpoint_step
from hermies_env.observation import BUILTIN_BLOCKS
from hermies_env.rewards import BUILTIN_TERMS, RATIO_DISTANCE_FLOOR, REWARD_TABLE
from hermies_env.sensors import gyro_sample, wrap_angle

__all__ = [
    "ACTION_MODES",
    "MOTOR_DRIVER",
    "TORQUE",
    "Episodes",
    "Physics",
    "control_chunks",
    "control_step",
    "vehicle_step",
]

TORQUE, MOTOR_DRIVER = range(len(ACTION_MODES))
#: The built-in reward terms' info keys, in the order of ``EPISODE["weights"]``.
REWARD_TERMS = tuple(REWARD_TABLE[name].info_key for name in BUILTIN_TERMS)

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
        ("weights", np.float64, (len(BUILTIN_TERMS),)),  # the built-in terms' weights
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

#: What the env's configuration switches on, shared by every vehicle of a simulation (one
#: record): the action mode and periods, the gyro's quantisation, the pose fix's timing, the
#: steering correction's limits and ``o_<block>``, the offset of every built-in observation
#: block (-1: absent), from the :class:`~hermies_env.observation.ObservationLayout`.
STEP_OPTIONS = np.dtype(
    [
        ("mode", np.int64),  # TORQUE or MOTOR_DRIVER
        ("dt", np.float64),  # control period, s
        ("substeps", np.int64),  # physics steps per control period
        ("hold", np.int64),  # control periods per env step
        ("latency", np.int64),  # control periods before an action takes effect
        ("gyro_lsb", np.float64),  # rad/s, 0: no quantisation
        ("gyro_full_scale", np.float64),  # rad/s
        ("fix_period", np.int64),  # control periods between pose fixes (0: no fix)
        ("fix_latency", np.int64),  # control periods from a fix's measurement to its arrival
        ("correction_max", np.float64),  # largest steering correction, rad (0: none)
        ("correction_rate", np.float64),  # the correction's rate limit, rad/s
        ("setpoint_plan", np.int64),  # 1: the velocity target is measured from the plan's (0: from zero)
        *[(f"o_{name}", np.int64) for name in BUILTIN_BLOCKS],
    ],
    align=True,
)


def step_options(config: EnvConfig) -> np.ndarray:
    """The (1,) :data:`STEP_OPTIONS` record of a simulation of ``config``."""
    opts = np.zeros(1, STEP_OPTIONS)
    o = opts[0]
    o["mode"] = config.mode
    o["dt"] = config.dt
    o["substeps"] = config.substeps
    o["hold"] = config.hold
    o["latency"] = config.latency_ticks
    o["setpoint_plan"] = config.setpoint_reference == "plan"
    sensors = config.sensors
    if sensors.gyro is not None:
        o["gyro_lsb"] = sensors.gyro.lsb
        o["gyro_full_scale"] = sensors.gyro.full_scale
    o["fix_period"] = sensors.fix_period
    o["fix_latency"] = sensors.fix_latency
    if config.steering_correction is not None:
        o["correction_max"] = config.steering_correction
        o["correction_rate"] = config.steering_correction_rate
    for name in BUILTIN_BLOCKS:
        o[f"o_{name}"] = config.layout.offset(name)
    return opts


class Physics(NamedTuple):
    """The fleet's arrays (:class:`~hermies_env.fleet.Fleet`) and its Chipmunk link, as the step reads them."""

    handles: np.ndarray
    pointers: np.ndarray
    counts: np.ndarray
    state: np.ndarray
    out: np.ndarray
    records: np.ndarray
    wheel: np.ndarray
    caster: np.ndarray
    wheel_state: np.ndarray
    vehicle: np.ndarray
    scratch: np.ndarray
    body: np.ndarray
    caster_state: np.ndarray
    caster_scratch: np.ndarray


class Episodes(NamedTuple):
    """The episode arrays of a :class:`~hermies_env.simulation.Simulation` (one row per vehicle)."""

    episode: np.ndarray  # (M,) EPISODE
    readings: np.ndarray  # (M, N) WHEEL_READINGS
    torque: np.ndarray  # (M, N) the last tick's commanded torques, N m
    target: np.ndarray  # (M, N) the last tick's steering targets, rad
    plan: np.ndarray  # (M, R, N) PLAN_SAMPLE
    plan_pose: np.ndarray  # (M, R) PLAN_POSE
    history: np.ndarray  # (M, R, 3) the pose after each tick
    noise: np.ndarray  # (M, R) SENSOR_NOISE
    obs: np.ndarray  # (M, D) float32 observations
    info: np.ndarray  # (M, I) info rows
    reward: np.ndarray  # (M,) the last step's reward
    terminated: np.ndarray  # (M,) bool, the plan ended with the last step
    held: np.ndarray  # (M, A) the last step's action


# --- the per-step info of one vehicle: one float row -------------------------------------
#: Scalar slots of an info row: the names are the info keys.
INFO_SCALARS = ("time", "rotation_ratio", "ratio_error_pct", *REWARD_TERMS)
I_TIME, I_RATIO, I_RATIO_ERROR, I_TERMS = range(4)
#: Then the pose (x, y, yaw), then one block of N values per name of :data:`INFO_WHEEL_BLOCKS`,
#: then one slot per registered reward term switched on.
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


def info_size(n_wheels: int, n_terms: int = 0) -> int:
    """Length of an info row of a vehicle with ``n_wheels`` drive wheels and ``n_terms`` registered terms."""
    return I_WHEELS + len(INFO_WHEEL_BLOCKS) * n_wheels + n_terms


def info_slices(n_wheels: int, terms: tuple[str, ...] = ()) -> dict[str, int | slice]:
    """Info key -> its slot (an int, for a scalar) or slice in an info row, in the order the envs
    report them (``wheel_ratio_error_pct`` only for more than two wheels; ``terms``: the
    registered reward terms switched on, after the built-in ones)."""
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
    for j, key in enumerate(REWARD_TERMS):
        out[key] = I_TERMS + j
    for j, name in enumerate(terms):
        out[REWARD_TABLE[name].info_key] = info_size(n) + j
    if n > 2:
        out["wheel_ratio_error_pct"] = block(W_RATIO_ERROR)
    return out


def info_spec(slices: dict[str, int | slice]) -> tuple[tuple[str, int | slice, bool], ...]:
    """``(key, slot, is_scalar)`` of every info key of ``slices``, in order (what :func:`build_infos` reads)."""
    return tuple((key, sl, isinstance(sl, int)) for key, sl in slices.items())


def build_infos(rows: np.ndarray, spec: tuple[tuple[str, int | slice, bool], ...]) -> list[dict[str, Any]]:
    """The info dicts of info ``rows`` (S, I), keys in the order of ``spec`` (:func:`info_spec`): the
    one builder of the single env's and the vector env's per-vehicle infos. The arrays are views
    of one copy of ``rows``, not of the simulation's."""
    rows = rows.copy()
    values = rows.tolist()
    if len(values) == 1:  # the single env's case, every step
        row, v = rows[0], values[0]
        return [{key: v[sl] if scalar else row[sl] for key, sl, scalar in spec}]
    return [{key: v[sl] if scalar else row[sl] for key, sl, scalar in spec} for row, v in zip(rows, values)]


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


# ------------------------------------------------------------------------ readings
@njit(cache=True)
def read_encoders(wheel_state, wheel, out):
    """Encoder wheel distances of one vehicle, m: whole clicks times the nominal metres per click."""
    for i in range(out.shape[0]):
        out[i] = math.floor(wheel_state[i].angle * wheel[i].clicks_per_rad) * wheel[i].metres_per_click


# --------------------------------------------------------------------- observation
@njit(cache=True)
def observe(opts, readings, wheel_state, steering_step, plan, k, n_steps, pose, out):
    """The always-present and ground-truth blocks of one vehicle's observation at tick ``k``
    (:mod:`hermies_env.observation`, at the offsets ``o_<block>`` of ``opts``, a
    :data:`STEP_OPTIONS` record), for env steps of ``opts.hold`` ticks of ``opts.dt`` seconds.

    ``readings`` (N,) :data:`WHEEL_READINGS`, ``plan`` (R, N) :data:`PLAN_SAMPLE`. The encoder
    velocity is the click difference over the last env step; the plan's targets are those
    for the end of the next step, its rates the mean rates over it (for ``hold = 1``: the
    plan's own rates over the next tick).
    """
    n = readings.shape[0]
    hold, dt = opts.hold, opts.dt
    nxt = min(k + hold, n_steps)
    for i in range(n):
        out[opts.o_encoder_distance + i] = readings[i].encoder
        out[opts.o_encoder_velocity + i] = (
            readings[i].encoder_velocity
            if hold == 1
            else (readings[i].encoder - readings[i].encoder_at_step) / (hold * dt)
        )
        out[opts.o_steering_measured + i] = quantize(wheel_state[i].servo, steering_step)
        out[opts.o_plan_velocity + i] = plan[nxt, i].velocity
        out[opts.o_plan_distance + i] = plan[nxt, i].distance
        out[opts.o_plan_steering + i] = plan[nxt, i].steering
        if hold == 1:
            out[opts.o_plan_acceleration + i] = plan[k, i].acceleration
            out[opts.o_plan_steering_rate + i] = plan[k, i].steering_rate
        else:
            out[opts.o_plan_acceleration + i] = (plan[nxt, i].velocity - plan[k, i].velocity) / (hold * dt)
            out[opts.o_plan_steering_rate + i] = (plan[nxt, i].steering - plan[k, i].steering) / (hold * dt)
    out[opts.o_phase] = k / n_steps
    if opts.o_true_pose >= 0:
        for j in range(3):
            out[opts.o_true_pose + j] = pose[j]
        for i in range(n):
            out[opts.o_true_ground_speed + i] = wheel_state[i].ground_speed


@njit(cache=True)
def observe_options(opts, readings, poses, history, noise, k, n_steps, gyro, out):
    """The sensors' and the steering correction's blocks of one vehicle's observation at tick ``k``
    (:mod:`hermies_env.observation`, at the offsets of ``opts``, a :data:`STEP_OPTIONS` record):

    * ``gyro_rate``: ``gyro``, the step's mean gyro sample (rad/s);
    * ``plan_pose``: the plan's pose for the end of the next step (``poses`` (R,) :data:`PLAN_POSE`);
    * ``pose_fix``, ``pose_fix_age``: fix ``f = (k - L) // P`` (P, L: the fix's period and
      latency in ticks), measured at tick ``j = f P``: the true pose ``history[j]`` plus the
      noise ``noise[f].fix`` (yaw wrapped), and its age ``(k - j) dt``; before the first
      fix has arrived (``k < P + L``), the start pose ``history[0]`` and ``k dt``;
    * ``steering_correction``: each wheel's correction (rad).
    """
    if opts.o_gyro_rate >= 0:
        out[opts.o_gyro_rate] = gyro
    if opts.o_plan_pose >= 0:
        nxt = min(k + opts.hold, n_steps)
        for j in range(3):
            out[opts.o_plan_pose + j] = poses[nxt].pose[j]
    o_fix = opts.o_pose_fix
    if o_fix >= 0:
        p = opts.fix_period
        if k >= p + opts.fix_latency:
            f = (k - opts.fix_latency) // p
            j = f * p
            out[o_fix] = history[j, 0] + noise[f].fix[0]
            out[o_fix + 1] = history[j, 1] + noise[f].fix[1]
            out[o_fix + 2] = wrap_angle(history[j, 2] + noise[f].fix[2])
        else:
            j = 0
            out[o_fix] = history[0, 0]
            out[o_fix + 1] = history[0, 1]
            out[o_fix + 2] = wrap_angle(history[0, 2])
        out[opts.o_pose_fix_age] = (k - j) * opts.dt
    if opts.o_steering_correction >= 0:
        for i in range(readings.shape[0]):
            out[opts.o_steering_correction + i] = readings[i].correction


# ------------------------------------------------------------------------- rewards
@njit(cache=True)
def reward_terms(readings, slip_speed, plan_k, weights):
    """The reward's four built-in terms (each <= 0) of one vehicle after a tick
    (:data:`hermies_env.rewards.REWARD_TABLE`; their ``fn`` is this in numpy):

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
def command(action, m, wheel, e, opts, t):
    """Vehicle ``m``'s commands of tick ``t`` of its step: its motor torques ``e.torque[m]`` (N,),
    their fractions of the limits (``e.readings[m].action``) and its servos' targets
    ``e.target[m]`` (N,): its plan's steering at the end of the tick, plus its steering
    correction (``e``: :class:`Episodes`).

    ``opts.mode`` :data:`TORQUE`: ``action`` (M, N) are torque fractions, clipped to [-1, 1] (the
    motor saturates). :data:`MOTOR_DRIVER`: ``action`` (M, 2N), clipped to [-1, 1], holds per
    wheel the velocity target ``a_i * velocity_full_scale`` and then the setpoint rate
    ``(a_{N+i} + 1) / 2 * rate_full_scale``, which one tick of the Motor Driver turns into torques.
    With ``opts.setpoint_plan`` the velocity target is ``v_i + a_i * velocity_full_scale``,
    clipped to +-``velocity_full_scale``, where ``v_i`` is the plan's velocity for the end of the
    step (the row the observation's ``plan_velocity`` showed: ``min(k0 + hold, n_steps)`` for the
    step that began at tick ``k0``).

    With a steering correction (``opts.correction_max`` c > 0, a :data:`STEP_OPTIONS` record)
    the action has N more values ``a_{B+i}`` (B = N or 2N): wheel ``i``'s correction moves
    toward ``clip(a_{B+i}, -1, 1) c`` by at most ``opts.correction_rate * dt`` per tick and is
    added to its planned angle; the servo then aims at that sum (quantised, at its rate limit).
    """
    mode, dt = opts.mode, opts.dt
    plan, readings, torque, target = e.plan, e.readings, e.torque, e.target
    last = plan.shape[1] - 1
    n = readings.shape[1]
    base = n if mode == TORQUE else 2 * n
    c_max = opts.correction_max
    c_step = opts.correction_rate * dt
    ep = e.episode[m]
    row = min(ep.k + 1, last)
    end = min(ep.k - t + opts.hold, ep.n_steps) if opts.setpoint_plan else 0
    for i in range(n):
        wp = wheel[m, i]
        r = readings[m, i]
        if mode == TORQUE:
            a = _clip1(action[m, i])
            tq = a * wp.torque_limit
        else:
            sp = _clip1(action[m, i]) * wp.velocity_full_scale
            if opts.setpoint_plan:
                sp = min(max(plan[m, end, i].velocity + sp, -wp.velocity_full_scale), wp.velocity_full_scale)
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
def contact_info(wheel_state, wheel, torque, info):
    """One vehicle's contact summary into its info row: slip speeds, tyre forces, normal loads,
    friction utilisation and torques (``torque``: its commanded torques); returns the sum of the
    squared torques."""
    n = wheel_state.shape[0]
    tsq = 0.0
    for i in range(n):
        st = wheel_state[i]
        force = math.hypot(st.force_x, st.force_y)
        info[I_WHEELS + W_SLIP * n + i] = math.hypot(st.slip_x, st.slip_y)
        info[I_WHEELS + W_FORCE * n + i] = force
        info[I_WHEELS + W_LOAD * n + i] = wheel[i].normal_load
        info[I_WHEELS + W_UTILIZATION * n + i] = force / wheel[i].mu_n
        info[I_WHEELS + W_TORQUE * n + i] = torque[i]
        tsq += torque[i] * torque[i]
    return tsq


@njit(cache=True)
def finish_tick(wheel_state, wheel, body, ep, readings, torque, plan, history, info, first, opts, noise):
    """After the physics of one Motor Driver tick: one vehicle's encoder readings, episode sums,
    pose history, gyro sample (with a gyro: summed over the env step, ``noise`` (R,)
    :data:`~hermies_env.sensors.SENSOR_NOISE`) and reward terms (summed into its info row over
    the env step; ``first``: the step's first tick) and its contact summary (``torque``: its
    commanded torques)."""
    n = readings.shape[0]
    dt = opts.dt
    ep.k += 1
    k = ep.k
    for i in range(n):
        r = readings[i]
        q = math.floor(wheel_state[i].angle * wheel[i].clicks_per_rad) * wheel[i].metres_per_click
        r.encoder_velocity = (q - r.encoder) / dt
        r.encoder = q
        info[I_WHEELS + W_DISTANCE * n + i] = q
    ep.torque_sq += contact_info(wheel_state, wheel, torque, info)
    pose = body.pose
    last = history[k - 1]
    ep.path_length += math.hypot(pose[0] - last[0], pose[1] - last[1])
    for j in range(3):
        history[k, j] = pose[j]
        info[I_POSE + j] = pose[j]
    if opts.o_gyro_rate >= 0:
        g = gyro_sample((pose[2] - last[2]) / dt, noise[k], opts.gyro_lsb, opts.gyro_full_scale)
        ep.gyro_sum = g if first else ep.gyro_sum + g
    slip = info[I_WHEELS + W_SLIP * n : I_WHEELS + (W_SLIP + 1) * n]
    terms = reward_terms(readings, slip, plan[k], ep.weights)
    for j in range(len(terms)):
        info[I_TERMS + j] = terms[j] if first else info[I_TERMS + j] + terms[j]


@njit(cache=True)
def info_metric(ep, readings, plan_k, info):
    """One vehicle's rotation-ratio slots (and, past two wheels, its wheel ratio errors)."""
    n = readings.shape[0]
    info[I_RATIO], info[I_RATIO_ERROR] = rotation_ratio(
        readings[0].encoder, readings[1].encoder, ep.min_metres_per_click, ep.goal_ratio
    )
    if n > 2:
        wheel_ratio_errors(readings, plan_k, ep.min_metres_per_click, info[I_WHEELS + W_RATIO_ERROR * n :])


@njit(cache=True)
def finish_step(p, e, m, opts):
    """At the end of an env step: vehicle ``m``'s reward, metric, end flag and observation
    (``p``: :class:`Physics`, ``e``: :class:`Episodes`)."""
    ep, readings, info = e.episode[m], e.readings[m], e.info[m]
    k = ep.k
    ep.steps += 1
    reward = info[I_TERMS]
    for j in range(1, len(ep.weights)):
        reward += info[I_TERMS + j]
    e.reward[m] = reward
    info_metric(ep, readings, e.plan[m, k], info)
    info[I_TIME] = k * opts.dt
    e.terminated[m] = k >= ep.n_steps
    observe(
        opts, readings, p.wheel_state[m], p.vehicle[m].steering_step, e.plan[m], k, ep.n_steps, p.body[m].pose,
        e.obs[m],
    )  # fmt: skip
    observe_options(
        opts,
        readings,
        e.plan_pose[m],
        e.history[m],
        e.noise[m],
        k,
        ep.n_steps,
        ep.gyro_sum / opts.hold,
        e.obs[m],
    )
    for i in range(readings.shape[0]):
        readings[i].encoder_at_step = readings[i].encoder


@njit(cache=True)
def reset_vehicle(p, e, m, options, gyro):
    """Vehicle ``m``'s observation and info row at its reset (tick 0; ``gyro``: the gyro's sample
    at rest): the state at the reset, reward terms 0."""
    opts = options[0]
    ep, readings, info = e.episode[m], e.readings[m], e.info[m]
    info[:] = 0.0
    info_metric(ep, readings, e.plan[m, 0], info)
    contact_info(p.wheel_state[m], p.wheel[m], e.torque[m], info)
    pose = p.body[m].pose
    for j in range(3):
        info[I_POSE + j] = pose[j]
    observe(
        opts, readings, p.wheel_state[m], p.vehicle[m].steering_step, e.plan[m], 0, ep.n_steps, pose, e.obs[m]
    )
    observe_options(opts, readings, e.plan_pose[m], e.history[m], e.noise[m], 0, ep.n_steps, gyro, e.obs[m])


@njit(cache=True)
def vehicle_step(action, m, p, e, opts):
    """One env step of vehicle ``m``: ``hold`` Motor Driver ticks, each :func:`command`,
    ``substeps`` physics steps (:func:`~hermies_env._kernels.physics_vehicle`) and
    :func:`finish_tick`; then :func:`finish_step`.

    It reads and writes row ``m`` of every array and vehicle ``m``'s Chipmunk space only (the
    handles and ``opts`` are read-only), so different vehicles may step on different threads
    and give the numbers they give one after another, bit for bit. Returns False if the
    physics' buffers went wrong.
    """
    ok = True
    substeps = opts.substeps
    held = e.held
    for t in range(opts.hold):
        command(held if t < opts.latency else action, m, p.wheel, e, opts, t)
        ok &= physics_vehicle(
            m, p.handles, p.pointers, p.counts, p.state, p.out, p.records, e.torque, e.target,
            p.wheel, p.caster, p.wheel_state, p.vehicle, p.scratch, p.body, p.caster_state,
            p.caster_scratch, opts.dt / substeps, substeps,
        )  # fmt: skip
        finish_tick(
            p.wheel_state[m], p.wheel[m], p.body[m], e.episode[m], e.readings[m], e.torque[m],
            e.plan[m], e.history[m], e.info[m], t == 0, opts, e.noise[m],
        )  # fmt: skip
    finish_step(p, e, m, opts)
    held[m, :] = action[m, :]
    return ok


@njit(cache=True)
def control_step(action, active, p, e, options):
    """One env step of every active vehicle, in one call: :func:`vehicle_step` of each in turn.

    ``p``: :class:`Physics`; ``e``: :class:`Episodes`; ``options``: the (1,)
    :data:`STEP_OPTIONS` record. ``action``: see :func:`command` (finite values; clipped
    there). The first ``latency`` ticks of the step still apply the previous step's action,
    ``e.held``, which then becomes ``action`` (a command takes ``latency`` ticks to arrive).
    The caller makes sure no active vehicle's plan ends within the step. Returns False if
    the physics' buffers went wrong (see :func:`~hermies_env._kernels.physics_vehicle`).
    """
    ok = True
    opts = options[0]
    for m in range(active.shape[0]):
        if active[m]:
            ok &= vehicle_step(action, m, p, e, opts)
    return ok


@njit(cache=True, nogil=True)
def control_chunks(action, active, p, e, options, counter, chunk):
    """:func:`control_step` of the vehicles this thread claims, without the GIL: it takes ranges
    of ``chunk`` vehicles from the shared ``counter`` (an int64 array, its first element 0 when
    the threads start: :func:`~hermies_env._kernels.claim`) until none is left. Threads that
    share a counter step every active vehicle once between them, each vehicle on one thread
    (:func:`vehicle_step`), so the results are those of :func:`control_step` whatever thread
    takes which range. Returns False if the physics' buffers went wrong."""
    ok = True
    opts = options[0]
    n = active.shape[0]
    while True:
        lo = claim(counter, chunk)
        if lo >= n:
            return ok
        for m in range(lo, min(lo + chunk, n)):
            if active[m]:
                ok &= vehicle_step(action, m, p, e, opts)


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
