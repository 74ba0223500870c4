"""The plant: a Pymunk chassis on friction-limited, steerable drive wheels.

One physics step of length ``dt``:

1. the steering servos move toward their (quantised) targets at the rate limit;
2. every contact's slip velocity is computed from the chassis twist and the
   wheel spins: ``s = (v_contact . e - R * Omega, v_contact . n)`` in the
   wheel's rolling (``e``) and lateral (``n``) directions;
3. the tyre forces ``F = -mu N s / sqrt(s_ref^2 + |s|^2)`` (a smooth slip curve
   whose magnitude never reaches ``mu N``: the friction circle), the casters'
   rolling resistance and the wheels' rolling resistance are linearised about
   the current state and the velocity update is solved **implicitly**
   (linearised backward Euler). The wheel spins are eliminated first (each
   couples only to its own contact), leaving a 3x3 solve for the chassis twist;
4. the forces applied are the linearised ones at the end of the step (so the
   update is exactly the linearly implicit Euler step: stable for the stiff
   wheel-spin and tyre modes); where the linearisation overshoots the slip
   curve, the force is cut back to the curve's value at the predicted slip, so
   it always lies inside the friction circle. The chassis force and torque go
   through Pymunk's integrator, the spin reactions to the wheels' spin states.

Stiff tyre forces integrated explicitly chatter between +-mu N; this update is
stable at any step and converges as ``dt`` shrinks (see ``tests/test_plant.py``).

Coordinates: the Pymunk body's origin is the vehicle's centre of mass;
:attr:`VehiclePlant.pose` reports the vehicle's reference point (the origin of
vehicle coordinates) instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from hermies_env import _kernels as K

try:  # Chipmunk's C functions, for the single-vehicle fast path of VehiclePlant.run
    from pymunk._chipmunk import lib as _cp
except ImportError:  # pragma: no cover - other Pymunk builds
    _cp = None
from hermies_env._kernels import physics_step
from hermies_env.vehicle import VehicleSpec

#: Speed below which the casters' and wheels' rolling resistance fades out
#: linearly (a smooth Coulomb law), m/s.
ROLLING_RESISTANCE_SPEED = 0.01


@dataclass
class ContactState:
    """Per-wheel contact quantities of the last physics step (ground truth)."""

    slip: np.ndarray  # (N, 2) slip velocity in the wheel frame (rolling, lateral), m/s
    force: np.ndarray  # (N, 2) tyre force on the chassis in the wheel frame, N
    ground_speed: np.ndarray  # (N,) contact velocity along the rolling direction, m/s


class VehiclePlant:
    """Rigid-body dynamics of one vehicle.

    Parameters
    ----------
    spec:
        The vehicle.
    space:
        A Pymunk space to live in (several vehicles may share one: they carry no
        shapes, so they never collide). ``None``: a space of its own.

    The plant's inputs are motor torques (N*m, saturated at each wheel's
    torque limit) and steering targets (rad); its outputs are the encoder
    readings and, for ground truth, the pose, velocities and contact forces.
    """

    def __init__(self, spec: VehicleSpec, space: pymunk.Space | None = None) -> None:
        self.spec = spec
        self.space = space if space is not None else self.make_space()
        self._mass = float(spec.mass)
        self._inertia = float(spec.yaw_inertia)
        self.body = pymunk.Body(self._mass, self._inertia)
        self.space.add(self.body)
        gx, gy = spec.center_of_mass
        self._com = (gx, gy)
        n = spec.n_wheels
        self.n = n
        # packed arrays for the compiled hot path (layout in hermies_env._kernels)
        loads = spec.normal_loads_all()
        self.wheel_loads = loads[:n].copy()
        self.caster_loads = loads[n:].copy()
        wp = np.zeros((n, 9))
        for i, w in enumerate(spec.wheels):
            wp[i, K.WP_OX] = w.position[0] - gx
            wp[i, K.WP_OY] = w.position[1] - gy
            wp[i, K.WP_R] = w.rolling_radius
            wp[i, K.WP_J] = w.spin_inertia
            wp[i, K.WP_MUN] = spec.tyre.mu * self.wheel_loads[i]
            wp[i, K.WP_RRN] = spec.tyre.rolling_resistance * self.wheel_loads[i] * w.rolling_radius
            wp[i, K.WP_TMAX] = w.torque_limit
            wp[i, K.WP_STEER_OFF] = w.steering_offset
            wp[i, K.WP_MOTOR_GAIN] = 1.0 + w.motor_gain_error
        self._wp = wp
        cp = np.zeros((len(spec.casters), 3))
        for j, c in enumerate(spec.casters):
            cp[j] = (c.position[0] - gx, c.position[1] - gy, c.rolling_resistance * self.caster_loads[j])
        self._cp = cp
        self._kc = np.zeros(7)
        self._kc[K.K_MASS] = self._mass
        self._kc[K.K_INERTIA] = self._inertia
        self._kc[K.K_SREF2] = spec.tyre.slip_velocity_ref**2
        self._kc[K.K_EPS2] = ROLLING_RESISTANCE_SPEED**2
        self._kc[K.K_STEER_Q] = spec.steering.resolution
        self._kc[K.K_DT] = -1.0  # set by the first step
        self._rate = spec.steering.rate_limit
        self._steer_q = spec.steering.resolution
        self._steer_offset = wp[:, K.WP_STEER_OFF].copy()
        self._mpc = np.array([w.metres_per_click for w in spec.wheels])
        self._cpr = np.array([w.encoder_clicks_per_rev for w in spec.wheels], dtype=float)
        self._muN = wp[:, K.WP_MUN].copy()
        self._scratch = np.zeros((n, 19))
        self._steer = np.zeros(n)
        self.ws = np.zeros((n, 10))
        self.reset()

    @staticmethod
    def make_space() -> pymunk.Space:
        """A space for vehicles seen from above: no gravity, no damping."""
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.damping = 1.0
        return space

    def attach(
        self, space: pymunk.Space, ws: np.ndarray | None = None, scratch: np.ndarray | None = None
    ) -> None:
        """Move the body into ``space`` (out of the space it is in), keeping its state.

        For :mod:`hermies_env.vector`, which steps many plants in one space with
        one kernel call. ``ws`` and ``scratch``: arrays shaped like the plant's
        wheel state and kernel scratch buffer (its rows of the vector env's
        stacks) to hold them from now on; their current contents are copied in.
        """
        for name, new in (("ws", ws), ("_scratch", scratch)):
            if new is None:
                continue
            cur = getattr(self, name)
            if new.shape != cur.shape or new.dtype != cur.dtype:
                raise ValueError(
                    f"{name.lstrip('_')} must be a {cur.dtype} array of shape {cur.shape}, got {new.dtype} {new.shape}"
                )
            new[...] = cur
            setattr(self, name, new)
        if space is not self.space:
            if self.body.space is not None:
                self.body.space.remove(self.body)
            space.add(self.body)
            self.space = space

    # ------------------------------------------------------------------ state
    def reset(
        self,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        steering: np.ndarray | None = None,
    ) -> None:
        """Put the vehicle at rest at ``pose`` (reference point x, y, yaw)."""
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        gx, gy = self._com
        self.body.position = (x + c * gx - s * gy, y + s * gx + c * gy)
        self.body.angle = yaw
        self.body.velocity = (0.0, 0.0)
        self.body.angular_velocity = 0.0
        ws = self.ws
        ws[:] = 0.0
        if steering is not None:
            ws[:, K.WS_SERVO] = steering
        self.time = 0.0

    # named views into the packed wheel state ``ws``
    @property
    def spin(self) -> np.ndarray:
        """(N,) wheel spin rates, rad/s."""
        return self.ws[:, K.WS_SPIN]

    @property
    def spin_angle(self) -> np.ndarray:
        """(N,) cumulative wheel rotation, rad."""
        return self.ws[:, K.WS_ANGLE]

    @property
    def servo_angle(self) -> np.ndarray:
        """(N,) steering servo angles (what the steering encoders track), rad."""
        return self.ws[:, K.WS_SERVO]

    @property
    def motor_torque(self) -> np.ndarray:
        """(N,) delivered motor torques (saturated, times the motor gain), N*m."""
        return self.ws[:, K.WS_TAU]

    @property
    def peak_utilization(self) -> np.ndarray:
        """(N,) running maximum of |F| / (mu N) since the last reset."""
        return self.ws[:, K.WS_PEAK]

    @property
    def contact(self) -> ContactState:
        ws = self.ws
        return ContactState(
            ws[:, K.WS_SLIP_X : K.WS_SLIP_Y + 1], ws[:, K.WS_FX : K.WS_FY + 1], ws[:, K.WS_GROUND]
        )

    @property
    def steering_angle(self) -> np.ndarray:
        """True steering angles, rad (servo angle plus misalignment)."""
        return self.servo_angle + self._steer_offset

    @property
    def steering_reading(self) -> np.ndarray:
        """The steering encoders' readings, rad (quantised servo angles)."""
        q = self._steer_q
        return np.round(self.servo_angle / q) * q

    @property
    def encoder_distance(self) -> np.ndarray:
        """Encoder wheel distances, m: whole clicks times the nominal metres per click."""
        return np.floor(self.spin_angle * (self._cpr / (2.0 * math.pi))) * self._mpc

    @property
    def pose(self) -> np.ndarray:
        """True (x, y, yaw) of the vehicle's reference point, m and rad."""
        yaw = self.body.angle
        c, s = math.cos(yaw), math.sin(yaw)
        gx, gy = self._com
        px, py = self.body.position
        return np.array([px - (c * gx - s * gy), py - (s * gx + c * gy), yaw])

    @property
    def twist(self) -> np.ndarray:
        """True (vx, vy, omega) of the reference point in world coordinates."""
        yaw = self.body.angle
        c, s = math.cos(yaw), math.sin(yaw)
        gx, gy = self._com
        rx, ry = -(c * gx - s * gy), -(s * gx + c * gy)
        vx, vy = self.body.velocity
        w = self.body.angular_velocity
        return np.array([vx - w * ry, vy + w * rx, w])

    # ------------------------------------------------------------------- step
    def apply(self, torque: np.ndarray, steering_target: np.ndarray, dt: float) -> None:
        """Compute one physics step's contact forces and wheel spins; set the chassis force.

        ``torque`` (N*m, array) is saturated at each wheel's ``torque_limit``
        and scaled by its motor's actual gain ``1 + motor_gain_error``;
        ``steering_target`` (rad, array) is what the servos aim for (at the
        encoder's resolution and the servo's rate limit). The caller then steps
        the space.
        """
        kc = self._kc
        if kc[K.K_DT] != dt:
            kc[K.K_DT] = dt
            kc[K.K_MAX_TURN] = self._rate * dt
        body = self.body
        vx, vy = body.velocity
        fx, fy, tq = physics_step(
            body.angle, vx, vy, body.angular_velocity, torque, steering_target,
            self._wp, self._cp, self.ws, kc, self._scratch, self._steer,
        )  # fmt: skip
        body.force = (fx, fy)
        body.torque = tq

    def step(self, torque: np.ndarray, steering_target: np.ndarray, dt: float) -> None:
        """Advance one physics step of ``dt`` seconds (see :meth:`apply`)."""
        self.apply(torque, steering_target, dt)
        self.space.step(dt)
        self.time += dt

    def run(self, torque: np.ndarray, steering_target: np.ndarray, dt: float, steps: int) -> None:
        """``steps`` physics steps with the same inputs (a zero-order hold over a control period).

        Numerically identical to calling :meth:`step` ``steps`` times. When the
        vehicle is alone in its space and Pymunk's C library is reachable, the loop calls
        Chipmunk directly (body getters and setters, ``cpSpaceStep``), skipping the
        Python wrappers' per-call overhead; a space with nothing else in it has
        no callbacks for those wrappers to run.
        """
        if _cp is None or len(self.space.bodies) != 1:  # a shared space is stepped by its owner
            for _ in range(steps):
                self.step(torque, steering_target, dt)
            return
        kc = self._kc
        if kc[K.K_DT] != dt:
            kc[K.K_DT] = dt
            kc[K.K_MAX_TURN] = self._rate * dt
        bp = self.body._body
        sp = self.space._space
        wp, cp, ws, scratch, steer = self._wp, self._cp, self.ws, self._scratch, self._steer
        get_v, get_a, get_w = _cp.cpBodyGetVelocity, _cp.cpBodyGetAngle, _cp.cpBodyGetAngularVelocity
        set_f, set_t, space_step = _cp.cpBodySetForce, _cp.cpBodySetTorque, _cp.cpSpaceStep
        for _ in range(steps):
            v = get_v(bp)
            fx, fy, tq = physics_step(
                get_a(bp), v.x, v.y, get_w(bp), torque, steering_target, wp, cp, ws, kc, scratch, steer
            )
            set_f(bp, (fx, fy))
            set_t(bp, tq)
            space_step(sp, dt)
        self.time += steps * dt

    # ------------------------------------------------------------ diagnostics
    def friction_utilization(self) -> np.ndarray:
        """(N,) |F| / (mu N) of the last step; below 1 by construction."""
        f = np.hypot(self.contact.force[:, 0], self.contact.force[:, 1])
        return f / self._muN

    @property
    def friction_limit(self) -> np.ndarray:
        """(N,) mu N of each drive wheel, N."""
        return self._muN
