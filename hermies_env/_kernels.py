"""Compiled physics of the plant: servos, motors and the implicit contact solve of one physics step.

The method is described in :mod:`hermies_env.plant`. Everything here is plain
loops over wheels and casters compiled by Numba, on structured arrays whose
fields have names (the dtypes below); a batch of ``M`` vehicles is the same
arrays with a leading ``M`` axis, and :func:`substep_batch` runs the very same
:func:`physics_step` on each vehicle, so vehicle ``m`` of a batch gives the
numbers a batch of one gives, operation for operation.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types, vectorize
from numba.extending import intrinsic

# --- structured layouts ---------------------------------------------------------
# Every layout is aligned (``align=True``): Numba's code for unaligned records is many times slower.
#: Per drive wheel, constant over an episode.
WHEEL_PARAMS = np.dtype(
    [
        ("offset_x", np.float64),  # steering axis from the centre of mass, vehicle frame, m
        ("offset_y", np.float64),
        ("radius", np.float64),  # true rolling radius, m
        ("spin_inertia", np.float64),  # kg m^2
        ("mu_n", np.float64),  # friction limit mu N, N
        ("rolling_torque", np.float64),  # rolling-resistance torque scale c_rr N r, N m
        ("torque_limit", np.float64),  # N m
        ("steering_offset", np.float64),  # true minus read steering angle, rad
        ("motor_gain", np.float64),  # delivered over commanded torque
        ("normal_load", np.float64),  # static normal load, N
        ("clicks_per_rad", np.float64),  # encoder clicks per radian of wheel rotation
        ("metres_per_click", np.float64),  # nominal rolled distance per encoder click, m
        # the Motor Driver (the robot's software: the spec's MotorDriverGains)
        ("kp", np.float64),  # N m per m/s of encoder velocity error
        ("ki", np.float64),  # N m per m of encoder distance error
        ("kff", np.float64),  # N m per m/s^2 of setpoint acceleration
        ("velocity_full_scale", np.float64),  # m/s
        ("rate_full_scale", np.float64),  # m/s^2
    ],
    align=True,
)
#: Per drive wheel, evolving.
WHEEL_STATE = np.dtype(
    [
        ("spin", np.float64),  # rad/s
        ("angle", np.float64),  # cumulative rotation, rad (what the encoder counts)
        ("servo", np.float64),  # steering servo angle, rad (what the steering encoder reads)
        ("slip_x", np.float64),  # slip velocity, rolling direction, m/s
        ("slip_y", np.float64),  # slip velocity, lateral direction, m/s
        ("force_x", np.float64),  # tyre force on the chassis, rolling direction, N
        ("force_y", np.float64),  # lateral, N
        ("ground_speed", np.float64),  # contact velocity along the rolling direction, m/s
        ("peak_utilization", np.float64),  # running max of |F| / (mu N)
        ("torque", np.float64),  # delivered motor torque, N m
    ],
    align=True,
)
#: Per caster, constant over an episode.
CASTER_PARAMS = np.dtype(
    [
        ("offset_x", np.float64),  # from the centre of mass, vehicle frame, m
        ("offset_y", np.float64),
        ("drag", np.float64),  # rolling-resistance force c_rr N, N
        ("normal_load", np.float64),  # static normal load, N
    ],
    align=True,
)
#: Per vehicle, constant over an episode.
VEHICLE_PARAMS = np.dtype(
    [
        ("mass", np.float64),  # kg
        ("inertia", np.float64),  # yaw inertia about the centre of mass, kg m^2
        ("slip_ref2", np.float64),  # tyre s_ref^2, (m/s)^2
        ("eps2", np.float64),  # rolling-resistance smoothing speed^2, (m/s)^2
        ("steering_step", np.float64),  # steering encoder resolution, rad
        ("steering_rate", np.float64),  # servo rate limit, rad/s
        ("com_x", np.float64),  # centre of mass in vehicle coordinates, m
        ("com_y", np.float64),
    ],
    align=True,
)
#: Per vehicle, the chassis as the envs report it: its reference point (the origin of vehicle
#: coordinates), not its centre of mass.
VEHICLE_STATE = np.dtype(
    [
        ("pose", np.float64, (3,)),  # world (x, y, yaw), m and rad
        ("twist", np.float64, (3,)),  # world (vx, vy, w), m/s and rad/s
        ("time", np.float64),  # simulated time since the reset, s
    ],
    align=True,
)
#: ``SpaceIO.handles``: Chipmunk entry points and pointers, and the batch buffers' layouts.
(
    H_EACH_BODY, H_SPACE_STEP, H_SPACE, H_GET_FUNC, H_SET_FUNC, H_GET_DATA, H_SET_DATA,
    H_STATE_STRIDE, H_ANGLE, H_POSITION, H_VELOCITY, H_ANGULAR_VELOCITY,
    H_FORCE_STRIDE, H_FORCE, H_TORQUE, H_GET_MAX, H_SET_MAX,
) = range(17)  # fmt: skip
N_HANDLES = 17
#: Per drive wheel, the Newton solve's working values (rewritten every physics step).
WHEEL_SCRATCH = np.dtype(
    [
        # slip Jacobian rows: slip = G (vx, vy, w) - (R spin, 0)
        ("roll_x", np.float64),
        ("roll_y", np.float64),
        ("roll_w", np.float64),
        ("lat_x", np.float64),
        ("lat_y", np.float64),
        ("lat_w", np.float64),
        ("steer", np.float64),  # true steering angle of this step, rad
        ("spin_new", np.float64),  # the Newton iterate of the end-of-step spin, rad/s
        ("grad_spin", np.float64),  # gradient of the potential along the spin
        ("free_step", np.float64),  # spin step at a fixed chassis twist, -grad / hess
        ("couple_x", np.float64),  # chassis-spin coupling of the Hessian over its spin entry
        ("couple_y", np.float64),
        ("couple_w", np.float64),
        ("spin_step", np.float64),  # the spin part of the Newton step
    ],
    align=True,
)

#: Newton iterations of the implicit step: at most, and the velocity step (m/s) below which it stops.
MAX_NEWTON = 12
NEWTON_TOL = 1e-11
#: Newton steps smaller than this (m/s) are taken whole: the potential is locally quadratic.
LINE_SEARCH_ABOVE = 1e-6
#: A whole Newton step smaller than this (m/s) ends the iteration: Newton's quadratic convergence
#: makes the next step of the order of its square, below NEWTON_TOL.
QUADRATIC_BELOW = 1e-7
#: Armijo constant and the most halvings of the backtracking line search.
ARMIJO = 1e-4
MAX_HALVINGS = 30
#: The quasi-static first guess of a wheel's spin is used while its torque asks for less than this
#: share of its friction limit.
QUASI_STATIC_BELOW = 0.9


# --- the steering encoder -------------------------------------------------------------
@njit(cache=True)
def quantize(angle, step):
    """``angle`` rounded to the nearest multiple of ``step`` (rad): the steering encoder's reading,
    and the servo's target (it aims at encoder values)."""
    return round(angle / step) * step


