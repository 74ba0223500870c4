"""The simulator's unmeasured parameters, each with a plausible range and where the range comes from.

The report (Reister & Unseren, ORNL) gives HERMIES-III's geometry, mass, steering servo and
Motor Driver arithmetic, but not its casters, tyres, motors or the velocity loop's structure.
:data:`UNKNOWNS` names every such parameter the true pose depends on, with the value the
default preset uses (``default``: what a v0 episode does), a plausible ``(low, high)`` range
and its ``source``. :func:`unknown_env_kwargs` turns a set of values into the kwargs of
``gym.make`` / :class:`~hermies_env.env.HermiesEnv` that realise them, for any of the three
envs; :func:`apply_unknowns` applies them to a :class:`~hermies_env.vehicle.VehicleSpec`.

An unknown is a vehicle field: it is applied to the env's base vehicle (``vehicle=``), which
``HermiesRandom``'s randomisation keeps for every field it does not draw. The one field the
randomisation draws, the steering offset (the toe), is applied on a random env as a shift of
every draw by ``value - default`` (:class:`ShiftedRandomization`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from hermies_env.randomization import Randomization
from hermies_env.vehicle import (
    CALIBRATION_RANGES,
    HERMIES_III,
    VehicleSpec,
    resolve_vehicle,
)

Apply = Callable[[VehicleSpec, float], VehicleSpec]


@dataclass(frozen=True)
class Unknown:
    """One unmeasured parameter.

    Attributes
    ----------
    name:
        Its key in :data:`UNKNOWNS`.
    low, high:
        The plausible range, in ``unit`` (``low <= default <= high``).
    default:
        The value the default preset (``HERMIES_III``) uses: what a v0 episode does.
    unit:
        SI unit (``"1"``: dimensionless).
    source:
        Where the range comes from (a datasheet figure, a textbook value, a similar robot's
        measurement, a fit), with the reference.
    doc:
        What the parameter is and which vehicle field holds it.
    apply:
        ``(vehicle, value) -> vehicle`` with the value set.
    drawn:
        ``True`` if ``HermiesRandom``'s randomisation draws the field per episode (then a
        random env shifts the draw by ``value - default``).
    """

    name: str
    low: float
    high: float
    default: float
    unit: str
    source: str
    doc: str
    apply: Apply = field(repr=False, compare=False)
    drawn: bool = False

    def __post_init__(self) -> None:
        for attr in ("low", "high", "default"):
            v = getattr(self, attr)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"unknown {self.name}: {attr} must be a finite number, got {v!r}")
        if not self.low <= self.default <= self.high:
            raise ValueError(
                f"unknown {self.name}: default {self.default!r} must lie in [{self.low}, {self.high}]"
            )

    def check(self, value: Any) -> float:
        """``value`` as a float; ``ValueError`` naming the unknown unless it lies in ``[low, high]``."""
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise ValueError(f"unknown {self.name} must be a number in {self.unit}, got {value!r}")
        if not self.low <= value <= self.high:
            raise ValueError(
                f"unknown {self.name} must lie in [{self.low}, {self.high}] {self.unit}, got {value!r}"
            )
        return float(value)


# --- how a value reaches the vehicle ----------------------------------------------------


def _casters(attr: str) -> Apply:
    def apply(vehicle: VehicleSpec, value: float) -> VehicleSpec:
        return replace(vehicle, casters=tuple(replace(c, **{attr: value}) for c in vehicle.casters))

    return apply


def _wheels(attr: str) -> Apply:
    def apply(vehicle: VehicleSpec, value: float) -> VehicleSpec:
        return vehicle.with_wheels(**{attr: value})

    return apply


def _gains(attr: str) -> Apply:
    def apply(vehicle: VehicleSpec, value: float) -> VehicleSpec:
        wheels = tuple(replace(w, gains=replace(w.gains, **{attr: value})) for w in vehicle.wheels)
        return replace(vehicle, wheels=wheels)

    return apply


def _toe(index: int) -> Apply:
    def apply(vehicle: VehicleSpec, value: float) -> VehicleSpec:
        return vehicle.with_wheel(index, steering_offset=value)

    return apply


def _speed_droop(vehicle: VehicleSpec, value: float) -> VehicleSpec:
    return vehicle.with_wheels(no_load_speed=math.inf if value == 0.0 else 1.0 / value)


def _bore_radius(vehicle: VehicleSpec, value: float) -> VehicleSpec:
    return replace(vehicle, tyre=replace(vehicle.tyre, bore_radius=value))


def _relaxation_length(vehicle: VehicleSpec, value: float) -> VehicleSpec:
    return replace(vehicle, tyre=replace(vehicle.tyre, relaxation_length=value))


def _com_height(vehicle: VehicleSpec, value: float) -> VehicleSpec:
    return replace(vehicle, com_height=value)


#: The revision of the unknowns' force models, stored with every result made from them (e.g.
#: ``experiments.sensitivity``'s draws) so that a result of another revision is not reused: 1 until
#: 2026-12-24; 2 from then, the tyre's relaxation a passive carcass (``Tyre.relaxation_length``).
MODEL_REVISION = 2

_H = HERMIES_III
_CASTER = _H.casters[0]
_WHEEL = _H.wheels[0]


_KP = CALIBRATION_RANGES["kp"]
_TOE = CALIBRATION_RANGES["steering_offset_1"]

#: The table's rows (a tuple, so that the order of application is the order written).
_ROWS: tuple[Unknown, ...] = (
    Unknown(
        "caster_swivel_friction", 0.0, 2.0, _CASTER.swivel_friction, "N m",
        "a ball/roller swivel bearing's friction coefficient 0.001-0.005 (SKF rolling bearings "
        "catalogue, 'Friction') under the caster's ~500 N load on a ~60 mm raceway gives "
        "0.03-0.15 N m; worn or sealed industrial swivels (and their seals' drag) up to 2 N m "
        "(issue 16 measured 0 / 0.5 / 2)",
        "Coulomb friction torque of every caster's swivel bearing (Caster.swivel_friction)",
        _casters("swivel_friction"),
    ),
    Unknown(
        "caster_rolling_resistance", 0.01, 0.06, _CASTER.rolling_resistance, "1",
        "rolling-resistance coefficients of hard polyurethane / nylon caster wheels on "
        "concrete, 0.01-0.06 (caster makers' push-force tables, e.g. Colson/Hamilton 'rolling "
        "resistance' charts; Gillespie, Fundamentals of Vehicle Dynamics, Table 4.1 for solid tyres)",
        "drag over normal load of every caster wheel (Caster.rolling_resistance)",
        _casters("rolling_resistance"),
    ),
    Unknown(
        "caster_trail", 0.03, 0.08, _CASTER.trail, "m",
        "swivel offset of 125-150 mm industrial casters, 30-80 mm (manufacturers' "
        "dimension tables, e.g. Tente / Blickle series for 100-300 kg per caster)",
        "distance of every caster wheel's contact behind its swivel axis (Caster.trail)",
        _casters("trail"),
    ),
    Unknown(
        "caster_support_stiffness", 0.1, 0.5, _CASTER.support_stiffness, "1",
        "the report gives no load split; sprung casters carry 10-50 % of a drive wheel's "
        "deflection load (Table 3 case 3 moves from -0.002 % to -0.45 % between 0.25 and "
        "0.15, issue 16); a rigid caster would be 1",
        "caster support stiffness relative to a drive wheel's: sets the static wheel/caster "
        "load split (Caster.support_stiffness)",
        _casters("support_stiffness"),
    ),
    Unknown(
        "toe_1", *_TOE, _H.wheels[0].steering_offset, "rad",
        "+-2 deg steering zero error of a hand-aligned servo (experiments.calibrate's range, "
        "vehicle.CALIBRATION_RANGES; the toe fit sits on its -2 deg bound)",
        "steering misalignment of the right drive wheel (DriveWheel.steering_offset of wheel 1)",
        _toe(0), True,
    ),
    Unknown(
        "toe_2", *_TOE, _H.wheels[1].steering_offset, "rad",
        "as toe_1 (vehicle.CALIBRATION_RANGES)",
        "steering misalignment of the left drive wheel (DriveWheel.steering_offset of wheel 2)",
        _toe(1), True,
    ),
    Unknown(
        "kp", *_KP, _WHEEL.gains.kp, "N m s/m",
        "experiments.calibrate's range (vehicle.CALIBRATION_RANGES): soft to stiff velocity "
        "loops of a 40:1 geared DC drive; the fit is 1445",
        "the Motor Driver's proportional velocity gain, every wheel (MotorDriverGains.kp)",
        _gains("kp"),
    ),
    Unknown(
        "ki", 0.0, 5000.0, _WHEEL.gains.ki, "N m/m",
        "the report describes a velocity loop (Section 6) and does not give its structure; a "
        "PI loop tuned by the usual rule Ti = kp/ki >= 0.3 s (about 25x the loop's "
        "M r^2 / (N kp) = 11 ms time constant; Astrom & Hagglund, PID Controllers, ch. 4) "
        "has ki <= 5000 at kp = 1445",
        "the Motor Driver's integral gain on encoder distance error (MotorDriverGains.ki)",
        _gains("ki"),
    ),
    Unknown(
        "kff", 0.0, 80.0, _WHEEL.gains.kff, "N m s^2/m",
        "0 (none) to the full inertial feed-forward (M / N) r = 400 kg x 0.2 m = 80",
        "the Motor Driver's acceleration feed-forward (MotorDriverGains.kff)",
        _gains("kff"),
    ),
    Unknown(
        "torque_limit", 150.0, 500.0, _WHEEL.torque_limit, "N m",
        "a 0.5-1 kW drive motor's peak (current-limited) torque through a ~40:1 gearbox, "
        "150-500 N m at the wheel; 500 N m is the friction limit mu N r = 0.8 x 3000 N x 0.2 m",
        "the motor's current (torque) limit at the wheel, every wheel (DriveWheel.torque_limit)",
        _wheels("torque_limit"),
    ),
    Unknown(
        "motor_speed_droop", 0.0, 0.2, 0.0, "s/rad",
        "a 3000 rpm no-load DC motor through a 40:1 gearbox turns the wheel at 7.9 rad/s "
        "(1.6 m/s at r = 0.2 m); 5-30 rad/s no-load speeds (droop 0.033-0.2) span 24-48 V "
        "drives; 0: no torque-speed line (the v0 default, where the vehicle could reach 11 m/s)",
        "1 / the wheel's no-load speed: the motoring torque limit falls linearly to zero "
        "there (DriveWheel.no_load_speed = 1 / value; 0: inf)",
        _speed_droop,
    ),
    Unknown(
        "bore_radius", 0.0, 0.04, _H.tyre.bore_radius, "m",
        "a solid 0.2 m tyre 0.08-0.1 m wide flattened 2-4 mm under 3,000 N: a 0.05-0.07 m long "
        "patch, an equal-area circle of radius 0.03-0.045 m; issue 16's 10-20 N m estimate is a "
        "3 cm patch (a = 0.015 m); the spin moment (2/3) mu N a of a Coulomb patch (Johnson, "
        "Contact Mechanics, 1985, Sec. 5.7); 0: no bore moment (v0)",
        "effective contact-patch radius of the drive wheels' turn-slip (bore) moment (Tyre.bore_radius)",
        _bore_radius,
    ),
    Unknown(
        "relaxation_length", 0.0, 0.1, _H.tyre.relaxation_length, "m",
        "pneumatic car tyres relax over about their radius (Pacejka, Tire and Vehicle Dynamics, "
        "3rd ed., 2012, Sec. 7.2), solid industrial tyres over a fraction of it: 0.03-0.1 m, a "
        "70-220 ms lag at 0.45 m/s (issue 16); 0: the force follows the slip at once (v0)",
        "distance rolled at 0.45 m/s over which the drive tyres' force relaxes to its steady value "
        "(Tyre.relaxation_length: a carcass spring in series with the slip law)",
        _relaxation_length,
    ),
    Unknown(
        "com_height", 0.0, 0.9, _H.com_height, "m",
        "HERMIES-III's chassis is 1.9 m tall with the 160 kg manipulator on top (the report, "
        "Section 6); a mobile base with batteries and drives low has its centre of mass at a "
        "quarter to half its height, 0.4-0.9 m; 0: no load transfer (v0)",
        "centre-of-mass height for the load transfer between the supports (VehicleSpec.com_height)",
        _com_height,
    ),
)  # fmt: skip

#: Every unmeasured parameter by name, in application order.
UNKNOWNS: dict[str, Unknown] = {u.name: u for u in _ROWS}


def default_values() -> dict[str, float]:
    """Every unknown's default (what a v0 episode does)."""
    return {name: u.default for name, u in UNKNOWNS.items()}


