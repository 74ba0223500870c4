"""Compiled hot path of the plant: the linearised-implicit contact solve of one physics step.

See :mod:`hermies_env.plant` for the method. Written as plain loops over the
wheels and casters and compiled by Numba; :func:`physics_step` advances one vehicle;
the arrays are packed in the layout below so that a call costs little.
"""

from __future__ import annotations

import math

from numba import njit

# --- packed layout -------------------------------------------------------------
# wheel parameters wp (N, 9): offset x, offset y (from the centre of mass), rolling
# radius, spin inertia, mu N, rolling-resistance torque scale, torque limit,
# steering offset, motor gain (actual / commanded torque)
WP_OX, WP_OY, WP_R, WP_J, WP_MUN, WP_RRN, WP_TMAX, WP_STEER_OFF, WP_MOTOR_GAIN = range(9)
# caster parameters cp (C, 3): offset x, offset y, drag force
# wheel state ws (N, 10): spin, spin angle, servo angle, slip (2), force (2),
# ground speed, peak utilisation, applied torque
WS_SPIN, WS_ANGLE, WS_SERVO, WS_SLIP_X, WS_SLIP_Y, WS_FX, WS_FY, WS_GROUND, WS_PEAK, WS_TAU = range(10)
# constants k (7,): mass, yaw inertia, dt, s_ref^2, eps^2, steering step, max turn per step
K_MASS, K_INERTIA, K_DT, K_SREF2, K_EPS2, K_STEER_Q, K_MAX_TURN = range(7)

#: Newton iterations of the implicit step: at most, and the velocity step (m/s) below which it stops.
MAX_NEWTON = 12
NEWTON_TOL = 1e-11
#: Newton steps smaller than this (m/s) are taken whole: the potential is locally quadratic.
LINE_SEARCH_ABOVE = 1e-6


@njit(cache=True)
def _caster_velocity(cp, j, cy, sy, vx, vy, w):
    """World offset (rx, ry) of caster ``j`` from the centre of mass and its velocity (cvx, cvy)."""
    rx = cy * cp[j, 0] - sy * cp[j, 1]
    ry = sy * cp[j, 0] + cy * cp[j, 1]
    return rx, ry, vx - w * ry, vy + w * rx


@njit(cache=True)
def _energy(vx, vy, w, wp, cp, ws, kc, scratch, cy, sy, vx0, vy0, w0, spin_new, step):
    """The incremental potential of the implicit step, at chassis twist (vx, vy, w)
    and spins ``spin_new + step * scratch[:, 8]`` (the Newton direction of the spins)."""
    m = kc[K_MASS]
    dt = kc[K_DT]
    s_ref2 = kc[K_SREF2]
    eps2 = kc[K_EPS2]
    e = 0.5 * m * ((vx - vx0) ** 2 + (vy - vy0) ** 2) + 0.5 * kc[K_INERTIA] * (w - w0) ** 2
    for i in range(wp.shape[0]):
        sc = scratch[i]
        om = spin_new[i] + step * sc[8]
        Ri = wp[i, WP_R]
        sx = sc[0] * vx + sc[1] * vy + sc[2] * w - Ri * om
        sl = sc[3] * vx + sc[4] * vy + sc[5] * w
        d = om - ws[i, WS_SPIN]
        e += 0.5 * wp[i, WP_J] * d * d - dt * ws[i, WS_TAU] * om
        e += dt * wp[i, WP_MUN] * math.sqrt(s_ref2 + sx * sx + sl * sl)
        ug = Ri * om
        e += dt * (wp[i, WP_RRN] / Ri) * math.sqrt(ug * ug + eps2)
    for j in range(cp.shape[0]):
        drag = cp[j, 2]
        if drag == 0.0:
            continue
        rx, ry, cvx, cvy = _caster_velocity(cp, j, cy, sy, vx, vy, w)
        e += dt * drag * math.sqrt(cvx * cvx + cvy * cvy + eps2)
    return e