@vectorize(["float64(float64, float64)"], cache=True)
def quantize_array(angle, step):
    """:func:`quantize` elementwise (numpy arrays)."""
    return round(angle / step) * step


# --- pieces of the contact solve --------------------------------------------------------
@njit(cache=True)
def _slip_jacobians(yaw, wheel, scratch):
    """Rows of the slip Jacobian of every wheel at the step's chassis yaw and steering."""
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    for i in range(wheel.shape[0]):
        sc = scratch[i]
        rx = cy * wheel[i].offset_x - sy * wheel[i].offset_y
        ry = sy * wheel[i].offset_x + cy * wheel[i].offset_y
        phi = yaw + sc.steer
        ce = math.cos(phi)
        se = math.sin(phi)
        sc.roll_x = ce
        sc.roll_y = se
        sc.roll_w = se * rx - ce * ry
        sc.lat_x = -se
        sc.lat_y = ce
        sc.lat_w = ce * rx + se * ry


@njit(cache=True)
def _caster_velocity(caster, cy, sy, vx, vy, w):
    """World offset (rx, ry) of a caster from the centre of mass and its velocity (cvx, cvy)."""
    rx = cy * caster.offset_x - sy * caster.offset_y
    ry = sy * caster.offset_x + cy * caster.offset_y
    return rx, ry, vx - w * ry, vy + w * rx


