"""The plant: a Pymunk chassis on friction-limited, steerable drive wheels and passive casters.

One physics step of length ``dt`` (compiled, :mod:`hermies_env._kernels`,
:func:`~hermies_env._kernels.substep_one`):

1. the steering servos move toward their targets, quantised to the steering
   encoder's resolution, at the rate limit; each wheel's true angle is its
   servo angle times its encoder's scale error, plus its (unseen) misalignment
   and its compliant deflection under the tyre's aligning moment;
2. each motor delivers its torque command, saturated at the limit (falling to
   zero at the no-load speed when motoring), times its actual gain;
3. the chassis twist and the drive wheels' spins at the end of the step are
   found **implicitly** (backward Euler) with the drive wheels' contact forces
   evaluated at the end of the step: the tyres' ``F = -c mu N s / sqrt(s_ref^2 +
   |s|^2)`` of their slip velocity ``s = (v_contact . e - R Omega, k v_contact .
   n)`` (rolling direction ``e``, lateral ``n``, lateral scale ``k`` and grip
   factor ``c`` of an anisotropic tyre, 1 for a round one: a smooth slip curve
   that never reaches the friction limit) and the wheels' smooth Coulomb rolling
   resistance, with the casters' joint force on the chassis as a lagged external
   force (its last estimate, corrected at every step by what Chipmunk's joints
   did beyond it). Each contact force is minus the gradient of a convex
   potential, so the step is the unique minimiser of a strictly convex
   incremental potential; Newton's method with a backtracking line search finds
   it, the spins eliminated so that each iteration is a 3x3 solve. Three terms are off
   unless the spec switches them on (:mod:`hermies_env.unknowns`): each wheel's bore
   (turn-slip) moment ``-M_max z / sqrt(z_ref^2 + z^2)`` of its yaw rate over the floor
   (``Tyre.bore_radius``), a convex potential in the yaw rate too; the tyre's relaxation
   (``Tyre.relaxation_length``): the curve acts at the contact patch, which hangs from the
   rim on a carcass spring (the Moreau envelope of the curve's potential: convex still); and
   load transfer (``VehicleSpec.com_height``): the friction limits follow the normal loads
   that the last step's acceleration moved between the supports;
4. the forces on the exact curves at that state update the wheel states, and
   their resultant on the chassis goes to Pymunk; the casters' rolling
   resistance goes to their forks, and their contacts' anchors are placed;
   Chipmunk then solves the casters' joints (pivot, swivel friction,
   friction-limited groove) and integrates every body.

With ``caster_solver="implicit"`` (``-v4``) there are no joints: each caster is a
massless fork whose contact's sideways force (a stick in series with the smaller
of the swivel's ``T_s / trail`` and the wheel's ``mu N``: a Huber term, convex)
and rolling resistance are two more terms of step 3's potential, the forks are
kinematic bodies that follow (:func:`~hermies_env._kernels.implicit_caster_update`),
and Chipmunk integrates the chassis alone.

Stiff tyre forces integrated explicitly chatter between +-mu N; this step is
stable at any ``dt`` and converges as ``dt`` shrinks (``tests/test_plant.py``).

:class:`VehiclePlant` is one vehicle of a :class:`~hermies_env.fleet.Fleet`
(by default a fleet of its own) with named views of its state. Coordinates: the
Pymunk body's origin is the vehicle's centre of mass; :attr:`VehiclePlant.pose`
reports the vehicle's reference point (the origin of vehicle coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymunk

from hermies_env import core
from hermies_env._kernels import quantize_array
from hermies_env.fleet import ROLLING_RESISTANCE_SPEED, Fleet
from hermies_env.vehicle import VehicleSpec

__all__ = ["ROLLING_RESISTANCE_SPEED", "ContactState", "VehiclePlant"]


@dataclass
class ContactState:
    """Per-wheel contact quantities of the last physics step (ground truth)."""

    slip: np.ndarray  # (N, 2) slip velocity in the wheel frame (rolling, lateral), m/s
    force: np.ndarray  # (N, 2) tyre force on the chassis in the wheel frame, N
    ground_speed: np.ndarray  # (N,) contact velocity along the rolling direction, m/s


def _wheel_state(field: str, doc: str) -> property:
    """A read-only view of the plant's wheel-state field ``field``."""
    return property(lambda self: self.ws[field], doc=doc)


