"""Compiled hot path of the plant: the linearised-implicit contact solve of one physics step.

See :mod:`hermies_env.plant` for the method. Written as plain loops over the
wheels and casters and compiled by Numba; :func:`physics_step` advances one vehicle;
the arrays are packed in the layout below so that a call costs little.
"""

from __future__ import annotations

import math

import numpy as np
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


@njit(cache=True)
def contact_step(yaw, vx, vy, w, wp, cp, ws, kc, scratch, steer):
    """Contact solve of one physics step of one vehicle (packed arrays, layout above).

    Reads the applied torques ``ws[:, WS_TAU]`` and the true steering angles
    ``steer``; updates the spins, spin angles, slips, forces (wheel frame),
    ground speeds and peak utilisations in ``ws``; returns the world force and
    torque on the chassis (about its centre of mass) for Pymunk to integrate.
    ``scratch`` is an (N, 12) buffer.
    """
    m = kc[K_MASS]
    inertia = kc[K_INERTIA]
    dt = kc[K_DT]
    s_ref2 = kc[K_SREF2]
    eps2 = kc[K_EPS2]
    n = wp.shape[0]
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    a00 = m
    a01 = 0.0
    a02 = 0.0
    a10 = 0.0
    a11 = m
    a12 = 0.0
    a20 = 0.0
    a21 = 0.0
    a22 = inertia
    b0 = 0.0
    b1 = 0.0
    b2 = 0.0
    for i in range(n):
        ox = wp[i, WP_OX]
        oy = wp[i, WP_OY]
        rx = cy * ox - sy * oy
        ry = sy * ox + cy * oy
        phi = yaw + steer[i]
        ce = math.cos(phi)
        se = math.sin(phi)
        # slip Jacobian G: rows (rolling, lateral), columns (vx, vy, w)
        g00 = ce
        g01 = se
        g02 = se * rx - ce * ry
        g10 = -se
        g11 = ce
        g12 = ce * rx + se * ry
        Ri = wp[i, WP_R]
        sx = g00 * vx + g01 * vy + g02 * w - Ri * ws[i, WS_SPIN]
        sl = g10 * vx + g11 * vy + g12 * w
        rho2 = s_ref2 + sx * sx + sl * sl
        rho = math.sqrt(rho2)
        k = wp[i, WP_MUN] / rho
        fx = -k * sx
        fy = -k * sl
        k3 = wp[i, WP_MUN] / (rho2 * rho)
        # K = dF/ds = -mu N (I / rho - s s^T / rho^3)
        kxx = -k + k3 * sx * sx
        kxy = k3 * sx * sl
        kyy = -k + k3 * sl * sl
        # wheel rolling resistance, a smooth Coulomb torque on the spin
        ug = Ri * ws[i, WS_SPIN]
        den_rr = math.sqrt(ug * ug + eps2)
        t_rr = -wp[i, WP_RRN] * ug / den_rr
        d_rr = -wp[i, WP_RRN] * Ri * eps2 / (den_rr * den_rr * den_rr)
        # eliminate the spin: dOmega = alpha - beta . dU
        den = wp[i, WP_J] - dt * Ri * Ri * kxx - dt * d_rr
        alpha = dt * (ws[i, WS_TAU] - Ri * fx + t_rr) / den
        kg0 = kxx * g00 + kxy * g10
        kg1 = kxx * g01 + kxy * g11
        kg2 = kxx * g02 + kxy * g12
        c = dt * Ri / den
        be0 = c * kg0
        be1 = c * kg1
        be2 = c * kg2
        kl0 = kxy * g00 + kyy * g10
        kl1 = kxy * g01 + kyy * g11
        kl2 = kxy * g02 + kyy * g12
        h0 = Ri * (g00 * kxx + g10 * kxy)
        h1 = Ri * (g01 * kxx + g11 * kxy)
        h2 = Ri * (g02 * kxx + g12 * kxy)
        # A -= dt (G^T K G + R (G^T K e_x) beta^T)
        a00 -= dt * (g00 * kg0 + g10 * kl0 + h0 * be0)
        a01 -= dt * (g00 * kg1 + g10 * kl1 + h0 * be1)
        a02 -= dt * (g00 * kg2 + g10 * kl2 + h0 * be2)
        a10 -= dt * (g01 * kg0 + g11 * kl0 + h1 * be0)
        a11 -= dt * (g01 * kg1 + g11 * kl1 + h1 * be1)
        a12 -= dt * (g01 * kg2 + g11 * kl2 + h1 * be2)
        a20 -= dt * (g02 * kg0 + g12 * kl0 + h2 * be0)
        a21 -= dt * (g02 * kg1 + g12 * kl1 + h2 * be1)
        a22 -= dt * (g02 * kg2 + g12 * kl2 + h2 * be2)
        # b += G^T (F - R K e_x alpha)
        px = fx - Ri * kxx * alpha
        py = fy - Ri * kxy * alpha
        b0 += g00 * px + g10 * py
        b1 += g01 * px + g11 * py
        b2 += g02 * px + g12 * py
        sc = scratch[i]
        sc[0] = g00
        sc[1] = g01
        sc[2] = g02
        sc[3] = g10
        sc[4] = g11
        sc[5] = g12
        sc[6] = sx
        sc[7] = sl
        sc[8] = alpha
        sc[9] = be0
        sc[10] = be1
        sc[11] = be2

    for j in range(cp.shape[0]):
        drag = cp[j, 2]
        if drag == 0.0:
            continue
        ox = cp[j, 0]
        oy = cp[j, 1]
        rx = cy * ox - sy * oy
        ry = sy * ox + cy * oy
        cvx = vx - w * ry
        cvy = vy + w * rx
        rho2 = cvx * cvx + cvy * cvy + eps2
        rho = math.sqrt(rho2)
        k = drag / rho
        k3 = drag / (rho2 * rho)
        kxx = -k + k3 * cvx * cvx
        kxy = k3 * cvx * cvy
        kyy = -k + k3 * cvy * cvy
        # H = [[1, 0, -ry], [0, 1, rx]]; A -= dt H^T K H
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
        b0 += fx
        b1 += fy
        b2 += rx * fy - ry * fx

    b0 *= dt
    b1 *= dt
    b2 *= dt
    # Cramer's rule for A dU = b
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    du0 = (b0 * c00 + b1 * (a02 * a21 - a01 * a22) + b2 * (a01 * a12 - a02 * a11)) / det
    du1 = (b0 * c01 + b1 * (a00 * a22 - a02 * a20) + b2 * (a02 * a10 - a00 * a12)) / det
    du2 = (b0 * c02 + b1 * (a01 * a20 - a00 * a21) + b2 * (a00 * a11 - a01 * a10)) / det

    # forces on the exact curves at the predicted end-of-step state
    fwx = 0.0
    fwy = 0.0
    tq = 0.0
    for i in range(n):
        sc = scratch[i]
        g00 = sc[0]
        g01 = sc[1]
        g02 = sc[2]
        g10 = sc[3]
        g11 = sc[4]
        g12 = sc[5]
        Ri = wp[i, WP_R]
        d_spin = sc[8] - (sc[9] * du0 + sc[10] * du1 + sc[11] * du2)
        sx_p = sc[6] + g00 * du0 + g01 * du1 + g02 * du2 - Ri * d_spin
        sl_p = sc[7] + g10 * du0 + g11 * du1 + g12 * du2
        s_p = math.sqrt(sx_p * sx_p + sl_p * sl_p)
        rho = math.sqrt(s_ref2 + s_p * s_p)
        k = wp[i, WP_MUN] / rho
        fx = -k * sx_p
        fy = -k * sl_p
        util = s_p / rho
        if util > ws[i, WS_PEAK]:
            ws[i, WS_PEAK] = util
        spin_p = ws[i, WS_SPIN] + d_spin
        ug = Ri * spin_p
        t_rr = -wp[i, WP_RRN] * ug / math.sqrt(ug * ug + eps2)
        new_spin = ws[i, WS_SPIN] + dt * (ws[i, WS_TAU] - Ri * fx + t_rr) / wp[i, WP_J]
        ws[i, WS_SPIN] = new_spin
        ws[i, WS_ANGLE] += new_spin * dt
        fwx += g00 * fx + g10 * fy
        fwy += g01 * fx + g11 * fy
        tq += g02 * fx + g12 * fy
        ws[i, WS_SLIP_X] = sx_p
        ws[i, WS_SLIP_Y] = sl_p
        ws[i, WS_FX] = fx
        ws[i, WS_FY] = fy
        ws[i, WS_GROUND] = sx_p + Ri * spin_p
    vxp = vx + du0
    vyp = vy + du1
    wp = w + du2
    for j in range(cp.shape[0]):
        drag = cp[j, 2]
        if drag == 0.0:
            continue
        ox = cp[j, 0]
        oy = cp[j, 1]
        rx = cy * ox - sy * oy
        ry = sy * ox + cy * oy
        cvx = vxp - wp * ry
        cvy = vyp + wp * rx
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