@njit(cache=True)
def _slips(sc, radius, spin, vx, vy, w):
    """(rolling, lateral) slip velocity of one wheel, m/s."""
    return (
        sc.roll_x * vx + sc.roll_y * vy + sc.roll_w * w - radius * spin,
        sc.lat_x * vx + sc.lat_y * vy + sc.lat_w * w,
    )


@njit(cache=True)
def _potential(vx, vy, w, step, wheel, caster, ws, veh, scratch, cy, sy, vx0, vy0, w0, dt):
    """The incremental potential of the implicit step at chassis twist (vx, vy, w) and spins
    ``spin_new + step * spin_step`` (the spin part of the Newton direction)."""
    e = 0.5 * veh.mass * ((vx - vx0) ** 2 + (vy - vy0) ** 2) + 0.5 * veh.inertia * (w - w0) ** 2
    for i in range(wheel.shape[0]):
        sc = scratch[i]
        wp = wheel[i]
        om = sc.spin_new + step * sc.spin_step
        sx, sl = _slips(sc, wp.radius, om, vx, vy, w)
        d = om - ws[i].spin
        e += 0.5 * wp.spin_inertia * d * d - dt * ws[i].torque * om
        e += dt * wp.mu_n * math.sqrt(veh.slip_ref2 + sx * sx + sl * sl)
        ug = wp.radius * om
        e += dt * (wp.rolling_torque / wp.radius) * math.sqrt(ug * ug + veh.eps2)
    for j in range(caster.shape[0]):
        if caster[j].drag == 0.0:
            continue
        _, _, cvx, cvy = _caster_velocity(caster[j], cy, sy, vx, vy, w)
        e += dt * caster[j].drag * math.sqrt(cvx * cvx + cvy * cvy + veh.eps2)
    return e


