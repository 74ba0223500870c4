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


class ObservationLayout:
    """Where each block lives in the flat observation of a vehicle with ``n_wheels`` wheels."""

    def __init__(self, n_wheels: int, ground_truth: bool = False) -> None:
        if n_wheels < 2:
            raise ValueError(f"n_wheels must be >= 2, got {n_wheels}")
        self.n_wheels = n_wheels
        self.ground_truth = ground_truth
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
        return Observation(**parts, phase=float(obs[s["phase"]][0]), **gt)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) for the observation space."""
        high = np.full(self.size, BOUND, dtype=np.float32)
        for name in ("steering_measured", "plan_steering"):
            high[self.slices[name]] = np.pi
        if self.ground_truth:
            high[self.slices["true_pose"]] = BOUND
        low = -high
        low[self.slices["phase"]] = 0.0
        high[self.slices["phase"]] = 1.0
        return low, high