def check_values(values: Mapping[str, Any]) -> dict[str, float]:
    """``values`` checked: known names, numbers in range (``ValueError`` naming the name, the value
    and what is allowed)."""
    if not isinstance(values, Mapping):
        raise ValueError(f"values must be a dict of unknown name -> value, got {values!r}")
    out = {}
    for name, value in values.items():
        if name not in UNKNOWNS:
            raise ValueError(f"unknown parameter {name!r}; allowed: {sorted(UNKNOWNS)}")
        out[name] = UNKNOWNS[name].check(value)
    return out


def apply_unknowns(vehicle: VehicleSpec | str, values: Mapping[str, Any]) -> VehicleSpec:
    """``vehicle`` with each of ``values`` set (the others unchanged), in :data:`UNKNOWNS` order."""
    spec = resolve_vehicle(vehicle)
    checked = check_values(values)
    for name, unknown in UNKNOWNS.items():
        if name in checked:
            spec = unknown.apply(spec, checked[name])
    return spec


@dataclass(frozen=True)
class ShiftedRandomization(Randomization):
    """A :class:`Randomization` whose drawn steering offsets are shifted per wheel.

    Attributes
    ----------
    steering_offset_shift:
        Added to wheel ``i``'s drawn steering offset, rad (one value per wheel, or ``()``).
    """

    steering_offset_shift: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        shift = tuple(float(s) for s in self.steering_offset_shift)
        if not all(math.isfinite(s) and abs(s) < 0.1 for s in shift):
            raise ValueError(
                f"steering_offset_shift must hold finite values in (-0.1, 0.1) rad, got {shift!r}"
            )
        object.__setattr__(self, "steering_offset_shift", shift)

    def sample_vehicle(self, base: VehicleSpec, rng: np.random.Generator) -> VehicleSpec:
        vehicle = super().sample_vehicle(base, rng)
        for i, s in enumerate(self.steering_offset_shift):
            vehicle = vehicle.with_wheel(i, steering_offset=vehicle.wheels[i].steering_offset + s)
        return vehicle