@njit(cache=True)
def _newton_system(ux, uy, uw, vx, vy, w, wheel, caster, ws, veh, scratch, cy, sy, dt):
    """The Newton system of the potential at (ux, uy, uw) and the spin iterates, spins eliminated.

    Returns the 3x3 Schur-reduced Hessian ``a`` (row-major, 9 values), its
    right-hand side ``r`` and ``q``, minus the chassis part of the gradient (for
    the line search's slope). Stores each wheel's spin gradient, free step and
    coupling in ``scratch``.
    """
    m = veh.mass
    a00 = m
    a01 = 0.0
    a02 = 0.0
    a10 = 0.0
    a11 = m
    a12 = 0.0
    a20 = 0.0
    a21 = 0.0
    a22 = veh.inertia
    q0 = -(m * (ux - vx))
    q1 = -(m * (uy - vy))
    q2 = -(veh.inertia * (uw - w))
    r0 = q0
    r1 = q1
    r2 = q2
    for i in range(wheel.shape[0]):
        sc = scratch[i]
        wp = wheel[i]
        radius = wp.radius
        om = sc.spin_new
        sx, sl = _slips(sc, radius, om, ux, uy, uw)
        # the tyre: F = -mu N s / rho, K = dF/ds = -mu N (I / rho - s s^T / rho^3)
        rho2 = veh.slip_ref2 + sx * sx + sl * sl
        rho = math.sqrt(rho2)
        k = wp.mu_n / rho
        fx = -k * sx
        fy = -k * sl
        k3 = wp.mu_n / (rho2 * rho)
        kxx = -k + k3 * sx * sx
        kxy = k3 * sx * sl
        kyy = -k + k3 * sl * sl
        # smooth Coulomb rolling resistance of the wheel
        ug = radius * om
        den = math.sqrt(ug * ug + veh.eps2)
        t_rr = -wp.rolling_torque * ug / den
        d_rr = -wp.rolling_torque * radius * veh.eps2 / (den * den * den)
        # the wheel's row: H_ww d_spin + H_wc . dU = -g_w
        h_ww = wp.spin_inertia - dt * (radius * radius * kxx + d_rr)
        g_w = wp.spin_inertia * (om - ws[i].spin) - dt * (ws[i].torque - radius * fx + t_rr)
        c = dt * radius
        hw0 = c * (kxx * sc.roll_x + kxy * sc.lat_x)
        hw1 = c * (kxx * sc.roll_y + kxy * sc.lat_y)
        hw2 = c * (kxx * sc.roll_w + kxy * sc.lat_w)
        sc.grad_spin = g_w
        sc.free_step = -g_w / h_ww
        sc.couple_x = hw0 / h_ww
        sc.couple_y = hw1 / h_ww
        sc.couple_w = hw2 / h_ww
        # K G (2x3)
        kg0 = kxx * sc.roll_x + kxy * sc.lat_x
        kg1 = kxx * sc.roll_y + kxy * sc.lat_y
        kg2 = kxx * sc.roll_w + kxy * sc.lat_w
        kl0 = kxy * sc.roll_x + kyy * sc.lat_x
        kl1 = kxy * sc.roll_y + kyy * sc.lat_y
        kl2 = kxy * sc.roll_w + kyy * sc.lat_w
        # chassis rows: H_cc -= dt G^T K G, and the Schur term H_cw H_wc^T / H_ww
        a00 -= dt * (sc.roll_x * kg0 + sc.lat_x * kl0) + hw0 * sc.couple_x
        a01 -= dt * (sc.roll_x * kg1 + sc.lat_x * kl1) + hw0 * sc.couple_y
        a02 -= dt * (sc.roll_x * kg2 + sc.lat_x * kl2) + hw0 * sc.couple_w
        a10 -= dt * (sc.roll_y * kg0 + sc.lat_y * kl0) + hw1 * sc.couple_x
        a11 -= dt * (sc.roll_y * kg1 + sc.lat_y * kl1) + hw1 * sc.couple_y
        a12 -= dt * (sc.roll_y * kg2 + sc.lat_y * kl2) + hw1 * sc.couple_w
        a20 -= dt * (sc.roll_w * kg0 + sc.lat_w * kl0) + hw2 * sc.couple_x
        a21 -= dt * (sc.roll_w * kg1 + sc.lat_w * kl1) + hw2 * sc.couple_y
        a22 -= dt * (sc.roll_w * kg2 + sc.lat_w * kl2) + hw2 * sc.couple_w
        # right-hand side: -g_c - H_cw (-g_w / H_ww), with -g_c += dt G^T F
        gx = dt * (sc.roll_x * fx + sc.lat_x * fy)
        gy = dt * (sc.roll_y * fx + sc.lat_y * fy)
        gw = dt * (sc.roll_w * fx + sc.lat_w * fy)
        q0 += gx
        q1 += gy
        q2 += gw
        r0 += gx - hw0 * sc.free_step
        r1 += gy - hw1 * sc.free_step
        r2 += gw - hw2 * sc.free_step
    for j in range(caster.shape[0]):
        drag = caster[j].drag
        if drag == 0.0:
            continue
        rx, ry, cvx, cvy = _caster_velocity(caster[j], cy, sy, ux, uy, uw)
        rho2 = cvx * cvx + cvy * cvy + veh.eps2
        rho = math.sqrt(rho2)
        k = drag / rho
        k3 = drag / (rho2 * rho)
        kxx = -k + k3 * cvx * cvx
        kxy = k3 * cvx * cvy
        kyy = -k + k3 * cvy * cvy
        # the caster's velocity is J (vx, vy, w), J = [[1, 0, -ry], [0, 1, rx]]; H_cc -= dt J^T K J
        hk0 = -ry * kxx + rx * kxy
        hk1 = -ry * kxy + rx * kyy
        a00 -= dt * kxx
        a01 -= dt * kxy
        a02 -= dt * hk0
        a10 -= dt * kxy
        a11 -= dt * kyy
        a12 -= dt * hk1
        a20 -= dt * hk0
        a21 -= dt * hk1
        a22 -= dt * (-ry * hk0 + rx * hk1)
        fx = -k * cvx
        fy = -k * cvy
        q0 += dt * fx
        q1 += dt * fy
        q2 += dt * (rx * fy - ry * fx)
        r0 += dt * fx
        r1 += dt * fy
        r2 += dt * (rx * fy - ry * fx)
    return a00, a01, a02, a10, a11, a12, a20, a21, a22, r0, r1, r2, q0, q1, q2


