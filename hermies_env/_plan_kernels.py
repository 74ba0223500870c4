"""Compiled expansion of planned motions: the loops behind :mod:`hermies_env.tasks`.

An episode's plan is a few thousand samples; expanded with NumPy, a random task cost about a
millisecond at every reset, most of it in the many array operations of short arrays. These
loops do the same arithmetic, operation for operation and in the same order (the same
``sin``/``cos`` of the C library NumPy calls, once per distinct angle of a run of equal ones;
the running sums of ``numpy.cumsum``), so the plans are the ones the NumPy expressions in
their docstrings give, bit for bit (``tests/test_hotpath.py`` holds the recorded plans' hashes).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _clip(x, lo, hi):
    """``numpy.clip(x, lo, hi)`` of one number: ``min(max(x, lo), hi)`` taking the second of two
    equal values, as NumPy's does (so the signs of zeros are NumPy's)."""
    x = x if x > lo else lo
    return x if x < hi else hi


@njit(cache=True, inline="always")
def _same(a, b):
    """``a`` and ``b`` the same number, sign of zero included (so a function of them is too)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@njit(cache=True)
def ramp_segments(v0, th0, speeds, steering, counts, accel, rate, dt, vel, steer):
    """Fill ``vel`` and ``steer`` (1 + sum(counts), N) with the rate-limited approach to each
    segment's targets (:func:`hermies_env.tasks.from_segments`). Row 0 is ``v0``, ``th0``;
    segment ``j`` (``speeds[j]``, ``steering[j]``, ``counts[j]`` ticks) then holds per tick
    ``k = 1..counts[j]``::

        a = accel * dv / dv.max()   (dv = |target_v - v|; accel everywhere if dv is 0)
        vel = v + clip(target_v - v, -a * dt * k, a * dt * k)
        steer = th + clip(target_th - th, -rate * dt * k, rate * dt * k)
    """
    n = v0.shape[0]
    v = v0.copy()
    th = th0.copy()
    a = np.empty(n)
    vel[0] = v
    steer[0] = th
    row = 1
    for j in range(counts.shape[0]):
        dv_max = 0.0
        for i in range(n):
            dv_max = max(dv_max, abs(speeds[j, i] - v[i]))
        for i in range(n):
            a[i] = accel * abs(speeds[j, i] - v[i]) / dv_max if dv_max > 0 else accel
        lo_rate = -rate * dt
        hi_rate = rate * dt
        for k in range(1, counts[j] + 1):
            fk = float(k)
            for i in range(n):
                vel[row, i] = v[i] + _clip(speeds[j, i] - v[i], -a[i] * dt * fk, a[i] * dt * fk)
                steer[row, i] = th[i] + _clip(steering[j, i] - th[i], lo_rate * fk, hi_rate * fk)
            row += 1
        if counts[j] > 0:
            v[:] = vel[row - 1]
            th[:] = steer[row - 1]


@njit(cache=True)
def plan_rates(velocity, steering, dt, distance, acceleration, steering_rate, vec):
    """The integrals, rates and interval-mean wheel velocity vectors of a plan
    (:func:`hermies_env.tasks._finish`), into the zeroed ``distance``, ``acceleration``,
    ``steering_rate`` (T+1, N) and ``vec`` (T, 2N)::

        distance[1:] = cumsum(0.5 * (velocity[1:] + velocity[:-1]) * dt, axis=0)
        acceleration[:-1] = diff(velocity, axis=0) / dt   (steering_rate likewise)
        ang, v = 0.5 * (steering[1:] + steering[:-1]), 0.5 * (velocity[1:] + velocity[:-1])
        vec = stack([v * cos(ang), v * sin(ang)], axis=-1).reshape(T, 2N)
    """
    t, n = velocity.shape[0] - 1, velocity.shape[1]
    for i in range(n):
        total = 0.0
        last, cos_a, sin_a = math.nan, 1.0, 0.0  # a held steering angle's cos and sin, once
        for k in range(t):
            mean_v = 0.5 * (velocity[k + 1, i] + velocity[k, i])
            total = mean_v * dt if k == 0 else total + mean_v * dt
            distance[k + 1, i] = total
            acceleration[k, i] = (velocity[k + 1, i] - velocity[k, i]) / dt
            steering_rate[k, i] = (steering[k + 1, i] - steering[k, i]) / dt
            ang = 0.5 * (steering[k + 1, i] + steering[k, i])
            if not _same(ang, last):
                last, cos_a, sin_a = ang, math.cos(ang), math.sin(ang)
            vec[k, 2 * i] = mean_v * cos_a
            vec[k, 2 * i + 1] = mean_v * sin_a


@njit(cache=True)
def integrate_pose(twists, dt, pose):
    """Integrate body twists (T, 3) held over each interval into the zeroed ``pose`` (T+1, 3)
    (exact SE(2) arcs: :func:`hermies_env.tasks._integrate_pose`)."""
    x = y = yaw = 0.0
    last, sa, ca = math.nan, 0.0, 1.0  # a held turn rate's sin and cos, once
    for k in range(twists.shape[0]):
        vx, vy, w = twists[k, 0], twists[k, 1], twists[k, 2]
        th = w * dt
        if abs(th) < 1e-12:
            dx, dy = vx * dt, vy * dt
        else:
            if not _same(th, last):
                last, sa, ca = th, math.sin(th), math.cos(th)
            dx = (sa * vx - (1 - ca) * vy) / w
            dy = ((1 - ca) * vx + sa * vy) / w
        c, s = math.cos(yaw), math.sin(yaw)
        x = c * dx - s * dy if k == 0 else x + (c * dx - s * dy)
        y = s * dx + c * dy if k == 0 else y + (s * dx + c * dy)
        yaw = th if k == 0 else yaw + th
        pose[k + 1, 0] = x
        pose[k + 1, 1] = y
        pose[k + 1, 2] = yaw


