"""The force/position controller with a heading and pose loop: the report's law driven by what
the gyro and the pose fixes see and the encoders cannot.

:class:`ForceHeadingController` (``"force_heading"`` in :data:`controllers.CONTROLLERS`) is
:class:`~controllers.policies.ForcePositionController` with its plan rescaled and its
steering corrected from the pose error that :class:`~controllers.estimation.PoseFilter`
estimates; :class:`HeadingGains` holds the loop's gains. The derivation is in the class
docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np

from controllers.estimation import FilterNoise, PoseFilter, twist_map
from controllers.policies import ForcePositionController, Signals
from hermies_env.observation import Observation
from hermies_env.sensors import SensorSuite
from hermies_env.vehicle import VehicleSpec

__all__ = ["ForceHeadingController", "HeadingGains", "HeadingSignals"]

#: ``C`` of the least-squares solve (per m^2): far below ``J^T W J`` (order 0.1-1 per m^2 while the
#: plan moves), it only picks the least-norm solution where the solve is singular.
_REGULARISATION = 1e-6
#: Without the steering correction the speed scale drives the yaw of a plan that turns by more than
#: this per metre driven (a radius under 20 m), 1/m, and the distance along any other plan.
_TURNING = 0.05
#: Rate at which the speed scale returns to 1 once the plan's steering moves, 1/s.
_SCALE_RETURN = 0.2


@dataclass(frozen=True)
class HeadingGains:
    """Gains of the heading/pose loop of :class:`ForceHeadingController`.

    The loop is written per metre driven (see the class docstring): a proportional
    gain ``k_p`` and an integral gain ``k_i`` make an error obey
    ``e'' + k_p e' + k_i e = 0`` along the arc length, a spatial natural frequency
    ``sqrt(k_i)`` (1/m) and damping ratio ``k_p / (2 sqrt(k_i))``: one pair for the
    yaw error, one (slower: the fixes come at a few Hz with centimetres of noise) for
    the position error. The defaults come from the search of
    ``python -m experiments.sensor_controller --search`` (its figures are in the README).
    A :class:`ForceHeadingController` constructed directly keeps these defaults; the comparison
    runs ``agents/tuned_hyperparams.json``'s gains (its ``controllers`` key, written by
    ``python -m experiments.tune_gains --write-best``) when the file has them, as do
    ``experiments.evaluate --policy force_heading`` and the residual learners on this base.

    Attributes
    ----------
    k_yaw, k_yaw_i:
        Yaw-error gains, 1/m and 1/m^2, >= 0.
    k_position, k_position_i:
        Position-error gains, 1/m and 1/m^2, >= 0 (used with a pose fix only).
    yaw_length:
        Where the steering cannot meet every error at once (the speed scale frozen,
        see :class:`ForceHeadingController`), 1 rad of yaw error weighs as much as
        ``yaw_length`` metres of position error, m (> 0).
    max_scale_change:
        The plan's speed is scaled by at most ``1 +- max_scale_change`` (in [0, 0.9]).
    min_speed:
        Below this RMS planned wheel speed, m/s (> 0), the loop holds its outputs:
        at rest the pose error cannot be driven.
    odometry_noise:
        The filter's odometry random walk, m/sqrt(s) (> 0; :class:`~controllers.estimation.FilterNoise`).
    """

    k_yaw: float = 3.0
    k_yaw_i: float = 2.25
    k_position: float = 1.0
    k_position_i: float = 0.25
    yaw_length: float = 1.0
    max_scale_change: float = 0.5
    min_speed: float = 0.02
    odometry_noise: float = 0.03

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"HeadingGains.{f.name} must be a finite number >= 0, got {v!r}")
        for name in ("yaw_length", "min_speed", "odometry_noise"):
            if getattr(self, name) <= 0:
                raise ValueError(f"HeadingGains.{name} must be > 0, got {getattr(self, name)!r}")
        if self.max_scale_change > 0.9:
            raise ValueError(
                f"HeadingGains.max_scale_change must lie in [0, 0.9], got {self.max_scale_change!r}"
            )


class HeadingSignals(NamedTuple):
    """The heading loop's terms of one step of one env (for logging)."""

    pose: np.ndarray
    """(3,) the estimated pose (x, y, yaw), m and rad."""
    bias: float
    """The estimated gyro bias, rad/s."""
    error: np.ndarray
    """(3,) the pose error against the plan in the vehicle frame (x, y: m; yaw: rad)."""
    scale: float
    """The factor on the plan's wheel velocities."""
    correction: np.ndarray
    """(N,) the requested steering corrections, rad (zero without the option)."""


