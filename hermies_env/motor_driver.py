"""The Motor Driver: the robot's 100 Hz per-wheel velocity loop (the report's Section 6), in floating point.

The report's Wheel Driver sends the Motor Driver, per wheel, a setpoint ``sp``
(a velocity target) and a rate ``sp_dot`` (how fast the setpoint may move);
the Motor Driver closes the wheel loop on the encoders every tick. Per wheel
and tick of ``dt`` seconds:

1. the setpoint velocity ``v_set`` moves toward ``sp`` by at most
   ``sp_dot * dt`` (:func:`setpoint_step`); its change over the tick is the
   setpoint acceleration ``a_set``; the distance setpoint ``d_set`` integrates
   ``v_set`` (trapezoid);
2. ``torque = kp (v_set - v_enc) + ki (d_set - d_enc) + kff a_set``
   (:func:`motor_torque`, N m), saturated at the wheel's torque limit. While a
   wheel is saturated and the setpoint pushes it further, ``d_set`` keeps its
   error instead of growing it (conditional integration, against wind-up).

The gains are the vehicle spec's :class:`~hermies_env.vehicle.MotorDriverGains`.
The envs run this loop in ``action_mode="motor_driver"`` (compiled, in
:func:`hermies_env.core.command`); :class:`MotorDriver` is the same arithmetic
for numpy arrays, for the classical controllers that compute torques themselves.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit, vectorize

from hermies_env.vehicle import MotorDriverGains, VehicleSpec

__all__ = ["MotorDriver", "motor_torque", "setpoint_step"]


@vectorize(["float64(float64, float64, float64, float64, float64, float64, float64, float64)"], cache=True)
def motor_torque(kp, ki, kff, v_set, d_set, a_set, v_enc, d_enc):
    """``kp (v_set - v_enc) + ki (d_set - d_enc) + kff a_set``: the unsaturated torque command, N m."""
    return kp * (v_set - v_enc) + ki * (d_set - d_enc) + kff * a_set


@njit(cache=True)
def setpoint_step(v_set, sp, rate, dt):
    """The setpoint velocity after one tick: ``sp`` if within ``rate * dt`` of ``v_set``, else
    ``rate * dt`` closer to it (m/s)."""
    step = rate * dt
    gap = sp - v_set
    if abs(gap) <= step:
        return sp
    return v_set + step if gap > 0.0 else v_set - step


class MotorDriver:
    """The floating-point Motor Driver's torque law for arrays of wheels (stateless).

    ``torque_i = kp_i (v_sp_i - v_enc_i) + ki_i (d_sp_i - d_enc_i) + kff_i a_sp_i`` (N m)

    with ``v_sp``, ``d_sp``, ``a_sp`` the setpoint velocity (m/s), distance (m) and
    acceleration (m/s^2) and ``v_enc``, ``d_enc`` the encoder velocity and distance.

    Parameters
    ----------
    gains:
        One :class:`MotorDriverGains` per wheel (or one for all wheels, then
        ``torque_limit`` sets the wheel count).
    torque_limit:
        Per-wheel torque limit, N m, each > 0.
    """

    def __init__(
        self, gains: Sequence[MotorDriverGains] | MotorDriverGains, torque_limit: Sequence[float]
    ) -> None:
        limit = np.asarray(torque_limit, dtype=float).reshape(-1)
        if limit.size < 1 or not np.all(np.isfinite(limit)) or np.any(limit <= 0):
            raise ValueError(f"torque_limit must hold finite values > 0 N*m, got {limit.tolist()}")
        if isinstance(gains, MotorDriverGains):
            gains = [gains] * limit.size
        gains = list(gains)
        if len(gains) != limit.size:
            raise ValueError(
                f"gains must hold one MotorDriverGains per wheel ({limit.size}), got {len(gains)}"
            )
        self.gains = tuple(gains)
        self.kp = np.array([g.kp for g in gains])
        self.ki = np.array([g.ki for g in gains])
        self.kff = np.array([g.kff for g in gains])
        self.velocity_full_scale = np.array([g.velocity_full_scale for g in gains])
        self.rate_full_scale = np.array([g.rate_full_scale for g in gains])
        self.torque_limit = limit

    @classmethod
    def from_vehicle(cls, vehicle: VehicleSpec) -> MotorDriver:
        """The Motor Driver of a vehicle spec's (nominal) wheels."""
        return cls([w.gains for w in vehicle.wheels], [w.torque_limit for w in vehicle.wheels])

    @property
    def n_wheels(self) -> int:
        return self.torque_limit.size

    def torque(
        self,
        v_sp: np.ndarray,
        d_sp: np.ndarray,
        a_sp: np.ndarray,
        v_enc: np.ndarray,
        d_enc: np.ndarray,
    ) -> np.ndarray:
        """Unsaturated torque, N m (:func:`motor_torque`)."""
        return motor_torque(self.kp, self.ki, self.kff, v_sp, d_sp, a_sp, v_enc, d_enc)

    def saturate(self, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(torque clipped to +-torque_limit, saturation sign: +1/-1 where clipped, else 0)."""
        lim = self.torque_limit
        sat = np.where(torque > lim, 1, np.where(torque < -lim, -1, 0))
        return np.clip(torque, -lim, lim), sat

    def setpoint_action(self, v_sp: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """The ``action_mode="motor_driver"`` action that sends velocity targets ``v_sp`` (m/s) and
        setpoint rates ``rate`` (m/s^2, >= 0): ``[v_sp / velocity_full_scale, 2 rate /
        rate_full_scale - 1]``, float32, clipped to [-1, 1]."""
        a = np.concatenate([v_sp / self.velocity_full_scale, 2.0 * rate / self.rate_full_scale - 1.0])
        return np.clip(a, -1.0, 1.0).astype(np.float32)
