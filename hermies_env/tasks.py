"""Planned motions: segment tables (the report's Tables 1 and 2) and their expansion.

A :class:`Plan` holds, sampled at the control rate, what the Wheel Driver hands
the Motor Driver: per-wheel velocity targets (ramped at the acceleration
limit), the distances they integrate to, and steering angles (moved at the servo
rate limit), plus the planned pose of the vehicle, obtained from the wheel
targets through rigid-body kinematics.

Builders: :func:`rotation` (about an ICR, any N-wheel layout),
:func:`translation` (straight at an angle), :func:`moving_icr_path`
(time-varying steering) and :func:`from_segments` (any table).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from hermies_env import _plan_kernels as PK
from hermies_env.vehicle import VehicleSpec

#: The report's drive parameters (Section 6).
REPORT_SPEED = 0.45  # m/s, fastest wheel
REPORT_ACCEL = 0.2097  # m/s^2, fastest wheel
REPORT_STEER_TIME = 2.5  # s, first segment of Table 1 (Table 2 says 3.0; we use 2.5)
REPORT_SETTLE_TIME = 3.0  # s added to the last segment for the forces to decay
TEN_FEET = 3.048  # m


@dataclass(frozen=True)
class Segment:
    """One row of a segment table: hold these targets for ``duration`` seconds.

    The wheel speed targets are approached at the acceleration limit and the
    steering angles at the servo rate, as the Motor Driver does.
    """

    duration: float
    speeds: tuple[float, ...]
    steering: tuple[float, ...]

    def __post_init__(self) -> None:
        if not math.isfinite(self.duration) or self.duration <= 0:
            raise ValueError(f"segment duration must be > 0 s, got {self.duration!r}")
        object.__setattr__(self, "speeds", tuple(float(v) for v in self.speeds))
        object.__setattr__(self, "steering", tuple(float(a) for a in self.steering))
        if len(self.speeds) != len(self.steering):
            raise ValueError(
                f"segment speeds and steering must have one value per wheel, got "
                f"{len(self.speeds)} and {len(self.steering)}"
            )
        for name, vals in (("speeds", self.speeds), ("steering", self.steering)):
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"segment {name} must be finite, got {vals}")


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned motion sampled every ``dt`` seconds at times ``k * dt``, ``k = 0..T``.

    Attributes
    ----------
    dt:
        Sample interval (the control period), s.
    velocity, distance, steering:
        (T+1, N) wheel velocity targets (m/s), their integral (m) and the
        steering angle targets (rad).
    acceleration, steering_rate:
        (T+1, N) rates over the interval starting at each sample (the last row is 0).
    pose:
        (T+1, 3) planned (x, y, yaw) of the reference point, starting at 0.
    kind:
        ``"rotation"``, ``"translation"`` or ``"path"``.
    icr:
        The centre of rotation in the start pose's vehicle coordinates (rotation only).
    planned_rotation:
        Planned yaw change, rad; ``planned_distance``: reference-point path length, m.
    segments:
        The table the plan was expanded from (empty for a sampled path).
    """

    dt: float
    velocity: np.ndarray
    distance: np.ndarray
    acceleration: np.ndarray
    steering: np.ndarray
    steering_rate: np.ndarray
    pose: np.ndarray
    kind: str
    icr: tuple[float, float] | None = None
    segments: tuple[Segment, ...] = field(default=())

    @property
    def n_steps(self) -> int:
        """Number of control steps T."""
        return self.velocity.shape[0] - 1

    @property
    def n_wheels(self) -> int:
        return self.velocity.shape[1]

    @property
    def duration(self) -> float:
        return self.n_steps * self.dt

    @property
    def final_distance(self) -> np.ndarray:
        return self.distance[-1]

    @property
    def goal_ratio(self) -> float:
        """Planned total movement of wheel 1 over wheel 2 (the report's goal)."""
        d = self.distance[-1]
        return float(d[0] / d[1]) if abs(d[1]) > 1e-9 else math.nan

    @property
    def planned_rotation(self) -> float:
        return float(self.pose[-1, 2] - self.pose[0, 2])

    @property
    def planned_distance(self) -> float:
        steps = np.diff(self.pose[:, :2], axis=0)
        return float(np.hypot(steps[:, 0], steps[:, 1]).sum())

    def padded(self, multiple: int) -> Plan:
        """This plan held at its last sample until its length ``T`` is a multiple of ``multiple``
        (itself if it already is). Every builder's plan ends at rest, so the extra samples
        only lengthen the final settling."""
        if isinstance(multiple, bool) or not isinstance(multiple, int) or multiple < 1:
            raise ValueError(f"multiple must be an integer >= 1, got {multiple!r}")
        extra = -self.n_steps % multiple
        if extra == 0:
            return self

        def hold(a: np.ndarray, zero: bool = False) -> np.ndarray:
            tail = np.zeros((extra, *a.shape[1:])) if zero else np.repeat(a[-1:], extra, axis=0)
            out = np.concatenate([a, tail])
            out.setflags(write=False)
            return out

        return replace(
            self,
            velocity=hold(self.velocity),
            distance=hold(self.distance),
            acceleration=hold(self.acceleration, zero=True),
            steering=hold(self.steering),
            steering_rate=hold(self.steering_rate, zero=True),
            pose=hold(self.pose),
        )

    @property
    def progress_kind(self) -> str:
        """``"rotation"`` when the plan's yaw change dominates, else ``"distance"``."""
        if self.kind == "rotation" or (self.kind == "path" and abs(self.planned_rotation) > 0.2):
            return "rotation"
        return "distance"


