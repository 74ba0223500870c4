"""Compiled physics of the plant: servos, motors, the tyre and the implicit contact solve of one
physics step, the casters' contacts, and the calls into Chipmunk.

The method is described in :mod:`hermies_env.plant`. Everything here is plain
loops over wheels and casters compiled by Numba, on structured arrays whose
fields have names (the dtypes below; :func:`record` builds one by name); a batch
of ``M`` vehicles is the same arrays with a leading ``M`` axis, and
:func:`physics_period` runs the very same :func:`substep_one` (the drive wheels'
:func:`physics_step` and the casters' :func:`caster_contacts`, or with implicit casters
:func:`implicit_caster_rows` and :func:`implicit_caster_update` around a contact solve that
holds them too) on each vehicle, so
vehicle ``m`` of a batch gives the numbers a batch of one gives, operation for
operation. The tyre's law is its own four functions (:func:`tyre_potential`,
:func:`tyre_force`, :func:`tyre_force_and_stiffness`, :func:`tyre_rolling_slip`).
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
        # alternatives to a steering zero error (hermies_env.vehicle.DriveWheel)
        ("steering_scale", np.float64),  # true over read steering angle (1 + encoder scale error)
        ("contact_offset", np.float64),  # contact patch left of the steering axis, m
        ("steering_compliance", np.float64),  # rad per N m of aligning moment
        ("pneumatic_trail", np.float64),  # m: the aligning moment is -trail * lateral force
        ("no_load_speed", np.float64),  # rad/s: motoring torque falls to 0 there (inf: none)
        ("lateral_scale", np.float64),  # 1 / rho: lateral slip scale of an anisotropic tyre
        ("grip", np.float64),  # c: the friction-ellipse factor of an anisotropic tyre (1: circle)
        # terms that are off at 0 (hermies_env.vehicle: Tyre.bore_radius, VehicleSpec.com_height)
        ("mu", np.float64),  # friction coefficient (mu_n / normal_load)
        ("bore_moment", np.float64),  # turn-slip moment limit (2/3) mu N a at the static load, N m (0: off)
        ("bore_rate_ref2", np.float64),  # (s_ref / a)^2, (rad/s)^2: the bore moment's reference rate
        ("transfer_x", np.float64),  # normal-load change per m/s^2 of forward acceleration, N s^2/m
        ("transfer_y", np.float64),  # per m/s^2 of leftward acceleration, N s^2/m
        # the tyre's carcass in series with its slip law, N/m (0: none, the force follows the slip)
        ("carcass_stiffness", np.float64),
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
        ("compliance", np.float64),  # steering deflection under the aligning moment, rad
        ("bore", np.float64),  # turn-slip (bore) moment on the chassis, N m
        ("deflection_x", np.float64),  # the carcass's deflection, rolling direction, m (force -k q)
        ("deflection_y", np.float64),  # lateral, in the tyre's scaled coordinate, m
    ],
    align=True,
)
#: Per caster, constant over an episode (the caster's fork is a Pymunk body of its own).
CASTER_PARAMS = np.dtype(
    [
        ("offset_x", np.float64),  # swivel axis from the centre of mass, vehicle frame, m
        ("offset_y", np.float64),
        ("drag", np.float64),  # rolling-resistance force c_rr N, N
        ("normal_load", np.float64),  # static normal load, N
        ("trail", np.float64),  # contact behind the swivel axis, m
        ("swivel_friction", np.float64),  # the swivel bearing's friction torque, N m
        # the regularised friction's slip speed, rad/s; 0: Coulomb friction, Chipmunk's motor
        ("swivel_slip", np.float64),
        # 1: the contact's anchor is put where the contact is when Chipmunk solves the joints
        # (caster_solver "resolved"); 0: where it is at the start of the step (v0)
        ("anchor_lead", np.float64),
        # caster_solver "implicit": the sideways friction limit mu N of the caster's wheel, N, and
        # its stick's resistance per step, N s/m: a stiffness of this over the step (the other
        # solvers leave both to Chipmunk)
        ("mu_n", np.float64),
        ("stick", np.float64),
    ],
    align=True,
)
#: Per caster, evolving (reported; Chipmunk holds the fork's state).
CASTER_STATE = np.dtype(
    [
        ("angle", np.float64),  # the fork's heading, world frame, rad
        ("swivel", np.float64),  # the fork's heading relative to the chassis, in (-pi, pi], rad
        ("rolling_speed", np.float64),  # the wheel's speed along the fork's heading, m/s
        # caster_solver "implicit": the sideways force the stuck caster holds on the chassis, N
        ("held_force", np.float64),
    ],
    align=True,
)
#: A contact's rolling and sideways velocity as rows of the chassis twist (vx, vy, w) about the
#: centre of mass, world frame (a drive wheel's slip Jacobian; an implicit caster's contact).
_VELOCITY_ROWS = [(name, np.float64) for name in ("roll_x", "roll_y", "roll_w", "lat_x", "lat_y", "lat_w")]
#: Per caster, the implicit caster solve's values of one physics step (caster_solver "implicit";
#: rewritten every step).
CASTER_SCRATCH = np.dtype(
    [
        *_VELOCITY_ROWS,  # at the fork's present swivel angle
        ("limit", np.float64),  # the sideways force's limit min(T_s / trail, mu N), N
        ("stick", np.float64),  # S: the stick's resistance within the step (a stiffness S / dt), N s/m
        ("free", np.float64),  # held force / (k dt): the sideways velocity that holds no force, m/s
        ("drag", np.float64),  # rolling-resistance force c_rr N, N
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
        ("com_height", np.float64),  # centre of mass above the floor, m (0: no load transfer)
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
        # the coupling with Chipmunk's joints (the casters), centre of mass, world frame:
        ("predicted", np.float64, (3,)),  # the chassis (vx, vy, w) the contact solve predicted
        ("joint_force", np.float64, (3,)),  # the joints' force and torque on the chassis, estimated
        ("accel", np.float64, (2,)),  # the last physics step's centre-of-mass acceleration, vehicle frame
    ],
    align=True,
)


def record(dtype: np.dtype, **fields: float) -> tuple:
    """One record of the structured ``dtype`` from its fields by name, as the tuple (in the dtype's
    field order) that assigning to an element takes; ``ValueError`` naming any field missing or
    unknown (no field is left at a silent default)."""
    names = _NAMES.get(dtype)
    if names is None:
        names = _NAMES[dtype] = (dtype.names, frozenset(dtype.names))
    if fields.keys() != names[1]:
        missing = [n for n in dtype.names if n not in fields]
        unknown = [n for n in fields if n not in dtype.names]
        raise ValueError(f"a record of {dtype.names} needs every field: missing {missing}, unknown {unknown}")
    return tuple(map(fields.__getitem__, names[0]))


def zero(records: np.ndarray) -> None:
    """Every field of the structured array ``records`` (e.g. one vehicle's row) zero, as
    ``records[...] = 0`` sets them (all bytes 0: 0, 0.0, False), as one fill of its bytes when
    it is contiguous instead of numpy's assignment field by field (several us a row)."""
    if records.flags.c_contiguous:
        records.view(np.uint8).fill(0)
    else:
        records[...] = 0


#: record's field names of each dtype, in order and as a set
_NAMES: dict[np.dtype, tuple[tuple[str, ...], frozenset[str]]] = {}


#: ``SpaceIO.handles``: Chipmunk entry points and pointers, and the batch buffers' layouts.
(
    H_EACH_BODY, H_SPACE_STEP, H_SPACE, H_GET_FUNC, H_SET_FUNC, H_GET_DATA, H_SET_DATA,
    H_STATE_STRIDE, H_ANGLE, H_POSITION, H_VELOCITY, H_ANGULAR_VELOCITY,
    H_FORCE_STRIDE, H_FORCE, H_TORQUE, H_GET_MAX, H_SET_MAX,
    H_OUT_ANGLE, H_OUT_POSITION, H_OUT_VELOCITY, H_OUT_ANGULAR_VELOCITY,
) = range(21)  # fmt: skip
N_HANDLES = 21
#: ``SpaceIO.pointers[m]``: vehicle ``m``'s space and its buffers' descriptors (``pmBatchedData *``).
P_SPACE, P_GET_DATA, P_SET_DATA = range(3)
N_POINTERS = 3
#: Per drive wheel, the Newton solve's working values (rewritten every physics step).
WHEEL_SCRATCH = np.dtype(
    [
        *_VELOCITY_ROWS,  # slip Jacobian rows: slip = G (vx, vy, w) - (R spin, 0)
        ("steer", np.float64),  # true steering angle of this step, rad
        ("roll_bias", np.float64),  # rolling slip from the contact's swing as the wheel steers, m/s
        ("spin_new", np.float64),  # the Newton iterate of the end-of-step spin, rad/s
        ("grad_spin", np.float64),  # gradient of the potential along the spin
        ("free_step", np.float64),  # spin step at a fixed chassis twist, -grad / hess
        ("couple_x", np.float64),  # chassis-spin coupling of the Hessian over its spin entry
        ("couple_y", np.float64),
        ("couple_w", np.float64),
        ("spin_step", np.float64),  # the spin part of the Newton step
        ("limit", np.float64),  # c mu N of this step (N: the static load plus its transfer), N
        ("rolling", np.float64),  # rolling-resistance torque scale of this step, N m
        ("bore", np.float64),  # the bore moment's limit of this step, N m (0: off)
        ("steer_rate", np.float64),  # the true steering angle's rate of this step, rad/s
    ],
    align=True,
)

#: Newton iterations of the implicit step: at most, and the velocity step (m/s) below which it stops.
MAX_NEWTON = 12
#: At most, with implicit casters in the step: their stick's force is piecewise linear in the twist
#: (stiff while it holds, constant once it slips), and Newton crossing its kinks can need more
#: iterations than the smooth tyres do (a coast that stopped at 12 gained energy: a step that is
#: not the minimiser is not passive; with 60 every one of them is).
MAX_NEWTON_CASTERS = 60
NEWTON_TOL = 1e-11
#: Newton steps smaller than this (m/s) are taken whole: the potential is locally quadratic.
LINE_SEARCH_ABOVE = 1e-6
#: A whole Newton step smaller than this (m/s) ends the iteration: Newton's quadratic convergence
#: makes the next step of the order of its square, below NEWTON_TOL.
QUADRATIC_BELOW = 1e-7
#: Armijo constant and the most halvings of the backtracking line search.
ARMIJO = 1e-4
MAX_HALVINGS = 30
#: Relaxation of the steering's compliant deflection toward its aligning-moment target, per
#: physics step (the deflection lags the lateral force by about one step).
COMPLIANCE_RELAXATION = 0.5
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


# --- the tyre -------------------------------------------------------------------------
# A tyre of friction limit ``mu N`` (times the grip factor ``c`` of an anisotropic tyre) at slip
# velocity ``s = (s_x, k s_y)`` (rolling, and lateral in the tyre's scaled coordinate: ``k`` is
# ``WHEEL_PARAMS.lateral_scale``, 1 for a round tyre) pushes with
#     F = -c mu N s / rho,   rho = sqrt(s_ref^2 + |s|^2),
# a smooth slip curve whose magnitude never reaches ``c mu N`` (the friction circle). It is
# minus the gradient of the convex potential ``c mu N rho``, which makes the implicit step the
# minimiser of a convex incremental potential (:func:`contact_step`). The four functions below
# are the whole law: its potential, its force and stiffness, and its inverse along the rolling
# direction; the contact solve calls nothing else of the tyre.
@njit(cache=True, inline="always")
def tyre_potential(scale, slip_ref2, sx, sl):
    """``scale * rho``: the tyre's potential (``scale = c mu N``, times the step ``dt`` when the
    caller integrates it)."""
    return scale * math.sqrt(slip_ref2 + sx * sx + sl * sl)


@njit(cache=True, inline="always")
def tyre_force(limit, slip_ref2, sx, sl):
    """The force ``(F_x, F_y) = -limit s / rho`` at slip ``(sx, sl)`` (``limit = c mu N``)."""
    rho = math.sqrt(slip_ref2 + sx * sx + sl * sl)
    k = limit / rho
    return -k * sx, -k * sl


@njit(cache=True, inline="always")
def tyre_force_and_stiffness(limit, slip_ref2, sx, sl):
    """The force ``F = -limit s / rho`` and its Jacobian ``K = dF/ds = -limit (I / rho - s s^T /
    rho^3)`` (symmetric: ``kxx, kxy, kyy``), at slip ``(sx, sl)``."""
    rho2 = slip_ref2 + sx * sx + sl * sl
    rho = math.sqrt(rho2)
    k = limit / rho
    k3 = limit / (rho2 * rho)
    return -k * sx, -k * sl, -k + k3 * sx * sx, k3 * sx * sl, -k + k3 * sl * sl


@njit(cache=True, inline="always")
def tyre_rolling_slip(share, slip_ref2, sl):
    """The rolling slip at which the tyre's rolling force is ``-share * limit`` (``|share| < 1``)
    at lateral slip ``sl``: the inverse of :func:`tyre_force` along the rolling direction."""
    return share * math.sqrt(slip_ref2 + sl * sl) / math.sqrt(1.0 - share * share)


#: Newton iterations of the carcass's contact slip (monotone from a lower bound: 2-5 suffice).
CARCASS_ITERATIONS = 30


@njit(cache=True, inline="always")
def carcass_slip(limit, slip_ref2, c, f_stick):
    """The contact patch's slip speed ``rho`` of a tyre whose carcass (a spring of stiffness ``k``)
    carries the slip law's force: ``limit rho / sqrt(s_ref^2 + rho^2) + c rho = f_stick``, with ``c
    = k dt`` and ``f_stick = k |q + dt s|`` the spring's force were the patch to stick this step.

    The left side is increasing and concave in ``rho``, so Newton's method from a lower bound (the
    larger of the linear and the saturated curve's roots) climbs to the root without overshooting.
    """
    if f_stick <= 0.0:
        return 0.0
    s_ref = math.sqrt(slip_ref2)
    rho = max(f_stick / (limit / s_ref + c), (f_stick - limit) / c)
    for _ in range(CARCASS_ITERATIONS):
        q = math.sqrt(slip_ref2 + rho * rho)
        step = (limit * rho / q + c * rho - f_stick) / (limit * slip_ref2 / (q * q * q) + c)
        rho -= step
        if abs(step) <= 1e-14 * (rho + s_ref):
            break
    return rho


@njit(cache=True, inline="always")
def carcass_force_and_stiffness(limit, slip_ref2, k, dt, qx, qy, sx, sl):
    """A relaxing tyre at rim slip ``(sx, sl)``: the carcass's new deflection ``q' = q + dt (s -
    s_c)`` and the force ``F = -k q'`` (the slip law's at the patch's slip ``s_c``), and ``K =
    dF/ds = -c H (H + c I)^-1`` (``H``: the slip law's Hessian at ``s_c``, ``c = k dt``: the
    carcass in series with the law). Returns ``(F_x, F_y, kxx, kxy, kyy, q'_x, q'_y, potential)``
    with the step's potential ``k |q'|^2 / 2 + dt limit sqrt(s_ref^2 + |s_c|^2)``, whose gradient
    in ``s`` is ``-dt F`` (the Moreau envelope of the law's)."""
    c = k * dt
    yx = qx + dt * sx
    yy = qy + dt * sl
    y = math.sqrt(yx * yx + yy * yy)
    rho = carcass_slip(limit, slip_ref2, c, k * y)
    if y > 0.0:
        ex = yx / y
        ey = yy / y
    else:
        ex = 1.0
        ey = 0.0
    d = y - dt * rho  # |q'|
    rho2 = slip_ref2 + rho * rho
    r = math.sqrt(rho2)
    h_par = limit * slip_ref2 / (rho2 * r)  # the law's stiffness along the slip and across it
    h_perp = limit / r
    e_par = c * h_par / (h_par + c)
    e_perp = c * h_perp / (h_perp + c)
    de = e_par - e_perp
    return (
        -k * d * ex,
        -k * d * ey,
        -(e_perp + de * ex * ex),
        -de * ex * ey,
        -(e_perp + de * ey * ey),
        d * ex,
        d * ey,
        0.5 * k * d * d + dt * limit * r,
    )


# --- the implicit casters (caster_solver "implicit") -------------------------------------
@njit(cache=True, inline="always")
def caster_side_force(limit, stick, z):
    """An implicit caster's sideways force at ``z`` (its contact's sideways velocity less the one
    that holds no force, m/s), its derivative in ``z`` and its potential (per unit ``dt``).

    The caster's stick is a spring (``k``) in series with a Coulomb slider of limit ``limit``
    (the swivel's ``T_s / trail`` or the wheel's ``mu N``, whichever is less): backward Euler of
    it over a step is the force ``clip(-k dt z, +-limit)``, the gradient of a Huber function of
    ``z`` (the Moreau envelope of Coulomb's ``limit |z|``), so it joins the step's convex
    potential: quadratic while the caster sticks, linear once it slips."""
    f = -stick * z
    if f > limit:
        return limit, 0.0, -limit * z - 0.5 * limit * limit / stick
    if f < -limit:
        return -limit, 0.0, limit * z - 0.5 * limit * limit / stick
    return f, -stick, 0.5 * stick * z * z


@njit(cache=True, inline="always")
def _caster_velocities(cs, vx, vy, w):
    """(sideways, rolling) velocity of an implicit caster's contact at chassis twist (vx, vy, w)."""
    return (cs.lat_x * vx + cs.lat_y * vy + cs.lat_w * w, cs.roll_x * vx + cs.roll_y * vy + cs.roll_w * w)


@njit(cache=True, inline="always")
def _caster_terms(cs, eps2, vx, vy, w):
    """An implicit caster at chassis twist (vx, vy, w): its sideways force and that force's
    derivative in the sideways velocity, its rolling resistance (the smooth Coulomb law) and that
    force's derivative in the rolling velocity, and its potential (per unit ``dt``)."""
    lat, roll = _caster_velocities(cs, vx, vy, w)
    f, df, e = caster_side_force(cs.limit, cs.stick, lat - cs.free)
    den = math.sqrt(roll * roll + eps2)
    return f, df, -cs.drag * roll / den, -cs.drag * eps2 / (den * den * den), e + cs.drag * den


@njit(cache=True)
def _caster_potential(vx, vy, w, cscr, veh, dt):
    """The implicit casters' share of the step's potential at chassis twist (vx, vy, w)."""
    e = 0.0
    for j in range(cscr.shape[0]):
        e += dt * _caster_terms(cscr[j], veh.eps2, vx, vy, w)[4]
    return e


@njit(cache=True)
def _caster_forces(vx, vy, w, cscr, veh):
    """The implicit casters' force and torque on the chassis at chassis twist (vx, vy, w), world
    frame, about the centre of mass (the sideways force and the rolling resistance)."""
    fx = 0.0
    fy = 0.0
    tq = 0.0
    for j in range(cscr.shape[0]):
        cs = cscr[j]
        f, _, fr, _, _ = _caster_terms(cs, veh.eps2, vx, vy, w)
        fx += f * cs.lat_x + fr * cs.roll_x
        fy += f * cs.lat_y + fr * cs.roll_y
        tq += f * cs.lat_w + fr * cs.roll_w
    return fx, fy, tq


# --- pieces of the contact solve --------------------------------------------------------
@njit(cache=True, inline="always")
def _carcass(sc, wp, st, veh, dt, sx, sl):
    """:func:`carcass_force_and_stiffness` of wheel ``wp`` (state ``st``) at rim slip ``(sx, sl)``."""
    return carcass_force_and_stiffness(
        sc.limit, veh.slip_ref2, wp.carcass_stiffness, dt, st.deflection_x, st.deflection_y, sx, sl
    )


@njit(cache=True)
def _slip_jacobians(yaw, wheel, scratch):
    """Rows of the slip Jacobian of every wheel at the step's chassis yaw and steering."""
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    for i in range(wheel.shape[0]):
        sc = scratch[i]
        wp = wheel[i]
        phi = yaw + sc.steer
        ce = math.cos(phi)
        se = math.sin(phi)
        # the contact: the steering axis, plus the contact offset along the wheel's left
        rx = cy * wp.offset_x - sy * wp.offset_y - wp.contact_offset * se
        ry = sy * wp.offset_x + cy * wp.offset_y + wp.contact_offset * ce
        sc.roll_x = ce
        sc.roll_y = se
        sc.roll_w = se * rx - ce * ry
        # lateral slip in the tyre's scaled coordinate (an anisotropic tyre; 1 for a round one)
        k = wp.lateral_scale
        sc.lat_x = -se * k
        sc.lat_y = ce * k
        sc.lat_w = (ce * rx + se * ry) * k


@njit(cache=True)
def _slips(sc, radius, spin, vx, vy, w):
    """(rolling, lateral) slip velocity of one wheel, m/s (the lateral one in the tyre's scaled
    coordinate)."""
    return (
        sc.roll_x * vx + sc.roll_y * vy + sc.roll_w * w - radius * spin + sc.roll_bias,
        sc.lat_x * vx + sc.lat_y * vy + sc.lat_w * w,
    )


@njit(cache=True)
def _potential(vx, vy, w, step, wheel, ws, veh, scratch, cscr, cy, sy, vx0, vy0, w0, dt):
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
        if wp.carcass_stiffness > 0.0:
            e += _carcass(sc, wp, ws[i], veh, dt, sx, sl)[7]
        else:
            e += tyre_potential(dt * sc.limit, veh.slip_ref2, sx, sl)
        ug = wp.radius * om
        e += dt * (sc.rolling / wp.radius) * math.sqrt(ug * ug + veh.eps2)
    e += _bore_potential(w, wheel, scratch, dt)
    if cscr.shape[0] > 0:
        e += _caster_potential(vx, vy, w, cscr, veh, dt)
    return e


@njit(cache=True)
def _newton_system(ux, uy, uw, vx, vy, w, wheel, ws, veh, scratch, cscr, cy, sy, dt):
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
        if wp.carcass_stiffness > 0.0:
            fx, fy, kxx, kxy, kyy, _, _, _ = _carcass(sc, wp, ws[i], veh, dt, sx, sl)
        else:
            fx, fy, kxx, kxy, kyy = tyre_force_and_stiffness(sc.limit, veh.slip_ref2, sx, sl)
        # smooth Coulomb rolling resistance of the wheel
        ug = radius * om
        den = math.sqrt(ug * ug + veh.eps2)
        t_rr = -sc.rolling * ug / den
        d_rr = -sc.rolling * radius * veh.eps2 / (den * den * den)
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
        if sc.bore > 0.0:  # the bore moment: convex in the yaw rate, -dt M z / rho
            z = uw + sc.steer_rate
            rho2 = wp.bore_rate_ref2 + z * z
            rho = math.sqrt(rho2)
            a22 += dt * sc.bore * wp.bore_rate_ref2 / (rho2 * rho)
            q2 -= dt * sc.bore * z / rho
            r2 -= dt * sc.bore * z / rho
    for j in range(cscr.shape[0]):  # the implicit casters: forces along two rows of the twist
        cs = cscr[j]
        f, df, fr, dfr, _ = _caster_terms(cs, veh.eps2, ux, uy, uw)
        kl = -dt * df
        kr = -dt * dfr
        a00 += kl * cs.lat_x * cs.lat_x + kr * cs.roll_x * cs.roll_x
        a01 += kl * cs.lat_x * cs.lat_y + kr * cs.roll_x * cs.roll_y
        a02 += kl * cs.lat_x * cs.lat_w + kr * cs.roll_x * cs.roll_w
        a10 += kl * cs.lat_y * cs.lat_x + kr * cs.roll_y * cs.roll_x
        a11 += kl * cs.lat_y * cs.lat_y + kr * cs.roll_y * cs.roll_y
        a12 += kl * cs.lat_y * cs.lat_w + kr * cs.roll_y * cs.roll_w
        a20 += kl * cs.lat_w * cs.lat_x + kr * cs.roll_w * cs.roll_x
        a21 += kl * cs.lat_w * cs.lat_y + kr * cs.roll_w * cs.roll_y
        a22 += kl * cs.lat_w * cs.lat_w + kr * cs.roll_w * cs.roll_w
        gx = dt * (f * cs.lat_x + fr * cs.roll_x)
        gy = dt * (f * cs.lat_y + fr * cs.roll_y)
        gw = dt * (f * cs.lat_w + fr * cs.roll_w)
        q0 += gx
        q1 += gy
        q2 += gw
        r0 += gx
        r1 += gy
        r2 += gw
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
    ux, uy, uw, d0, d1, d2, q0, q1, q2, e0, wheel, ws, veh, scratch, cscr, cy, sy, vx, vy, w, dt
):
    """Backtracking (Armijo) step length along the Newton direction on the convex potential, and
    the potential there. ``e0``: the potential at the current iterate (NaN: not known yet).

    The slope ``g . d = -d^T H d`` is negative for the Newton direction.
    """
    slope = -(q0 * d0 + q1 * d1 + q2 * d2)
    for i in range(wheel.shape[0]):
        slope += scratch[i].grad_spin * scratch[i].spin_step
    if math.isnan(e0):
        e0 = _potential(ux, uy, uw, 0.0, wheel, ws, veh, scratch, cscr, cy, sy, vx, vy, w, dt)
    t = 1.0
    e1 = e0
    for _ in range(MAX_HALVINGS):
        e1 = _potential(
            ux + t * d0, uy + t * d1, uw + t * d2, t, wheel, ws, veh, scratch, cscr, cy, sy, vx, vy, w, dt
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
        u = -ws[i].torque / (wp.radius * sc.limit)  # the rolling slip's share of the grip
        if abs(u) < QUASI_STATIC_BELOW and wp.carcass_stiffness == 0.0:
            roll = sc.roll_x * vx + sc.roll_y * vy + sc.roll_w * w + sc.roll_bias
            lat = sc.lat_x * vx + sc.lat_y * vy + sc.lat_w * w
            spin = (roll - tyre_rolling_slip(u, veh.slip_ref2, lat)) / wp.radius
        sc.spin_new = spin


@njit(cache=True)
def _apply_end_forces(ux, uy, uw, wheel, ws, veh, scratch, cscr, cy, sy, dt):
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
        wp = wheel[i]
        sx, sl = _slips(sc, radius, om, ux, uy, uw)
        if wp.carcass_stiffness > 0.0:
            fx, fy, _, _, _, st.deflection_x, st.deflection_y, _ = _carcass(sc, wp, st, veh, dt, sx, sl)
        else:
            fx, fy = tyre_force(sc.limit, veh.slip_ref2, sx, sl)  # fy: conjugate to the scaled slip
        fwx += sc.roll_x * fx + sc.lat_x * fy
        fwy += sc.roll_y * fx + sc.lat_y * fy
        tq += sc.roll_w * fx + sc.lat_w * fy
        # the physical lateral slip and force
        sl /= wp.lateral_scale
        fy *= wp.lateral_scale
        util = math.sqrt(fx * fx + fy * fy) * wp.grip / sc.limit
        if util > st.peak_utilization:
            st.peak_utilization = util
        st.spin = om
        st.angle += om * dt
        st.slip_x = sx
        st.slip_y = sl
        st.force_x = fx
        st.force_y = fy
        st.ground_speed = sx + radius * om
        # the steering's deflection under the aligning moment -trail * F_y (relaxed toward it)
        target = -wp.steering_compliance * wp.pneumatic_trail * fy
        st.compliance += COMPLIANCE_RELAXATION * (target - st.compliance)
        if sc.bore > 0.0:
            z = uw + sc.steer_rate
            st.bore = -sc.bore * z / math.sqrt(wp.bore_rate_ref2 + z * z)
            tq += st.bore
    if cscr.shape[0] > 0:
        cx, cy_, ct = _caster_forces(ux, uy, uw, cscr, veh)
        fwx += cx
        fwy += cy_
        tq += ct
    return fwx, fwy, tq


@njit(cache=True)
def contact_step(yaw, vx, vy, w, wheel, ws, veh, scratch, cscr, dt):
    """Contact solve of one physics step of one vehicle.

    Backward Euler on the chassis twist and the wheel spins with the tyre and
    rolling-resistance forces at the END of the step. Every one of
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
    (about its centre of mass) for Pymunk to integrate, and the end-of-step twist.
    """
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    _slip_jacobians(yaw, wheel, scratch)
    _quasi_static_spins(vx, vy, w, wheel, ws, veh, scratch)
    ux = vx
    uy = vy
    uw = w
    e = math.nan  # the potential at the current iterate, once a line search has computed it
    for _ in range(MAX_NEWTON if cscr.shape[0] == 0 else MAX_NEWTON_CASTERS):
        a00, a01, a02, a10, a11, a12, a20, a21, a22, r0, r1, r2, q0, q1, q2 = _newton_system(
            ux, uy, uw, vx, vy, w, wheel, ws, veh, scratch, cscr, cy, sy, dt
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
                ux, uy, uw, d0, d1, d2, q0, q1, q2, e, wheel, ws, veh, scratch, cscr, cy, sy, vx, vy, w, dt
            )
        else:
            e = math.nan
        ux += t * d0
        uy += t * d1
        uw += t * d2
        for i in range(wheel.shape[0]):
            scratch[i].spin_new += t * scratch[i].spin_step
        if big * t < NEWTON_TOL or (t == 1.0 and big < QUADRATIC_BELOW and cscr.shape[0] == 0):
            break  # (the implicit casters' kinks break the quadratic convergence: no early stop)
    fx, fy, tq = _apply_end_forces(ux, uy, uw, wheel, ws, veh, scratch, cscr, cy, sy, dt)
    return fx, fy, tq, ux, uy, uw


#: The smallest normal load a wheel keeps under load transfer, relative to its static load (a wheel
#: that would lift keeps this much: the tyre's law needs a positive limit).
MIN_LOAD_SHARE = 1e-3


@njit(cache=True)
def _normal_loads(wheel, ws, veh, scratch, accel, dt):
    """Each wheel's friction limit ``c mu N``, rolling-resistance scale and bore-moment limit for
    this step, under its static load plus the transfer from ``accel`` (when ``com_height > 0``).

    The bore moment shares the patch's friction with the force: its limit is scaled by
    ``sqrt(1 - u^2)`` of the last step's utilisation ``u`` (a lagged, hence convex, coupling).
    """
    for i in range(wheel.shape[0]):
        wp = wheel[i]
        sc = scratch[i]
        if veh.com_height > 0.0:
            load = wp.normal_load + wp.transfer_x * accel[0] + wp.transfer_y * accel[1]
            share = max(load / wp.normal_load, MIN_LOAD_SHARE)
            sc.limit = wp.grip * wp.mu_n * share
            sc.rolling = wp.rolling_torque * share
        else:
            share = 1.0
            sc.limit = wp.grip * wp.mu_n
            sc.rolling = wp.rolling_torque
        if wp.bore_moment > 0.0:
            st = ws[i]
            u = math.sqrt(st.force_x * st.force_x + st.force_y * st.force_y) / (wp.mu_n * share)
            sc.bore = wp.bore_moment * share * math.sqrt(max(0.0, 1.0 - u * u))


@njit(cache=True)
def _bore_potential(w, wheel, scratch, dt):
    """The bore moments' incremental potential ``dt M sqrt(r_ref^2 + z^2)`` at chassis yaw rate ``w``
    (``z = w + steering rate``: the wheel's yaw rate over the floor)."""
    e = 0.0
    for i in range(wheel.shape[0]):
        sc = scratch[i]
        if sc.bore > 0.0:
            z = w + sc.steer_rate
            e += dt * sc.bore * math.sqrt(wheel[i].bore_rate_ref2 + z * z)
    return e


@njit(cache=True)
def servos_and_motors(torque, target, wheel, ws, veh, scratch, accel, dt):
    """Move each steering servo toward its quantised target at the rate limit; saturate the torque
    command at the limit and scale it by the motor's gain (into ``ws.torque``)."""
    max_turn = veh.steering_rate * dt
    _normal_loads(wheel, ws, veh, scratch, accel, dt)
    for i in range(wheel.shape[0]):
        st = ws[i]
        wp = wheel[i]
        d = quantize(target[i], veh.steering_step) - st.servo
        if d > max_turn:
            d = max_turn
        elif d < -max_turn:
            d = -max_turn
        st.servo += d
        steer = st.servo * wp.steering_scale + wp.steering_offset + st.compliance
        sc = scratch[i]
        # an offset contact swings along the rolling direction as the wheel steers
        sc.roll_bias = -wp.contact_offset * (steer - sc.steer) / dt if dt > 0.0 else 0.0
        if wp.bore_moment > 0.0:
            sc.steer_rate = (steer - sc.steer) / dt if dt > 0.0 else 0.0
        sc.steer = steer
        t = torque[i]
        lim = wp.torque_limit
        if t * st.spin > 0.0:  # motoring: the torque falls with speed
            lim *= max(0.0, 1.0 - abs(st.spin) / wp.no_load_speed)
        st.torque = wp.motor_gain * (lim if t > lim else (-lim if t < -lim else t))


@njit(cache=True)
def physics_step(yaw, vx, vy, w, torque, target, wheel, ws, veh, scratch, cscr, accel, dt):
    """Servos, motors and contact solve of one physics step of one vehicle; returns the chassis'
    world force and torque and its end-of-step twist. ``accel``: the last step's centre-of-mass
    acceleration in the vehicle frame (for the load transfer)."""
    servos_and_motors(torque, target, wheel, ws, veh, scratch, accel, dt)
    return contact_step(yaw, vx, vy, w, wheel, ws, veh, scratch, cscr, dt)


# --- casters: forks on swivel joints, their contacts kept by Chipmunk --------------------
@njit(cache=True)
def _copy_record(state, h, r_in, out, r_out):
    """Write a body's current angle, position, velocity and angular velocity back into its
    output record (the batched setter writes every listed field of every body)."""
    s = r_in * h[H_STATE_STRIDE]
    o = r_out * h[H_FORCE_STRIDE]
    out[o + h[H_OUT_ANGLE]] = state[s + h[H_ANGLE]]
    out[o + h[H_OUT_POSITION]] = state[s + h[H_POSITION]]
    out[o + h[H_OUT_POSITION] + 1] = state[s + h[H_POSITION] + 1]
    out[o + h[H_OUT_VELOCITY]] = state[s + h[H_VELOCITY]]
    out[o + h[H_OUT_VELOCITY] + 1] = state[s + h[H_VELOCITY] + 1]
    out[o + h[H_OUT_ANGULAR_VELOCITY]] = state[s + h[H_ANGULAR_VELOCITY]]


@njit(cache=True, inline="always")
def _set_record(out, h, r, angle, px, py, vx, vy, w):
    """Set body record ``r``'s angle, position, velocity and angular velocity, with no force or
    torque (a body the compiled step places itself: the casters' anchors, the implicit forks)."""
    o = r * h[H_FORCE_STRIDE]
    out[o + h[H_OUT_ANGLE]] = angle
    out[o + h[H_OUT_POSITION]] = px
    out[o + h[H_OUT_POSITION] + 1] = py
    out[o + h[H_OUT_VELOCITY]] = vx
    out[o + h[H_OUT_VELOCITY] + 1] = vy
    out[o + h[H_OUT_ANGULAR_VELOCITY]] = w
    out[o + h[H_FORCE]] = 0.0
    out[o + h[H_FORCE] + 1] = 0.0
    out[o + h[H_TORQUE]] = 0.0


@njit(cache=True)
def swivel_torque(rate, friction, slip):
    """The regularised swivel friction on the fork turning at ``rate`` relative to the chassis,
    N m: ``-friction * rate / sqrt(rate^2 + slip^2)``, Coulomb's ``-friction * sign(rate)``
    above the slip speed ``slip`` (rad/s), viscous below it."""
    return -friction * rate / math.sqrt(rate * rate + slip * slip)


@njit(cache=True)
def caster_contacts(state, h, caster, records, veh, out, dt):
    """Each caster's rolling resistance, and its contact's anchor for Chipmunk.

    The fork (a body whose origin is the swivel axis) carries its wheel's contact
    ``trail`` behind the axis along its heading. Rolling resistance, a smooth
    Coulomb force ``-c_rr N v_roll / sqrt(v_roll^2 + eps^2)`` along the heading at the
    contact, is applied to the fork as a force (it is weak and smooth: explicit is
    stable). The sideways grip is Chipmunk's: a groove joint with a friction-limited
    ``max_force`` keeps the contact on the line through itself along the heading,
    against a kinematic anchor body placed here at the contact (at rest), so the
    wheel rolls freely and slides sideways only beyond its friction limit.

    Chipmunk moves every body by its velocity (``dt`` s) before it solves the joints. With
    ``anchor_lead`` 1 the anchor goes where the contact is then; with 0 (v0) where it is now,
    ``speed * dt`` behind along the groove, which lengthens the lever arm of the groove's
    force about the swivel by as much: at 100 Hz and 0.4 m/s, 8 % of a 5 cm trail, so the
    swivel friction's sideways force on the chassis came out 8 % short (a first-order error,
    the largest of the random tasks' smooth runs in the README's convergence study).
    """
    nc = caster.shape[0]
    wc = state[records[0] * h[H_STATE_STRIDE] + h[H_ANGULAR_VELOCITY]]
    for j in range(nc):
        rf = records[1 + j]
        ra = records[1 + nc + j]
        s = rf * h[H_STATE_STRIDE]
        phi = state[s + h[H_ANGLE]]
        c = math.cos(phi)
        sn = math.sin(phi)
        rx = -caster[j].trail * c  # the contact from the swivel axis, world frame
        ry = -caster[j].trail * sn
        w = state[s + h[H_ANGULAR_VELOCITY]]
        vx = state[s + h[H_VELOCITY]] - w * ry
        vy = state[s + h[H_VELOCITY] + 1] + w * rx
        roll = vx * c + vy * sn
        f = -caster[j].drag * roll / math.sqrt(roll * roll + veh.eps2)
        _copy_record(state, h, rf, out, rf)
        o = rf * h[H_FORCE_STRIDE]
        out[o + h[H_FORCE]] = f * c
        out[o + h[H_FORCE] + 1] = f * sn
        out[o + h[H_TORQUE]] = rx * f * sn - ry * f * c
        if caster[j].swivel_slip > 0.0:
            tau = swivel_torque(w - wc, caster[j].swivel_friction, caster[j].swivel_slip)
            out[o + h[H_TORQUE]] += tau
            out[records[0] * h[H_FORCE_STRIDE] + h[H_TORQUE]] -= tau
        # the anchor: at the contact (now, or when Chipmunk solves), at rest
        px = state[s + h[H_POSITION]]
        py = state[s + h[H_POSITION] + 1]
        if caster[j].anchor_lead > 0.0:  # Chipmunk first moves the fork by dt of its velocity
            px += dt * state[s + h[H_VELOCITY]]
            py += dt * state[s + h[H_VELOCITY] + 1]
            rx = -caster[j].trail * math.cos(phi + dt * w)
            ry = -caster[j].trail * math.sin(phi + dt * w)
        _set_record(out, h, ra, 0.0, px + rx, py + ry, 0.0, 0.0, 0.0)


@njit(cache=True)
def implicit_caster_rows(state, h, records, caster, caster_state, cscr, dt):
    """Each implicit caster's rows and limits for this step's contact solve, at the fork's present
    heading (``caster_solver="implicit"``; ``cscr``: (C,) ``CASTER_SCRATCH``).

    The caster is massless here (its mass rides on the chassis at the swivel axis): its wheel's
    contact, ``trail`` behind the axis along the fork's heading, takes a sideways force from the
    floor that the fork passes to the chassis whole (the swivel bearing takes its moment), so the
    chassis feels that force at the contact, and the rolling resistance along the heading. The
    sideways force is an elastic stick in series with a Coulomb slider (:func:`caster_side_force`)
    whose limit is the smaller of the swivel's ``T_s / trail`` (the swivel slips: the fork turns)
    and the wheel's ``mu N`` (the wheel slides).
    """
    s0 = records[0] * h[H_STATE_STRIDE]
    yaw = state[s0 + h[H_ANGLE]]
    c = math.cos(yaw)
    sn = math.sin(yaw)
    for j in range(cscr.shape[0]):
        cp = caster[j]
        cs = cscr[j]
        phi = state[records[1 + j] * h[H_STATE_STRIDE] + h[H_ANGLE]]
        hx = math.cos(phi)
        hy = math.sin(phi)
        rx = c * cp.offset_x - sn * cp.offset_y - cp.trail * hx  # the contact from the centre of mass
        ry = sn * cp.offset_x + c * cp.offset_y - cp.trail * hy
        cs.lat_x = -hy
        cs.lat_y = hx
        cs.lat_w = hy * ry + hx * rx
        cs.roll_x = hx
        cs.roll_y = hy
        cs.roll_w = hy * rx - hx * ry
        cs.limit = min(cp.swivel_friction / cp.trail, cp.mu_n)
        cs.stick = cp.stick
        cs.free = caster_state[j].held_force / cs.stick
        cs.drag = cp.drag


@njit(cache=True)
def implicit_caster_update(state, h, records, caster, caster_state, cscr, ux, uy, uw, out, dt):
    """After the contact solve (end-of-step chassis twist ``(ux, uy, uw)``): each implicit
    caster's held force, and its fork's swing over the step, written into the fork's output
    record (a kinematic body: Chipmunk moves it by the velocities set here) with the contact's
    anchor at rest under the wheel.

    What the stick does not take up of the contact's sideways motion slips: in the swivel (the
    fork turns relative to the chassis at that speed over the trail) or, when the wheel's grip is
    the smaller limit, on the floor (the fork holds its swivel angle). A free caster's swing
    (``da/dt = -(V / trail) sin a`` toward trailing its axis' velocity ``V``) is integrated exactly
    over the step, and a slipping swivel's swing is scaled as the free one's is, so a fast,
    short-trailed caster neither overshoots nor oscillates."""
    s0 = records[0] * h[H_STATE_STRIDE]
    yaw = state[s0 + h[H_ANGLE]]
    c = math.cos(yaw)
    sn = math.sin(yaw)
    gx = state[s0 + h[H_POSITION]]
    gy = state[s0 + h[H_POSITION] + 1]
    nc = cscr.shape[0]
    for j in range(nc):
        cp = caster[j]
        cs = cscr[j]
        lat, _ = _caster_velocities(cs, ux, uy, uw)
        f = caster_side_force(cs.limit, cs.stick, lat - cs.free)[0]
        caster_state[j].held_force = f
        px = c * cp.offset_x - sn * cp.offset_y  # the swivel axis from the centre of mass
        py = sn * cp.offset_x + c * cp.offset_y
        vpx = ux - uw * py  # its velocity
        vpy = uy + uw * px
        rf = records[1 + j]
        phi = state[rf * h[H_STATE_STRIDE] + h[H_ANGLE]]
        turn = 0.0  # the fork's turn relative to the chassis over the step, rad
        if cp.swivel_friction <= cp.mu_n * cp.trail:
            turn = dt * (lat - cs.free + f / cs.stick) / cp.trail
            speed = math.sqrt(vpx * vpx + vpy * vpy)
            a = speed * dt / cp.trail
            if a > 0.0 and turn != 0.0:
                rel = phi - math.atan2(vpy, vpx)
                rel -= 2.0 * math.pi * math.floor((rel + math.pi) / (2.0 * math.pi))
                exact = 2.0 * math.atan(math.tan(0.5 * rel) * math.exp(-a)) - rel
                explicit = -a * math.sin(rel)
                den = explicit - dt * uw
                if abs(den) > 1e-12:
                    ratio = (exact - dt * uw) / den
                    top = math.expm1(a) / a
                    turn *= min(max(ratio, 0.0), top)
        _set_record(out, h, rf, phi, gx + px, gy + py, vpx, vpy, uw + turn / dt)
        cx = gx + px - cp.trail * math.cos(phi)
        _set_record(out, h, records[1 + nc + j], 0.0, cx, gy + py - cp.trail * math.sin(phi), 0.0, 0.0, 0.0)


# --- one vehicle's physics step, on its space's records --------------------------------
@njit(cache=True)
def substep_one(
    m, state, h, records, torque, target, wheel, caster, ws, veh, scratch, body, caster_state, cscr, dt, out
):
    """:func:`physics_step` and :func:`caster_contacts` of vehicle ``m``, reading and writing its
    space's Pymunk records.

    ``state`` and ``out``: flat float buffers of records laid out as
    ``pymunk.batch.get_body_layout`` says (the offsets in ``h``, the ``H_*`` slots);
    ``records``: the record of the chassis, then of each fork, then of each anchor. The
    output records take every body's force and torque and its state written back (or,
    for an anchor, set). The per-vehicle arrays carry the fleet's leading ``M`` axis.

    The drive wheels' implicit solve and Chipmunk's joints (the casters) are coupled by a
    lagged estimate of the joints' force on the chassis: the chassis velocity Chipmunk
    produced minus the one the last solve predicted is the joints' impulse beyond the
    estimate, so the estimate accumulates it; the solve then takes the estimate as an
    external force (a shift of the momentum it starts from) and the tyres react to the
    casters within the step instead of one step late. Without it the splitting error
    is of first order in ``dt`` with a large constant (the casters' friction-limited
    contacts are stiff): rotation errors several points off at 100 Hz physics.
    """
    r = records[0]
    _copy_record(state, h, r, out, r)
    s = r * h[H_STATE_STRIDE]
    v = veh[m]
    b = body[m]
    vx, vy, w = state[s + h[H_VELOCITY]], state[s + h[H_VELOCITY] + 1], state[s + h[H_ANGULAR_VELOCITY]]
    # the joints' force: what moved the chassis off the last prediction, accumulated
    jf = b.joint_force
    implicit = cscr.shape[1] > 0
    if implicit:  # no joints: the casters are in the contact solve
        implicit_caster_rows(state, h, records, caster[m], caster_state[m], cscr[m], dt)
    else:
        jf[0] += v.mass * (vx - b.predicted[0]) / dt
        jf[1] += v.mass * (vy - b.predicted[1]) / dt
        jf[2] += v.inertia * (w - b.predicted[2]) / dt
    fx, fy, tq, ux, uy, uw = physics_step(
        state[s + h[H_ANGLE]], vx + dt * jf[0] / v.mass, vy + dt * jf[1] / v.mass, w + dt * jf[2] / v.inertia,
        torque[m], target[m], wheel[m], ws[m], v, scratch[m], cscr[m], b.accel, dt,
    )  # fmt: skip
    if v.com_height > 0.0:  # the chassis' acceleration over this step, vehicle frame (lagged a step)
        yaw = state[s + h[H_ANGLE]]
        ax = (fx + jf[0]) / v.mass
        ay = (fy + jf[1]) / v.mass
        b.accel[0] = math.cos(yaw) * ax + math.sin(yaw) * ay
        b.accel[1] = -math.sin(yaw) * ax + math.cos(yaw) * ay
    b.predicted[0] = ux
    b.predicted[1] = uy
    b.predicted[2] = uw
    o = r * h[H_FORCE_STRIDE]
    out[o + h[H_FORCE]] = fx
    out[o + h[H_FORCE] + 1] = fy
    out[o + h[H_TORQUE]] = tq
    if implicit:
        implicit_caster_update(state, h, records, caster[m], caster_state[m], cscr[m], ux, uy, uw, out, dt)
    else:
        caster_contacts(state, h, caster[m], records, veh[m], out, dt)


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
def body_state(m, state, h, records, veh, caster, out, caster_out):
    """Vehicle ``m``'s reference-point pose and world twist (into ``out[m]``, ``VEHICLE_STATE``)
    from its chassis record in ``state`` (the body's origin is the centre of mass), and its
    casters' headings and rolling speeds (into ``caster_out[m]``, ``CASTER_STATE``)."""
    s = records[0] * h[H_STATE_STRIDE]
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
    for j in range(caster.shape[1]):
        f = records[1 + j] * h[H_STATE_STRIDE]
        phi = state[f + h[H_ANGLE]]
        rel = phi - yaw
        cs = caster_out[m, j]
        cs.angle = phi
        cs.swivel = rel - 2.0 * math.pi * math.floor((rel + math.pi) / (2.0 * math.pi))
        wf = state[f + h[H_ANGULAR_VELOCITY]]
        tr = caster[m, j].trail
        vx = state[f + h[H_VELOCITY]] + wf * tr * math.sin(phi)
        vy = state[f + h[H_VELOCITY] + 1] - wf * tr * math.cos(phi)
        cs.rolling_speed = vx * math.cos(phi) + vy * math.sin(phi)


@njit(cache=True)
def physics_vehicle(
    m, h, pointers, counts, state, out, records,
    torque, target, wheel, caster, ws, veh, scratch, body, caster_state, cscr, dt, steps,
):  # fmt: skip
    """``steps`` physics steps of vehicle ``m``, then its chassis and caster states (one vehicle of
    :func:`physics_period`; it touches row ``m`` of every array and vehicle ``m``'s space only, so
    vehicles may run on different threads). Returns False if Pymunk changed one of its buffers'
    capacity."""
    p = pointers[m]
    for _ in range(steps):
        counts[m, 0, 0] = 0
        _call_each_body(h[H_EACH_BODY], p[P_SPACE], h[H_GET_FUNC], p[P_GET_DATA])
        substep_one(
            m, state[m], h, records[m], torque, target, wheel, caster, ws, veh, scratch, body, caster_state,
            cscr, dt, out[m],
        )  # fmt: skip
        counts[m, 1, 0] = 0
        _call_each_body(h[H_EACH_BODY], p[P_SPACE], h[H_SET_FUNC], p[P_SET_DATA])
        _call_space_step(h[H_SPACE_STEP], p[P_SPACE], dt)
    counts[m, 0, 0] = 0
    _call_each_body(h[H_EACH_BODY], p[P_SPACE], h[H_GET_FUNC], p[P_GET_DATA])
    body_state(m, state[m], h, records[m], veh, caster, body, caster_state)
    body[m].time += steps * dt
    return counts[m, 0, 1] == h[H_GET_MAX] and counts[m, 1, 1] == h[H_SET_MAX]


@njit(cache=True)
def physics_period(
    h, pointers, counts, state, out, records, active,
    torque, target, wheel, caster, ws, veh, scratch, body, caster_state, cscr, dt, steps,
):  # fmt: skip
    """``steps`` physics steps of every active vehicle, then its chassis and caster states, in one
    call; the other vehicles' spaces are not stepped.

    Each step of vehicle ``m`` (:func:`physics_vehicle`): its bodies' states in one pass
    (``cpSpaceEachBody`` with Pymunk's batched getter, into ``state[m]``),
    :func:`substep_one`, its bodies' forces, torques and states in one pass (the batched
    setter, from ``out[m]``), one ``cpSpaceStep`` of its space (which also solves its
    casters' joints). ``h``: entry points and layouts (``H_*``); ``pointers[m]``: its space
    and buffer descriptors (``P_*``); ``counts[m]``: int32 views of its two buffers'
    (element count, capacity), the count reset before each pass (the getter appends, the
    setter reads from the start), :class:`hermies_env.fleet.SpaceIO`. Returns False if
    Pymunk changed a buffer's capacity (it reallocated it, and no longer writes into
    ``state``): the caller must raise.
    """
    ok = True
    for m in range(active.shape[0]):
        if active[m]:
            ok &= physics_vehicle(
                m, h, pointers, counts, state, out, records,
                torque, target, wheel, caster, ws, veh, scratch, body, caster_state, cscr, dt, steps,
            )  # fmt: skip
    return ok


@intrinsic
def claim(typingctx, counter, size):
    """Atomically add ``size`` to ``counter[0]`` (an int64 array) and return its previous value:
    threads sharing the counter each take a different range ``[value, value + size)``."""
    sig = types.int64(counter, size)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.bitcast(ary.data, ir.IntType(64).as_pointer())
        return builder.atomic_rmw("add", ptr, args[1], "seq_cst")

    return sig, codegen


@njit(cache=True)
def space_calls(h, pointers, counts, m, steps, dt):
    """The Chipmunk calls of :func:`physics_period` for vehicle ``m`` alone (read, write, step,
    ``steps`` times, then a read), with whatever its output records hold: for timing them apart
    from the contact solve."""
    p = pointers[m]
    for _ in range(steps):
        counts[m, 0, 0] = 0
        _call_each_body(h[H_EACH_BODY], p[P_SPACE], h[H_GET_FUNC], p[P_GET_DATA])
        counts[m, 1, 0] = 0
        _call_each_body(h[H_EACH_BODY], p[P_SPACE], h[H_SET_FUNC], p[P_SET_DATA])
        _call_space_step(h[H_SPACE_STEP], p[P_SPACE], dt)
    counts[m, 0, 0] = 0
    _call_each_body(h[H_EACH_BODY], p[P_SPACE], h[H_GET_FUNC], p[P_GET_DATA])