@dataclass
class _HeadingBatch:
    """The loop's state of every env of a batch."""

    filter: PoseFilter
    k: np.ndarray  # (E,) steps since the start
    plan_now: np.ndarray  # (E, 3) the plan's pose now (the last step's plan_pose)
    z: np.ndarray  # (E, 1 + N) integrators: speed scale, then the steering corrections
    scale: np.ndarray  # (E,) last step's speed scale
    moved: np.ndarray  # (E,) the plan has moved since the start
    constant: np.ndarray  # (E,) the plan's steering has not changed while it moved

    def restart(self, envs: np.ndarray) -> None:
        self.filter.restart(envs)
        self.k[envs] = 0
        self.plan_now[envs] = 0.0
        self.z[envs] = 0.0
        self.scale[envs] = 1.0
        self.moved[envs] = False
        self.constant[envs] = True


class ForceHeadingController(ForcePositionController):
    """The report's force/position controller plus a heading and pose loop on the gyro and the
    pose fixes, acting through the pseudovelocity and the steering correction.

    ## State

    The report's controller's (constraint errors, pseudovelocity error, Motor Driver
    setpoints), and:
    the estimate ``x = (p, psi, b)`` of the reference point's position and yaw and of the
    gyro's bias (:class:`~controllers.estimation.PoseFilter`: gyro and odometry
    predict, the zero-rate update at rest and the delayed pose fixes correct); the
    plan's pose now ``(p_G, psi_G)`` (the previous step's ``plan_pose``; the plan
    starts at the start pose); and the loop's integrators ``z`` (one per actuator).

    ## Model

    With every wheel rolling where it points, the body twist ``xi = (v_x, v_y, omega)``
    of the reference point is the least-squares rigid twist of the wheel velocity vectors
    ``u_i = q_dot_i (cos phi_i, sin phi_i)``: ``xi = T u`` (:func:`~controllers.estimation.twist_map`;
    the plans' own poses are built this way, and for HERMIES-III's misaligned wheels it
    predicts the -16.6 % of Table 3's case 3 under force control). The force law holds
    ``q_dot = s q_dot_G`` (the plan's velocities scaled by ``s``, see below) and the true
    angles are ``phi = theta + c + delta``: the plan's, the correction, and the wheels'
    unknown misalignment. About the plan (``s = 1``, ``c = delta = 0``)::

        xi = xi_G + J (w + d),   J = [xi_G, dxi/dphi_1, ..., dxi/dphi_N]   (3 x (1 + N))

    with the actuation ``w = (s - 1, c_1, ..., c_N)`` and the disturbance ``d = (0, delta)``.
    ``J`` scales with the speed; per metre of the arc length ``sigma`` (``d sigma = v dt``,
    ``v`` the RMS planned wheel speed) it is ``J^ = J / v``, fixed by the plan's geometry.

    ## Error

    The pose error in the vehicle frame, ``e = (R(-psi) (p_G - p), psi_G - psi)``. To first
    order in ``e``::

        de/dt = A_e e + xi_G - xi = A_e e - J (w + d),
        A_e = [[0, omega_G, -v_Gy], [-omega_G, 0, v_Gx], [0, 0, 0]]

    (the vehicle frame turns under a position error, and a yaw error points the planned
    velocity elsewhere; ``xi_G = (v_Gx, v_Gy, omega_G)``); per metre,
    ``e' = A^_e e - J^ (w + d)`` with ``A^_e = A_e / v``.

    ## Law

    ::

        w = J+ (K_p e + A^_e e) + z,    z' = J+ K_i e,    J+ = (J^T W J^ + C)^-1 J^T W

    with ``K_p = diag(k_position, k_position, k_yaw)``, ``K_i = diag(k_position_i,
    k_position_i, k_yaw_i)`` (:class:`HeadingGains`) and the weighted least-squares inverse
    ``J+`` (``W = diag(1, 1, yaw_length^2)``; ``C = 1e-6 I`` regularises it where it is
    singular). The integrators run per metre (``dz = J+ K_i e v dt``) while the plan
    moves faster than ``min_speed``, and hold (conditional integration) where ``s`` or
    ``c`` saturate; at rest the outputs hold. Where ``J^`` has full row rank (two wheels
    with the correction: ``J^`` is 3 x 3), ``J^ J+ = I`` and ``e' = -K_p e - J^ (z + d)``,
    so ``e'' + K_p e' + K_i e = 0`` in ``sigma``: each error decays at ``sqrt(k_i)`` per
    metre, and ``z -> -d``: the correction learns ``-delta`` and ``s`` returns to 1.

    A block the sensors do not measure is not fed back: with the gyro alone the position
    error is taken as zero, and the solve keeps the reference point's velocity at the
    plan's while it corrects the yaw rate (for misaligned HERMIES wheels it finds their
    toe). Without the correction ``w = s - 1`` alone corrects the progress along the plan:
    its yaw where the plan turns (by more than 0.05 rad per metre), else its distance (with
    a fix); the error across the path stays. Where the plan's steering moves while it
    drives (a moving-ICR path), ``s`` returns to 1 (at 0.2 per second) and leaves ``J``:
    there the cumulative encoder ratio, ``int s q_dot_1 / int s q_dot_2``, would change
    with ``s``, and the steering alone fits ``e`` in the least-squares sense.

    ## Why the rigid-body constraints still hold

    ``s`` acts on the plan the force law sees: ``q_dot_G' = s q_dot_G`` and
    ``a_G' = s a_G + s_dot q_dot_G``. The geometry ``A, B, F`` is still built from the
    planned angles ``theta`` (not ``theta + c``), so ``A q_dot_G' = s A q_dot_G = 0``: the
    scaled target lies in the free direction (``A F = 0``), the constraint forces still
    drive ``A q_dot -> 0`` and the encoder ratio keeps the plan's goal (the report's
    metric is untouched by ``s``), while the pseudovelocity loop tracks ``s vG``. The
    correction turns the true angles ``theta + c + delta`` toward ``theta``: the
    constraint the encoders are held to becomes the wheels' true rolling constraint, so
    that they stop scrubbing against each other.

    Parameters
    ----------
    vehicle, dt:
        See :class:`~controllers.policies.WheelPolicy`.
    heading_gains:
        :class:`HeadingGains` (default: the documented defaults).
    sensors:
        The env's :class:`~hermies_env.sensors.SensorSuite`: its datasheets are the
        filter's noise model (:meth:`from_env` passes it). ``None``: the default specs
        of the sensors in ``observation_layout``.
    options:
        :class:`~controllers.policies.ForcePositionController`'s keywords (``gains``,
        ``steering``, ``anti_windup``) and :class:`~controllers.policies.WheelPolicy`'s
        (``integer=True`` is not supported).

    Without any sensor in the layout the loop has nothing to feed back and the
    controller is the force/position controller.
    """

    def __init__(
        self,
        vehicle: VehicleSpec,
        dt: float,
        *,
        heading_gains: HeadingGains | None = None,
        sensors: SensorSuite | None = None,
        **options: Any,
    ) -> None:
        if options.get("integer"):
            raise ValueError("ForceHeadingController runs the float Motor Driver only: integer must be False")
        super().__init__(vehicle, dt, **options)
        hg = HeadingGains() if heading_gains is None else heading_gains
        if not isinstance(hg, HeadingGains):
            raise ValueError(f"heading_gains must be a HeadingGains, got {type(hg).__name__}")
        self.heading_gains = hg
        names = self.layout.sensors
        if sensors is None:
            sensors = SensorSuite.resolve(names, None, self.dt)
        if not isinstance(sensors, SensorSuite):
            raise ValueError(f"sensors must be a SensorSuite or None, got {sensors!r}")
        if sensors.names != names:
            raise ValueError(f"sensors {sensors.names} do not match the observation layout's {names}")
        self.sensors = sensors
        self.noise = FilterNoise.from_sensors(sensors, odometry_noise=hg.odometry_noise)
        fix = sensors.pose_fix
        self._history = 1 if fix is None else int(math.ceil(fix.latency / self.dt + 1e-9)) + 2
        self._twist = twist_map(self.positions)  # (3, 2N)
        self._heading: _HeadingBatch | None = None
        self.heading: HeadingSignals | tuple[HeadingSignals, ...] | None = None

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any):
        """As :meth:`WheelPolicy.from_env <controllers.policies.WheelPolicy.from_env>`, with the
        env's sensors (their datasheets) as the filter's noise model."""
        base = env.unwrapped
        sensors = base.sensors if hasattr(base, "sensors") else env.get_attr("sensors")[0]
        kwargs.setdefault("sensors", sensors)
        return super().from_env(env, **kwargs)

    def reset(self) -> None:
        super().reset()
        self._heading = None
        self.heading = None

    # ------------------------------------------------------------------ the loop
    def _new_heading(self, n_envs: int) -> _HeadingBatch:
        n = self.n_wheels
        return _HeadingBatch(
            filter=PoseFilter(n_envs, self.dt, self.noise, self._history),
            k=np.zeros(n_envs, dtype=np.int64),
            plan_now=np.zeros((n_envs, 3)),
            z=np.zeros((n_envs, 1 + n)),
            scale=np.ones(n_envs),
            moved=np.zeros(n_envs, dtype=bool),
            constant=np.ones(n_envs, dtype=bool),
        )

    def _body_twist(self, speed: np.ndarray, angle: np.ndarray) -> np.ndarray:
        """(E, 3) the least-squares twist of wheels rolling at ``speed`` (E, N) along ``angle`` (E, N)."""
        u = np.stack([speed * np.cos(angle), speed * np.sin(angle)], axis=-1).reshape(speed.shape[0], -1)
        return u @ self._twist.T

    def _estimate(self, hb: _HeadingBatch, o: Observation) -> None:
        """Advance the filter over the step that led to observation ``o``."""
        f = hb.filter
        odo = self._body_twist(o.encoder_velocity, o.steering_measured)
        rate = o.gyro_rate if o.gyro_rate is not None else odo[:, 2]
        rest = np.all(o.encoder_velocity == 0.0, axis=1) & np.all(o.plan_velocity == 0.0, axis=1) & ~hb.moved
        going = hb.k > 0  # the first observation follows the reset: nothing to predict
        if not going.any():
            return
        fix = age = when = None
        if o.pose_fix is not None:
            age = o.pose_fix_age
            fix, when = o.pose_fix, hb.k * self.dt - age
        x0, p0 = f.x.copy(), f.P.copy()
        f.step(rate, odo[:, :2], rest, fix, age, when)
        if not going.all():  # the envs just started keep the start state
            f.x[~going], f.P[~going] = x0[~going], p0[~going]
            f.k[~going] -= 1

    def _loop(self, hb: _HeadingBatch, o: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(speed scale (E,), steering corrections (E, N), pose error (E, 3)) of this step."""
        hg = self.heading_gains
        n, e = self.n_wheels, hb.k.size
        x = hb.filter.x
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        dxy = hb.plan_now[:, :2] - x[:, :2]
        err = np.column_stack(
            [c * dxy[:, 0] + s * dxy[:, 1], -s * dxy[:, 0] + c * dxy[:, 1], hb.plan_now[:, 2] - x[:, 2]]
        )
        has_fix = o.pose_fix is not None
        if not has_fix:
            err[:, :2] = 0.0  # not measured: not fed back
        steer = self.steering_correction is not None
        m = 1 + n if steer else 1
        lim = self._limits()[:m]
        speed = np.sqrt(np.mean(o.plan_velocity**2, axis=1))
        moving = speed > hg.min_speed
        hb.constant &= ~(np.any(o.plan_velocity != 0.0, axis=1) & np.any(o.plan_steering_rate != 0.0, axis=1))
        # a plan whose steering moves: the scale returns to 1 and stays there
        frozen = ~hb.constant
        hb.z[frozen, 0] -= np.clip(hb.z[frozen, 0], -_SCALE_RETURN * self.dt, _SCALE_RETURN * self.dt)
        w = np.zeros((e, 1 + n))
        w[:, :m] = np.clip(hb.z[:, :m], -lim, lim)  # at rest: hold
        if not moving.any():
            return 1.0 + w[:, 0], w[:, 1:], err
        v = np.where(moving, speed, 1.0)
        xi = self._body_twist(o.plan_velocity, o.plan_steering) / v[:, None]  # J^'s first column
        if steer:
            sn, cs = np.sin(o.plan_steering), np.cos(o.plan_steering)
            du = np.zeros((e, n, 2 * n))
            idx = np.arange(n)
            du[:, idx, 2 * idx] = -o.plan_velocity * sn
            du[:, idx, 2 * idx + 1] = o.plan_velocity * cs
            dxi = (du @ self._twist.T).transpose(0, 2, 1) / v[:, None, None]  # (E, 3, N): d xi / d phi_i
            jac = np.concatenate([np.where(frozen[:, None], 0.0, xi)[:, :, None], dxi], axis=2)
            weight = np.broadcast_to(np.array([1.0, 1.0, hg.yaw_length**2]), (e, 3))
            # the frame's turn and the yaw error move the position error: A^_e e
            coupling = np.column_stack(
                [
                    xi[:, 2] * err[:, 1] - xi[:, 1] * err[:, 2],
                    -xi[:, 2] * err[:, 0] + xi[:, 0] * err[:, 2],
                    np.zeros(e),
                ]
            )
        else:
            jac = np.where(frozen[:, None], 0.0, xi)[:, :, None]
            # the speed scale drives the progress along the plan: its yaw if it turns, else its distance
            turning = np.abs(xi[:, 2]) > _TURNING
            weight = np.where(
                turning[:, None], np.array([0.0, 0.0, 1.0]), np.array([1.0, 1.0, 0.0]) * float(has_fix)
            )
            coupling = np.zeros_like(err)
        wj = weight[:, :, None] * jac
        normal = jac.transpose(0, 2, 1) @ wj + _REGULARISATION * np.eye(m)
        pinv = np.linalg.solve(normal, wj.transpose(0, 2, 1))  # (E, m, 3): J+
        k_p = np.array([hg.k_position, hg.k_position, hg.k_yaw])
        k_i = np.array([hg.k_position_i, hg.k_position_i, hg.k_yaw_i])
        w_p = (pinv @ (k_p * err + coupling)[:, :, None])[:, :, 0]
        dz = (pinv @ (k_i * err)[:, :, None])[:, :, 0] * (speed * self.dt)[:, None]
        z = hb.z[:, :m]
        z_new = z + dz
        total = w_p + z_new
        windup = (np.abs(total) > lim) & (np.sign(dz) == np.sign(total))
        z_new = np.where(windup, z, z_new)
        hb.z[:, :m] = np.where(moving[:, None], z_new, z)
        w[:, :m] = np.where(moving[:, None], np.clip(w_p + hb.z[:, :m], -lim, lim), w[:, :m])
        return 1.0 + w[:, 0], w[:, 1:], err

    def _limits(self) -> np.ndarray:
        return np.array(
            [self.heading_gains.max_scale_change] + [self.steering_correction or 0.0] * self.n_wheels
        )

    def _act(self, obs: Observation, starts: np.ndarray) -> tuple[np.ndarray, list[Signals]]:
        e = starts.size
        hb = self._heading
        if hb is None or hb.k.size != e:
            hb = self._heading = self._new_heading(e)
        elif starts.any():
            hb.restart(starts)
        if self.layout.sensors:
            self._estimate(hb, obs)
            scale, corr, err = self._loop(hb, obs)
        else:
            scale, corr, err = np.ones(e), np.zeros((e, self.n_wheels)), np.zeros((e, 3))
        s_dot = (scale - hb.scale) / self.dt
        scaled = obs._replace(
            plan_velocity=obs.plan_velocity * scale[:, None],
            plan_acceleration=obs.plan_acceleration * scale[:, None] + obs.plan_velocity * s_dot[:, None],
        )
        actions, sigs = super()._act(scaled, starts)
        hb.scale = scale
        hb.moved |= np.any(obs.plan_velocity != 0.0, axis=1)
        if obs.plan_pose is not None:
            hb.plan_now = obs.plan_pose.copy()
        hb.k += 1
        x = hb.filter.x
        self.heading = tuple(
            HeadingSignals(pose=x[m, :3].copy(), bias=float(x[m, 3]), error=err[m].copy(), scale=float(scale[m]),
                           correction=corr[m].copy())
            for m in range(e)
        )  # fmt: skip
        if e == 1:
            self.heading = self.heading[0]
        if self.steering_correction is not None:
            actions = np.concatenate([actions, (corr / self.steering_correction).astype(np.float32)], axis=1)
        return actions, sigs
