"""The Motor Driver: the per-wheel velocity loop, in floating point and as the robot's integer loop.

Section 6 of the report (Reister & Unseren): the Wheel Driver
(about 20 Hz, floating point, SI units) sends the Motor Driver a setpoint ``sp``, a
rate ``sp_dot`` and the array ``sine``; the Motor Driver (guaranteed 100 Hz,
integers only, encoder clicks and clock ticks) turns them into motor torques and
returns encoder readings.

:class:`MotorDriver`
    The floating-point loop of a vehicle's :class:`~hermies_env.vehicle.MotorDriverGains`:
    ``torque = kp (v_sp - v_enc) + ki (d_sp - d_enc) + kff a_sp`` (N*m), stateless
    (:mod:`hermies_env.motor_driver`, re-exported here).

:class:`IntegerMotorDriver`
    The same loop as the robot ran it, in 32-bit integers (emulated with numpy
    int64 and a :class:`Int32Checker` that raises ``OverflowError`` whenever an
    operand, product or sum leaves the int32 range), plus the constraint-error
    accumulation through ``sine`` that the report added for force control.

Integer units (wheel ``i``; ``mpc_i`` = the spec's nominal metres per click,
``dt`` = one tick)
----------------------------------------------------------------------------
=================  ======================================  =========================
quantity           one count is                            HERMIES-III (mpc 62.8 um)
=================  ======================================  =========================
encoder            1 click = ``mpc_i`` m                   62.8 um
velocity ``sp``    ``2**-SP_SHIFT`` click/tick             24.5 um/s (full 16 bits:
                                                           +-0.80 m/s)
acceleration       ``2**-SP_SHIFT`` click/tick per tick    2.45 mm/s^2
(setpoint change)
distance error     ``2**-SP_SHIFT`` click                  0.245 um
constraint error   ``1/SINE_ONE`` click of the reference   7.7 nm
                   wheel (the one with the smallest mpc)
torque             ``torque_limit_i / TORQUE_FULL_SCALE``  7.6 mN*m (limit 250 N*m)
=================  ======================================  =========================

``SP_SHIFT = 8`` gives sub-click velocity resolution (the plan's setpoint changes by
0.2097 m/s^2 * 0.01 s = 86 counts per tick instead of 0.33 clicks) while a
setpoint still fits 16 bits up to 0.80 m/s for HERMIES-III.

Overflow discipline (the report: "each integer should have less than 16 bits"
before a multiplication): every factor is saturated to 16 bits (``+-32767``)
before it is multiplied by a gain that is also below ``2**15``, so each product is
below ``2**30``; a product is then shifted right by the gain's own shift. Each
gain ``g`` (torque counts per input count) is stored as ``Q / 2**SH`` with the
largest ``SH`` that keeps ``Q <= 32767``. The constraint error's decay
``alpha * dt * e`` (``alpha dt`` with 12 fractional bits: 410 / 4096 = 0.1001 per
tick for the report's alpha = 10 1/s) is split into whole clicks and the
sub-click remainder so that its products stay within int32 for any ``e`` in the
int32 range. :class:`Int32Checker` verifies all of it at run time.

Any number of wheels: the report's two-wheel array ``sine`` (``8192 beta_i``, the
row ``[beta_1, -beta_2]`` of Eq. 31) generalises to two coefficients per wheel
pair, ``round(8192 a_pi)`` and ``round(8192 a_pj)`` of the pair's unit row, for all
``N (N - 1) / 2`` pairs; for two wheels that is exactly ``(sine[0], -sine[1])``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hermies_env.motor_driver import MotorDriver
from hermies_env.vehicle import VehicleSpec

__all__ = [
    "INT16_MAX",
    "INT32_MAX",
    "SINE_ONE",
    "SINE_SHIFT",
    "SP_SHIFT",
    "TORQUE_FULL_SCALE",
    "FixedGain",
    "Int32Checker",
    "IntegerMotorDriver",
    "MotorDriver",
]

INT32_MAX = 2**31 - 1
INT16_MAX = 2**15 - 1
#: ``sine[i] = round(SINE_ONE * beta_i)`` (the report's 8192 = 2**13: 14 bits with the sign).
SINE_SHIFT = 13
SINE_ONE = 1 << SINE_SHIFT
#: Velocity setpoints carry ``SP_SHIFT`` fractional bits of a click per tick.
SP_SHIFT = 8
#: ``|torque| <= TORQUE_FULL_SCALE`` counts maps to the wheel's torque limit (the report: below 32768).
TORQUE_FULL_SCALE = 32767
#: Fractional bits of ``alpha * dt`` in the integer decay of the constraint error (<= SINE_SHIFT).
ALPHA_SHIFT = 12


# ------------------------------------------------------------------ float loop
# The floating-point Motor Driver is the robot's own loop, part of the simulator
# (the envs run it in action_mode="motor_driver"): hermies_env.motor_driver.MotorDriver.


# --------------------------------------------------------------- int32 checking
class Int32Checker:
    """Checked int32 arithmetic on numpy int64 arrays.

    Every operand and result is checked against ``[-2**31 + 1, 2**31 - 1]``;
    leaving it raises ``OverflowError`` (a 32-bit Motor Driver would have
    wrapped). :attr:`max_magnitude` is the largest magnitude seen so far (of any
    operand, product or sum), for tests and for sizing the scale factors.
    """

    def __init__(self) -> None:
        self.max_magnitude = 0

    def _check(self, x: np.ndarray, what: str) -> np.ndarray:
        values = x.ravel().tolist()  # Python ints: exact, and fast for a handful of wheels
        m = max(max(values), -min(values)) if values else 0
        if m > INT32_MAX:
            raise OverflowError(f"int32 overflow in {what}: magnitude {m} > {INT32_MAX}")
        if m > self.max_magnitude:
            self.max_magnitude = m
        return x

    def asint(self, x: np.ndarray | int, what: str = "operand") -> np.ndarray:
        """An int64 array of integer values, checked against int32."""
        arr = np.asarray(x)
        if arr.dtype != np.int64:
            if arr.dtype.kind not in "iu":
                raise TypeError(f"{what} must be an integer array, got dtype {arr.dtype}")
            arr = arr.astype(np.int64)
        return self._check(arr, what)

    def mul(self, a: np.ndarray | int, b: np.ndarray | int, what: str = "product") -> np.ndarray:
        """``a * b`` elementwise, operands and product checked."""
        a = self.asint(a, what)
        b = self.asint(b, what)
        return self._check(a * b, what)

    def add(self, a: np.ndarray | int, b: np.ndarray | int, what: str = "sum") -> np.ndarray:
        """``a + b`` elementwise, checked."""
        a = self.asint(a, what)
        b = self.asint(b, what)
        return self._check(a + b, what)

    def sub(self, a: np.ndarray | int, b: np.ndarray | int, what: str = "difference") -> np.ndarray:
        """``a - b`` elementwise, checked."""
        a = self.asint(a, what)
        b = self.asint(b, what)
        return self._check(a - b, what)


def _sat16(x: np.ndarray) -> np.ndarray:
    """Saturate to a 16-bit factor (+-32767), as the driver does before every multiplication."""
    return np.minimum(np.maximum(x, -INT16_MAX), INT16_MAX)


@dataclass(frozen=True)
class FixedGain:
    """A non-negative real gain as ``q / 2**shift`` with ``q <= 32767`` (16-bit factor).

    ``shift`` is the largest (up to 30) that keeps ``q`` within 16 bits, so the
    relative rounding error is below ``2**-14`` for any gain above ``2**-16``.
    """

    q: int
    shift: int

    @classmethod
    def from_real(cls, value: float, name: str = "gain") -> FixedGain:
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if value == 0:
            return cls(0, 0)
        if value > INT16_MAX:
            raise ValueError(
                f"{name} = {value:.6g} torque counts per input count does not fit a 16-bit factor "
                f"(max {INT16_MAX}): lower the gain or SP_SHIFT"
            )
        shift = min(30, int(math.floor(math.log2(INT16_MAX / value))))
        q = round(value * 2**shift)
        if q > INT16_MAX:  # rounding up past the limit
            shift -= 1
            q = round(value * 2**shift)
        return cls(int(q), int(shift))

    @property
    def value(self) -> float:
        return self.q / 2**self.shift


# ---------------------------------------------------------------- integer loop
class IntegerMotorDriver:
    """The Motor Driver's 100 Hz loop in int32 arithmetic, for all wheels of one vehicle.

    One tick, in the order a controller calls it:

    1. :meth:`set_constraints` (from the Wheel Driver): the per-pair ``sine``
       coefficients and whether the cumulative errors decay (Eq. 53).
    2. :meth:`sense` with the encoder readings (clicks): measured velocity
       ``vel = enc - enc_prev`` (clicks/tick) and the constraint-error
       accumulation ``e_p += c_pi vel_i + c_pj vel_j`` for every wheel pair ``p``
       (Eq. 48 in integers; for two wheels ``e += sine[0] vel_0 - sine[1] vel_1``),
       minus ``alpha dt e_p`` when decaying (Eq. 53).
    3. :meth:`drive` with the setpoint ``sp`` and rate ``sp_dot`` (from the Wheel
       Driver): the setpoint moves toward ``sp`` by at most ``sp_dot`` counts,
       ``a = change``; the distance error integrates the setpoint (trapezoid) minus
       the encoder movement; and ``torque = KP sat16(sp - vel << SP_SHIFT) >> SH_P
       + KI sat16(d_err >> SP_SHIFT) >> SH_I + KFF sat16(a) >> SH_F``, clipped to
       ``+-TORQUE_FULL_SCALE``.

    Anti-windup (conditional integration on the previous tick's saturation, which
    is what an interrupt routine knows when it integrates): the distance error of
    a wheel whose last torque saturated is held when its increment has the sign of
    the saturation, and a pair's constraint error is held when its increment would
    push (through ``u1 = -k2 e``, i.e. ``tau = -k2 A^T e``) a saturated wheel
    further into saturation (see :meth:`sense`).

    Parameters
    ----------
    vehicle:
        The nominal spec: each wheel's ``metres_per_click``, ``torque_limit`` and
        :class:`MotorDriverGains`.
    dt:
        The tick, s (the report: 0.01). Must be > 0.
    pairs:
        The wheel pairs ``(i, j)``, ``i < j``, whose constraint errors are
        accumulated (default: all pairs in lexicographic order).
    alpha:
        Decay rate of the constraint errors, 1/s (Eq. 53), >= 0; stored as
        ``round(alpha dt 2**ALPHA_SHIFT) / 2**ALPHA_SHIFT`` per tick.
    sp_shift:
        Fractional bits of the velocity setpoint (default :data:`SP_SHIFT`).
    anti_windup:
        Hold the integrators as described above (default); ``False`` for comparison.
    checker:
        An :class:`Int32Checker` (one of its own by default).
    """

    def __init__(
        self,
        vehicle: VehicleSpec,
        dt: float,
        *,
        pairs: Sequence[tuple[int, int]] | None = None,
        alpha: float = 10.0,
        sp_shift: int = SP_SHIFT,
        anti_windup: bool = True,
        checker: Int32Checker | None = None,
    ) -> None:
        if not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if not math.isfinite(alpha) or alpha < 0:
            raise ValueError(f"alpha must be >= 0 1/s, got {alpha!r}")
        if int(sp_shift) != sp_shift or not 0 <= sp_shift <= 14:
            raise ValueError(f"sp_shift must be an integer in [0, 14], got {sp_shift!r}")
        n = vehicle.n_wheels
        self.n_wheels = n
        self.dt = float(dt)
        self.sp_shift = int(sp_shift)
        self.anti_windup = bool(anti_windup)
        if pairs is None:
            pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        self.pairs = tuple((int(i), int(j)) for i, j in pairs)
        for i, j in self.pairs:
            if not 0 <= i < j < n:
                raise ValueError(f"pairs must satisfy 0 <= i < j < {n}, got ({i}, {j})")
        self._pi = np.array([p[0] for p in self.pairs], dtype=np.int64)
        self._pj = np.array([p[1] for p in self.pairs], dtype=np.int64)
        self.checker = checker if checker is not None else Int32Checker()
        # units
        self.metres_per_click = np.array([w.metres_per_click for w in vehicle.wheels])
        self.reference_click = float(self.metres_per_click.min())
        self.torque_limit = np.array([w.torque_limit for w in vehicle.wheels])
        scale = 2.0**self.sp_shift
        self.velocity_unit = self.metres_per_click / self.dt / scale  # m/s per count
        self.acceleration_unit = self.velocity_unit / self.dt  # m/s^2 per count of change per tick
        self.torque_unit = self.torque_limit / TORQUE_FULL_SCALE  # N*m per count
        wheels = vehicle.wheels
        #: per-wheel fixed-point gains, torque counts per input count (see the module docstring)
        self.kp = tuple(FixedGain.from_real(w.gains.kp * self.velocity_unit[i] / self.torque_unit[i], f"wheel {i} kp")
                        for i, w in enumerate(wheels))  # fmt: skip
        self.ki = tuple(FixedGain.from_real(w.gains.ki * self.metres_per_click[i] / self.torque_unit[i], f"wheel {i} ki")
                        for i, w in enumerate(wheels))  # fmt: skip
        self.kff = tuple(FixedGain.from_real(w.gains.kff * self.acceleration_unit[i] / self.torque_unit[i], f"wheel {i} kff")
                         for i, w in enumerate(wheels))  # fmt: skip
        self._gains = {
            name: (
                np.array([g.q for g in gs], dtype=np.int64),
                np.array([g.shift for g in gs], dtype=np.int64),
            )
            for name, gs in (("kp", self.kp), ("ki", self.ki), ("kff", self.kff))
        }
        self.alpha_q = int(round(alpha * self.dt * 2**ALPHA_SHIFT))
        if self.alpha_q > 2**ALPHA_SHIFT:
            raise ValueError(f"alpha * dt must be <= 1 (a stable decay per tick), got {alpha * dt!r}")
        self.reset()

    # --------------------------------------------------------------- state
    def reset(self) -> None:
        """At rest: encoders at zero, setpoints zero, errors zero, nothing saturated."""
        n, p = self.n_wheels, len(self.pairs)
        self.enc = np.zeros(n, dtype=np.int64)  # clicks
        self.vel = np.zeros(n, dtype=np.int64)  # clicks/tick
        self.sp = np.zeros(n, dtype=np.int64)  # counts (click/tick * 2**sp_shift)
        self.accel = np.zeros(n, dtype=np.int64)  # counts of setpoint change in the last tick
        self.distance_error = np.zeros(n, dtype=np.int64)  # counts (click * 2**sp_shift)
        self.constraint_error = np.zeros(p, dtype=np.int64)  # per pair, 1/SINE_ONE reference clicks
        self.coef = np.zeros((p, 2), dtype=np.int64)  # per pair: (c_i, c_j)
        self.decay = False
        self.torque = np.zeros(n, dtype=np.int64)  # counts, clipped to +-TORQUE_FULL_SCALE
        self.torque_command = np.zeros(n, dtype=np.int64)  # counts before clipping
        self.saturated = np.zeros(n, dtype=np.int64)  # sign of the last tick's saturation
        self.force_gain_sign = np.zeros((n, p), dtype=np.int64)  # sign of d torque / d e_p

    @property
    def sine(self) -> np.ndarray:
        """The report's array for two wheels: ``(c_0, -c_1)`` of pair (0, 1) (``8192 beta_i``)."""
        if self.n_wheels != 2:
            raise ValueError(f"sine is the report's two-wheel array; this driver has {self.n_wheels} wheels")
        return np.array([self.coef[0, 0], -self.coef[0, 1]])

    def pair_coefficients(self, rows: np.ndarray) -> np.ndarray:
        """Integer ``sine`` coefficients (P, 2) from unit pair rows (P, N), 0 for empty rows.

        ``c_pi = round(SINE_ONE * row_pi * mpc_i / mpc_ref)``: the row acts on wheel
        distances in metres, the accumulator on clicks of the reference wheel.
        """
        rows = np.asarray(rows, dtype=float)
        k = np.arange(len(self.pairs))
        ratio = self.metres_per_click / self.reference_click
        ci = np.rint(SINE_ONE * rows[k, self._pi] * ratio[self._pi])
        cj = np.rint(SINE_ONE * rows[k, self._pj] * ratio[self._pj])
        return np.stack([ci, cj], axis=1).astype(np.int64)

    # ------------------------------------------------------------ one tick
    def set_constraints(
        self,
        coef: np.ndarray,
        *,
        decay: bool = False,
        force_gain_sign: np.ndarray | None = None,
    ) -> None:
        """Load the per-pair ``sine`` coefficients (P, 2) for the coming ticks.

        Pairs whose coefficients are both zero (unconstrained) have their error
        reset to zero. ``decay``: apply Eq. 53's ``- alpha e``. ``force_gain_sign``
        (N, P): the sign of the effect of each pair's error on each wheel's
        torque, for anti-windup (zero: never held).
        """
        coef = self.checker.asint(np.array(coef), "sine")  # a copy: kept as state
        if coef.shape != (len(self.pairs), 2):
            raise ValueError(f"coef must have shape ({len(self.pairs)}, 2), got {coef.shape}")
        if np.any(np.abs(coef) > INT16_MAX):
            raise ValueError(f"sine coefficients must be within +-{INT16_MAX}, got {coef.tolist()}")
        self.coef = coef
        self.constraint_error[np.all(coef == 0, axis=1)] = 0
        self.decay = bool(decay)
        if force_gain_sign is None:
            self.force_gain_sign = np.zeros((self.n_wheels, len(self.pairs)), dtype=np.int64)
        else:
            self.force_gain_sign = np.sign(np.asarray(force_gain_sign)).astype(np.int64)

    def sense(self, encoder_clicks: np.ndarray) -> np.ndarray:
        """Read the encoders (clicks); update the velocity and the constraint errors; return ``vel``."""
        ck = self.checker
        enc = ck.asint(np.array(encoder_clicks), "encoder clicks")  # a copy: kept as state
        if enc.shape != (self.n_wheels,):
            raise ValueError(f"encoder_clicks must have shape ({self.n_wheels},), got {enc.shape}")
        self.vel = ck.sub(enc, self.enc, "encoder velocity")
        self.enc = enc
        if len(self.pairs):
            vel16 = _sat16(self.vel)
            inc = ck.add(
                ck.mul(self.coef[:, 0], vel16[self._pi], "sine * vel"),
                ck.mul(self.coef[:, 1], vel16[self._pj], "sine * vel"),
                "constraint-error increment",
            )
            e = self.constraint_error
            if self.decay:
                # alpha dt e = (alpha_q e) >> ALPHA_SHIFT, split into whole and sub-click parts
                whole = e >> SINE_SHIFT
                frac = e & (SINE_ONE - 1)
                dec = ck.add(
                    ck.mul(self.alpha_q, whole, "alpha * e") << (SINE_SHIFT - ALPHA_SHIFT),
                    ck.mul(self.alpha_q, frac, "alpha * e") >> ALPHA_SHIFT,
                    "alpha * e",
                )
                inc = ck.sub(inc, dec, "constraint-error increment")
            # anti-windup: hold pairs whose increment pushes a saturated wheel further
            if self.anti_windup:
                push = (self.saturated[:, None] * self.force_gain_sign).sum(axis=0) * np.sign(inc)
                inc = np.where(push > 0, 0, inc)
            self.constraint_error = ck.add(e, inc, "constraint error")
        return self.vel

    def drive(self, sp: np.ndarray, sp_dot: np.ndarray) -> np.ndarray:
        """Move the setpoint toward ``sp`` by at most ``sp_dot`` counts and return the torque counts."""
        ck = self.checker
        sp = _sat16(ck.asint(np.asarray(sp), "sp"))
        sp_dot = ck.asint(np.asarray(sp_dot), "sp_dot")
        if sp.shape != (self.n_wheels,) or sp_dot.shape != (self.n_wheels,):
            raise ValueError(
                f"sp and sp_dot must have shape ({self.n_wheels},), got {sp.shape}, {sp_dot.shape}"
            )
        if np.any(sp_dot < 0):
            raise ValueError(f"sp_dot must be >= 0 counts per tick, got {sp_dot.tolist()}")
        change = np.clip(ck.sub(sp, self.sp, "setpoint change"), -sp_dot, sp_dot)
        prev = self.sp
        self.sp = ck.add(prev, change, "setpoint")
        self.accel = change
        moved = ck.mul(self.vel, 1 << self.sp_shift, "vel << SP_SHIFT")
        # distance error: trapezoidal integral of the setpoint minus the encoder movement
        d_inc = ck.sub(ck.add(prev, self.sp, "setpoint sum") >> 1, moved, "distance-error increment")
        held = (self.saturated != 0) & (np.sign(d_inc) == self.saturated) & self.anti_windup
        self.distance_error = ck.add(self.distance_error, np.where(held, 0, d_inc), "distance error")
        v_err = ck.sub(self.sp, moved, "velocity error")
        d_err = self.distance_error >> self.sp_shift  # whole clicks
        torque = self._term("kp", v_err, "kp * velocity error")
        torque = ck.add(torque, self._term("ki", d_err, "ki * distance error"), "torque")
        torque = ck.add(torque, self._term("kff", change, "kff * acceleration"), "torque")
        self.torque_command = torque
        self.saturated = np.where(torque > TORQUE_FULL_SCALE, 1, np.where(torque < -TORQUE_FULL_SCALE, -1, 0))
        self.torque = np.clip(torque, -TORQUE_FULL_SCALE, TORQUE_FULL_SCALE)
        return self.torque

    def _term(self, name: str, x: np.ndarray, what: str) -> np.ndarray:
        """``(q * sat16(x)) >> shift`` per wheel (arithmetic shift: rounds toward -inf)."""
        q, shift = self._gains[name]
        return self.checker.mul(q, _sat16(x), what) >> shift

    # ------------------------------------------------------------ units
    def velocity_counts(self, velocity: np.ndarray) -> np.ndarray:
        """m/s -> setpoint counts (rounded, saturated to 16 bits)."""
        return _sat16(np.rint(np.asarray(velocity, dtype=float) / self.velocity_unit)).astype(np.int64)

    def encoder_clicks(self, distance: np.ndarray) -> np.ndarray:
        """Encoder distance, m -> clicks (rounded: the env reports whole clicks times mpc)."""
        return np.rint(np.asarray(distance, dtype=float) / self.metres_per_click).astype(np.int64)

    def constraint_error_m(self) -> np.ndarray:
        """The per-pair constraint errors in metres."""
        return self.constraint_error * (self.reference_click / SINE_ONE)

    def torque_nm(self) -> np.ndarray:
        """The last torque in N*m."""
        return self.torque * self.torque_unit