@njit(cache=True)
def load_plan(velocity, distance, steering, acceleration, steering_rate, pose, samples, poses):
    """Write a plan's (T+1, N) tables and (T+1, 3) poses into one vehicle's padded tables
    ``samples`` (R, N) :data:`~hermies_env.core.PLAN_SAMPLE` and ``poses`` (R,)
    :data:`~hermies_env.core.PLAN_POSE`: rows
    past its end repeat its last sample; ``path`` is
    ``cumsum(hypot(*diff(pose[:, :2], axis=0).T))`` after a 0."""
    t = velocity.shape[0]
    for k in range(samples.shape[0]):
        src = min(k, t - 1)
        for i in range(samples.shape[1]):
            s = samples[k, i]
            s.velocity = velocity[src, i]
            s.distance = distance[src, i]
            s.steering = steering[src, i]
            s.acceleration = acceleration[src, i]
            s.steering_rate = steering_rate[src, i]
    path = 0.0
    for k in range(poses.shape[0]):
        src = min(k, t - 1)
        p = poses[k]
        for j in range(3):
            p.pose[j] = pose[src, j]
        if 0 < k < t:
            step = math.hypot(pose[k, 0] - pose[k - 1, 0], pose[k, 1] - pose[k - 1, 1])
            path = step if k == 1 else path + step
        p.path = path if k > 0 else 0.0


@njit(cache=True, inline="always")
def _sign(x):
    """``numpy.sign`` of one number (0.0 for either zero)."""
    if x > 0:
        return 1.0
    if x < 0:
        return -1.0
    return 0.0 if x == 0 else x


@njit(cache=True, inline="always")
def _steering_of(vx, vy):
    """:func:`hermies_env.tasks._steering_from_velocity` of one wheel velocity vector."""
    ang = math.atan2(vy, vx)
    speed = math.hypot(vx, vy)
    flip = (ang > math.pi / 2 + 1e-12) or (ang <= -math.pi / 2 + 1e-12)
    if flip:
        ang = ang - _sign(ang) * math.pi
    if ang <= -math.pi / 2 + 1e-12:
        ang = ang + math.pi
    return ang, (-speed if flip else speed)


@njit(cache=True)
def path_samples(times, speed_profile, curvature, crab, pos, steer0, rate, dt, velocity, steering):
    """The samples of :func:`hermies_env.tasks.moving_icr_path` into ``velocity`` and ``steering``
    (T+1, N); returns the largest steering change between samples before the servos' initial
    ramp is written. ``times`` = (t_steer, t_ramp, t_cruise), ``speed_profile`` = (v_ref,
    a_ref), ``curvature`` = (k0, k1, denominator of the curvature's fraction), ``crab`` =
    (cos, sin) of the crab angle. With ``t = k dt``, ``tm = t - t_steer``::

        s = clip(minimum(tm, t_ramp), 0, None) * a_ref, or after the cruise
            clip(v_ref - (tm - t_ramp - t_cruise) * a_ref, 0, None)
        kappa = k0 + (k1 - k0) * clip((tm - t_ramp) / denominator, 0, 1)
        steering, sign = steering of the wheel directions of the twist (cos, sin, kappa)
        velocity = sign(sign) * |wheel velocity of the twist s * (cos, sin, kappa)|
        before the motion (tm < 0): steering = sign(steer0) * minimum(|steer0|, t * rate)
    """
    t_steer, t_ramp, t_cruise = times[0], times[1], times[2]
    v_ref, a_ref = speed_profile[0], speed_profile[1]
    k0, k1, denom = curvature[0], curvature[1], curvature[2]
    c, sn = crab[0], crab[1]
    end = t_ramp + t_cruise
    dk = k1 - k0
    jump = 0.0
    for k in range(velocity.shape[0]):
        t = float(k) * dt
        tm = t - t_steer
        lo = tm if tm <= t_ramp else t_ramp  # numpy.minimum
        s = (lo if lo >= 0 else 0.0) * a_ref
        if tm > end:
            after = v_ref - (tm - t_ramp - t_cruise) * a_ref
            s = after if after >= 0 else 0.0
        kappa = k0 + dk * _clip((tm - t_ramp) / denom, 0.0, 1.0)
        vx, vy, w = s * c, s * sn, s * kappa
        for i in range(pos.shape[0]):
            ang, sgn = _steering_of(c - kappa * pos[i, 1], sn + kappa * pos[i, 0])
            steering[k, i] = ang
            if k > 0:
                jump = max(jump, abs(ang - steering[k - 1, i]))
            velocity[k, i] = _sign(sgn) * math.hypot(vx - w * pos[i, 1], vy + w * pos[i, 0])
    for k in range(velocity.shape[0]):
        t = float(k) * dt
        if t - t_steer < 0:
            ramp = t * rate
            ramp = ramp if ramp >= 0 else 0.0
            for i in range(pos.shape[0]):
                a = abs(steer0[i])
                steering[k, i] = _sign(steer0[i]) * (a if a <= ramp else ramp)
    return jump