class VehiclePlant:
    """Rigid-body dynamics of one vehicle: vehicle ``index`` of ``fleet``.

    ``VehiclePlant(spec)`` is a vehicle in a fleet (and a Pymunk space) of its
    own. The plant's inputs are motor torques (N m, saturated at each wheel's
    torque limit) and steering targets (rad); its outputs are the encoder
    readings and, for ground truth, the pose, velocities and contact forces.
    """

    def __init__(
        self, spec: VehicleSpec | None = None, *, fleet: Fleet | None = None, index: int = 0
    ) -> None:
        if fleet is None:
            if not isinstance(spec, VehicleSpec):
                raise ValueError(f"spec must be a VehicleSpec, got {type(spec).__name__}")
            fleet = Fleet(1, spec.n_wheels, len(spec.casters))
            fleet.load(0, spec)
        elif spec is not None:
            fleet.load(index, spec)
        if not 0 <= index < fleet.num_vehicles:
            raise ValueError(f"index must lie in [0, {fleet.num_vehicles}), got {index!r}")
        self.fleet = fleet
        self.index = int(index)
        self.n = fleet.n_wheels

    @property
    def spec(self) -> VehicleSpec:
        return self.fleet.specs[self.index]

    @property
    def space(self) -> pymunk.Space:
        return self.fleet.spaces[self.index]

    @property
    def body(self) -> pymunk.Body:
        return self.fleet.bodies[self.index]

    @property
    def time(self) -> float:
        """Simulated time since the last reset, s."""
        return float(self.fleet.body[self.index]["time"])

    # ------------------------------------------------------------------ state
    def reset(
        self, pose: tuple[float, float, float] = (0.0, 0.0, 0.0), steering: np.ndarray | None = None
    ) -> None:
        """Put the vehicle at rest at ``pose`` (reference point x, y, yaw)."""
        self.fleet.reset(self.index, pose, steering)

    @property
    def ws(self) -> np.ndarray:
        """(N,) the wheel states (dtype ``hermies_env._kernels.WHEEL_STATE``), a view."""
        return self.fleet.wheel_state[self.index]

    spin = _wheel_state("spin", "(N,) wheel spin rates, rad/s.")
    servo_angle = _wheel_state("servo", "(N,) steering servo angles (what the steering encoders track), rad.")
    motor_torque = _wheel_state(
        "torque", "(N,) delivered motor torques (saturated, times the motor gain), N m."
    )
    peak_utilization = _wheel_state(
        "peak_utilization", "(N,) running maximum of |F| / (mu N) since the last reset."
    )

    @property
    def contact(self) -> ContactState:
        ws = self.ws
        return ContactState(
            np.stack([ws["slip_x"], ws["slip_y"]], axis=1),
            np.stack([ws["force_x"], ws["force_y"]], axis=1),
            ws["ground_speed"].copy(),
        )

    @property
    def steering_angle(self) -> np.ndarray:
        """True steering angles, rad: the servo angle (times the encoder's scale error) plus the
        misalignment and the compliant deflection."""
        w = self.fleet.wheel[self.index]
        return self.servo_angle * w["steering_scale"] + w["steering_offset"] + self.ws["compliance"]

    @property
    def steering_reading(self) -> np.ndarray:
        """The steering encoders' readings, rad (quantised servo angles)."""
        return quantize_array(self.servo_angle, self.fleet.vehicle[self.index]["steering_step"])

    @property
    def encoder_distance(self) -> np.ndarray:
        """Encoder wheel distances, m: whole clicks times the nominal metres per click."""
        out = np.empty(self.n)
        core.read_encoders(self.ws, self.fleet.wheel[self.index], out)
        return out

    @property
    def pose(self) -> np.ndarray:
        """True (x, y, yaw) of the vehicle's reference point, m and rad."""
        return self.fleet.pose[self.index].copy()

    @property
    def twist(self) -> np.ndarray:
        """True (vx, vy, omega) of the reference point in world coordinates."""
        return self.fleet.twist[self.index].copy()

    @property
    def caster_angle(self) -> np.ndarray:
        """(C,) each caster fork's heading in the world frame, rad."""
        return self.fleet.caster_state[self.index]["angle"].copy()

    @property
    def wheel_loads(self) -> np.ndarray:
        """(N,) static normal loads of the drive wheels, N."""
        return self.fleet.wheel[self.index]["normal_load"].copy()

    @property
    def support_loads(self) -> np.ndarray:
        """(N + C,) normal loads of every support (drive wheels, then casters) in the last physics
        step: the static loads plus the load transfer of the chassis' acceleration (equal to the
        static loads when ``spec.com_height`` is 0), N."""
        spec = self.spec
        return spec.normal_loads_all() + spec.load_transfer() @ self.fleet.body[self.index]["accel"]

    @property
    def step_friction_limit(self) -> np.ndarray:
        """(N,) the friction limit ``mu N`` each drive wheel had in the last physics step (its
        load transferred; :attr:`friction_limit` is the static one), N."""
        w = self.fleet.wheel[self.index]
        return self.fleet.scratch[self.index]["limit"] / w["grip"]

    # ------------------------------------------------------------------- step
    def run(self, torque: np.ndarray, steering_target: np.ndarray, dt: float, steps: int) -> None:
        """``steps`` physics steps of ``dt`` s with the same inputs (a zero-order hold over a control period).

        ``torque`` (N m, array) is saturated at each wheel's ``torque_limit`` and
        scaled by its motor's actual gain ``1 + motor_gain_error``;
        ``steering_target`` (rad, array) is what the servos aim for (at the
        encoder's resolution and the servo's rate limit). Only for a plant in a
        fleet of its own (a fleet of many is stepped as a whole: ``Fleet.run``).
        """
        if self.fleet.num_vehicles != 1:
            raise RuntimeError("this plant shares its fleet with other vehicles: step the fleet (Fleet.run)")
        n = self.n
        torque = np.asarray(torque, dtype=np.float64).reshape(1, n)
        target = np.asarray(steering_target, dtype=np.float64).reshape(1, n)
        self.fleet.run(torque, target, dt, steps)

    def step(self, torque: np.ndarray, steering_target: np.ndarray, dt: float) -> None:
        """Advance one physics step of ``dt`` seconds (see :meth:`run`)."""
        self.run(torque, steering_target, dt, 1)

    # ------------------------------------------------------------ diagnostics
    def friction_utilization(self) -> np.ndarray:
        """(N,) |F| / (mu N) of the last step; below 1 by construction."""
        ws = self.ws
        return np.hypot(ws["force_x"], ws["force_y"]) / self.friction_limit

    @property
    def friction_limit(self) -> np.ndarray:
        """(N,) mu N of each drive wheel, N."""
        return self.fleet.wheel[self.index]["mu_n"]