@njit(cache=True)
def _solve3(a00, a01, a02, a10, a11, a12, a20, a21, a22, r0, r1, r2):
    """``A^-1 r`` for a 3x3 ``A`` (Cramer's rule)."""
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    d0 = (r0 * c00 + r1 * (a02 * a21 - a01 * a22) + r2 * (a01 * a12 - a02 * a11)) / det
    d1 = (r0 * c01 + r1 * (a00 * a22 - a02 * a20) + r2 * (a02 * a10 - a00 * a12)) / det
    d2 = (r0 * c02 + r1 * (a01 * a20 - a00 * a21) + r2 * (a00 * a11 - a01 * a10)) / det
    return d0, d1, d2


@njit(cache=True)
def _line_search(
    ux, uy, uw, d0, d1, d2, q0, q1, q2, e0, wheel, caster, ws, veh, scratch, cy, sy, vx, vy, w, dt
):
    """Backtracking (Armijo) step length along the Newton direction on the convex potential, and
    the potential there. ``e0``: the potential at the current iterate (NaN: not known yet).

    The slope ``g . d = -d^T H d`` is negative for the Newton direction.
    """
    slope = -(q0 * d0 + q1 * d1 + q2 * d2)
    for i in range(wheel.shape[0]):
        slope += scratch[i].grad_spin * scratch[i].spin_step
    if math.isnan(e0):
        e0 = _potential(ux, uy, uw, 0.0, wheel, caster, ws, veh, scratch, cy, sy, vx, vy, w, dt)
    t = 1.0
    e1 = e0
    for _ in range(MAX_HALVINGS):
        e1 = _potential(
            ux + t * d0, uy + t * d1, uw + t * d2, t, wheel, caster, ws, veh, scratch, cy, sy, vx, vy, w, dt
        )
        if e1 <= e0 + ARMIJO * t * slope:
            break
        t *= 0.5
    return t, e1


@njit(cache=True)
def _quasi_static_spins(vx, vy, w, wheel, ws, veh, scratch):
    """A first guess of each wheel's end-of-step spin: the spin at which its tyre's rolling force
    balances its motor torque at the chassis twist of the step's start.

    The spin modes are much faster than a physics step (J / (R^2 mu N / s_ref) is tens of
    microseconds), so after a torque change the end-of-step slip is close to this balance. A
    wheel driven near or past the friction limit keeps its present spin as the guess.
    """
    for i in range(wheel.shape[0]):
        sc = scratch[i]
        wp = wheel[i]
        spin = ws[i].spin
        u = -ws[i].torque / (wp.radius * wp.mu_n)  # the rolling slip's share of the friction circle
        if abs(u) < QUASI_STATIC_BELOW:
            roll = sc.roll_x * vx + sc.roll_y * vy + sc.roll_w * w
            lat = sc.lat_x * vx + sc.lat_y * vy + sc.lat_w * w
            c = math.sqrt(veh.slip_ref2 + lat * lat)
            spin = (roll - u * c / math.sqrt(1.0 - u * u)) / wp.radius
        sc.spin_new = spin


