"""The observation layout, shared by the environments and every policy that reads them.

An observation is a flat ``float32`` vector of named blocks, in this order (a block
is present when its switch is on: ``always``; ``ground_truth`` with
``observe_ground_truth=True``, values the real robot could not measure; a sensor's
name, or ``any_sensor``, with ``HermiesEnv(sensors=...)`` (:mod:`hermies_env.sensors`);
``steering_correction`` with ``HermiesEnv(steering_correction=...)``):

{blocks}

A step is one control period (0.01 s at 100 Hz), or ``control_hz /
wheel_driver_hz`` of them with a slower Wheel Driver (``HermiesEnv(wheel_driver_hz=...)``).

The plan's yaw is unwrapped (it starts at 0 and turns by the planned rotation); the
pose fix's is wrapped. Take an env's layout from its ``layout`` attribute.

Every block is an entry of one table, :data:`OBSERVATION_TABLE` (name, values, bounds,
unit, whether the robot could measure it); the layout derives every offset from it,
and the compiled step writes the built-in blocks at the layout's offsets. A block
registered from outside the package (:func:`register_observation_block`) is switched on
by ``HermiesEnv(observation_blocks=("my_block",))`` and appended after all the above, in
the order named; it is computed with numpy from the step's
:class:`~hermies_env.views.StepArrays` right after the compiled step and at the reset,
for every vehicle at once, in the single and the vector env alike. Two such blocks come with
the package (:data:`PACKAGE_BLOCKS`): ``tracking_error`` (robot-computable; in the default
observation of the ``-v1`` envs) and ``pose_error`` (privileged: for an asymmetric critic).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hermies_env.sensors import SENSOR_NAMES
from hermies_env.views import StepArrays

__all__ = [
    "BOUND",
    "OBSERVATION_TABLE",
    "PACKAGE_BLOCKS",
    "PER_WHEEL_BLOCKS",
    "SCALAR_BLOCKS",
    "Observation",
    "ObservationBlock",
    "ObservationLayout",
    "register_observation_block",
]

#: Bound of the unbounded blocks (distances, velocities, rates, pose), far beyond anything physical.
BOUND = 1.0e4
#: When a block is present: always, with the ground truth, with any sensor, with a steering
#: correction, when named in ``observation_blocks`` (registered blocks), or with one sensor
#: (a name of :data:`hermies_env.sensors.SENSOR_NAMES`).
SWITCHES = ("always", "ground_truth", "any_sensor", "steering_correction", "requested", *SENSOR_NAMES)
PI = float(np.pi)


@dataclass(frozen=True)
class ObservationBlock:
    """One block of the observation.

    Attributes
    ----------
    name:
        Its name (:attr:`ObservationLayout.slices`, :meth:`ObservationLayout.split`).
    size:
        Its number of values; ``None``: one per drive wheel.
    low, high:
        Its bounds: one number for every value, or one per value.
    unit, doc:
        Unit and one line of meaning.
    switch:
        When it is present (:data:`SWITCHES`).
    privileged:
        Whether it holds what the robot cannot measure (the ground truth).
    fn:
        ``fn(arrays: StepArrays) -> (S, size)`` for a registered block; ``None`` for the
        built-in blocks, which the compiled step writes.
    """

    name: str
    size: int | None
    low: float | tuple[float, ...]
    high: float | tuple[float, ...]
    unit: str
    doc: str
    switch: str = "always"
    privileged: bool = False
    fn: Callable[[StepArrays], np.ndarray] | None = None

    def __post_init__(self) -> None:
        if self.switch not in SWITCHES:
            raise ValueError(
                f"observation block {self.name!r}: switch must be one of {SWITCHES}, got {self.switch!r}"
            )

    def width(self, n_wheels: int) -> int:
        """Its number of values on a vehicle of ``n_wheels`` wheels."""
        return n_wheels if self.size is None else self.size

    def bounds(self, n_wheels: int) -> tuple[np.ndarray, np.ndarray]:
        """(low, high), float32, one per value."""
        w = self.width(n_wheels)
        low = np.broadcast_to(np.asarray(self.low, dtype=np.float32), (w,))
        high = np.broadcast_to(np.asarray(self.high, dtype=np.float32), (w,))
        return low, high


def _block(name, size, low, high, unit, doc, switch="always", privileged=False) -> ObservationBlock:
    return ObservationBlock(name, size, low, high, unit, doc, switch, privileged)


#: name -> block, the built-in blocks in their order in the observation.
OBSERVATION_TABLE: dict[str, ObservationBlock] = {
    b.name: b
    for b in (
        _block("encoder_distance", None, -BOUND, BOUND, "m", "cumulative rolled distance (encoder)"),
        _block("encoder_velocity", None, -BOUND, BOUND, "m/s", "click difference over the last step"),
        _block("steering_measured", None, -PI, PI, "rad", "steering encoder reading (quantised)"),
        _block("plan_velocity", None, -BOUND, BOUND, "m/s", "velocity target for the end of the next step"),
        _block("plan_distance", None, -BOUND, BOUND, "m", "distance target for the end of the next step"),
        _block("plan_steering", None, -PI, PI, "rad", "steering target for the end of the next step"),
        _block("plan_acceleration", None, -BOUND, BOUND, "m/s^2", "planned acceleration over the next step"),
        _block("plan_steering_rate", None, -BOUND, BOUND, "rad/s", "planned steering rate over the next step"),
        _block("phase", 1, 0.0, 1.0, "1", "elapsed fraction of the plan, 0 to 1"),
        _block("true_pose", 3, -BOUND, BOUND, "m, m, rad", "true (x, y, yaw) of the reference point", "ground_truth", True),
        _block("true_ground_speed", None, -BOUND, BOUND, "m/s", "each wheel's true contact velocity along its rolling direction", "ground_truth", True),
        _block("gyro_rate", 1, -BOUND, BOUND, "rad/s", "mean of the gyro's samples over the last step (noise, bias, quantisation)", "gyro"),
        _block("plan_pose", 3, -BOUND, BOUND, "m, m, rad", "planned (x, y, yaw) of the reference point for the end of the next step", "any_sensor"),
        _block("pose_fix", 3, (-BOUND, -BOUND, -PI), (BOUND, BOUND, PI), "m, m, rad", "the last fix that has arrived (x, y, yaw in [-pi, pi]); the start pose before the first", "pose_fix"),
        _block("pose_fix_age", 1, 0.0, BOUND, "s", "time since that fix was measured (since the reset before the first)", "pose_fix"),
        _block("steering_correction", None, -PI, PI, "rad", "each wheel's steering correction now, after its rate limit", "steering_correction"),
    )
}  # fmt: skip


def block_table_markdown() -> str:
    """The table of observation blocks (Markdown), as this module's docstring shows it."""
    rows = [
        "| block | values | unit | low | high | switch | privileged | meaning |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for b in OBSERVATION_TABLE.values():
        size = "N" if b.size is None else str(b.size)
        low, high = (", ".join(f"{x:g}" for x in np.atleast_1d(v)) for v in (b.low, b.high))
        privileged = "yes" if b.privileged else "no"
        rows.append(
            f"| ``{b.name}`` | {size} | {b.unit} | {low} | {high} | {b.switch} | {privileged} | {b.doc} |"
        )
    return "\n".join(rows)


#: The built-in blocks' names, in their order.
BUILTIN_BLOCKS = tuple(OBSERVATION_TABLE)
#: The built-in blocks of one value, which :meth:`ObservationLayout.split` returns as floats.
SCALAR_BLOCKS = tuple(b.name for b in OBSERVATION_TABLE.values() if b.size == 1)
#: The blocks of one value per wheel that every observation starts with.
PER_WHEEL_BLOCKS = tuple(
    b.name for b in OBSERVATION_TABLE.values() if b.switch == "always" and b.size is None
)


def register_observation_block(
    name: str,
    size: int | str | None,
    low: float | Sequence[float],
    high: float | Sequence[float],
    fn: Callable[[StepArrays], np.ndarray],
    privileged: bool = False,
    unit: str = "",
    doc: str = "",
) -> ObservationBlock:
    """Add a block to :data:`OBSERVATION_TABLE`; an env switches it on with ``observation_blocks=(name, ...)``.

    ``size``: its number of values (>= 1), or ``"per_wheel"`` (or ``None``) for one per drive
    wheel. ``low``, ``high``: its bounds (a number, or one per value). ``fn(arrays)`` returns
    its (S, size) values for the vehicles of ``arrays`` (a
    :class:`~hermies_env.views.StepArrays`). Registering a name again replaces its entry
    (not a built-in's). Returns the entry.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"observation block name must be an identifier, got {name!r}")
    old = OBSERVATION_TABLE.get(name)
    if old is not None and (old.fn is None or name in PACKAGE_BLOCKS):
        raise ValueError(f"observation block {name!r} is built in; choose another name")
    if size == "per_wheel":
        size = None
    if size is not None and (isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1):
        raise ValueError(
            f"observation block {name!r}: size must be an integer >= 1 or 'per_wheel', got {size!r}"
        )
    if not callable(fn):
        raise ValueError(f"observation block {name!r}: fn must be callable (arrays) -> (S, size), got {fn!r}")
    bounds = []
    for which, v in (("low", low), ("high", high)):
        a = np.asarray(v, dtype=np.float64)
        if (
            a.ndim > 1
            or (a.ndim == 1 and size is not None and a.shape[0] != size)
            or not np.isfinite(a).all()
        ):
            raise ValueError(
                f"observation block {name!r}: {which} must be finite, one number or one per value"
            )
        bounds.append(float(a) if a.ndim == 0 else tuple(a.tolist()))
    block = ObservationBlock(
        name, None if size is None else int(size), *bounds, unit, doc, "requested", bool(privileged), fn
    )
    OBSERVATION_TABLE[name] = block
    return block


# ------------------------------------------------ the package's own switchable blocks
#: Soft-clip scale of ``tracking_error``, m: ``s tanh(d / s)`` is ``d`` within a fraction of
#: ``s`` and bounded by it (an untrained policy's metres of lag would otherwise set
#: ``VecNormalize``'s running scale for the rest of a training run).
TRACKING_ERROR_SCALE = 0.1


def tracking_error(a: StepArrays) -> np.ndarray:
    """Per wheel, the planned distance for the end of the next step minus the encoder distance,
    m, soft-clipped at :data:`TRACKING_ERROR_SCALE` (positive: the wheel lags its plan).

    Robot-computable (the encoders and the plan); the difference of ``plan_distance`` and
    ``encoder_distance``, which a normalised observation otherwise holds only as a small
    difference of two large values. ``agents.features``' ``tracking_error`` feature, in the env.
    """
    d = a.plan_next["distance"] - a.readings["encoder"]
    return TRACKING_ERROR_SCALE * np.tanh(d / TRACKING_ERROR_SCALE)


def pose_error(a: StepArrays) -> np.ndarray:
    """True pose minus the planned pose at the same tick: x m, y m (world frame) and the yaw
    difference wrapped to [-pi, pi] rad. Privileged (the ground truth): for a critic, never
    for a deployed policy."""
    d = a.pose - a.plan_pose
    d[:, 2] = np.arctan2(np.sin(d[:, 2]), np.cos(d[:, 2]))
    return d


#: The switchable blocks this package defines (computed like registered ones; not replaceable).
PACKAGE_BLOCKS = ("tracking_error", "pose_error")
register_observation_block(
    "tracking_error", "per_wheel", -TRACKING_ERROR_SCALE, TRACKING_ERROR_SCALE, tracking_error,
    unit="m", doc="planned minus encoder distance, soft-clipped: ``0.1 tanh((p - q) / 0.1)``",
)  # fmt: skip
register_observation_block(
    "pose_error", 3, (-BOUND, -BOUND, -PI), (BOUND, BOUND, PI), pose_error, privileged=True,
    unit="m, m, rad", doc="true minus planned (x, y, yaw) at the same tick (yaw wrapped)",
)  # fmt: skip
__doc__ = __doc__.replace("{blocks}", block_table_markdown())


class Observation(NamedTuple):
    """One observation split into its blocks (views into the flat vector); ``extra``: the registered blocks."""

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
    extra: dict[str, np.ndarray] | None = None


if Observation._fields[:-1] != BUILTIN_BLOCKS:  # the table is the source: the fields must follow it
    raise ImportError(
        f"Observation's fields {Observation._fields[:-1]} differ from the table {BUILTIN_BLOCKS}"
    )


class ObservationLayout:
    """Where each block lives in the flat observation of a vehicle with ``n_wheels`` wheels.

    ``ground_truth``: the ground-truth blocks; ``sensors``: names from
    :data:`hermies_env.sensors.SENSOR_NAMES` (their blocks and ``plan_pose``);
    ``steering_correction``: the ``steering_correction`` block; ``extra``: registered blocks
    (:func:`register_observation_block`), appended in this order. :attr:`blocks` lists the
    optional built-in blocks present (after the ground truth), in order; :attr:`extra` the
    registered ones.
    """

    def __init__(
        self,
        n_wheels: int,
        ground_truth: bool = False,
        sensors: tuple[str, ...] = (),
        steering_correction: bool = False,
        extra: tuple[str, ...] = (),
    ) -> None:
        if n_wheels < 2:
            raise ValueError(f"n_wheels must be >= 2, got {n_wheels}")
        unknown = [s for s in sensors if s not in SENSOR_NAMES]
        if unknown:
            raise ValueError(f"sensors holds {unknown}; allowed names: {list(SENSOR_NAMES)}")
        extra = tuple(extra)
        registered = [b.name for b in OBSERVATION_TABLE.values() if b.switch == "requested"]
        bad = [e for e in extra if e not in registered]
        if bad or len(set(extra)) != len(extra):
            raise ValueError(
                f"observation_blocks must name registered blocks once each, got {list(extra)}; allowed: {registered}"
            )
        self.n_wheels = n_wheels
        self.ground_truth = bool(ground_truth)
        self.sensors = tuple(s for s in SENSOR_NAMES if s in sensors)
        self.steering_correction = bool(steering_correction)
        self.extra = extra
        on = {"always", *self.sensors}
        on |= {"ground_truth"} if self.ground_truth else set()
        on |= {"any_sensor"} if self.sensors else set()
        on |= {"steering_correction"} if self.steering_correction else set()
        present = [b for b in OBSERVATION_TABLE.values() if b.switch in on] + [
            OBSERVATION_TABLE[e] for e in extra
        ]
        self.slices: dict[str, slice] = {}
        self.size = 0
        for b in present:
            w = b.width(n_wheels)
            self.slices[b.name] = slice(self.size, self.size + w)
            self.size += w
        self.blocks: tuple[str, ...] = tuple(
            b.name for b in present if b.switch not in ("always", "ground_truth", "requested")
        )

    def offset(self, name: str) -> int:
        """Index of block ``name``'s first value, or -1 if the layout lacks it."""
        sl = self.slices.get(name)
        return -1 if sl is None else sl.start

    def _key(self) -> tuple:
        return (self.n_wheels, self.ground_truth, self.sensors, self.steering_correction, self.extra)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ObservationLayout) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return (
            f"ObservationLayout(n_wheels={self.n_wheels}, ground_truth={self.ground_truth}, "
            f"sensors={self.sensors}, steering_correction={self.steering_correction}, extra={self.extra})"
        )

    def split(self, obs: np.ndarray) -> Observation:
        """Split a flat observation; raises ``ValueError`` on a wrong shape or a NaN/inf.

        The built-in blocks of one value come as floats; the registered blocks in ``extra``."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.size,):
            raise ValueError(
                f"observation must have shape ({self.size},) for {self.n_wheels} wheels, got {obs.shape}"
            )
        if not np.all(np.isfinite(obs)):
            bad = np.flatnonzero(~np.isfinite(obs)).tolist()
            raise ValueError(f"observation must be finite, got NaN/inf at indices {bad}")
        parts = {}
        for name, sl in self.slices.items():
            if name in self.extra:
                continue
            parts[name] = float(obs[sl][0]) if name in SCALAR_BLOCKS else obs[sl]
        extra = {name: obs[self.slices[name]] for name in self.extra} or None
        return Observation(**parts, extra=extra)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) for the observation space."""
        low = np.empty(self.size, dtype=np.float32)
        high = np.empty(self.size, dtype=np.float32)
        for name, sl in self.slices.items():
            low[sl], high[sl] = OBSERVATION_TABLE[name].bounds(self.n_wheels)
        return low, high
