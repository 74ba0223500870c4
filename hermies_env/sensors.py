"""Sensors beyond the encoders: a yaw-rate gyro and an absolute pose fix, as a datasheet gives them.

Both are off by default (``HermiesEnv(sensors=())``). ``sensors=("gyro",)``,
``("pose_fix",)`` or ``("gyro", "pose_fix")`` switch them on;
``sensor_params={"gyro": GyroSpec(...), "pose_fix": {"rate_hz": 5.0}}`` sets their
parameters (a spec or a dict of its fields; defaults below). Each adds blocks to the
observation (:mod:`hermies_env.observation`), and any sensor adds the plan's pose.

**Gyro** (:class:`GyroSpec`). Sampled once per control period (Motor Driver tick) of
``dt`` seconds; sample ``k`` is

    ``g_k = clip(lsb * round((r_k + b_k + w_k) / lsb), -full_scale, +full_scale)``

with ``r_k`` the true mean yaw rate over the tick (the yaw change over the tick over
``dt``: the chassis' rate as an integrating, anti-aliased gyro sees it), ``w_k`` white
noise of standard deviation ``noise_density / sqrt(dt)`` (the usual discrete IMU
noise model), and the bias ``b_k`` a random walk: ``b_0 ~ N(0, bias_initial_std^2)``,
``b_k = b_{k-1} + bias_random_walk * sqrt(dt) * n_k``. The observation's
``gyro_rate`` is the mean of the samples of the last env step (one sample at the
control rate; ``control_hz / wheel_driver_hz`` of them with a slower Wheel Driver),
and at the reset one sample at rest (``r_0 = 0``).

**Pose fix** (:class:`PoseFixSpec`), as from markers or a laser scanner. The fixes are
measured every ``P = control_hz / rate_hz`` control periods from the reset, at ticks
``P, 2P, ...``: fix ``f`` is the true reference-point pose at tick ``f P`` plus
Gaussian noise (``position_std`` on x and y, ``yaw_std`` on yaw, the yaw then wrapped
into ``[-pi, pi]``), and it arrives ``latency`` seconds later. The observation's
``pose_fix`` is the last fix that has arrived, ``pose_fix_age`` the time since it was
*measured* (at least ``latency``). Before the first fix arrives (the first
``P + latency`` ticks), the block holds the start pose (the vehicle is placed at the
origin at the reset: a known pose, without noise) and its age is the time since the
reset.

All noise is drawn at the reset from the env's seeded generator (after the episode's
vehicle and plan), into one table row per control period
(:data:`SENSOR_NOISE`), so the same seed gives the same run in the single and the
vector env.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numba import njit

__all__ = [
    "SENSOR_NAMES",
    "SENSOR_NOISE",
    "GyroSpec",
    "PoseFixSpec",
    "SensorSuite",
    "draw_noise",
    "gyro_sample",
    "wrap_angle",
]

#: The sensors an env can carry, in the order their blocks appear in the observation.
SENSOR_NAMES = ("gyro", "pose_fix")

#: One control period's noise of one vehicle (physical units: drawn and scaled at the reset).
SENSOR_NOISE = np.dtype(
    [
        ("gyro_white", np.float64),  # the gyro's white noise of sample k, rad/s
        ("gyro_bias", np.float64),  # the gyro's bias at sample k, rad/s
        ("fix", np.float64, (3,)),  # row f: the noise of pose fix f (x m, y m, yaw rad)
    ],
    align=True,
)


def _number(owner: str, name: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        allowed = "> 0" if positive else ">= 0"
        raise ValueError(f"{owner}.{name} must be finite and {allowed}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class GyroSpec:
    """A MEMS yaw-rate gyro (defaults: a mid-range part of the ADXRS450 class).

    Attributes
    ----------
    noise_density:
        Rate noise density (angle random walk), rad/s/sqrt(Hz), >= 0. Default
        2.6e-4 (0.015 deg/s/sqrt(Hz)): at 100 Hz a sample's standard deviation is
        2.6e-3 rad/s (0.15 deg/s).
    bias_initial_std:
        Standard deviation of the bias at the reset (turn-on bias after the factory
        calibration), rad/s, >= 0. Default 1.7e-3 (0.1 deg/s): uncorrected, 2 deg
        of heading in 20 s.
    bias_random_walk:
        Rate random walk of the bias, rad/s/sqrt(s), >= 0. Default 1e-5: the bias
        wanders by 4.5e-5 rad/s in 20 s.
    lsb:
        Quantisation step of a sample, rad/s, >= 0 (0: none). Default 2.2e-4
        (1/80 deg/s: the 80 LSB per deg/s of such a part's digital output).
    full_scale:
        Measurement range, rad/s, > 0: samples are clipped to +-full_scale. Default
        5.2 (300 deg/s).
    """

    noise_density: float = 2.6e-4
    bias_initial_std: float = 1.7e-3
    bias_random_walk: float = 1.0e-5
    lsb: float = 2.2e-4
    full_scale: float = 5.2

    def __post_init__(self) -> None:
        for f in fields(self):
            _number("GyroSpec", f.name, getattr(self, f.name), positive=f.name == "full_scale")


@dataclass(frozen=True)
class PoseFixSpec:
    """An absolute pose fix (markers or a laser scanner against a map).

    Attributes
    ----------
    rate_hz:
        Fixes per second, Hz, in [0.5, 10]; ``control_hz / rate_hz`` must be a whole
        number of control periods. Default 2.
    latency:
        Time from the measurement to its arrival, s, in [0, 1], a whole number of
        control periods. Default 0.1.
    position_std:
        Standard deviation of the noise on x and on y, m, >= 0. Default 0.02.
    yaw_std:
        Standard deviation of the noise on the yaw, rad, >= 0. Default 0.01 (0.57 deg).
    """

    rate_hz: float = 2.0
    latency: float = 0.1
    position_std: float = 0.02
    yaw_std: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            _number("PoseFixSpec", f.name, getattr(self, f.name), positive=f.name == "rate_hz")
        if not 0.5 <= self.rate_hz <= 10.0:
            raise ValueError(f"PoseFixSpec.rate_hz must lie in [0.5, 10] Hz, got {self.rate_hz!r}")
        if self.latency > 1.0:
            raise ValueError(f"PoseFixSpec.latency must lie in [0, 1] s, got {self.latency!r}")


_SPECS: dict[str, type] = {"gyro": GyroSpec, "pose_fix": PoseFixSpec}


@dataclass(frozen=True)
class SensorSuite:
    """The sensors of an env, resolved against its control period ``dt`` (s).

    Build it with :meth:`resolve`. ``gyro`` and ``pose_fix`` are ``None`` when absent;
    ``fix_period`` and ``fix_latency`` are the fix's period and latency in control
    periods (0 without a fix).
    """

    names: tuple[str, ...] = ()
    gyro: GyroSpec | None = None
    pose_fix: PoseFixSpec | None = None
    dt: float = 0.01
    fix_period: int = 0
    fix_latency: int = 0

    @classmethod
    def resolve(cls, sensors: Any, sensor_params: Any, dt: float) -> SensorSuite:
        """Check the env's ``sensors`` and ``sensor_params`` kwargs (``ValueError`` naming the
        field, the value and what is allowed) against the control period ``dt``."""
        if isinstance(sensors, str) or not isinstance(sensors, tuple | list):
            raise ValueError(f"sensors must be a tuple of names from {list(SENSOR_NAMES)}, got {sensors!r}")
        for s in sensors:
            if s not in SENSOR_NAMES:
                raise ValueError(f"sensors holds {s!r}; allowed names: {list(SENSOR_NAMES)}")
        if len(set(sensors)) != len(sensors):
            raise ValueError(f"sensors must not repeat a name, got {sensors!r}")
        names = tuple(s for s in SENSOR_NAMES if s in sensors)
        params = {} if sensor_params is None else sensor_params
        if not isinstance(params, dict):
            raise ValueError(
                f"sensor_params must be a dict {{name: spec or dict of its fields}} or None, got {sensor_params!r}"
            )
        for key in params:
            if key not in names:
                raise ValueError(
                    f"sensor_params has {key!r}, which is not among sensors={names}; "
                    f"allowed keys: the sensors switched on"
                )
        specs: dict[str, Any] = {}
        for name in names:
            spec_cls = _SPECS[name]
            value = params.get(name)
            if value is None:
                spec = spec_cls()
            elif isinstance(value, spec_cls):
                spec = value
            elif isinstance(value, dict):
                known = {f.name for f in fields(spec_cls)}
                unknown = sorted(set(value) - known)
                if unknown:
                    raise ValueError(
                        f"sensor_params[{name!r}] has unknown fields {unknown}; allowed: {sorted(known)}"
                    )
                spec = spec_cls(**value)
            else:
                raise ValueError(
                    f"sensor_params[{name!r}] must be a {spec_cls.__name__} or a dict of its fields, got {value!r}"
                )
            specs[name] = spec
        period = latency = 0
        fix = specs.get("pose_fix")
        if fix is not None:
            p = 1.0 / (fix.rate_hz * dt)
            if abs(p - round(p)) > 1e-6 or round(p) < 1:
                raise ValueError(
                    f"PoseFixSpec.rate_hz must divide the control rate {1.0 / dt:g} Hz into a whole number "
                    f"of control periods, got rate_hz={fix.rate_hz!r}"
                )
            period = int(round(p))
            lat = fix.latency / dt
            if abs(lat - round(lat)) > 1e-6:
                raise ValueError(
                    f"PoseFixSpec.latency must be a whole number of {dt:g} s control periods, got {fix.latency!r}"
                )
            latency = int(round(lat))
        return cls(names, specs.get("gyro"), fix, float(dt), period, latency)

    @property
    def any(self) -> bool:
        """Whether any sensor is on."""
        return bool(self.names)

    def fix_rows(self, ticks: int) -> int:
        """Rows of the noise table that the fixes of ``ticks`` control periods need (fix ``f`` in row ``f``)."""
        return ticks // self.fix_period + 1 if self.fix_period else 0


def draw_noise(suite: SensorSuite, rng: np.random.Generator, out: np.ndarray) -> None:
    """Draw one episode's sensor noise into ``out`` ((R,) :data:`SENSOR_NOISE`, R control periods
    plus one), from ``rng``: for the gyro the initial bias, the bias steps and the white noise,
    then for the fix 3 values per fix, in that order; nothing for an absent sensor."""
    rows = out.shape[0]
    out[:] = 0
    dt = suite.dt
    g = suite.gyro
    if g is not None:
        b0 = rng.normal(0.0, 1.0) * g.bias_initial_std
        steps = rng.standard_normal(rows - 1) * (g.bias_random_walk * math.sqrt(dt))
        out["gyro_bias"][0] = b0
        out["gyro_bias"][1:] = b0 + np.cumsum(steps)
        out["gyro_white"] = rng.standard_normal(rows) * (g.noise_density / math.sqrt(dt))
    f = suite.pose_fix
    if f is not None:
        n = min(rows, suite.fix_rows(rows - 1))
        scale = np.array([f.position_std, f.position_std, f.yaw_std])
        out["fix"][:n] = rng.standard_normal((n, 3)) * scale


# ----------------------------------------------------------------- compiled pieces
@njit(cache=True)
def wrap_angle(a):
    """``a`` wrapped into [-pi, pi], rad."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@njit(cache=True)
def gyro_sample(rate, noise, lsb, full_scale):
    """One gyro sample for the true mean rate ``rate`` (rad/s) with the noise row ``noise``
    (:data:`SENSOR_NOISE`): bias and white noise added, quantised to ``lsb``, clipped."""
    g = rate + noise.gyro_bias + noise.gyro_white
    if lsb > 0.0:
        g = round(g / lsb) * lsb
    if g > full_scale:
        return full_scale
    if g < -full_scale:
        return -full_scale
    return g
