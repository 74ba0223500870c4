"""The training distribution of ``HermiesRandom-v0``: random tasks and randomised physics.

Everything is drawn from the generator that ``reset(seed=...)`` seeds, so a seed
fixes both the task and the vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from hermies_env import tasks
from hermies_env.tasks import Plan
from hermies_env.vehicle import Payload, VehicleSpec


def _check_range(name: str, lo_hi: tuple[float, float], lo_min: float = -math.inf) -> None:
    try:
        lo, hi = lo_hi
        finite = (
            math.isfinite(lo) and math.isfinite(hi) and not isinstance(lo, bool) and not isinstance(hi, bool)
        )
    except (TypeError, ValueError):
        finite = False
    if not finite or lo > hi or lo < lo_min:
        raise ValueError(
            f"{name} must be a finite range (low, high) with {lo_min} <= low <= high, got {lo_hi!r}"
        )


@dataclass(frozen=True)
class Randomization:
    """Ranges of the training distribution. Each ``(low, high)`` is sampled uniformly.

    Attributes
    ----------
    task_weights:
        Probabilities of (rotation, translation, moving-ICR path).
    rotation_deg:
        |rotation angle|, degrees; the sign is drawn with equal probability.
    icr_distance:
        Distance of the rotation centre from the vehicle's origin, m (its
        bearing is uniform; centres within ``icr_clearance`` of a wheel are redrawn).
    translation_distance:
        |distance|, m; the sign is random.
    translation_heading_deg:
        Wheel angle of a straight move, degrees.
    path_length, path_curvature, path_crab_deg:
        Moving-ICR path: length (m), start and end curvature each drawn from
        ``path_curvature`` (1/m), crab angle (degrees).
    mu:
        Friction coefficient.
    payload_mass, payload_offset_x, payload_offset_y:
        kg and m (vehicle coordinates).
    radius_error:
        Per-wheel rolling-radius mismatch (fraction).
    steering_offset_deg:
        Per-wheel steering misalignment, degrees.
    gain_spread:
        Per-wheel motor torque constant multiplied by ``1 + U(-spread, spread)``
        (the controller does not know it).
    """

    task_weights: tuple[float, float, float] = (0.5, 0.25, 0.25)
    rotation_deg: tuple[float, float] = (30.0, 180.0)
    icr_distance: tuple[float, float] = (1.5, 5.0)
    icr_clearance: float = 0.6
    translation_distance: tuple[float, float] = (1.0, 4.0)
    translation_heading_deg: tuple[float, float] = (-75.0, 75.0)
    path_length: tuple[float, float] = (2.0, 5.0)
    path_curvature: tuple[float, float] = (-0.4, 0.4)
    path_crab_deg: tuple[float, float] = (-40.0, 40.0)
    mu: tuple[float, float] = (0.5, 1.0)
    payload_mass: tuple[float, float] = (0.0, 200.0)
    payload_offset_x: tuple[float, float] = (-0.3, 0.3)
    payload_offset_y: tuple[float, float] = (-0.2, 0.2)
    radius_error: tuple[float, float] = (-0.01, 0.01)
    steering_offset_deg: tuple[float, float] = (-2.0, 2.0)
    gain_spread: float = 0.1

    def __post_init__(self) -> None:
        w = self.task_weights
        try:
            ok = len(w) == 3 and all(math.isfinite(x) and x >= 0 for x in w) and sum(w) > 0
        except TypeError:
            ok = False
        if not ok:
            raise ValueError(f"task_weights must be 3 non-negative numbers with a positive sum, got {w!r}")
        _check_range("rotation_deg", self.rotation_deg, 1.0)
        _check_range("icr_distance", self.icr_distance, 0.0)
        _check_range("translation_distance", self.translation_distance, 0.05)
        _check_range("translation_heading_deg", self.translation_heading_deg, -89.0)
        if self.translation_heading_deg[1] > 89.0:
            raise ValueError(
                f"translation_heading_deg must lie in [-89, 89], got {self.translation_heading_deg!r}"
            )
        _check_range("path_length", self.path_length, 0.1)
        _check_range("path_curvature", self.path_curvature)
        _check_range("path_crab_deg", self.path_crab_deg, -80.0)
        _check_range("mu", self.mu, 1e-3)
        _check_range("payload_mass", self.payload_mass, 0.0)
        _check_range("payload_offset_x", self.payload_offset_x)
        _check_range("payload_offset_y", self.payload_offset_y)
        _check_range("radius_error", self.radius_error, -0.19)
        _check_range("steering_offset_deg", self.steering_offset_deg, -10.0)
        _check_range("icr_clearance", (self.icr_clearance, self.icr_clearance), 0.0)
        if (
            isinstance(self.gain_spread, bool)
            or not isinstance(self.gain_spread, int | float)
            or not 0 <= self.gain_spread < 0.5
        ):
            raise ValueError(f"gain_spread must lie in [0, 0.5), got {self.gain_spread!r}")

    # ------------------------------------------------------------------
    def sample_vehicle(self, base: VehicleSpec, rng: np.random.Generator) -> VehicleSpec:
        """``base`` with randomised floor, payload and per-wheel imperfections."""
        u = rng.uniform
        tyre = replace(base.tyre, mu=float(u(*self.mu)))
        for _ in range(20):
            payload = Payload(
                mass=float(u(*self.payload_mass)),
                offset=(float(u(*self.payload_offset_x)), float(u(*self.payload_offset_y))),
                yaw_inertia=base.payload.yaw_inertia,
            )
            wheels = tuple(
                replace(
                    w,
                    radius_error=float(u(*self.radius_error)),
                    steering_offset=math.radians(float(u(*self.steering_offset_deg))),
                    motor_gain_error=float(u(-self.gain_spread, self.gain_spread)),
                )
                for w in base.wheels
            )
            try:
                return replace(base, tyre=tyre, payload=payload, wheels=wheels)
            except ValueError:  # the payload tipped the vehicle: redraw
                continue
        raise ValueError("could not draw a stable vehicle in 20 tries: narrow the payload ranges")

    def sample_plan(self, vehicle: VehicleSpec, rng: np.random.Generator, dt: float) -> Plan:
        """A random rotation, translation or moving-ICR path for ``vehicle``."""
        p = np.asarray(self.task_weights, dtype=float)
        cdf = (p / p.sum()).cumsum()
        cdf /= cdf[-1]
        u = rng.uniform
        for _ in range(50):
            kind = _choice(rng, cdf)
            try:
                if kind == 0:
                    angle = math.radians(float(u(*self.rotation_deg))) * _sign(rng)
                    r, bearing = float(u(*self.icr_distance)), float(u(-math.pi, math.pi))
                    center = (r * math.cos(bearing), r * math.sin(bearing))
                    gaps = np.hypot(*(vehicle.wheel_positions - np.asarray(center)).T)
                    if gaps.min() < self.icr_clearance:
                        continue
                    return tasks.rotation(vehicle, angle, center, dt=dt)
                if kind == 1:
                    dist = float(u(*self.translation_distance)) * _sign(rng)
                    heading = math.radians(float(u(*self.translation_heading_deg)))
                    return tasks.translation(vehicle, dist, heading, dt=dt)
                curv = (float(u(*self.path_curvature)), float(u(*self.path_curvature)))
                return tasks.moving_icr_path(
                    vehicle,
                    float(u(*self.path_length)),
                    curv,
                    math.radians(float(u(*self.path_crab_deg))),
                    dt=dt,
                )
            except ValueError:  # an infeasible draw (e.g. steering through 90 deg): redraw
                continue
        raise ValueError("could not draw a feasible task in 50 tries: check the task ranges")


# ``Generator.choice``'s draws without its per-call checks (a reset draws a task or two; the
# checks took a fifth of sample_plan's own time): tests/test_hotpath.py holds them to choice's.
def _choice(rng: np.random.Generator, cdf: np.ndarray) -> int:
    """``int(rng.choice(len(p), p=p))`` for the normalised cumulative ``cdf`` of ``p``, the same
    draw from the same generator state (one ``rng.random()``)."""
    return int(cdf.searchsorted(rng.random(), side="right"))


def _sign(rng: np.random.Generator) -> float:
    """``float(rng.choice([-1.0, 1.0]))``, the same draw (one ``rng.integers(0, 2)``)."""
    return 1.0 if rng.integers(0, 2) else -1.0