@njit(cache=True)
def _apply_end_forces(ux, uy, uw, wheel, caster, ws, veh, scratch, cy, sy, dt):
    """Forces on the exact curves at the converged end-of-step state; updates the wheel states and
    returns the world force and torque on the chassis about its centre of mass."""
    fwx = 0.0
    fwy = 0.0
    tq = 0.0
    for i in range(wheel.shape[0]):
        sc = scratch[i]
        st = ws[i]
        radius = wheel[i].radius
        om = sc.spin_new
        sx, sl = _slips(sc, radius, om, ux, uy, uw)
        s_p = math.sqrt(sx * sx + sl * sl)
        rho = math.sqrt(veh.slip_ref2 + s_p * s_p)
        k = wheel[i].mu_n / rho
        fx = -k * sx
        fy = -k * sl
        util = s_p / rho
        if util > st.peak_utilization:
            st.peak_utilization = util
        st.spin = om
        st.angle += om * dt
        fwx += sc.roll_x * fx + sc.lat_x * fy
        fwy += sc.roll_y * fx + sc.lat_y * fy
        tq += sc.roll_w * fx + sc.lat_w * fy
        st.slip_x = sx
        st.slip_y = sl
        st.force_x = fx
        st.force_y = fy
        st.ground_speed = sx + radius * om
    for j in range(caster.shape[0]):
        drag = caster[j].drag
        if drag == 0.0:
            continue
        rx, ry, cvx, cvy = _caster_velocity(caster[j], cy, sy, ux, uy, uw)
        k = drag / math.sqrt(cvx * cvx + cvy * cvy + veh.eps2)
        fx = -k * cvx
        fy = -k * cvy
        fwx += fx
        fwy += fy
        tq += rx * fy - ry * fx
    return fwx, fwy, tq


@njit(cache=True)
def contact_step(yaw, vx, vy, w, wheel, caster, ws, veh, scratch, dt):
    """Contact solve of one physics step of one vehicle.

    Backward Euler on the chassis twist and the wheel spins with the tyre,
    caster and rolling-resistance forces at the END of the step. Every one of
    those forces is minus the gradient of a convex potential (the tyre's is
    ``mu N sqrt(s_ref^2 + |s|^2)`` of its slip), so the implicit step is the
    unique minimiser of a strictly convex incremental potential; Newton's method
    with a backtracking line search finds it (usually in one to three
    iterations). The wheel spins are eliminated in each Newton solve (each
    couples only to its own contact), leaving a 3x3 system.

    Reads the delivered torques ``ws.torque`` and the true steering angles
    ``scratch.steer``; updates spins, spin angles, slips, forces (wheel frame, on
    the exact curve, so inside the friction circle), ground speeds and peak
    utilisations in ``ws``; returns the world force and torque on the chassis
    (about its centre of mass) for Pymunk to integrate.
    """
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    _slip_jacobians(yaw, wheel, scratch)
    _quasi_static_spins(vx, vy, w, wheel, ws, veh, scratch)
    ux = vx
    uy = vy
    uw = w
    e = math.nan  # the potential at the current iterate, once a line search has computed it
    for _ in range(MAX_NEWTON):
        a00, a01, a02, a10, a11, a12, a20, a21, a22, r0, r1, r2, q0, q1, q2 = _newton_system(
            ux, uy, uw, vx, vy, w, wheel, caster, ws, veh, scratch, cy, sy, dt
        )
        d0, d1, d2 = _solve3(a00, a01, a02, a10, a11, a12, a20, a21, a22, r0, r1, r2)
        big = abs(d0) + abs(d1) + abs(d2)
        for i in range(wheel.shape[0]):
            sc = scratch[i]
            sc.spin_step = sc.free_step - (sc.couple_x * d0 + sc.couple_y * d1 + sc.couple_w * d2)
            big += abs(wheel[i].radius * sc.spin_step)
        t = 1.0
        if big > LINE_SEARCH_ABOVE:
            t, e = _line_search(
                ux, uy, uw, d0, d1, d2, q0, q1, q2, e, wheel, caster, ws, veh, scratch, cy, sy, vx, vy, w, dt
            )
        else:
            e = math.nan
        ux += t * d0
        uy += t * d1
        uw += t * d2
        for i in range(wheel.shape[0]):
            scratch[i].spin_new += t * scratch[i].spin_step
        if big * t < NEWTON_TOL or (t == 1.0 and big < QUADRATIC_BELOW):
            break
    return _apply_end_forces(ux, uy, uw, wheel, caster, ws, veh, scratch, cy, sy, dt)


