"""The vehicle description: one frozen, validated source of truth, in SI units.

A vehicle is a rigid chassis on ``N >= 2`` steerable drive wheels and any
number of passive casters. Vehicle coordinates: origin midway between the
drive wheels of HERMIES-III (in general: the point the planner uses as the
vehicle's reference), ``x`` forward, ``y`` left, angles counter-clockwise.

Every number the report (Reister & Unseren, ORNL) gives is used as given; every
other number is an assumption, marked ``# assumption`` with its plausible range.
The ranges of the values that ``experiments.calibrate`` fits are in
:data:`CALIBRATION_RANGES`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

GRAVITY = 9.81  # m/s^2


def _check_finite(name: str, value: float) -> None:
    if type(value) is float and value - value == 0.0:  # the common case, first: a finite float
        return
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")


def _check_positive(name: str, value: float) -> None:
    _check_finite(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


def _check_nonnegative(name: str, value: float) -> None:
    _check_finite(name, value)
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")


def _repr_omitting_off(obj: object, optional: tuple[str, ...]) -> str:
    """The dataclass repr of ``obj`` without the ``optional`` fields that hold their default (the
    terms that are off): a spec without them reads, and hashes by its repr, as before they existed."""
    parts = [
        f"{f.name}={getattr(obj, f.name)!r}"
        for f in fields(obj)  # type: ignore[arg-type]
        if f.repr and not (f.name in optional and getattr(obj, f.name) == f.default)
    ]
    return f"{type(obj).__qualname__}({', '.join(parts)})"


def _check_point(name: str, value: tuple[float, float]) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a pair (x, y) in metres, got {value!r}") from exc
    _check_finite(f"{name}[0]", x)
    _check_finite(f"{name}[1]", y)
    return (x, y)


@dataclass(frozen=True)
class MotorDriverGains:
    """The Motor Driver's per-wheel velocity loop (the report's Section 6).

    ``torque = kp * (v_target - v) + ki * integral(v_target - v) dt + kff * a_target``
    in wheel-torque units. A finite ``kp`` and a small ``ki`` make the loop
    yield under load, which is what lets independently controlled wheels fight.

    Attributes
    ----------
    kp:
        Proportional velocity gain, N*m per (m/s) of encoder speed error. Must be >= 0.
    ki:
        Integral gain, N*m per metre of accumulated encoder distance error. Must be >= 0.
    kff:
        Acceleration feed-forward, N*m per (m/s^2) of planned acceleration. Must be >= 0.
    velocity_full_scale:
        The largest velocity setpoint the Wheel Driver can send, m/s (> 0): an
        action of +-1 in the envs' ``action_mode="motor_driver"``.
    rate_full_scale:
        The largest setpoint rate (``sp_dot``), m/s^2 (> 0): how fast the Motor
        Driver may move its setpoint toward the target.
    """

    kp: float = 2000.0  # assumption (HERMIES_III: calibrated, see CALIBRATION_RANGES)
    ki: float = 0.0  # assumption: the report's loop is a velocity loop
    kff: float = 30.0  # assumption: about (M/N_wheels) * radius
    # assumption: the integer driver's 16-bit setpoint range (2**15 counts of 2**-8 click per
    # 10 ms tick is 0.80 m/s for HERMIES-III's 62.8 um clicks); the report drives at 0.45 m/s
    velocity_full_scale: float = 0.8
    # assumption: 20x the report's 0.2097 m/s^2 ramps, room for the force controller's corrections
    rate_full_scale: float = 4.0

    def __post_init__(self) -> None:
        _check_nonnegative("gains.kp", self.kp)
        _check_nonnegative("gains.ki", self.ki)
        _check_nonnegative("gains.kff", self.kff)
        _check_positive("gains.velocity_full_scale", self.velocity_full_scale)
        _check_positive("gains.rate_full_scale", self.rate_full_scale)


@dataclass(frozen=True)
class DriveWheel:
    """A steerable drive wheel.

    Attributes
    ----------
    position:
        Steering-axis position (x, y) in vehicle coordinates, m.
    radius:
        Nominal radius, m: what the encoder arithmetic assumes. Must be > 0.
    radius_error:
        True effective rolling radius relative to nominal, minus one
        (0.01 = 1 % larger). Must lie in (-0.2, 0.2).
    steering_offset:
        Steering misalignment, rad: true angle minus the angle the steering
        encoder reads (a zero-offset error of the servo). Must lie in (-0.2, 0.2).
    motor_gain_error:
        Actual motor torque over commanded torque, minus one (motor-constant
        spread between wheels). Must lie in (-0.5, 0.5).
    spin_inertia:
        Spin inertia of wheel, gearbox and motor reflected to the wheel, kg*m^2. > 0.
    torque_limit:
        Motor torque limit at the wheel, N*m. > 0.
    encoder_clicks_per_rev:
        Encoder clicks per wheel revolution. Integer > 0.
    gains:
        The Motor Driver velocity-loop gains.
    steering_scale_error:
        True over read steering angle, minus one (a steering encoder's scale error). Must
        lie in (-0.1, 0.1).
    contact_offset:
        Lateral offset of the tyre's contact patch from the steering axis, m, positive to
        the wheel's left (a scrub radius): the patch swings as the wheel steers, and its
        velocity is not the axis's. Must lie in (-0.15, 0.15).
    steering_compliance:
        Torsional compliance between the steering servo and the wheel, rad per N*m (the
        inverse of the stiffness; 0: rigid). The wheel deflects under the tyre's aligning
        moment ``-pneumatic_trail * F_lateral``. Must lie in [0, 5e-4] (stiffer than 2000
        N*m/rad: the deflection then follows the force stably within a physics step).
    pneumatic_trail:
        Distance behind the contact centre at which the lateral force acts, m. >= 0.
    no_load_speed:
        Wheel spin rate at which the motor's torque in the direction of rotation falls to
        zero (a linear torque-speed line from the limit at stall), rad/s; ``inf``: no such
        limit. > 0.
    """

    position: tuple[float, float]
    radius: float = 0.2  # assumption: 0.15-0.25 m for a vehicle of this size
    radius_error: float = 0.0
    steering_offset: float = 0.0
    motor_gain_error: float = 0.0
    spin_inertia: float = 0.6  # assumption: motor rotor through a ~40:1 gearbox
    torque_limit: float = 250.0  # assumption: 1250 N at the contact with r = 0.2 m
    encoder_clicks_per_rev: int = 20_000  # assumption
    gains: MotorDriverGains = field(default_factory=MotorDriverGains)
    steering_scale_error: float = 0.0
    contact_offset: float = 0.0
    steering_compliance: float = 0.0
    pneumatic_trail: float = 0.02  # assumption: 0.01-0.04 m for a solid tyre of this size
    no_load_speed: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _check_point("wheel.position", self.position))
        _check_positive("wheel.radius", self.radius)
        _check_finite("wheel.radius_error", self.radius_error)
        if not -0.2 < self.radius_error < 0.2:
            raise ValueError(f"wheel.radius_error must lie in (-0.2, 0.2), got {self.radius_error!r}")
        _check_finite("wheel.steering_offset", self.steering_offset)
        if not -0.2 < self.steering_offset < 0.2:
            raise ValueError(
                f"wheel.steering_offset must lie in (-0.2, 0.2) rad, got {self.steering_offset!r}"
            )
        _check_finite("wheel.motor_gain_error", self.motor_gain_error)
        if not -0.5 < self.motor_gain_error < 0.5:
            raise ValueError(f"wheel.motor_gain_error must lie in (-0.5, 0.5), got {self.motor_gain_error!r}")
        _check_positive("wheel.spin_inertia", self.spin_inertia)
        _check_positive("wheel.torque_limit", self.torque_limit)
        if (
            int(self.encoder_clicks_per_rev) != self.encoder_clicks_per_rev
            or self.encoder_clicks_per_rev <= 0
        ):
            raise ValueError(
                f"wheel.encoder_clicks_per_rev must be a positive integer, got {self.encoder_clicks_per_rev!r}"
            )
        if not isinstance(self.gains, MotorDriverGains):
            raise ValueError(f"wheel.gains must be a MotorDriverGains, got {type(self.gains).__name__}")
        for name, lo, hi in (
            ("steering_scale_error", -0.1, 0.1),
            ("contact_offset", -0.15, 0.15),
        ):
            v = getattr(self, name)
            _check_finite(f"wheel.{name}", v)
            if not lo < v < hi:
                raise ValueError(f"wheel.{name} must lie in ({lo}, {hi}), got {v!r}")
        _check_nonnegative("wheel.steering_compliance", self.steering_compliance)
        if self.steering_compliance > 5e-4:
            raise ValueError(
                f"wheel.steering_compliance must lie in [0, 5e-4] rad/(N*m), got {self.steering_compliance!r}"
            )
        _check_nonnegative("wheel.pneumatic_trail", self.pneumatic_trail)
        if (
            isinstance(self.no_load_speed, bool)
            or not isinstance(self.no_load_speed, int | float)
            or not self.no_load_speed > 0
        ):
            raise ValueError(
                f"wheel.no_load_speed must be > 0 rad/s (inf: no limit), got {self.no_load_speed!r}"
            )

    @property
    def rolling_radius(self) -> float:
        """True effective rolling radius, m."""
        return self.radius * (1.0 + self.radius_error)

    @property
    def metres_per_click(self) -> float:
        """Encoder resolution in nominal rolled distance, m."""
        return 2.0 * math.pi * self.radius / self.encoder_clicks_per_rev


@dataclass(frozen=True)
class Steering:
    """The steering servos, shared by all drive wheels (Section 6).

    Attributes
    ----------
    rate_limit:
        Maximum steering rate, rad/s (HERMIES-III: 1.0546). > 0.
    clicks_per_quarter_turn:
        Steering encoder clicks per 90 degrees (16384).
    reading_step:
        Readings change in steps of this many clicks (16), so 1024 distinct
        values per 90 degrees.
    """

    rate_limit: float = 1.0546
    clicks_per_quarter_turn: int = 16384
    reading_step: int = 16

    def __post_init__(self) -> None:
        _check_positive("steering.rate_limit", self.rate_limit)
        if self.clicks_per_quarter_turn <= 0:
            raise ValueError(
                f"steering.clicks_per_quarter_turn must be > 0, got {self.clicks_per_quarter_turn!r}"
            )
        if self.reading_step <= 0 or self.clicks_per_quarter_turn % self.reading_step:
            raise ValueError(
                "steering.reading_step must be > 0 and divide clicks_per_quarter_turn, "
                f"got {self.reading_step!r}"
            )

    @property
    def resolution(self) -> float:
        """Smallest change of a steering reading, rad."""
        return (math.pi / 2) * self.reading_step / self.clicks_per_quarter_turn


@dataclass(frozen=True)
class Caster:
    """A passive swivel caster: a wheel on a fork that turns about a vertical swivel axis.

    The fork is a Pymunk body pinned to the chassis at the swivel axis; its wheel
    touches the floor ``trail`` behind the axis, rolls freely along the fork's
    heading against rolling resistance, and resists sliding sideways up to
    ``mu`` times its load. A sideways slip therefore turns the fork until the
    wheel trails the motion; turning it costs ``swivel_friction``. With
    ``caster_solver="implicit"`` the fork is massless (``mass`` rides on the
    chassis at the swivel axis, ``swivel_inertia`` is not used) and its wheel's
    contact is part of the drive wheels' contact solve.

    Attributes
    ----------
    position:
        Swivel axis (x, y) in vehicle coordinates, m.
    rolling_resistance:
        Rolling-resistance coefficient (drag / normal load). >= 0.
    support_stiffness:
        Vertical stiffness relative to a drive wheel's, for the static load
        distribution (casters on springs carry less). > 0.
    trail:
        Distance of the wheel's contact behind the swivel axis, m. > 0.
    mu:
        Sideways friction coefficient of the caster wheel. > 0.
    mass:
        Mass of fork and wheel, kg. > 0.
    swivel_inertia:
        Their inertia about the swivel axis, kg*m^2. > 0.
    swivel_friction:
        Friction torque of the swivel bearing, N*m. >= 0.
    """

    position: tuple[float, float]
    rolling_resistance: float = 0.03  # assumption: 0.01-0.06 for hard casters
    support_stiffness: float = 0.25  # assumption: sprung casters
    trail: float = 0.05  # assumption: 0.03-0.08 m for industrial casters of this size
    mu: float = 0.6  # assumption: polyurethane on concrete, 0.4-0.8
    mass: float = 4.0  # assumption: a 125 mm caster with its fork, 2-6 kg
    swivel_inertia: float = 0.01  # assumption: kg m^2, the wheel at the trail plus the fork
    swivel_friction: float = 0.5  # assumption: N m, a ball swivel bearing under about 500 N

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _check_point("caster.position", self.position))
        _check_nonnegative("caster.rolling_resistance", self.rolling_resistance)
        _check_positive("caster.support_stiffness", self.support_stiffness)
        _check_positive("caster.trail", self.trail)
        _check_positive("caster.mu", self.mu)
        _check_positive("caster.mass", self.mass)
        _check_positive("caster.swivel_inertia", self.swivel_inertia)
        _check_nonnegative("caster.swivel_friction", self.swivel_friction)


#: Relaxation lengths below this (m) are none: the carcass's lag would be under 2.2 us at 0.45 m/s.
MIN_RELAXATION_LENGTH = 1e-6


@dataclass(frozen=True, repr=False)
class Tyre:
    """Floor/tyre contact of the drive wheels.

    The slip curve maps the contact's slip velocity ``s`` (2-vector, m/s) to a
    force ``F = -mu N s / sqrt(s_ref^2 + |s|^2)``: linear with stiffness
    ``mu N / s_ref`` for small slip, saturating on the friction circle
    ``|F| < mu N`` for large slip.

    Attributes
    ----------
    mu:
        Friction coefficient. > 0.
    slip_velocity_ref:
        Slip velocity at which the force reaches 71 % of ``mu N``, m/s (the
        tyre's compliance). > 0.
    rolling_resistance:
        Drive-wheel rolling-resistance coefficient. >= 0.
    lateral_stiffness_ratio:
        Lateral over longitudinal slip stiffness, ``kappa`` (1: an isotropic tyre). The
        potential becomes ``c mu N sqrt(s_ref^2 + s_x^2 + kappa s_y^2)`` with ``c =
        min(1, 1 / sqrt(kappa))``, so the limits are ``c mu N`` along and ``c sqrt(kappa)
        mu N`` across: a friction ellipse inside the circle. Must lie in [0.1, 10].
    bore_radius:
        Effective radius ``a`` of a drive wheel's contact patch for its turn-slip (bore) moment,
        m; 0 (the default): no bore moment. A patch turning at ``z`` rad/s over the floor (the
        chassis' yaw rate plus the wheel's steering rate) feels ``M = -M_max z / sqrt(z_ref^2 +
        z^2)``, with ``M_max = (2/3) mu N a`` (a circular Coulomb patch under uniform pressure:
        Johnson, *Contact Mechanics*, 1985, Sec. 5.7, spin of a contact) times ``sqrt(1 - u^2)``
        of the friction the force uses (``u = |F| / (mu N)``), and ``z_ref = slip_velocity_ref /
        a`` (the patch's edge at the tyre's reference slip). The moment is convex in the yaw
        rate, so it is part of the implicit contact solve. Plausible range 0.01-0.04 m: a solid
        tyre of 0.2 m radius, 0.08-0.1 m wide, flattened 2-4 mm under 3,000 N has a patch about
        0.05-0.07 m long, an equal-area circle of radius 0.03-0.045 m; issue 16's estimate of
        10-20 N m per wheel in experiment 1 takes a 3 cm patch (a = 0.015 m). Must lie in [0, 0.1].
    relaxation_length:
        Distance rolled over which the tyre's force builds up at ``relaxation_speed``, m; 0 (the
        default): the force follows the slip at once. Above 0 the slip law acts at the contact
        patch, and the patch hangs from the rim on the carcass, a spring of stiffness ``k = C
        v / sigma`` (``C = c mu N / s_ref``, the law's slope at zero slip; ``v`` the
        ``relaxation_speed``): the force is ``-k q`` of the carcass's deflection ``q``, which grows
        with the rim's slip and relaxes as the patch slides, ``dq/dt = s - s_c`` with the law's
        force at ``s_c`` equal to ``-k q``. At small slip that is a first-order lag of time
        constant ``sigma / v`` (Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., 2012, Sec. 7.2: a
        carcass spring in series with the contact; his relaxation length at ``v``). The force
        stays inside the friction circle (the law's at ``s_c``) and the carcass is passive: it
        stores ``k |q|^2 / 2`` (at most ``(c mu N)^2 / (2 k)``) and gives back no more. Plausible
        range 0.03-0.1 m: pneumatic car tyres relax over about their radius, solid industrial
        tyres over a fraction of it; at 0.45 m/s that is a 70-220 ms lag (issue 16). Must lie in
        [0, 0.5]; below ``MIN_RELAXATION_LENGTH`` (1 um: a 2 us lag) the tyre does not relax.
    relaxation_speed:
        The contact speed ``v`` at which the force relaxes over ``relaxation_length``, m/s (> 0):
        the report's driving speed by default. (This tyre's law is one of slip speed, whose
        cornering stiffness grows with the speed, so with a constant carcass the distance
        scales with the speed and the time ``sigma / v`` does not.)
    """

    mu: float = 0.8  # assumption: rubber on a concrete lab floor, 0.5-1.0
    slip_velocity_ref: float = 0.01  # assumption (HERMIES_III: calibrated)
    rolling_resistance: float = 0.015  # assumption: 0.005-0.03
    lateral_stiffness_ratio: float = 1.0  # assumption: 0.5-2 for solid industrial tyres
    bore_radius: float = 0.0  # off (v0); plausible 0.01-0.04 m (see above)
    relaxation_length: float = 0.0  # off (v0); plausible 0.03-0.1 m (see above)
    relaxation_speed: float = 0.45  # about the report's driving speed (issue 16's 0.45 m/s)

    def __post_init__(self) -> None:
        _check_positive("tyre.mu", self.mu)
        _check_positive("tyre.slip_velocity_ref", self.slip_velocity_ref)
        _check_nonnegative("tyre.rolling_resistance", self.rolling_resistance)
        _check_finite("tyre.lateral_stiffness_ratio", self.lateral_stiffness_ratio)
        if not 0.1 <= self.lateral_stiffness_ratio <= 10.0:
            raise ValueError(
                f"tyre.lateral_stiffness_ratio must lie in [0.1, 10], got {self.lateral_stiffness_ratio!r}"
            )
        _check_finite("tyre.bore_radius", self.bore_radius)
        if not 0.0 <= self.bore_radius <= 0.1:
            raise ValueError(f"tyre.bore_radius must lie in [0, 0.1] m, got {self.bore_radius!r}")
        _check_finite("tyre.relaxation_length", self.relaxation_length)
        if not 0.0 <= self.relaxation_length <= 0.5:
            raise ValueError(f"tyre.relaxation_length must lie in [0, 0.5] m, got {self.relaxation_length!r}")
        _check_positive("tyre.relaxation_speed", self.relaxation_speed)

    def __repr__(self) -> str:
        return _repr_omitting_off(self, ("bore_radius", "relaxation_length", "relaxation_speed"))

    def carcass_stiffness(self, limit: float) -> float:
        """The carcass's stiffness under a wheel of friction limit ``limit`` (``c mu N``, N), N/m:
        ``limit * relaxation_speed / (slip_velocity_ref * relaxation_length)``; 0 when the tyre
        does not relax, or relaxes over less than :data:`MIN_RELAXATION_LENGTH` (a carcass that
        stiff lags by microseconds, and its force would be the small difference of large ones)."""
        if self.relaxation_length < MIN_RELAXATION_LENGTH:
            return 0.0
        return limit * self.relaxation_speed / (self.slip_velocity_ref * self.relaxation_length)


@dataclass(frozen=True)
class Chassis:
    """The rigid chassis without its payload.

    Attributes
    ----------
    mass:
        kg, > 0.
    length, width:
        Footprint, m, > 0 (for the yaw inertia of a uniform plate and for drawing).
    center:
        Centre of the footprint (and of the chassis mass) in vehicle coordinates, m.
    yaw_inertia:
        About the chassis' own centre of mass, kg*m^2; ``None``: a uniform plate.
    """

    mass: float
    length: float
    width: float
    center: tuple[float, float] = (0.0, 0.0)
    yaw_inertia: float | None = None

    def __post_init__(self) -> None:
        _check_positive("chassis.mass", self.mass)
        _check_positive("chassis.length", self.length)
        _check_positive("chassis.width", self.width)
        object.__setattr__(self, "center", _check_point("chassis.center", self.center))
        if self.yaw_inertia is not None:
            _check_positive("chassis.yaw_inertia", self.yaw_inertia)

    @property
    def inertia(self) -> float:
        if self.yaw_inertia is not None:
            return self.yaw_inertia
        return self.mass * (self.length**2 + self.width**2) / 12.0


@dataclass(frozen=True)
class Payload:
    """A point-like payload (HERMIES-III: a 160 kg manipulator) at an offset.

    Attributes
    ----------
    mass:
        kg, >= 0.
    offset:
        Centre of mass in vehicle coordinates, m.
    yaw_inertia:
        About its own centre of mass, kg*m^2, >= 0.
    """

    mass: float = 0.0
    offset: tuple[float, float] = (0.0, 0.0)
    yaw_inertia: float = 0.0

    def __post_init__(self) -> None:
        _check_nonnegative("payload.mass", self.mass)
        object.__setattr__(self, "offset", _check_point("payload.offset", self.offset))
        _check_nonnegative("payload.yaw_inertia", self.yaw_inertia)


#: VehicleSpec._support_solve's (stiffnesses, basis, normal matrix) by support layout: the
#: randomisation never moves a support, so every episode's vehicle reuses its layout's (read-only)
_SUPPORT_SYSTEMS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


@dataclass(frozen=True, repr=False)
class VehicleSpec:
    """A whole vehicle. Validated on construction; derived quantities are properties.

    Attributes
    ----------
    name:
        For display.
    chassis, payload, wheels, casters, steering, tyre:
        The parts; ``wheels`` needs at least two drive wheels, none coincident.
    com_height:
        Height of the centre of mass (chassis and payload) above the floor, m; 0 (the default):
        no load transfer, every support keeps its static load. Above 0 the chassis' horizontal
        acceleration ``a`` (of the last physics step, in the vehicle frame) moves load between
        the supports: ``sum dN = 0`` and ``sum dN (x, y) = -m h a``, shared by the supports'
        springs as the static loads are (:meth:`load_transfer`). The drive wheels' friction
        limits, rolling resistance and bore moments follow their loads (a wheel keeps at least
        0.1 % of its static load); the casters' rolling drag and sideways grip keep their static
        loads (Chipmunk's groove limit is set per episode). Plausible range for HERMIES-III
        0.4-0.9 m: its chassis is 1.9 m tall (the report, Section 6) with the 160 kg manipulator
        on top, and batteries and drives low in the base put a mobile base's centre of mass at
        a quarter to half its height. Must lie in [0, 2].
    """

    name: str
    chassis: Chassis
    wheels: tuple[DriveWheel, ...]
    casters: tuple[Caster, ...] = ()
    payload: Payload = field(default_factory=Payload)
    steering: Steering = field(default_factory=Steering)
    tyre: Tyre = field(default_factory=Tyre)
    com_height: float = 0.0  # off (v0); plausible 0.4-0.9 m for HERMIES-III (see above)

    def __post_init__(self) -> None:
        _check_finite("com_height", self.com_height)
        if not 0.0 <= self.com_height <= 2.0:
            raise ValueError(f"com_height must lie in [0, 2] m, got {self.com_height!r}")
        object.__setattr__(self, "wheels", tuple(self.wheels))
        object.__setattr__(self, "casters", tuple(self.casters))
        if len(self.wheels) < 2:
            raise ValueError(f"wheels must hold at least 2 drive wheels, got {len(self.wheels)}")
        for i, w in enumerate(self.wheels):
            if not isinstance(w, DriveWheel):
                raise ValueError(f"wheels[{i}] must be a DriveWheel, got {type(w).__name__}")
        for i, c in enumerate(self.casters):
            if not isinstance(c, Caster):
                raise ValueError(f"casters[{i}] must be a Caster, got {type(c).__name__}")
        points = [w.position for w in self.wheels]
        for i in range(len(points)):
            for j in range(i + 1, len(points)):
                if math.dist(points[i], points[j]) < 1e-3:
                    raise ValueError(
                        f"wheels[{i}] and wheels[{j}] coincide at {points[i]}: "
                        "drive wheels must be at least 1 mm apart"
                    )
        loads = self._static_loads()
        if np.any(loads <= 0):
            raise ValueError(
                "the centre of mass lies outside the support polygon: static normal loads "
                f"{np.round(loads, 1).tolist()} N must all be > 0"
            )

    def __repr__(self) -> str:
        return _repr_omitting_off(self, ("com_height",))

    # --- derived quantities -------------------------------------------------
    @property
    def n_wheels(self) -> int:
        return len(self.wheels)

    @property
    def mass(self) -> float:
        return self.chassis.mass + self.payload.mass

    @property
    def center_of_mass(self) -> tuple[float, float]:
        m_c, m_p = self.chassis.mass, self.payload.mass
        cx, cy = self.chassis.center
        px, py = self.payload.offset
        return ((m_c * cx + m_p * px) / self.mass, (m_c * cy + m_p * py) / self.mass)

    @property
    def yaw_inertia(self) -> float:
        """About the combined centre of mass, kg*m^2."""
        gx, gy = self.center_of_mass
        cx, cy = self.chassis.center
        px, py = self.payload.offset
        return (
            self.chassis.inertia
            + self.chassis.mass * ((cx - gx) ** 2 + (cy - gy) ** 2)
            + self.payload.yaw_inertia
            + self.payload.mass * ((px - gx) ** 2 + (py - gy) ** 2)
        )

    @property
    def wheel_positions(self) -> np.ndarray:
        """(N, 2) drive-wheel positions, m."""
        return np.array([w.position for w in self.wheels], dtype=float)

    def _support_solve(self, rhs: np.ndarray) -> np.ndarray:
        """``N_j = k_j (a + b x_j + c y_j)`` with ``(sum N, sum N x, sum N y) = rhs``."""
        key = (
            tuple(w.position for w in self.wheels),
            tuple((c.position, c.support_stiffness) for c in self.casters),
        )
        system = _SUPPORT_SYSTEMS.get(key)
        if system is None:
            pts = [w.position for w in self.wheels] + [c.position for c in self.casters]
            k = np.array([1.0] * len(self.wheels) + [c.support_stiffness for c in self.casters])
            P = np.array(pts, dtype=float)
            basis = np.column_stack([np.ones(len(P)), P[:, 0], P[:, 1]])  # (S, 3)
            lhs = basis.T @ (k[:, None] * basis)
            for a in (k, basis, lhs):
                a.setflags(write=False)
            if len(_SUPPORT_SYSTEMS) >= 64:  # a handful of layouts in practice
                _SUPPORT_SYSTEMS.clear()
            system = _SUPPORT_SYSTEMS[key] = (k, basis, lhs)
        k, basis, lhs = system
        try:
            coef = np.linalg.solve(lhs, rhs)
        except np.linalg.LinAlgError:
            coef = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
        return k * (basis @ coef)

    def load_transfer(self) -> np.ndarray:
        """(S, 2) normal-load change of every support (drive wheels first, then casters) per m/s^2
        of the centre of mass's forward and leftward acceleration, N s^2/m (zero when
        ``com_height`` is 0): ``sum dN = 0``, ``sum dN x = -m h a_x``, ``sum dN y = -m h a_y``."""
        mh = self.mass * self.com_height
        if mh == 0.0:
            return np.zeros((len(self.wheels) + len(self.casters), 2))
        return np.column_stack(
            [self._support_solve(np.array([0.0, -mh, 0.0])), self._support_solve(np.array([0.0, 0.0, -mh]))]
        )

    def normal_loads_all(self) -> np.ndarray:
        """Static normal loads of all supports (drive wheels first, then casters), N.

        The supports are springs of relative stiffness ``k_j`` (1 for a drive
        wheel, ``caster.support_stiffness`` for a caster) under a rigid, level
        chassis: ``N_j = k_j (a + b x_j + c y_j)`` with ``a, b, c`` from the
        force and the two moment balances about the centre of mass.
        """
        return self._static_loads().copy()

    def _static_loads(self) -> np.ndarray:
        """:meth:`normal_loads_all`, solved once per spec (it is frozen) and kept."""
        loads = self.__dict__.get("_loads")
        if loads is None:
            gx, gy = self.center_of_mass
            W = self.mass * GRAVITY
            # sum N = W, sum N x = W gx, sum N y = W gy (collinear supports: the least-norm solution,
            # the vehicle balances on a line)
            loads = self._support_solve(np.array([W, W * gx, W * gy]))
            object.__setattr__(self, "_loads", loads)
        return loads

    @property
    def wheel_loads(self) -> np.ndarray:
        """(N,) static normal loads of the drive wheels, N."""
        return self.normal_loads_all()[: self.n_wheels]

    # --- editing ------------------------------------------------------------
    def with_wheels(self, **changes: object) -> VehicleSpec:
        """A copy with the same change applied to every drive wheel."""
        return replace(self, wheels=tuple(replace(w, **changes) for w in self.wheels))

    def with_wheel(self, index: int, **changes: object) -> VehicleSpec:
        """A copy with drive wheel ``index`` changed."""
        if not 0 <= index < self.n_wheels:
            raise ValueError(f"index must lie in [0, {self.n_wheels}), got {index}")
        wheels = list(self.wheels)
        wheels[index] = replace(wheels[index], **changes)
        return replace(self, wheels=tuple(wheels))


# --- presets ------------------------------------------------------------------

HALF_TRACK = 0.3816  # m: half the 0.7632 m between HERMIES-III's drive wheels

#: The plant parameters of ``HERMIES_III`` that the report does not give and
#: ``python -m experiments.calibrate`` fits to the report's force-off cases
#: (Table 3, cases 1, 2, 5, 6), with the physically plausible range each may take.
#: A name ending in ``_1`` or ``_2`` is the right or left wheel's.
CALIBRATION_RANGES: dict[str, tuple[float, float]] = {
    "kp": (200.0, 6000.0),  # N*m/(m/s): Motor Driver velocity-loop gain, soft to stiff
    "slip_velocity_ref": (0.004, 0.04),  # m/s: tyre compliance, stiff to soft rubber
    "steering_offset_1": (-0.035, 0.035),  # rad: +-2 deg steering zero (alignment) error
    "steering_offset_2": (-0.035, 0.035),
    "steering_scale_error_1": (-0.05, 0.05),  # steering encoder scale error, +-5 %
    "steering_scale_error_2": (-0.05, 0.05),
    "contact_offset_1": (-0.1, 0.1),  # m: contact patch left of the steering axis (scrub radius)
    "contact_offset_2": (-0.1, 0.1),
    "steering_compliance": (0.0, 5e-4),  # rad/(N*m): rigid to 2000 N*m/rad, both wheels
    "lateral_stiffness_ratio": (0.5, 2.0),  # the tyre's lateral over longitudinal stiffness
}

#: The hypotheses ``experiments.calibrate`` compares: each explains the force-off errors with
#: the Motor Driver's gain, the tyre's compliance and one physical cause (or a mix).
HYPOTHESES: dict[str, tuple[str, ...]] = {
    "toe": ("kp", "slip_velocity_ref", "steering_offset_1", "steering_offset_2"),
    "compliance": ("kp", "slip_velocity_ref", "steering_compliance", "lateral_stiffness_ratio"),
    "offset": ("kp", "slip_velocity_ref", "contact_offset_1", "contact_offset_2"),
    "encoder_scale": ("kp", "slip_velocity_ref", "steering_scale_error_1", "steering_scale_error_2"),
    "mixed": (
        "kp",
        "slip_velocity_ref",
        "steering_offset_1",
        "steering_offset_2",
        "steering_compliance",
        "lateral_stiffness_ratio",
    ),  # fmt: skip
}

#: The fitted values of every hypothesis and the one chosen as the default preset, as
#: ``python -m experiments.calibrate`` last wrote them (package data).
CALIBRATIONS_FILE = Path(__file__).with_name("calibrations.json")


def _load_calibrations() -> tuple[str, dict[str, dict[str, float]]]:
    data = json.loads(CALIBRATIONS_FILE.read_text())
    return data["default"], {name: dict(fit["params"]) for name, fit in data["fits"].items()}


DEFAULT_HYPOTHESIS, FITTED_CALIBRATIONS = _load_calibrations()
#: The default preset's values (``HERMIES_III``).
HERMIES_III_CALIBRATION: dict[str, float] = FITTED_CALIBRATIONS[DEFAULT_HYPOTHESIS]


def build_hermies_iii(**calibration: float) -> VehicleSpec:
    """HERMIES-III with the given calibrated values (defaults: :data:`HERMIES_III_CALIBRATION`;
    a parameter neither names takes its nominal value: aligned, rigid, isotropic).

    Raises ``ValueError`` for an unknown name or a value outside :data:`CALIBRATION_RANGES`.
    """
    values = {**HERMIES_III_CALIBRATION, **calibration}
    for name, value in values.items():
        if name not in CALIBRATION_RANGES:
            raise ValueError(f"unknown calibration parameter {name!r}; allowed: {sorted(CALIBRATION_RANGES)}")
        lo, hi = CALIBRATION_RANGES[name]
        if not lo <= value <= hi:
            raise ValueError(f"calibration parameter {name} must lie in [{lo}, {hi}], got {value!r}")
    gains = MotorDriverGains(kp=values["kp"])

    def wheel(i: int, y: float) -> DriveWheel:
        return DriveWheel(
            position=(0.0, y),
            gains=gains,
            steering_offset=values.get(f"steering_offset_{i}", 0.0),
            steering_scale_error=values.get(f"steering_scale_error_{i}", 0.0),
            contact_offset=values.get(f"contact_offset_{i}", 0.0),
            steering_compliance=values.get("steering_compliance", 0.0),
        )

    wheels = (wheel(1, -HALF_TRACK), wheel(2, +HALF_TRACK))  # right, left
    half_l, half_w = 0.8, 0.65  # the 1.6 m x 1.3 m footprint
    inset = 0.1  # assumption: casters 10 cm inside the corners
    casters = tuple(
        Caster(position=(sx * (half_l - inset), sy * (half_w - inset))) for sx in (+1, -1) for sy in (-1, +1)
    )
    return VehicleSpec(
        name="HERMIES-III",
        # 800 kg in all: 640 kg of base and 160 kg of manipulator (assumption:
        # the report's 800 kg includes the manipulator), the manipulator 0.2 m
        # ahead of the drive axle (assumption).
        chassis=Chassis(mass=640.0, length=1.6, width=1.3),
        payload=Payload(mass=160.0, offset=(0.2, 0.0), yaw_inertia=5.0),
        wheels=wheels,
        casters=casters,
        tyre=Tyre(
            slip_velocity_ref=values["slip_velocity_ref"],
            lateral_stiffness_ratio=values.get("lateral_stiffness_ratio", 1.0),
        ),
    )


#: The values of the calibration parameters a hypothesis leaves out: aligned, exact, rigid, isotropic.
NOMINAL_CALIBRATION: dict[str, float] = {
    "steering_offset_1": 0.0,
    "steering_offset_2": 0.0,
    "steering_scale_error_1": 0.0,
    "steering_scale_error_2": 0.0,
    "contact_offset_1": 0.0,
    "contact_offset_2": 0.0,
    "steering_compliance": 0.0,
    "lateral_stiffness_ratio": 1.0,
}


def hermies_iii_preset(values: dict[str, float]) -> VehicleSpec:
    """HERMIES-III with exactly ``values`` (``kp`` and ``slip_velocity_ref`` among them) and
    :data:`NOMINAL_CALIBRATION` for every other calibration parameter."""
    missing = {"kp", "slip_velocity_ref"} - set(values)
    if missing:
        raise ValueError(f"values must hold {sorted(missing)}, got {sorted(values)}")
    return build_hermies_iii(**{**NOMINAL_CALIBRATION, **values})


def _four_wheel(c: float = 0.6, d: float = 0.45) -> VehicleSpec:
    """The report's Fig. 1 vehicle: wheels 1 (+c,-d), 2 (+c,+d), 3 (-c,-d), 4 (-c,+d)."""
    wheels = tuple(DriveWheel(position=p) for p in ((+c, -d), (+c, +d), (-c, -d), (-c, +d)))
    return VehicleSpec(
        name="four-wheel",
        chassis=Chassis(mass=800.0, length=2 * c + 0.4, width=2 * d + 0.4),
        wheels=wheels,
    )


HERMIES_III: VehicleSpec = hermies_iii_preset(HERMIES_III_CALIBRATION)
FOUR_WHEEL: VehicleSpec = _four_wheel()

#: ``"hermies_iii"`` (the default hypothesis' fit), ``"hermies_iii_{hypothesis}"`` for every fitted
#: hypothesis, ``"four_wheel"``.
PRESETS: dict[str, VehicleSpec] = {
    "hermies_iii": HERMIES_III,
    **{f"hermies_iii_{name}": hermies_iii_preset(values) for name, values in FITTED_CALIBRATIONS.items()},
    "four_wheel": FOUR_WHEEL,
}


def resolve_vehicle(vehicle: VehicleSpec | str) -> VehicleSpec:
    """A spec from a spec or a preset name (``"hermies_iii"``, ``"four_wheel"``)."""
    if isinstance(vehicle, VehicleSpec):
        return vehicle
    if isinstance(vehicle, str) and vehicle.lower() in PRESETS:
        return PRESETS[vehicle.lower()]
    raise ValueError(f"vehicle must be a VehicleSpec or one of {sorted(PRESETS)}, got {vehicle!r}")
