"""``M`` vehicles in one Pymunk space: their physical state as arrays with a leading ``M`` axis.

A :class:`Fleet` holds, for ``M`` vehicles of ``N`` drive wheels and ``C``
casters, the structured arrays of :mod:`hermies_env._kernels` (wheel and caster
parameters, wheel states, vehicle constants) and one Pymunk body per chassis in
one space (the bodies carry no shapes, so vehicles never collide). One control
period of every vehicle is one compiled call (:func:`~hermies_env._kernels.control_period`)
that, at each physics step, reads every body's state through Pymunk's batched
getter, runs the contact solve of every vehicle, writes every body's force and
torque through the batched setter and steps the space (:class:`SpaceIO`).

A single vehicle is the fleet of one (:class:`hermies_env.plant.VehiclePlant`).
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pymunk.batch as pb

from hermies_env import _kernels as K
from hermies_env.vehicle import VehicleSpec

#: Speed below which the casters' and wheels' rolling resistance fades out
#: linearly (a smooth Coulomb law), m/s.
ROLLING_RESISTANCE_SPEED = 0.01

_BF = pb.BodyFields
_STATE_FIELDS = _BF.ANGLE | _BF.POSITION | _BF.VELOCITY | _BF.ANGULAR_VELOCITY
_FORCE_FIELDS = _BF.FORCE | _BF.TORQUE
_ENTRY_POINTS = (
    "cpSpaceEachBody",
    "cpSpaceStep",
    "pmSpaceBodyGetIteratorFuncBatched",
    "pmSpaceBodySetIteratorFuncBatched",
)


def make_space() -> pymunk.Space:
    """A space for vehicles seen from above: no gravity, no damping."""
    space = pymunk.Space()
    space.gravity = (0.0, 0.0)
    space.damping = 1.0
    return space


class SpaceIO:
    """Every body's state out of, and every body's force into, one Pymunk space, from compiled code.

    Pymunk's batched accessors (``pymunk.batch``) walk the space's bodies in C
    and copy the requested fields into a float buffer, or back. This class keeps
    the two buffers as numpy arrays of fixed size (:attr:`state`, :attr:`out`)
    and gives the compiled loop (:func:`~hermies_env._kernels.physics_period`)
    the addresses it calls: ``cpSpaceEachBody`` with Pymunk's batched iterator
    functions and their data, ``cpSpaceStep``, the space; with the buffers'
    layouts, all in :attr:`handles` (slots ``hermies_env._kernels.H_*``). Field
    offsets come from ``pymunk.batch.get_body_layout``, never hard-coded.

    Each buffer keeps spare room beyond the records: Pymunk's buffer grows
    (reallocates) when an append reaches its last two slots, which must never
    happen to an array it does not own; the compiled loop reports it if it did.

    ``compiled=False`` (or a Pymunk build without these entry points) does the
    same work through ``pymunk.batch``'s Python functions and ``Space.step``
    (:meth:`read`, :meth:`write_and_step`).
    """

    def __init__(self, space: pymunk.Space, n_bodies: int, compiled: bool | None = None) -> None:
        self.space = space
        self.n_bodies = int(n_bodies)
        state = pb.get_body_layout(_STATE_FIELDS)
        force = pb.get_body_layout(_FORCE_FIELDS)
        spare = max(state.float_stride, force.float_stride, 4)
        self.state = np.zeros(self.n_bodies * state.float_stride + spare)
        self.out = np.zeros(self.n_bodies * force.float_stride + spare)
        self._get = pb.Buffer()
        self._get.set_float_buf(self.state)
        self._set = pb.Buffer()
        self._set.set_float_buf(self.out)
        h = np.zeros(K.N_HANDLES, dtype=np.int64)
        h[K.H_STATE_STRIDE] = state.float_stride
        h[K.H_ANGLE] = state[_BF.ANGLE][0]
        h[K.H_POSITION] = state[_BF.POSITION][0]
        h[K.H_VELOCITY] = state[_BF.VELOCITY][0]
        h[K.H_ANGULAR_VELOCITY] = state[_BF.ANGULAR_VELOCITY][0]
        h[K.H_FORCE_STRIDE] = force.float_stride
        h[K.H_FORCE] = force[_BF.FORCE][0]
        h[K.H_TORQUE] = force[_BF.TORQUE][0]
        h[K.H_GET_MAX] = self.state.size
        h[K.H_SET_MAX] = self.out.size
        self.handles = h
        self.get_count = np.zeros(2, dtype=np.int32)
        self.set_count = np.zeros(2, dtype=np.int32)
        self.compiled = self._link() if compiled is None or compiled else False
        if compiled and not self.compiled:
            raise RuntimeError("this Pymunk build does not expose the entry points of the compiled loop")

    def _link(self) -> bool:
        """Fill in the C addresses; False when this Pymunk build does not have them."""
        try:
            from pymunk._chipmunk import ffi, lib
        except ImportError:
            return False

        def address(cdata) -> int:
            return int(ffi.cast("uintptr_t", cdata))

        try:
            if ffi.offsetof("pmFloatArray", "num") != 0 or ffi.offsetof("pmFloatArray", "max") != 4:
                return False
            entry = {name: address(ffi.addressof(lib, name)) for name in _ENTRY_POINTS}
            self._data = [
                self._batched_data(ffi, buf, f)
                for buf, f in ((self._get, _STATE_FIELDS), (self._set, _FORCE_FIELDS))
            ]
        except (AttributeError, TypeError, ffi.error):
            return False
        h = self.handles
        h[K.H_EACH_BODY] = entry["cpSpaceEachBody"]
        h[K.H_SPACE_STEP] = entry["cpSpaceStep"]
        h[K.H_GET_FUNC] = entry["pmSpaceBodyGetIteratorFuncBatched"]
        h[K.H_SET_FUNC] = entry["pmSpaceBodySetIteratorFuncBatched"]
        h[K.H_GET_DATA] = address(self._data[0])
        h[K.H_SET_DATA] = address(self._data[1])
        h[K.H_SPACE] = address(self.space._space)
        # (num, max) of each buffer's pmFloatArray, as int32 views
        self.get_count = np.frombuffer(ffi.buffer(self._get._float_arr, 8), dtype=np.int32)
        self.set_count = np.frombuffer(ffi.buffer(self._set._float_arr, 8), dtype=np.int32)
        return True

    @staticmethod
    def _batched_data(ffi, buffer: pb.Buffer, fields: pb.BodyFields):
        data = ffi.new("pmBatchedData *")
        data.fields = fields.value
        data.floatArray = buffer._float_arr
        data.intArray = buffer._int_arr
        return data

    def records(self, bodies: list[pymunk.Body]) -> np.ndarray:
        """The record index of each body in the space's iteration order."""
        ids = pb.Buffer()
        pb.get_space_bodies(self.space, _BF.BODY_ID, ids)
        order = np.frombuffer(ids.int_buf(), dtype=np.uintp)
        if order.size != self.n_bodies:
            raise RuntimeError(f"the space holds {order.size} bodies, expected {self.n_bodies}")
        where = {int(body_id): r for r, body_id in enumerate(order)}
        return np.array([where[b.id] for b in bodies], dtype=np.int64)

    # the same work as the compiled loop, from Python (compiled=False)
    def read(self) -> None:
        """Every body's state into :attr:`state`."""
        self._get.clear()
        pb.get_space_bodies(self.space, _STATE_FIELDS, self._get)
        n = self.n_bodies * int(self.handles[K.H_STATE_STRIDE])
        self.state[:n] = np.frombuffer(self._get.float_buf(), dtype=np.float64)[:n]

    def write_and_step(self, dt: float) -> None:
        """Every body's force and torque from :attr:`out`; step the space."""
        pb.set_space_bodies(self.space, _FORCE_FIELDS, self._set)
        self.space.step(dt)