# ---------------------------------------------------------------- kinematics
def twist_map(positions: np.ndarray) -> np.ndarray:
    """(3, 2N) least-squares map from stacked wheel velocity vectors ``(u_1x, u_1y, ...)`` to the
    body twist of the reference point.

    Wheel i moves at ``(vx - w * y_i, vy + w * x_i)`` for a body twist
    ``(vx, vy, w)`` of the reference point. The array is read-only and shared between calls
    with the same positions.
    """
    positions = np.asarray(positions, dtype=float)
    key = (positions.shape, positions.tobytes())
    cached = _TWIST_MAPS.get(key)
    if cached is None:
        if len(_TWIST_MAPS) >= 64:  # a handful of layouts in practice
            _TWIST_MAPS.clear()
        cached = _TWIST_MAPS[key] = _twist_map(positions)
        cached.setflags(write=False)
    return cached


#: twist_map's results by layout: the randomisation never moves the wheels, so each episode
#: of a vehicle reuses its pseudo-inverse (the same array, bit for bit).
_TWIST_MAPS: dict[tuple, np.ndarray] = {}


def _twist_map(positions: np.ndarray) -> np.ndarray:
    n = len(positions)
    G = np.zeros((2 * n, 3))
    G[0::2, 0] = 1.0
    G[1::2, 1] = 1.0
    G[0::2, 2] = -positions[:, 1]
    G[1::2, 2] = positions[:, 0]
    return np.linalg.pinv(G)