@njit(cache=True)
def contact_step(yaw, vx, vy, w, wp, cp, ws, kc, scratch, steer):
    """Contact solve of one physics step of one vehicle (packed arrays, layout above).

    Backward Euler on the chassis twist and the wheel spins with the tyre,
    caster and rolling-resistance forces at the END of the step. Every one of
    those forces is minus the gradient of a convex potential (the tyre's is
    ``mu N sqrt(s_ref^2 + |s|^2)`` of its slip), so the implicit step is the
    unique minimiser of a strictly convex incremental potential; Newton's method
    with a backtracking line search finds it (usually in one to three
    iterations). The wheel spins are eliminated in each Newton solve (each
    couples only to its own contact), leaving a 3x3 system.

    Reads the applied torques ``ws[:, WS_TAU]`` and the true steering angles
    ``steer``; updates the spins, spin angles, slips, forces (wheel frame, on
    the exact curve, so inside the friction circle), ground speeds and peak
    utilisations in ``ws``; returns the world force and torque on the chassis
    (about its centre of mass) for Pymunk to integrate. ``scratch`` is an
    (N, 19) buffer.
    """
    n = wp.shape[0]
    m = kc[K_MASS]
    inertia = kc[K_INERTIA]
    dt = kc[K_DT]
    s_ref2 = kc[K_SREF2]
    eps2 = kc[K_EPS2]
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    # slip Jacobians G (rows: rolling, lateral; columns: vx, vy, w), fixed over the step
    for i in range(n):
        ox = wp[i, WP_OX]
        oy = wp[i, WP_OY]
        rx = cy * ox - sy * oy
        ry = sy * ox + cy * oy
        phi = yaw + steer[i]
        ce = math.cos(phi)
        se = math.sin(phi)
        sc = scratch[i]
        sc[0] = ce
        sc[1] = se
        sc[2] = se * rx - ce * ry
        sc[3] = -se
        sc[4] = ce
        sc[5] = ce * rx + se * ry
    spin_new = scratch[:, 18]  # the spin iterate
    for i in range(n):
        spin_new[i] = ws[i, WS_SPIN]
    ux = vx
    uy = vy
    uw = w
    for _it in range(MAX_NEWTON):
        # gradient g = M (u - u0) - dt Q(u) and Hessian H = M - dt dQ/du, spins eliminated
        a00 = m
        a01 = 0.0
        a02 = 0.0
        a10 = 0.0
        a11 = m
        a12 = 0.0
        a20 = 0.0
        a21 = 0.0
        a22 = inertia
        # q = -g_c (the chassis gradient), r = the Schur-reduced right-hand side
        q0 = -(m * (ux - vx))
        q1 = -(m * (uy - vy))
        q2 = -(inertia * (uw - w))
        r0 = q0
        r1 = q1
        r2 = q2
        for i in range(n):
            sc = scratch[i]
            g00 = sc[0]
            g01 = sc[1]
            g02 = sc[2]
            g10 = sc[3]
            g11 = sc[4]
            g12 = sc[5]
            Ri = wp[i, WP_R]
            om = spin_new[i]
            sx = g00 * ux + g01 * uy + g02 * uw - Ri * om
            sl = g10 * ux + g11 * uy + g12 * uw
            muN = wp[i, WP_MUN]
            rho2 = s_ref2 + sx * sx + sl * sl
            rho = math.sqrt(rho2)
            k = muN / rho
            fx = -k * sx
            fy = -k * sl
            k3 = muN / (rho2 * rho)
            # K = dF/ds = -mu N (I / rho - s s^T / rho^3), negative definite
            kxx = -k + k3 * sx * sx
            kxy = k3 * sx * sl
            kyy = -k + k3 * sl * sl
            ug = Ri * om
            den_rr = math.sqrt(ug * ug + eps2)
            t_rr = -wp[i, WP_RRN] * ug / den_rr
            d_rr = -wp[i, WP_RRN] * Ri * eps2 / (den_rr * den_rr * den_rr)
            # wheel row: H_ww dOm + H_wc . dU = -g_w
            hww = wp[i, WP_J] - dt * (Ri * Ri * kxx + d_rr)
            gw = wp[i, WP_J] * (om - ws[i, WS_SPIN]) - dt * (ws[i, WS_TAU] - Ri * fx + t_rr)
            c = dt * Ri
            hw0 = c * (kxx * g00 + kxy * g10)
            hw1 = c * (kxx * g01 + kxy * g11)
            hw2 = c * (kxx * g02 + kxy * g12)
            # dOm = (-g_w - H_wc . dU) / H_ww
            sc[6] = -gw / hww
            sc[7] = gw
            sc[9] = hw0 / hww
            sc[10] = hw1 / hww
            sc[11] = hw2 / hww
            # K G (2x3)
            kg0 = kxx * g00 + kxy * g10
            kg1 = kxx * g01 + kxy * g11
            kg2 = kxx * g02 + kxy * g12
            kl0 = kxy * g00 + kyy * g10
            kl1 = kxy * g01 + kyy * g11
            kl2 = kxy * g02 + kyy * g12
            # chassis rows: H_cc -= dt G^T K G, Schur term - H_cw H_wc^T / H_ww (H_cw = H_wc)
            a00 -= dt * (g00 * kg0 + g10 * kl0) + hw0 * sc[9]
            a01 -= dt * (g00 * kg1 + g10 * kl1) + hw0 * sc[10]
            a02 -= dt * (g00 * kg2 + g10 * kl2) + hw0 * sc[11]
            a10 -= dt * (g01 * kg0 + g11 * kl0) + hw1 * sc[9]
            a11 -= dt * (g01 * kg1 + g11 * kl1) + hw1 * sc[10]
            a12 -= dt * (g01 * kg2 + g11 * kl2) + hw1 * sc[11]
            a20 -= dt * (g02 * kg0 + g12 * kl0) + hw2 * sc[9]
            a21 -= dt * (g02 * kg1 + g12 * kl1) + hw2 * sc[10]
            a22 -= dt * (g02 * kg2 + g12 * kl2) + hw2 * sc[11]
            # rhs: -g_c - H_cw (-g_w / H_ww), with -g_c += dt G^T F
            q0 += dt * (g00 * fx + g10 * fy)
            q1 += dt * (g01 * fx + g11 * fy)
            q2 += dt * (g02 * fx + g12 * fy)
            r0 += dt * (g00 * fx + g10 * fy) - hw0 * sc[6]
            r1 += dt * (g01 * fx + g11 * fy) - hw1 * sc[6]
            r2 += dt * (g02 * fx + g12 * fy) - hw2 * sc[6]
        for j in range(cp.shape[0]):
            drag = cp[j, 2]
            if drag == 0.0:
                continue
            rx, ry, cvx, cvy = _caster_velocity(cp, j, cy, sy, ux, uy, uw)
            rho2 = cvx * cvx + cvy * cvy + eps2
            rho = math.sqrt(rho2)
            k = drag / rho
            k3 = drag / (rho2 * rho)
            kxx = -k + k3 * cvx * cvx
            kxy = k3 * cvx * cvy
            kyy = -k + k3 * cvy * cvy
            # H = [[1, 0, -ry], [0, 1, rx]];  H_cc -= dt H^T K H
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
        # Cramer's rule for the 3x3 Newton system
        c00 = a11 * a22 - a12 * a21
        c01 = a12 * a20 - a10 * a22
        c02 = a10 * a21 - a11 * a20
        det = a00 * c00 + a01 * c01 + a02 * c02
        d0 = (r0 * c00 + r1 * (a02 * a21 - a01 * a22) + r2 * (a01 * a12 - a02 * a11)) / det
        d1 = (r0 * c01 + r1 * (a00 * a22 - a02 * a20) + r2 * (a02 * a10 - a00 * a12)) / det
        d2 = (r0 * c02 + r1 * (a01 * a20 - a00 * a21) + r2 * (a00 * a11 - a01 * a10)) / det
        big = abs(d0) + abs(d1) + abs(d2)
        for i in range(n):
            sc = scratch[i]
            sc[8] = sc[6] - (sc[9] * d0 + sc[10] * d1 + sc[11] * d2)  # dOm
            big += abs(wp[i, WP_R] * sc[8])
        t = 1.0
        if big > LINE_SEARCH_ABOVE:
            # backtracking (Armijo) line search on the convex potential; the slope
            # g . d = -d^T H d is negative for the Newton direction
            slope = -(q0 * d0 + q1 * d1 + q2 * d2)
            for i in range(n):
                slope += scratch[i, 7] * scratch[i, 8]
            e0 = _energy(ux, uy, uw, wp, cp, ws, kc, scratch, cy, sy, vx, vy, w, spin_new, 0.0)
            for _ls in range(30):
                e1 = _energy(
                    ux + t * d0,
                    uy + t * d1,
                    uw + t * d2,
                    wp,
                    cp,
                    ws,
                    kc,
                    scratch,
                    cy,
                    sy,
                    vx,
                    vy,
                    w,
                    spin_new,
                    t,
                )
                if e1 <= e0 + 1e-4 * t * slope:
                    break
                t *= 0.5
        ux += t * d0
        uy += t * d1
        uw += t * d2
        for i in range(n):
            spin_new[i] += t * scratch[i, 8]
        if big * t < NEWTON_TOL:
            break

    # forces on the exact curves at the converged end-of-step state
    fwx = 0.0
    fwy = 0.0
    tq = 0.0
    for i in range(n):
        sc = scratch[i]
        Ri = wp[i, WP_R]
        om = spin_new[i]
        sx = sc[0] * ux + sc[1] * uy + sc[2] * uw - Ri * om
        sl = sc[3] * ux + sc[4] * uy + sc[5] * uw
        s_p = math.sqrt(sx * sx + sl * sl)
        rho = math.sqrt(s_ref2 + s_p * s_p)
        k = wp[i, WP_MUN] / rho
        fx = -k * sx
        fy = -k * sl
        util = s_p / rho
        if util > ws[i, WS_PEAK]:
            ws[i, WS_PEAK] = util
        ws[i, WS_SPIN] = om
        ws[i, WS_ANGLE] += om * dt
        fwx += sc[0] * fx + sc[3] * fy
        fwy += sc[1] * fx + sc[4] * fy
        tq += sc[2] * fx + sc[5] * fy
        ws[i, WS_SLIP_X] = sx
        ws[i, WS_SLIP_Y] = sl
        ws[i, WS_FX] = fx
        ws[i, WS_FY] = fy
        ws[i, WS_GROUND] = sx + Ri * om
    for j in range(cp.shape[0]):
        drag = cp[j, 2]
        if drag == 0.0:
            continue
        rx, ry, cvx, cvy = _caster_velocity(cp, j, cy, sy, ux, uy, uw)
        k = drag / math.sqrt(cvx * cvx + cvy * cvy + eps2)
        fx = -k * cvx
        fy = -k * cvy
        fwx += fx
        fwy += fy
        tq += rx * fy - ry * fx
    return fwx, fwy, tq