class Fleet:
    """``num_vehicles`` vehicles with ``n_wheels`` drive wheels and ``n_casters`` casters each.

    Arrays (leading axis: vehicle ``m``; dtypes in :mod:`hermies_env._kernels`):

    ================  ======  ==========================================================
    attribute         shape   content
    ================  ======  ==========================================================
    ``wheel``         (M, N)  ``WHEEL_PARAMS``: geometry, radius, inertia, limits, loads, encoder
    ``wheel_state``   (M, N)  ``WHEEL_STATE``: spins, angles, servos, slips, forces
    ``caster``        (M, C)  ``CASTER_PARAMS``
    ``vehicle``       (M,)    ``VEHICLE_PARAMS``: mass, inertia, tyre, steering, centre of mass
    ``body``          (M,)    ``VEHICLE_STATE``: reference-point ``pose``, ``twist``, ``time``
    ================  ======  ==========================================================

    ``body`` is current after every :meth:`run` and :meth:`reset`. Vehicle ``m``
    is loaded with :meth:`load` (a spec) and put at rest with :meth:`reset`;
    :meth:`run` advances all (or the ``active``) vehicles.
    """

    def __init__(
        self, num_vehicles: int, n_wheels: int, n_casters: int, compiled_io: bool | None = None
    ) -> None:
        for name, value, least in (
            ("num_vehicles", num_vehicles, 1),
            ("n_wheels", n_wheels, 2),
            ("n_casters", n_casters, 0),
        ):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
        m, n, c = int(num_vehicles), int(n_wheels), int(n_casters)
        self.num_vehicles, self.n_wheels, self.n_casters = m, n, c
        self.wheel = np.zeros((m, n), K.WHEEL_PARAMS)
        self.wheel_state = np.zeros((m, n), K.WHEEL_STATE)
        self.scratch = np.zeros((m, n), K.WHEEL_SCRATCH)
        self.caster = np.zeros((m, c), K.CASTER_PARAMS)
        self.vehicle = np.zeros(m, K.VEHICLE_PARAMS)
        self.body = np.zeros(m, K.VEHICLE_STATE)
        self.specs: list[VehicleSpec | None] = [None] * m
        self._all = np.ones(m, dtype=bool)
        self._compiled_io = compiled_io
        self.space = make_space()
        self.bodies = [pymunk.Body(1.0, 1.0) for _ in range(m)]
        self.space.add(*self.bodies)
        self._connect()

    def _connect(self) -> None:
        self.io = SpaceIO(self.space, self.num_vehicles, self._compiled_io)
        self.record = self.io.records(self.bodies)

    # pickling: the C addresses are found anew for the unpickled space
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["io"], state["record"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._connect()

    @property
    def pose(self) -> np.ndarray:
        """(M, 3) reference-point (x, y, yaw), a view."""
        return self.body["pose"]

    @property
    def twist(self) -> np.ndarray:
        """(M, 3) reference-point world (vx, vy, w), a view."""
        return self.body["twist"]

    # ------------------------------------------------------------------ loading
    def load(self, m: int, spec: VehicleSpec) -> None:
        """Make vehicle ``m`` the vehicle ``spec``, at rest at the origin (see :meth:`reset`)."""
        if not isinstance(spec, VehicleSpec):
            raise ValueError(f"spec must be a VehicleSpec, got {type(spec).__name__}")
        if spec.n_wheels != self.n_wheels or len(spec.casters) != self.n_casters:
            raise ValueError(
                f"vehicle {m} must have {self.n_wheels} drive wheels and {self.n_casters} casters like the "
                f"rest of the fleet, got {spec.n_wheels} and {len(spec.casters)}"
            )
        gx, gy = spec.center_of_mass
        loads = spec.normal_loads_all()
        n = self.n_wheels
        for i, w in enumerate(spec.wheels):
            self.wheel[m, i] = (
                w.position[0] - gx,
                w.position[1] - gy,
                w.rolling_radius,
                w.spin_inertia,
                spec.tyre.mu * loads[i],
                spec.tyre.rolling_resistance * loads[i] * w.rolling_radius,
                w.torque_limit,
                w.steering_offset,
                1.0 + w.motor_gain_error,
                loads[i],
                w.encoder_clicks_per_rev / (2.0 * math.pi),
                w.metres_per_click,
                w.gains.kp,
                w.gains.ki,
                w.gains.kff,
                w.gains.velocity_full_scale,
                w.gains.rate_full_scale,
            )
        for j, c in enumerate(spec.casters):
            load = loads[n + j]
            self.caster[m, j] = (c.position[0] - gx, c.position[1] - gy, c.rolling_resistance * load, load)
        self.vehicle[m] = (
            spec.mass,
            spec.yaw_inertia,
            spec.tyre.slip_velocity_ref**2,
            ROLLING_RESISTANCE_SPEED**2,
            spec.steering.resolution,
            spec.steering.rate_limit,
            gx,
            gy,
        )
        body = self.bodies[m]
        body.mass = spec.mass
        body.moment = spec.yaw_inertia
        self.specs[m] = spec
        self.reset(m)

    def reset(
        self, m: int, pose: tuple[float, float, float] = (0.0, 0.0, 0.0), steering: np.ndarray | None = None
    ) -> None:
        """Put vehicle ``m`` at rest at ``pose`` (reference point x, y, yaw), servos at ``steering``."""
        x, y, yaw = (float(v) for v in pose)
        c, s = math.cos(yaw), math.sin(yaw)
        gx, gy = float(self.vehicle[m]["com_x"]), float(self.vehicle[m]["com_y"])
        body = self.bodies[m]
        body.position = (x + c * gx - s * gy, y + s * gx + c * gy)
        body.angle = yaw
        body.velocity = (0.0, 0.0)
        body.angular_velocity = 0.0
        body.force = (0.0, 0.0)
        body.torque = 0.0
        self.wheel_state[m] = 0
        if steering is not None:
            self.wheel_state[m]["servo"] = steering
        self.body[m] = ((x, y, yaw), (0.0, 0.0, 0.0), 0.0)

    # --------------------------------------------------------------------- step
    def run(
        self, torque: np.ndarray, target: np.ndarray, dt: float, steps: int, active: np.ndarray | None = None
    ) -> None:
        """``steps`` physics steps of ``dt`` s with the same inputs (a zero-order hold).

        ``torque`` (M, N) float64: commanded motor torques, N m (saturated at each
        wheel's limit, times its motor gain); ``target`` (M, N) float64: the
        steering servos' targets, rad. ``active`` (M,) bool: vehicles to advance
        (default all); the others get no force (they are at rest: freshly
        reset). Updates :attr:`body`.
        """
        active = self._all if active is None else active
        io = self.io
        arrays = (self.wheel, self.caster, self.wheel_state, self.vehicle, self.scratch, self.body)
        if io.compiled:
            ok = K.physics_period(
                io.handles, io.get_count, io.set_count, io.state, io.out, self.record, active,
                torque, target, *arrays, dt, steps,
            )  # fmt: skip
            if not ok:
                raise RuntimeError(
                    "a Pymunk batch buffer was reallocated: the space holds more bodies than expected"
                )
            return
        h = io.handles
        for _ in range(steps):
            io.read()
            K.substep_batch(
                io.state, h[K.H_STATE_STRIDE], h[K.H_ANGLE], h[K.H_VELOCITY], h[K.H_ANGULAR_VELOCITY],
                self.record, active, torque, target, *arrays[:5], dt,
                io.out, h[K.H_FORCE_STRIDE], h[K.H_FORCE], h[K.H_TORQUE],
            )  # fmt: skip
            io.write_and_step(dt)
        io.read()
        K.body_states(io.state, h, self.record, self.vehicle, self.body)
        self.body["time"] += np.where(active, steps * dt, 0.0)