def _randomizes(env_id: str | None, env_kwargs: Mapping[str, Any]) -> Randomization | None:
    r = env_kwargs.get("randomization")
    if r is None and env_id is not None and "HermiesRandom" in env_id:
        r = Randomization()
    return r


def unknown_env_kwargs(
    values: Mapping[str, Any], env_id: str | None = None, **env_kwargs: Any
) -> dict[str, Any]:
    """The kwargs of ``gym.make(env_id, ...)`` (or :class:`~hermies_env.env.HermiesEnv`) that realise
    ``values`` on top of ``env_kwargs``.

    ``vehicle`` (default ``"hermies_iii"``) gets every value. ``env_id`` (or a ``randomization``
    kwarg) tells whether the env randomises: ``HermiesRandom`` draws each wheel's steering
    offset per episode, so there a toe value shifts the draw by ``value - default`` (a
    :class:`ShiftedRandomization`). Values equal to the defaults return ``env_kwargs`` with the
    same vehicle, so the episode is today's bit for bit.
    """
    checked = check_values(values)
    randomization = _randomizes(env_id, env_kwargs)
    out = dict(env_kwargs)
    base = resolve_vehicle(env_kwargs.get("vehicle", "hermies_iii"))
    fixed = {k: v for k, v in checked.items() if randomization is None or not UNKNOWNS[k].drawn}
    out["vehicle"] = apply_unknowns(base, fixed)
    shift = [0.0] * base.n_wheels
    for i, name in enumerate(("toe_1", "toe_2")):
        if randomization is not None and name in checked:
            shift[i] = checked[name] - UNKNOWNS[name].default
    if any(s != 0.0 for s in shift):
        kept = {f.name: getattr(randomization, f.name) for f in fields(Randomization)}
        out["randomization"] = ShiftedRandomization(**kept, steering_offset_shift=tuple(shift))
    return out