@njit(cache=True)
def servos_and_motors(torque, target, wheel, ws, veh, scratch, dt):
    """Move each steering servo toward its quantised target at the rate limit; saturate the torque
    command at the limit and scale it by the motor's gain (into ``ws.torque``)."""
    max_turn = veh.steering_rate * dt
    for i in range(wheel.shape[0]):
        st = ws[i]
        d = quantize(target[i], veh.steering_step) - st.servo
        if d > max_turn:
            d = max_turn
        elif d < -max_turn:
            d = -max_turn
        st.servo += d
        scratch[i].steer = st.servo + wheel[i].steering_offset
        t = torque[i]
        lim = wheel[i].torque_limit
        st.torque = wheel[i].motor_gain * (lim if t > lim else (-lim if t < -lim else t))


@njit(cache=True)
def physics_step(yaw, vx, vy, w, torque, target, wheel, caster, ws, veh, scratch, dt):
    """Servos, motors and contact solve of one physics step of one vehicle; returns the chassis'
    world force and torque."""
    servos_and_motors(torque, target, wheel, ws, veh, scratch, dt)
    return contact_step(yaw, vx, vy, w, wheel, caster, ws, veh, scratch, dt)


# --- many vehicles per call -------------------------------------------------------------
@njit(cache=True)
def substep_batch(
    state, s_stride, o_angle, o_vel, o_w, record, active,
    torque, target, wheel, caster, ws, veh, scratch, dt,
    out, f_stride, o_force, o_torque,
):  # fmt: skip
    """:func:`physics_step` for every vehicle of a batch, reading and writing Pymunk records.

    Vehicle ``m`` reads its chassis angle, velocity and angular velocity from
    record ``record[m]`` of ``state`` (a flat float buffer of ``s_stride`` values
    a record, laid out as ``pymunk.batch.get_body_layout`` says: the ``o_*``
    offsets) and writes its force and torque into record ``record[m]`` of
    ``out``. The per-vehicle arrays carry a leading ``M`` axis. An inactive
    vehicle (``active[m]`` false) is left alone and gets zero force and torque.
    """
    for m in range(wheel.shape[0]):
        o = record[m] * f_stride
        if not active[m]:
            out[o + o_force] = 0.0
            out[o + o_force + 1] = 0.0
            out[o + o_torque] = 0.0
            continue
        s = record[m] * s_stride
        fx, fy, tq = physics_step(
            state[s + o_angle], state[s + o_vel], state[s + o_vel + 1], state[s + o_w],
            torque[m], target[m], wheel[m], caster[m], ws[m], veh[m], scratch[m], dt,
        )  # fmt: skip
        out[o + o_force] = fx
        out[o + o_force + 1] = fy
        out[o + o_torque] = tq


# --- calls into Chipmunk from compiled code -------------------------------------------
@intrinsic
def _call_each_body(typingctx, func, space, iterator, data):
    """``cpSpaceEachBody(space, iterator, data)`` through the function's address ``func``
    (every argument an int64 address)."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr, ptr])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [builder.inttoptr(a, ptr) for a in args[1:]])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _call_space_step(typingctx, func, space, dt):
    """``cpSpaceStep(space, dt)`` through the function's address ``func``."""
    sig = types.void(types.int64, types.int64, types.float64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ir.DoubleType()])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], ptr), args[2]])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True)
