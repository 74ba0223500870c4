"""The observation layout, shared by the environments and every policy that reads them.

An observation is a flat ``float32`` vector of named blocks, each with one value
per drive wheel unless stated otherwise:

====  ===================  ==========  ======================================
block name                 unit        meaning
====  ===================  ==========  ======================================
0     encoder_distance     m           cumulative rolled distance (encoder)
1     encoder_velocity     m/s         click difference over the last step
2     steering_measured    rad         steering encoder reading (quantised)
3     plan_velocity        m/s         velocity target for the end of the next step
4     plan_distance        m           distance target for the end of the next step
5     plan_steering        rad         steering target for the end of the next step
6     plan_acceleration    m/s^2       planned acceleration over the next step
7     plan_steering_rate   rad/s       planned steering rate over the next step
8     phase                1 value     elapsed fraction of the plan, 0 to 1
====  ===================  ==========  ======================================

A step is one control period (0.01 s at 100 Hz), or ``control_hz /
wheel_driver_hz`` of them with a slower Wheel Driver (``HermiesEnv(wheel_driver_hz=...)``).

With ``observe_ground_truth=True`` two blocks follow, which the real robot could
not measure: ``true_pose`` (x, y, yaw of the reference point; 3 values) and
``true_ground_speed`` (each wheel's contact velocity along its rolling
direction, m/s).

The optional sensors and the steering correction (``HermiesEnv(sensors=...,
steering_correction=...)``, :mod:`hermies_env.sensors`) append, after those, in this
order and only when switched on:

===================  ==========  ===============================  =========================================
block name           values      unit                             meaning
===================  ==========  ===============================  =========================================
gyro_rate            1           rad/s                            ``"gyro"``: mean of the gyro's samples over the last step (noise, bias, quantisation)
plan_pose            3           m, m, rad                        any sensor: planned (x, y, yaw) of the reference point for the end of the next step
pose_fix             3           m, m, rad                        ``"pose_fix"``: the last fix that has arrived (x, y, yaw in [-pi, pi]); the start pose before the first
pose_fix_age         1           s                                ``"pose_fix"``: time since that fix was measured (since the reset before the first)
steering_correction  N           rad                              ``steering_correction``: each wheel's correction now, after its rate limit
===================  ==========  ===============================  =========================================

The plan's yaw is unwrapped (it starts at 0 and turns by the planned rotation); the
pose fix's is wrapped. Such layouts are not inferred from a size
(:meth:`ObservationLayout.for_size` knows the plain and ground-truth ones only): take the
env's ``layout``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

PER_WHEEL_BLOCKS = (
    "encoder_distance",
    "encoder_velocity",
    "steering_measured",
    "plan_velocity",
    "plan_distance",
    "plan_steering",
    "plan_acceleration",
    "plan_steering_rate",
)


#: Bound of the unbounded blocks (distances, velocities, rates, pose), far beyond anything physical.
BOUND = 1.0e4


class Observation(NamedTuple):
    """One observation split into its blocks (views into the flat vector)."""

    encoder_distance: np.ndarray
    encoder_velocity: np.ndarray
    steering_measured: np.ndarray
    plan_velocity: np.ndarray
    plan_distance: np.ndarray
    plan_steering: np.ndarray
    plan_acceleration: np.ndarray
    plan_steering_rate: np.ndarray
    phase: float
    true_pose: np.ndarray | None = None
    true_ground_speed: np.ndarray | None = None
    gyro_rate: float | None = None
    plan_pose: np.ndarray | None = None
    pose_fix: np.ndarray | None = None
    pose_fix_age: float | None = None
    steering_correction: np.ndarray | None = None


#: The optional blocks after the ground truth, in their order: name -> values (``None``: one per wheel).
EXTRA_BLOCKS: dict[str, int | None] = {
    "gyro_rate": 1,
    "plan_pose": 3,
    "pose_fix": 3,
    "pose_fix_age": 1,
    "steering_correction": None,
}
#: The blocks of one value, which :meth:`ObservationLayout.split` returns as floats.
SCALAR_BLOCKS = ("phase", "gyro_rate", "pose_fix_age")


class ObservationLayout:
    """Where each block lives in the flat observation of a vehicle with ``n_wheels`` wheels.

    ``ground_truth``: the ground-truth blocks; ``sensors``: names from
    :data:`hermies_env.sensors.SENSOR_NAMES` (their blocks and ``plan_pose``);
    ``steering_correction``: the ``steering_correction`` block. :attr:`blocks` lists
    the optional blocks present, in order.
    """

    def __init__(
        self,
        n_wheels: int,
        ground_truth: bool = False,
        sensors: tuple[str, ...] = (),
        steering_correction: bool = False,
    ) -> None:
        if n_wheels < 2:
            raise ValueError(f"n_wheels must be >= 2, got {n_wheels}")
        unknown = [s for s in sensors if s not in ("gyro", "pose_fix")]
        if unknown:
            raise ValueError(f"sensors holds {unknown}; allowed names: ['gyro', 'pose_fix']")
        self.n_wheels = n_wheels
        self.ground_truth = bool(ground_truth)
        self.sensors = tuple(s for s in ("gyro", "pose_fix") if s in sensors)
        self.steering_correction = bool(steering_correction)
        n = n_wheels
        self.slices: dict[str, slice] = {
            name: slice(k * n, (k + 1) * n) for k, name in enumerate(PER_WHEEL_BLOCKS)
        }
        base = len(PER_WHEEL_BLOCKS) * n
        self.slices["phase"] = slice(base, base + 1)
        self.size = base + 1
        if ground_truth:
            self.slices["true_pose"] = slice(self.size, self.size + 3)
            self.slices["true_ground_speed"] = slice(self.size + 3, self.size + 3 + n)
            self.size += 3 + n
        present = {
            "gyro_rate": "gyro" in self.sensors,
            "plan_pose": bool(self.sensors),
            "pose_fix": "pose_fix" in self.sensors,
            "pose_fix_age": "pose_fix" in self.sensors,
            "steering_correction": self.steering_correction,
        }
        self.blocks: tuple[str, ...] = tuple(name for name in EXTRA_BLOCKS if present[name])
        for name in self.blocks:
            width = EXTRA_BLOCKS[name] or n
            self.slices[name] = slice(self.size, self.size + width)
            self.size += width

    def offset(self, name: str) -> int:
        """Index of block ``name``'s first value, or -1 if the layout lacks it."""
        sl = self.slices.get(name)
        return -1 if sl is None else sl.start

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ObservationLayout) and (
            self.n_wheels,
            self.ground_truth,
            self.sensors,
            self.steering_correction,
        ) == (other.n_wheels, other.ground_truth, other.sensors, other.steering_correction)

    def __hash__(self) -> int:
        return hash((self.n_wheels, self.ground_truth, self.sensors, self.steering_correction))

    def __repr__(self) -> str:
        return (
            f"ObservationLayout(n_wheels={self.n_wheels}, ground_truth={self.ground_truth}, "
            f"sensors={self.sensors}, steering_correction={self.steering_correction})"
        )

    @classmethod
    def for_size(cls, size: int) -> ObservationLayout:
        """The layout an observation of ``size`` values has (with or without ground truth)."""
        n_plain, rem = divmod(size - 1, len(PER_WHEEL_BLOCKS))
        if rem == 0 and n_plain >= 2:
            return cls(n_plain)
        n_gt, rem = divmod(size - 4, len(PER_WHEEL_BLOCKS) + 1)
        if rem == 0 and n_gt >= 2:
            return cls(n_gt, ground_truth=True)
        raise ValueError(f"observation size {size} matches no vehicle layout (8 N + 1 or 9 N + 4)")

    def split(self, obs: np.ndarray) -> Observation:
        """Split a flat observation; raises ``ValueError`` on a wrong shape or a NaN/inf."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.size,):
            raise ValueError(
                f"observation must have shape ({self.size},) for {self.n_wheels} wheels, got {obs.shape}"
            )
        if not np.all(np.isfinite(obs)):
            bad = np.flatnonzero(~np.isfinite(obs)).tolist()
            raise ValueError(f"observation must be finite, got NaN/inf at indices {bad}")
        s = self.slices
        parts = {name: obs[s[name]] for name in PER_WHEEL_BLOCKS}
        gt = {}
        if self.ground_truth:
            gt = {"true_pose": obs[s["true_pose"]], "true_ground_speed": obs[s["true_ground_speed"]]}
        extra = {
            name: float(obs[s[name]][0]) if name in SCALAR_BLOCKS else obs[s[name]] for name in self.blocks
        }
        return Observation(**parts, phase=float(obs[s["phase"]][0]), **gt, **extra)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) for the observation space."""
        high = np.full(self.size, BOUND, dtype=np.float32)
        for name in ("steering_measured", "plan_steering"):
            high[self.slices[name]] = np.pi
        if self.ground_truth:
            high[self.slices["true_pose"]] = BOUND
        if "pose_fix" in self.slices:
            high[self.slices["pose_fix"].stop - 1] = np.pi  # the fix's yaw, wrapped
        if self.steering_correction:
            high[self.slices["steering_correction"]] = np.pi
        low = -high
        low[self.slices["phase"]] = 0.0
        high[self.slices["phase"]] = 1.0
        if "pose_fix_age" in self.slices:
            low[self.slices["pose_fix_age"]] = 0.0
        return low, high
