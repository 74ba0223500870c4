"""The pose estimate of a vehicle from its gyro, its encoders and occasional pose fixes.

:class:`PoseFilter` is a small extended Kalman filter over a batch of ``E`` envs,
on the state ``x = (p_x, p_y, psi, b)``: the reference point's position (m) and yaw
(rad) in the plan's frame, and the gyro's bias (rad/s). Every step of ``dt``
seconds:

* **prediction** from the step's mean gyro rate ``g`` and the body velocity
  ``(v_x, v_y)`` of the reference point, the least-squares rigid twist of the
  encoder velocities along the measured steering angles (odometry)::

      psi_mid = psi + (g - b) dt / 2
      p      += R(psi_mid) (v_x, v_y) dt
      psi    += (g - b) dt

  Without a gyro the odometry's own yaw rate replaces ``g - b`` and ``b`` stays 0.
  Process noise: the gyro's white noise (``noise_density^2 dt`` on ``psi``), its
  bias random walk (``bias_random_walk^2 dt`` on ``b``), and the odometry's error,
  which grows with the distance driven (``odometry_noise^2 |v| dt`` on each
  coordinate; it stands for the wheel slip that the encoders cannot see; without a
  gyro also ``odometry_yaw_noise^2 |v| dt`` on ``psi``).
* **zero-rate update** while the vehicle stands (the plan and the encoders at
  rest): the gyro then reads its bias, ``g = b + w``, ``Var w = noise_density^2 / dt``.
* **pose fix** ``z = (x, y, yaw)`` measured ``age`` seconds ago (``H = [I_3 0]``,
  the fix's datasheet noise, the yaw innovation wrapped into [-pi, pi]). The filter
  keeps its last states, covariances and inputs; a fix rewinds to the step it was
  measured at, is applied there and the steps since are predicted again with
  their stored inputs, so that the latency costs nothing but the fix's age.

The noise figures are the sensors' datasheet values
(:class:`~hermies_env.sensors.GyroSpec`, :class:`~hermies_env.sensors.PoseFixSpec`)
plus :attr:`FilterNoise.odometry_noise`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hermies_env.sensors import GyroSpec, PoseFixSpec, SensorSuite
from hermies_env.tasks import twist_map

__all__ = ["FilterNoise", "PoseFilter", "twist_map"]


@dataclass(frozen=True)
class FilterNoise:
    """The noise model of :class:`PoseFilter` (standard deviations and densities, SI units).

    ``gyro`` and ``fix`` are the sensors' datasheets (``None``: the sensor is absent).
    ``odometry_noise``: the odometry's position error per square root of the distance
    driven, m/sqrt(m) (> 0; 0.03: 3 cm after 1 m, of the order of the scrub of
    misaligned wheels, far more than the encoders' resolution).
    ``odometry_yaw_noise``: its yaw error likewise, rad/sqrt(m) (> 0), used without a gyro.
    """

    gyro: GyroSpec | None = None
    fix: PoseFixSpec | None = None
    odometry_noise: float = 0.03
    odometry_yaw_noise: float = 0.05

    def __post_init__(self) -> None:
        for name in ("odometry_noise", "odometry_yaw_noise"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"FilterNoise.{name} must be > 0, got {v!r}")

    @classmethod
    def from_sensors(cls, sensors: SensorSuite, **changes: float) -> FilterNoise:
        """The datasheets of ``sensors`` (``changes``: the odometry's figures)."""
        return cls(gyro=sensors.gyro, fix=sensors.pose_fix, **changes)


class PoseFilter:
    """The extended Kalman filter of the module docstring over ``n_envs`` envs.

    Parameters
    ----------
    n_envs:
        Batch size E (>= 1).
    dt:
        Step period, s (> 0).
    noise:
        :class:`FilterNoise`.
    history:
        Steps of states and inputs kept for late fixes (>= 1): a fix older than that
        is ignored.

    Attributes
    ----------
    x:
        (E, 4) the estimate ``(p_x, p_y, psi, b)`` after the last :meth:`step`.
    P:
        (E, 4, 4) its covariance.
    k:
        (E,) steps since each env's start.
    """

    def __init__(self, n_envs: int, dt: float, noise: FilterNoise, history: int = 1) -> None:
        if not (isinstance(n_envs, int | np.integer) and n_envs >= 1):
            raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if not (isinstance(history, int | np.integer) and history >= 1):
            raise ValueError(f"history must be an integer >= 1, got {history!r}")
        self.n_envs, self.dt, self.noise, self.history = int(n_envs), float(dt), noise, int(history)
        e, h = self.n_envs, self.history
        self.x = np.zeros((e, 4))
        self.P = np.zeros((e, 4, 4))
        self.k = np.zeros(e, dtype=np.int64)
        self.last_fix = np.zeros(e)  # measurement time of the last fix used, s (0: the start pose)
        self._x = np.zeros((e, h, 4))
        self._P = np.zeros((e, h, 4, 4))
        self._u = np.zeros((e, h, 4))  # the inputs that led to each stored step: g, v_x, v_y, at rest
        g = noise.gyro
        # process noise per second (gyro) and per metre driven (odometry)
        self._q_time = np.array(
            [
                0.0,
                0.0,
                g.noise_density**2 if g is not None else 0.0,
                g.bias_random_walk**2 if g is not None else 0.0,
            ]
        )
        self._q_distance = np.array(
            [
                noise.odometry_noise**2,
                noise.odometry_noise**2,
                0.0 if g is not None else noise.odometry_yaw_noise**2,
                0.0,
            ]
        )
        self.restart(np.ones(e, dtype=bool))

    def restart(self, envs: np.ndarray) -> None:
        """Put the envs where ``envs`` (bool, (E,)) is True back at the start pose (exactly known)
        with the gyro's turn-on bias uncertainty."""
        g = self.noise.gyro
        p0 = np.diag([0.0, 0.0, 0.0, g.bias_initial_std**2 if g is not None else 0.0])
        self.x[envs] = 0.0
        self.P[envs] = p0
        self.k[envs] = 0
        self.last_fix[envs] = 0.0
        self._x[envs] = 0.0
        self._P[envs] = p0
        self._u[envs] = 0.0

    # ---------------------------------------------------------------- pieces
    def _predict(self, x, P, u):
        """One step of the prediction for rows ``x`` (B, 4), ``P`` (B, 4, 4), inputs ``u`` (B, 4)."""
        dt = self.dt
        gyro = self.noise.gyro is not None
        rate = u[:, 0] - x[:, 3] if gyro else u[:, 0]
        psi_mid = x[:, 2] + 0.5 * rate * dt
        c, s = np.cos(psi_mid), np.sin(psi_mid)
        vx, vy = u[:, 1], u[:, 2]
        x = x.copy()
        x[:, 0] += (c * vx - s * vy) * dt
        x[:, 1] += (s * vx + c * vy) * dt
        x[:, 2] += rate * dt
        f = np.broadcast_to(np.eye(4), P.shape).copy()
        dpx, dpy = (-s * vx - c * vy) * dt, (c * vx - s * vy) * dt  # d p / d psi
        f[:, 0, 2], f[:, 1, 2] = dpx, dpy
        if gyro:
            f[:, 0, 3], f[:, 1, 3] = -0.5 * dt * dpx, -0.5 * dt * dpy
            f[:, 2, 3] = -dt
        q = self._q_time * dt + self._q_distance * (np.hypot(vx, vy) * dt)[:, None]
        P = f @ P @ f.transpose(0, 2, 1) + q[:, :, None] * np.eye(4)
        return x, P

    def _zero_rate(self, x, P, g, rest):
        """The zero-rate update (the gyro reads its bias) of the rows where ``rest``."""
        if self.noise.gyro is None or not rest.any():
            return x, P
        r = self.noise.gyro.noise_density**2 / self.dt
        x, P = x.copy(), P.copy()
        h = P[rest, :, 3]  # P H^T, H = [0 0 0 1]
        s = P[rest, 3, 3] + r
        gain = h / s[:, None]
        x[rest] += gain * (g[rest] - x[rest, 3])[:, None]
        P[rest] -= gain[:, :, None] * P[rest, 3, None, :]
        return x, P

    def _fix(self, x, P, z):
        """The fix update of one env's state ``x`` (4,), ``P`` (4, 4) with ``z`` (3,)."""
        f = self.noise.fix
        r = np.diag([f.position_std**2, f.position_std**2, f.yaw_std**2])
        innov = z - x[:3]
        innov[2] = (innov[2] + math.pi) % (2.0 * math.pi) - math.pi
        ph = P[:, :3]
        s = P[:3, :3] + r
        gain = np.linalg.solve(s.T, ph.T).T  # P H^T S^-1
        x = x + gain @ innov
        P = P - gain @ P[:3, :]
        return x, 0.5 * (P + P.T)

    # ------------------------------------------------------------------ step
    def step(
        self,
        rate: np.ndarray,
        body_velocity: np.ndarray,
        rest: np.ndarray,
        fix: np.ndarray | None = None,
        fix_age: np.ndarray | None = None,
        fix_time: np.ndarray | None = None,
    ) -> None:
        """Advance every env by one step.

        ``rate`` (E,): the step's mean gyro reading (rad/s; the odometry's yaw rate
        without a gyro); ``body_velocity`` (E, 2): the odometry's ``(v_x, v_y)``, m/s;
        ``rest`` (E,) bool: the vehicle stood still over the step (zero-rate update);
        ``fix`` (E, 3), ``fix_age`` (E,), ``fix_time`` (E,): the last fix that has
        arrived, its age and its measurement time (s since the start); a fix whose
        time is later than the last one used is applied.
        """
        u = np.column_stack([rate, body_velocity, rest.astype(float)])
        x, P = self._predict(self.x, self.P, u)
        x, P = self._zero_rate(x, P, u[:, 0], rest)
        self.x, self.P = x, P
        self.k += 1
        slot = self.k % self.history
        envs = np.arange(self.n_envs)
        self._x[envs, slot], self._P[envs, slot], self._u[envs, slot] = x, P, u
        if fix is None:
            return
        new = fix_time > self.last_fix + 0.5 * self.dt
        for m in np.flatnonzero(new).tolist():
            back = int(round(fix_age[m] / self.dt))
            self.last_fix[m] = fix_time[m]
            if back >= self.history or back > self.k[m]:
                continue  # older than what is kept
            j = int(self.k[m]) - back
            xm, pm = self._fix(self._x[m, j % self.history], self._P[m, j % self.history], fix[m])
            self._x[m, j % self.history], self._P[m, j % self.history] = xm, pm
            for i in range(j + 1, int(self.k[m]) + 1):  # the steps since, again
                ui = self._u[m, i % self.history][None, :]
                xs, ps = self._predict(xm[None, :], pm[None, :, :], ui)
                xs, ps = self._zero_rate(xs, ps, ui[:, 0], ui[:, 3] > 0.5)
                xm, pm = xs[0], ps[0]
                self._x[m, i % self.history], self._P[m, i % self.history] = xm, pm
            self.x[m], self.P[m] = xm, pm