def wheel_velocities(positions: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """(..., N, 2) wheel velocity vectors for body twists (..., 3) (vx, vy, w)."""
    twist = np.asarray(twist, dtype=float)
    vx, vy, w = twist[..., 0, None], twist[..., 1, None], twist[..., 2, None]
    return np.stack([vx - w * positions[:, 1], vy + w * positions[:, 0]], axis=-1)


def _integrate_pose(twists: np.ndarray, dt: float) -> np.ndarray:
    """Integrate body twists held over each interval (exact SE(2) arcs; compiled:
    :func:`hermies_env._plan_kernels.integrate_pose`)."""
    pose = np.zeros((len(twists) + 1, 3))
    PK.integrate_pose(np.ascontiguousarray(twists, dtype=float), float(dt), pose)
    return pose


def _steering_from_velocity(vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steering angle in (-pi/2, pi/2] and signed speed of wheel velocity vectors (..., 2)."""
    ang = np.arctan2(vel[..., 1], vel[..., 0])
    speed = np.hypot(vel[..., 0], vel[..., 1])
    flip = (ang > math.pi / 2 + 1e-12) | (ang <= -math.pi / 2 + 1e-12)
    ang = np.where(flip, ang - np.sign(ang) * math.pi, ang)
    ang = np.where(ang <= -math.pi / 2 + 1e-12, ang + math.pi, ang)
    return ang, np.where(flip, -speed, speed)


def _finish(
    vehicle: VehicleSpec,
    velocity: np.ndarray,
    steering: np.ndarray,
    dt: float,
    kind: str,
    icr: tuple[float, float] | None = None,
    segments: tuple[Segment, ...] = (),
) -> Plan:
    velocity = np.ascontiguousarray(velocity, dtype=float)
    steering = np.ascontiguousarray(steering, dtype=float)
    distance = np.zeros_like(velocity)
    acceleration = np.zeros_like(velocity)
    steering_rate = np.zeros_like(steering)
    # and the body twist over each interval from the mean wheel velocity vectors
    vec = np.empty((len(velocity) - 1, 2 * velocity.shape[1]))
    PK.plan_rates(velocity, steering, float(dt), distance, acceleration, steering_rate, vec)
    twists = vec @ twist_map(vehicle.wheel_positions).T
    pose = _integrate_pose(twists, dt)
    for a in (velocity, distance, acceleration, steering, steering_rate, pose):
        a.setflags(write=False)
    return Plan(dt, velocity, distance, acceleration, steering, steering_rate, pose, kind, icr, segments)


def from_segments(
    vehicle: VehicleSpec,
    segments: Sequence[Segment],
    *,
    accel: float = REPORT_ACCEL,
    dt: float = 0.01,
    initial_steering: Sequence[float] | None = None,
    kind: str = "path",
    icr: tuple[float, float] | None = None,
) -> Plan:
    """Expand a segment table into targets sampled every ``dt``.

    At each segment start, every wheel's ramp rate is set so all wheels reach
    their new speed together, the wheel with the largest change at ``accel``
    (the report: left wheel 0.2097 / 1.2088 = 0.1735 m/s^2). Steering targets
    move toward the segment's angles at the servo's rate limit.
    """
    n = vehicle.n_wheels
    if not segments:
        raise ValueError("segments must hold at least one Segment")
    if not math.isfinite(accel) or accel <= 0:
        raise ValueError(f"accel must be > 0 m/s^2, got {accel!r}")
    if not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be > 0 s, got {dt!r}")
    for j, seg in enumerate(segments):
        if len(seg.speeds) != n:
            raise ValueError(f"segments[{j}] has {len(seg.speeds)} wheel values, the vehicle has {n}")
    th = np.zeros(n) if initial_steering is None else np.asarray(initial_steering, dtype=float)
    counts = np.array([max(round(seg.duration / dt), 0) for seg in segments], dtype=np.int64)
    vel = np.empty((1 + int(counts.sum()), n))
    steer = np.empty_like(vel)
    # rate-limited approach to each segment's targets, tick by tick (compiled)
    PK.ramp_segments(
        np.zeros(n), np.array(th, dtype=float).reshape(n), np.array([seg.speeds for seg in segments]),
        np.array([seg.steering for seg in segments]), counts, float(accel),
        float(vehicle.steering.rate_limit), float(dt), vel, steer,
    )  # fmt: skip
    return _finish(vehicle, vel, steer, dt, kind, icr, tuple(segments))


def _hold_time(distance: float, speed: float, accel: float) -> tuple[float, float]:
    """(speed, time the speed target is held) to cover ``distance`` with ramps at ``accel``.

    The target is held through the ramp-up and the cruise: ``v/a + (D - v^2/a)/v``
    (the report: 2.15 + 12.32 = 14.47 s). Short moves use a lower top speed.
    """
    if distance < speed * speed / accel:
        speed = math.sqrt(distance * accel)
    return speed, speed / accel + (distance - speed * speed / accel) / speed


def _steer_time(vehicle: VehicleSpec, steering: np.ndarray, minimum: float) -> float:
    needed = float(np.max(np.abs(steering))) / vehicle.steering.rate_limit
    return max(minimum, math.ceil((needed + 0.5) * 10) / 10)


def _steer_hold_stop(
    vehicle: VehicleSpec, steering: np.ndarray, speeds, hold: float, stop: float, steer_time: float
) -> tuple[Segment, Segment, Segment]:
    """Table 1's three segments: steer to ``steering`` at rest (at least ``steer_time`` s), hold
    the wheel ``speeds`` for ``hold`` s, then stop and settle for ``stop`` s."""
    zeros = (0.0,) * len(speeds)
    first = _steer_time(vehicle, steering, steer_time)
    return (
        Segment(first, zeros, tuple(steering)),
        Segment(hold, tuple(speeds), tuple(steering)),
        Segment(stop, zeros, tuple(steering)),
    )


def rotation(
    vehicle: VehicleSpec,
    angle: float = math.radians(120),
    center: tuple[float, float] = (2.0, 2.0),
    *,
    speed: float = REPORT_SPEED,
    accel: float = REPORT_ACCEL,
    steer_time: float = REPORT_STEER_TIME,
    settle_time: float = REPORT_SETTLE_TIME,
    dt: float = 0.01,
) -> Plan:
    """Rotate by ``angle`` (rad, positive counter-clockwise) about ``center`` (vehicle frame).

    Steering angles and wheel speeds follow from the geometry: wheel i is at
    radius ``r_i`` from the centre and runs at ``r_i * Omega``; the wheel
    farthest from the centre runs at ``speed`` and ramps at ``accel``.
    Three segments as in Table 1: steer at rest, hold the speeds, stop and settle.
    """
    if not math.isfinite(angle) or angle == 0:
        raise ValueError(f"angle must be finite and non-zero, got {angle!r}")
    P = np.asarray(center, dtype=float)
    if P.shape != (2,) or not np.all(np.isfinite(P)):
        raise ValueError(f"center must be a finite (x, y) pair in metres, got {center!r}")
    pos = vehicle.wheel_positions
    radii = np.hypot(*(pos - P).T)
    if radii.min() < 1e-3 * max(radii.max(), 1e-9) or radii.max() < 1e-6:
        raise ValueError(f"center {tuple(center)} must not coincide with a drive wheel")
    # unit-rate (Omega = +1) velocity of each wheel: (-(y - Py), x - Px)
    unit = wheel_velocities(pos - P, np.array([0.0, 0.0, 1.0]))
    steering, signed_r = _steering_from_velocity(unit)
    sign = math.copysign(1.0, angle)
    v_fast, hold = _hold_time(radii.max() * abs(angle), speed, accel)
    speeds = sign * signed_r / radii.max() * v_fast
    segs = _steer_hold_stop(vehicle, steering, speeds, hold, v_fast / accel + settle_time, steer_time)
    return from_segments(vehicle, segs, accel=accel, dt=dt, kind="rotation", icr=(float(P[0]), float(P[1])))


def translation(
    vehicle: VehicleSpec,
    distance: float = TEN_FEET,
    heading: float = math.radians(30),
    *,
    speed: float = REPORT_SPEED,
    accel: float = REPORT_ACCEL,
    steer_time: float = REPORT_STEER_TIME,
    settle_time: float = REPORT_SETTLE_TIME,
    dt: float = 0.01,
) -> Plan:
    """Move ``distance`` m (negative: backwards) with every wheel at ``heading`` rad."""
    if not math.isfinite(distance) or distance == 0:
        raise ValueError(f"distance must be finite and non-zero, got {distance!r}")
    if not math.isfinite(heading) or not -math.pi / 2 < heading <= math.pi / 2:
        raise ValueError(f"heading must lie in (-pi/2, pi/2] rad, got {heading!r}")
    n = vehicle.n_wheels
    v, hold = _hold_time(abs(distance), speed, accel)
    steering = (heading,) * n
    speeds = (math.copysign(v, distance),) * n
    segs = _steer_hold_stop(vehicle, np.array(steering), speeds, hold, v / accel + settle_time, steer_time)
    return from_segments(vehicle, segs, accel=accel, dt=dt, kind="translation")


def moving_icr_path(
    vehicle: VehicleSpec,
    length: float = 4.0,
    curvature: tuple[float, float] = (0.0, 0.4),
    crab: float = 0.4,
    *,
    speed: float = REPORT_SPEED,
    accel: float = REPORT_ACCEL,
    steer_time: float = REPORT_STEER_TIME,
    settle_time: float = REPORT_SETTLE_TIME,
    dt: float = 0.01,
) -> Plan:
    """A path whose ICR moves: the path curvature changes linearly with time while cruising.

    The reference point moves in the body direction ``crab`` (rad) with
    curvature (1/m, positive: turning left) going from ``curvature[0]`` to
    ``curvature[1]`` during the cruise; the steering angles change continuously
    (within the servo's rate limit), so the controller's ``F_dot`` term matters.
    ``length`` (m) is the reference point's path length.
    """
    if not math.isfinite(length) or length <= 0:
        raise ValueError(f"length must be > 0 m, got {length!r}")
    k0, k1 = (float(k) for k in curvature)
    if not (math.isfinite(k0) and math.isfinite(k1)):
        raise ValueError(f"curvature must be finite, got {curvature!r}")
    if not -math.pi / 2 < crab < math.pi / 2:
        raise ValueError(f"crab must lie in (-pi/2, pi/2) rad, got {crab!r}")
    pos = vehicle.wheel_positions

    def wheel_dirs(kappa: np.ndarray | float) -> np.ndarray:
        """(..., N, 2) wheel directions per unit reference speed at curvatures ``kappa`` (...)."""
        kappa = np.asarray(kappa, dtype=float)
        twist = np.empty((*kappa.shape, 3))
        twist[..., 0], twist[..., 1], twist[..., 2] = math.cos(crab), math.sin(crab), kappa
        return wheel_velocities(pos, twist)

    # the reference speed is set so the fastest wheel never exceeds ``speed``
    gain = float(np.hypot(*np.moveaxis(wheel_dirs(np.linspace(k0, k1, 21)), -1, 0)).max())
    v_ref = speed / gain
    a_ref = accel / gain
    v_ref, _ = _hold_time(length, v_ref, a_ref)
    t_ramp = v_ref / a_ref
    t_cruise = (length - v_ref * t_ramp) / v_ref
    # slow the curvature change if the servos could not follow it
    rate = vehicle.steering.rate_limit
    probe = np.linspace(k0, k1, 41)
    ang = np.unwrap(_steering_from_velocity(wheel_dirs(probe))[0], axis=0)
    if k1 != k0:
        dang_dk = np.abs(np.diff(ang, axis=0)).max() / abs(probe[1] - probe[0])
        min_cruise = dang_dk * abs(k1 - k0) / (0.8 * rate)
        if t_cruise < min_cruise:
            raise ValueError(
                f"curvature change {k0} -> {k1} over length {length} m needs the steering "
                f"faster than the servo's {rate} rad/s: lengthen the path"
            )
    steer0, _ = _steering_from_velocity(wheel_dirs(k0))
    t_steer = _steer_time(vehicle, steer0, steer_time)
    t_total = t_steer + 2 * t_ramp + t_cruise + settle_time
    T = round(t_total / dt)
    velocity, steering = np.empty((T + 1, len(pos))), np.empty((T + 1, len(pos)))
    # speed profile, curvature, steering and wheel speeds per sample (compiled)
    jump = PK.path_samples(
        np.array([t_steer, t_ramp, t_cruise]), np.array([v_ref, a_ref]),
        np.array([k0, k1, max(t_cruise, 1e-9)]), np.array([math.cos(crab), math.sin(crab)]),
        pos, steer0, float(rate), float(dt), velocity, steering,
    )  # fmt: skip
    if jump > 1.5 * rate * dt:
        raise ValueError(
            f"curvature {k0} -> {k1} with crab {crab} turns a wheel through 90 deg "
            "(its steering would jump): choose a smaller curvature change"
        )
    return _finish(vehicle, velocity, steering, dt, "path")