@njit(cache=True)
def physics_step(yaw, vx, vy, w, torque, target, wp, cp, ws, kc, scratch, steer):
    """Servos, torque saturation and contact solve of one physics step (packed arrays)."""
    n = wp.shape[0]
    q = kc[K_STEER_Q]
    max_turn = kc[K_MAX_TURN]
    for i in range(n):
        goal = round(target[i] / q) * q
        d = goal - ws[i, WS_SERVO]
        if d > max_turn:
            d = max_turn
        elif d < -max_turn:
            d = -max_turn
        ws[i, WS_SERVO] += d
        steer[i] = ws[i, WS_SERVO] + wp[i, WP_STEER_OFF]
        t = torque[i]
        lim = wp[i, WP_TMAX]
        ws[i, WS_TAU] = wp[i, WP_MOTOR_GAIN] * (lim if t > lim else (-lim if t < -lim else t))
    return contact_step(yaw, vx, vy, w, wp, cp, ws, kc, scratch, steer)


# --- many vehicles per call (hermies_env.vector) --------------------------------
@njit(cache=True)
def physics_step_batch(
    state, state_stride, o_angle, o_vel, o_w, record, active,
    torque, target, wp, cp, ws, kc, scratch, steer,
    out, out_stride, o_force, o_torque,
):  # fmt: skip
    """:func:`physics_step` for M vehicles in one call: every wheel's tyre force at once.

    Vehicle ``m`` reads its chassis angle, velocity and angular velocity from
    record ``record[m]`` of ``state`` (a flat ``pymunk.batch`` float buffer of
    ``state_stride`` values a record; the field offsets ``o_*`` come from
    ``pymunk.batch.get_body_layout``) and writes its force and torque into
    record ``record[m]`` of ``out`` (laid out for ``pymunk.batch.set_space_bodies``).
    The per-vehicle arrays are stacked along a leading axis: ``torque``,
    ``target``, ``steer`` (M, N); ``wp`` (M, N, 9); ``cp`` (M, C, 3); ``ws``
    (M, N, 10); ``kc`` (M, 7); ``scratch`` (M, N, 12). An inactive vehicle
    (``active[m]`` false) is left alone and gets zero force and torque.

    Each vehicle goes through the very same :func:`physics_step` as a single
    plant, so the numbers are identical, operation for operation.
    """
    for m in range(wp.shape[0]):
        o = record[m] * out_stride
        if not active[m]:
            out[o + o_force] = 0.0
            out[o + o_force + 1] = 0.0
            out[o + o_torque] = 0.0
            continue
        s = record[m] * state_stride
        fx, fy, tq = physics_step(
            state[s + o_angle], state[s + o_vel], state[s + o_vel + 1], state[s + o_w],
            torque[m], target[m], wp[m], cp[m], ws[m], kc[m], scratch[m], steer[m],
        )  # fmt: skip
        out[o + o_force] = fx
        out[o + o_force + 1] = fy
        out[o + o_torque] = tq


@njit(cache=True)
def reference_poses(state, state_stride, o_angle, o_pos, record, com, pose):
    """(x, y, yaw) of each vehicle's reference point from its body's record (see ``VehiclePlant.pose``).

    ``com`` (M, 2) holds the centre of mass in vehicle coordinates; ``pose`` (M, 3) is written.
    """
    for m in range(com.shape[0]):
        s = record[m] * state_stride
        yaw = state[s + o_angle]
        c = math.cos(yaw)
        sn = math.sin(yaw)
        gx = com[m, 0]
        gy = com[m, 1]
        pose[m, 0] = state[s + o_pos] - (c * gx - sn * gy)
        pose[m, 1] = state[s + o_pos + 1] - (sn * gx + c * gy)
        pose[m, 2] = yaw