def body_states(state, h, record, veh, out):
    """Reference-point pose and world twist of each vehicle (into ``out``, ``VEHICLE_STATE``) from
    its body's record in ``state`` (the body's origin is the centre of mass)."""
    stride = h[H_STATE_STRIDE]
    for m in range(veh.shape[0]):
        s = record[m] * stride
        yaw = state[s + h[H_ANGLE]]
        c = math.cos(yaw)
        sn = math.sin(yaw)
        rx = c * veh[m].com_x - sn * veh[m].com_y  # centre of mass from the reference point, world frame
        ry = sn * veh[m].com_x + c * veh[m].com_y
        w = state[s + h[H_ANGULAR_VELOCITY]]
        pose = out[m].pose
        twist = out[m].twist
        pose[0] = state[s + h[H_POSITION]] - rx
        pose[1] = state[s + h[H_POSITION] + 1] - ry
        pose[2] = yaw
        twist[0] = state[s + h[H_VELOCITY]] + w * ry
        twist[1] = state[s + h[H_VELOCITY] + 1] - w * rx
        twist[2] = w


@njit(cache=True)
def physics_period(
    h,
    get_count,
    set_count,
    state,
    out,
    record,
    active,
    torque,
    target,
    wheel,
    caster,
    ws,
    veh,
    scratch,
    body,
    dt,
    steps,
):
    """``steps`` physics steps of every vehicle of a space, then their chassis states, in one call.

    Each step: every body's state in one pass (``cpSpaceEachBody`` with
    Pymunk's batched getter, into ``state``), :func:`substep_batch`, every
    body's force and torque in one pass (the batched setter, from ``out``), one
    ``cpSpaceStep``. ``h``: the entry points, pointers
    and layouts (``H_*``, :class:`hermies_env.fleet.SpaceIO`); ``get_count`` and
    ``set_count``: views of each buffer's (element count, capacity), the count
    reset before each pass (the getter appends, the setter reads from the
    start). Returns False if Pymunk changed a buffer's capacity (it reallocated
    it, and no longer writes into ``state``): the caller must raise.
    """
    ss, fs = h[H_STATE_STRIDE], h[H_FORCE_STRIDE]
    oa, ov, ow, of, ot = h[H_ANGLE], h[H_VELOCITY], h[H_ANGULAR_VELOCITY], h[H_FORCE], h[H_TORQUE]
    for _ in range(steps):
        get_count[0] = 0
        _call_each_body(h[H_EACH_BODY], h[H_SPACE], h[H_GET_FUNC], h[H_GET_DATA])
        substep_batch(
            state,
            ss,
            oa,
            ov,
            ow,
            record,
            active,
            torque,
            target,
            wheel,
            caster,
            ws,
            veh,
            scratch,
            dt,
            out,
            fs,
            of,
            ot,
        )
        set_count[0] = 0
        _call_each_body(h[H_EACH_BODY], h[H_SPACE], h[H_SET_FUNC], h[H_SET_DATA])
        _call_space_step(h[H_SPACE_STEP], h[H_SPACE], dt)
    get_count[0] = 0
    _call_each_body(h[H_EACH_BODY], h[H_SPACE], h[H_GET_FUNC], h[H_GET_DATA])
    body_states(state, h, record, veh, body)
    for m in range(active.shape[0]):
        if active[m]:
            body[m].time += steps * dt
    return get_count[1] == h[H_GET_MAX] and set_count[1] == h[H_SET_MAX]


@njit(cache=True)
def space_calls(h, get_count, set_count, steps, dt):
    """The Chipmunk calls of :func:`physics_period` alone (read, write, step, ``steps`` times, then a
    read), with whatever forces the bodies hold: for timing them apart from the contact solve."""
    for _ in range(steps):
        get_count[0] = 0
        _call_each_body(h[H_EACH_BODY], h[H_SPACE], h[H_GET_FUNC], h[H_GET_DATA])
        set_count[0] = 0
        _call_each_body(h[H_EACH_BODY], h[H_SPACE], h[H_SET_FUNC], h[H_SET_DATA])
        _call_space_step(h[H_SPACE_STEP], h[H_SPACE], dt)
    get_count[0] = 0
    _call_each_body(h[H_EACH_BODY], h[H_SPACE], h[H_GET_FUNC], h[H_GET_DATA])
