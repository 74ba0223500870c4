"""``M`` vehicles, each in a Pymunk space of its own: their physical state as arrays with a leading ``M`` axis.

A :class:`Fleet` holds, for ``M`` vehicles of ``N`` drive wheels and ``C``
casters, the structured arrays of :mod:`hermies_env._kernels` (wheel and caster
parameters, wheel states, vehicle constants) and per vehicle a Pymunk space with
its chassis body, its casters' fork and anchor bodies and their joints (the
bodies carry no shapes; with ``implicit_casters`` the forks are kinematic bodies the
compiled step moves, and there are no joints). One control period of every vehicle is one compiled call
(:func:`~hermies_env._kernels.physics_period`) that, at each physics step, reads
every body's state through Pymunk's batched getter, runs the contact solve of
every vehicle, writes every body's force and torque through the batched setter
and steps each space (:class:`SpaceIO`). Its whole state, Chipmunk's joint
impulses included, saves and restores through :mod:`hermies_env.state` (also
what ``pickle`` and ``copy.deepcopy`` of a fleet use).

A single vehicle is the fleet of one (:class:`hermies_env.plant.VehiclePlant`).
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pymunk.batch as pb
from pymunk._chipmunk import lib as _chipmunk

from hermies_env import _kernels as K
from hermies_env.state import capture_fleet, impulse_pointer, restore_fleet
from hermies_env.vehicle import VehicleSpec

#: Speed below which the casters' and wheels' rolling resistance fades out
#: linearly (a smooth Coulomb law), m/s.
ROLLING_RESISTANCE_SPEED = 0.01

_BF = pb.BodyFields
_STATE_FIELDS = _BF.ANGLE | _BF.POSITION | _BF.VELOCITY | _BF.ANGULAR_VELOCITY
# written for every body: forces, and the state (written back, or set for the casters' anchors)
_FORCE_FIELDS = _BF.FORCE | _BF.TORQUE | _BF.ANGLE | _BF.POSITION | _BF.VELOCITY | _BF.ANGULAR_VELOCITY
#: Sequential-impulse iterations of Chipmunk's solver per step (the casters' joints), by default
#: (``Fleet(solver_iterations=...)``; :data:`hermies_env.config.CASTER_SOLVERS`).
SOLVER_ITERATIONS = 10
#: Half length of each caster's groove along its heading, m: far more than a contact moves in a step.
GROOVE_HALF_LENGTH = 1.0


def _rest(body, x: float, y: float, angle: float) -> None:
    """The Chipmunk body ``body`` (a ``cpBody *``) at rest at ``(x, y)``, ``angle``, with no force
    or torque: Pymunk's ``position``, ``angle``, ``velocity``, ``angular_velocity``, ``force`` and
    ``torque`` setters in that order, as the calls they make."""
    _chipmunk.cpBodySetPosition(body, (x, y))
    _chipmunk.cpBodySetAngle(body, angle)
    _chipmunk.cpBodySetVelocity(body, (0.0, 0.0))
    _chipmunk.cpBodySetAngularVelocity(body, 0.0)
    _chipmunk.cpBodySetForce(body, (0.0, 0.0))
    _chipmunk.cpBodySetTorque(body, 0.0)


#: How hard a caster's stick holds under the implicit caster solver (``Fleet(implicit_casters=True)``,
#: ``caster_solver="implicit"``), N s/m: within a physics step the stuck contact resists a sideways
#: velocity with this (a spring of this over ``dt``), so at every rate the held force follows within a
#: small fraction of the step and the stick tends to a rigid one as the step shrinks, as
#: Chipmunk's joints hold. A penalty, not a measured compliance (the README's convergence study).
CASTER_STICK = 1e7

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


def wheel_params(spec: VehicleSpec, i: int, load: float, transfer: tuple[float, float] = (0.0, 0.0)) -> tuple:
    """Drive wheel ``i`` of ``spec`` under its static normal ``load`` (N) as a
    ``WHEEL_PARAMS`` record: offsets from the centre of mass, the tyre's friction limit
    and anisotropy, the motor, the encoder, the Motor Driver's gains; its bore moment and its
    load ``transfer`` per m/s^2 of forward and leftward acceleration (N s^2/m)."""
    w = spec.wheels[i]
    gx, gy = spec.center_of_mass
    ratio = spec.tyre.lateral_stiffness_ratio
    grip = min(1.0, 1.0 / math.sqrt(ratio))
    return K.record(
        K.WHEEL_PARAMS,
        offset_x=w.position[0] - gx,
        offset_y=w.position[1] - gy,
        radius=w.rolling_radius,
        spin_inertia=w.spin_inertia,
        mu_n=spec.tyre.mu * load,
        rolling_torque=spec.tyre.rolling_resistance * load * w.rolling_radius,
        torque_limit=w.torque_limit,
        steering_offset=w.steering_offset,
        motor_gain=1.0 + w.motor_gain_error,
        normal_load=load,
        clicks_per_rad=w.encoder_clicks_per_rev / (2.0 * math.pi),
        metres_per_click=w.metres_per_click,
        kp=w.gains.kp,
        ki=w.gains.ki,
        kff=w.gains.kff,
        velocity_full_scale=w.gains.velocity_full_scale,
        rate_full_scale=w.gains.rate_full_scale,
        steering_scale=1.0 + w.steering_scale_error,
        contact_offset=w.contact_offset,
        steering_compliance=w.steering_compliance,
        pneumatic_trail=w.pneumatic_trail,
        no_load_speed=w.no_load_speed,
        lateral_scale=math.sqrt(ratio),
        grip=grip,
        mu=spec.tyre.mu,
        bore_moment=(2.0 / 3.0) * spec.tyre.mu * load * spec.tyre.bore_radius,
        # (s_ref / a)^2, a floored at 1 um so that it stays finite (the moment is then negligible)
        bore_rate_ref2=(spec.tyre.slip_velocity_ref / max(spec.tyre.bore_radius, 1e-6)) ** 2,
        transfer_x=transfer[0],
        transfer_y=transfer[1],
        carcass_stiffness=spec.tyre.carcass_stiffness(grip * spec.tyre.mu * load),
    )


class SpaceIO:
    """Every body's state out of, and every body's force into, the vehicles' Pymunk spaces, from
    compiled code.

    Each vehicle lives in a space of its own (its chassis, caster forks, anchors and
    joints), so vehicles never interact and Chipmunk solves each one's joints in the
    same order whatever the other vehicles do. Pymunk's batched accessors
    (``pymunk.batch``) walk a space's bodies in C and copy the requested fields into a
    float buffer, or back; here vehicle ``m``'s buffers are row ``m`` of :attr:`state`
    and :attr:`out` (numpy arrays of fixed size), and the compiled loop
    (:func:`~hermies_env._kernels.physics_period`) calls ``cpSpaceEachBody`` with
    Pymunk's batched iterator functions and ``cpSpaceStep`` itself, through the
    addresses in :attr:`handles` (shared: entry points and layouts, slots
    ``hermies_env._kernels.H_*``) and :attr:`pointers` (per vehicle: space and the two
    buffers' descriptors). Field offsets come from ``pymunk.batch.get_body_layout``,
    never hard-coded.

    Each buffer keeps spare room beyond its records: Pymunk's buffer grows (reallocates)
    when an append reaches its last two slots, which must never happen to an array it
    does not own; the compiled loop reports it if it did.

    ``compiled=False`` (or a Pymunk build without these entry points) does the same work
    through ``pymunk.batch``'s Python functions and ``Space.step`` (:meth:`read`,
    :meth:`write_and_step`).
    """

    def __init__(
        self, spaces: list[pymunk.Space], bodies_per_space: int, compiled: bool | None = None
    ) -> None:
        self.spaces = list(spaces)
        self.n_bodies = int(bodies_per_space)
        m = len(self.spaces)
        state = pb.get_body_layout(_STATE_FIELDS)
        force = pb.get_body_layout(_FORCE_FIELDS)
        spare = max(state.float_stride, force.float_stride, 4)
        self.state = np.zeros((m, self.n_bodies * state.float_stride + spare))
        self.out = np.zeros((m, self.n_bodies * force.float_stride + spare))
        h = np.zeros(K.N_HANDLES, dtype=np.int64)
        h[K.H_STATE_STRIDE] = state.float_stride
        h[K.H_ANGLE] = state[_BF.ANGLE][0]
        h[K.H_POSITION] = state[_BF.POSITION][0]
        h[K.H_VELOCITY] = state[_BF.VELOCITY][0]
        h[K.H_ANGULAR_VELOCITY] = state[_BF.ANGULAR_VELOCITY][0]
        h[K.H_FORCE_STRIDE] = force.float_stride
        h[K.H_FORCE] = force[_BF.FORCE][0]
        h[K.H_TORQUE] = force[_BF.TORQUE][0]
        h[K.H_OUT_ANGLE] = force[_BF.ANGLE][0]
        h[K.H_OUT_POSITION] = force[_BF.POSITION][0]
        h[K.H_OUT_VELOCITY] = force[_BF.VELOCITY][0]
        h[K.H_OUT_ANGULAR_VELOCITY] = force[_BF.ANGULAR_VELOCITY][0]
        h[K.H_GET_MAX] = self.state.shape[1]
        h[K.H_SET_MAX] = self.out.shape[1]
        self.handles = h
        self.pointers = np.zeros((m, K.N_POINTERS), dtype=np.int64)
        self.counts = np.zeros((m, 2, 4), dtype=np.int32)
        self._buffers: list[tuple[pb.Buffer, pb.Buffer]] = []
        self.compiled = self._link() if compiled is None or compiled else False
        if compiled and not self.compiled:
            raise RuntimeError("this Pymunk build does not expose the entry points of the compiled loop")
        if not self.compiled:
            for row in range(m):
                get, put = pb.Buffer(), pb.Buffer()
                put.set_float_buf(self.out[row])
                self._buffers.append((get, put))

    def _link(self) -> bool:
        """Fill in the C addresses; False when this Pymunk build does not have them."""
        try:
            from pymunk._chipmunk import ffi, lib
        except ImportError:
            return False

        def address(cdata) -> int:
            return int(ffi.cast("uintptr_t", cdata))

        m = len(self.spaces)
        try:
            if ffi.sizeof("pmFloatArray") != 16 or ffi.offsetof("pmFloatArray", "num") != 0:
                return False
            if ffi.offsetof("pmFloatArray", "max") != 4:
                return False
            entry = {name: address(ffi.addressof(lib, name)) for name in _ENTRY_POINTS}
            # per vehicle: [2 m] reads into state[m], [2 m + 1] writes from out[m]
            arrays = ffi.new("pmFloatArray[]", 2 * m)
            ints = ffi.new("pmIntArray[]", 2 * m)
            data = ffi.new("pmBatchedData[]", 2 * m)
        except (AttributeError, TypeError, ffi.error):
            return False
        for row in range(m):
            for k, (buf, fields) in enumerate(
                ((self.state[row], _STATE_FIELDS), (self.out[row], _FORCE_FIELDS))
            ):
                a = arrays[2 * row + k]
                a.arr = ffi.cast("cpFloat *", buf.ctypes.data)
                a.max = buf.size
                a.num = 0
                d = data[2 * row + k]
                d.fields = fields.value
                d.floatArray = ffi.addressof(arrays, 2 * row + k)
                d.intArray = ffi.addressof(ints, 2 * row + k)
            self.pointers[row, K.P_SPACE] = address(self.spaces[row]._space)
            self.pointers[row, K.P_GET_DATA] = address(ffi.addressof(data, 2 * row))
            self.pointers[row, K.P_SET_DATA] = address(ffi.addressof(data, 2 * row + 1))
        self._cdata = (arrays, ints, data)  # keep them alive
        # (num, max, arr) of every pmFloatArray, as int32 views: [row, read/write, field]
        self.counts = np.frombuffer(ffi.buffer(arrays), dtype=np.int32).reshape(m, 2, 4)
        h = self.handles
        h[K.H_EACH_BODY] = entry["cpSpaceEachBody"]
        h[K.H_SPACE_STEP] = entry["cpSpaceStep"]
        h[K.H_GET_FUNC] = entry["pmSpaceBodyGetIteratorFuncBatched"]
        h[K.H_SET_FUNC] = entry["pmSpaceBodySetIteratorFuncBatched"]
        return True

    def records(self, row: int, bodies: list[pymunk.Body]) -> np.ndarray:
        """The record index of each body in space ``row``'s iteration order."""
        ids = pb.Buffer()
        pb.get_space_bodies(self.spaces[row], _BF.BODY_ID, ids)
        order = np.frombuffer(ids.int_buf(), dtype=np.uintp)
        if order.size != self.n_bodies:
            raise RuntimeError(f"space {row} holds {order.size} bodies, expected {self.n_bodies}")
        where = {int(body_id): r for r, body_id in enumerate(order)}
        return np.array([where[b.id] for b in bodies], dtype=np.int64)

    # the same work as the compiled loop, from Python (compiled=False)
    def read(self, row: int) -> None:
        """Every body's state of space ``row`` into ``state[row]``."""
        get = self._buffers[row][0]
        get.clear()
        pb.get_space_bodies(self.spaces[row], _STATE_FIELDS, get)
        n = self.n_bodies * int(self.handles[K.H_STATE_STRIDE])
        self.state[row, :n] = np.frombuffer(get.float_buf(), dtype=np.float64)[:n]

    def write_and_step(self, row: int, dt: float) -> None:
        """Every body's force, torque and state of space ``row`` from ``out[row]``; step the space."""
        pb.set_space_bodies(self.spaces[row], _FORCE_FIELDS, self._buffers[row][1])
        self.spaces[row].step(dt)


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
    ``body``          (M,)    ``VEHICLE_STATE``: reference-point ``pose``, ``twist``, ``time``,
                              the lagged estimate of the casters' joint force
    ``scratch``       (M, N)  ``WHEEL_SCRATCH``: the Newton solve's values (the last steering
                              angle carries over to the next step)
    ``caster_state``  (M, C)  ``CASTER_STATE``: each caster's heading, swivel angle, rolling speed
    ================  ======  ==========================================================

    Pymunk: per vehicle a space (``spaces[m]``) with a chassis body (``bodies[m]``),
    per caster a fork body on a pivot joint at its swivel axis with a friction motor
    for the swivel bearing (``forks[m][j]``) and a kinematic anchor at its wheel's
    contact, held by a friction-limited groove joint along the fork's heading
    (``anchors[m][j]``): three constraints per caster, solved by Chipmunk at every
    physics step. A vehicle that is not advanced (:meth:`run`'s ``active``) is not
    stepped at all. ``swivel_slip`` (rad/s) picks the swivel bearing's friction: 0, Coulomb
    friction (the motor's largest torque, as v0); > 0, the regularised friction of
    :func:`hermies_env._kernels.swivel_torque` applied by the compiled step (the motor then
    holds nothing). ``solver_iterations`` and ``anchor_lead`` are how Chipmunk solves the
    casters' joints (:data:`hermies_env.config.CASTER_SOLVERS`: v0's 10 iterations and anchors at
    the step's start, or the resolved solver's).

    ``body`` and ``caster_state`` are current after every :meth:`run` and :meth:`reset`.
    Vehicle ``m`` is loaded with :meth:`load` (a spec) and put at rest with
    :meth:`reset`; :meth:`run` advances all (or the ``active``) vehicles.
    """

    #: The arrays that, with the Pymunk bodies and joints, make the fleet's state (:class:`hermies_env.state.FleetState`).
    STATE_ARRAYS = ("wheel", "wheel_state", "scratch", "caster", "vehicle", "body", "caster_state")

    def __init__(
        self,
        num_vehicles: int,
        n_wheels: int,
        n_casters: int,
        compiled_io: bool | None = None,
        swivel_slip: float = 0.0,
        solver_iterations: int = SOLVER_ITERATIONS,
        anchor_lead: float = 0.0,
        implicit_casters: bool = False,
    ) -> None:
        for name, value, least in (
            ("num_vehicles", num_vehicles, 1),
            ("n_wheels", n_wheels, 2),
            ("n_casters", n_casters, 0),
        ):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
        if not isinstance(swivel_slip, float | int) or not swivel_slip >= 0.0:
            raise ValueError(f"swivel_slip must be a number >= 0 rad/s, got {swivel_slip!r}")
        if (
            isinstance(solver_iterations, bool)
            or not isinstance(solver_iterations, int | np.integer)
            or solver_iterations < 1
        ):
            raise ValueError(f"solver_iterations must be an integer >= 1, got {solver_iterations!r}")
        if anchor_lead not in (0.0, 1.0):
            raise ValueError(
                f"anchor_lead must be 0 (the contact at the step's start) or 1 (when Chipmunk solves), got {anchor_lead!r}"
            )
        if not isinstance(implicit_casters, bool | np.bool_):
            raise ValueError(f"implicit_casters must be True or False, got {implicit_casters!r}")
        if implicit_casters and swivel_slip > 0.0:
            raise ValueError(
                f"implicit_casters takes the Coulomb swivel (swivel_slip 0), got swivel_slip {swivel_slip!r}"
            )
        #: True: the casters are massless forks solved in the contact step (no Chipmunk joints)
        self.implicit_casters = bool(implicit_casters)
        #: the swivel friction's slip speed, rad/s: 0 Coulomb (Chipmunk's motor), > 0 regularised
        self.swivel_slip = float(swivel_slip)
        #: Chipmunk's sequential-impulse iterations per physics step (the casters' joints)
        self.solver_iterations = int(solver_iterations)
        #: 1: each caster's contact anchor is placed where the contact is when Chipmunk solves; 0: v0's
        self.anchor_lead = float(anchor_lead)
        m, n, c = int(num_vehicles), int(n_wheels), int(n_casters)
        self.num_vehicles, self.n_wheels, self.n_casters = m, n, c
        self.wheel = np.zeros((m, n), K.WHEEL_PARAMS)
        self.wheel_state = np.zeros((m, n), K.WHEEL_STATE)
        self.scratch = np.zeros((m, n), K.WHEEL_SCRATCH)
        self.caster = np.zeros((m, c), K.CASTER_PARAMS)
        self.vehicle = np.zeros(m, K.VEHICLE_PARAMS)
        self.body = np.zeros(m, K.VEHICLE_STATE)
        self.caster_state = np.zeros((m, c), K.CASTER_STATE)
        #: (M, C) with the implicit casters, else (M, 0): their contact solve's values
        self.caster_scratch = np.zeros((m, c if self.implicit_casters else 0), K.CASTER_SCRATCH)
        self.specs: list[VehicleSpec | None] = [None] * m
        self._all = np.ones(m, dtype=bool)
        self._compiled_io = compiled_io
        self.spaces = [make_space() for _ in range(m)]
        self.bodies = [pymunk.Body(1.0, 1.0) for _ in range(m)]
        fork_type = pymunk.Body.KINEMATIC if self.implicit_casters else pymunk.Body.DYNAMIC
        self.forks = [[pymunk.Body(1.0, 1.0, body_type=fork_type) for _ in range(c)] for _ in range(m)]
        self.anchors = [[pymunk.Body(body_type=pymunk.Body.KINEMATIC) for _ in range(c)] for _ in range(m)]
        self.joints: list[list[tuple[pymunk.Constraint, ...]]] = [[] for _ in range(m)]
        # each joint's accumulated impulse where Chipmunk keeps it (hermies_env.state.impulse_pointer)
        self._impulses: list[list[tuple]] = [[] for _ in range(m)]
        for v in range(m):
            self.spaces[v].iterations = self.solver_iterations
            self.spaces[v].add(self.bodies[v], *self.forks[v], *self.anchors[v])
        self._connect()

    def _connect(self) -> None:
        self.io = SpaceIO(self.spaces, 1 + 2 * self.n_casters, self._compiled_io)
        #: (M, 1 + 2C): the record of each vehicle's chassis, forks and anchors in its space's buffers
        self.records = np.stack(
            [
                self.io.records(v, [self.bodies[v], *self.forks[v], *self.anchors[v]])
                for v in range(self.num_vehicles)
            ]
        )

    # pickling and copying go through the whole state (hermies_env.state): Pymunk's own pickling
    # drops the impulses Chipmunk's solver warm-starts from
    def __getstate__(self) -> dict:
        sizes = (self.num_vehicles, self.n_wheels, self.n_casters)
        return {
            "sizes": sizes,
            "compiled_io": self._compiled_io,
            "swivel_slip": self.swivel_slip,
            "solver_iterations": self.solver_iterations,
            "anchor_lead": self.anchor_lead,
            "implicit_casters": self.implicit_casters,
            "state": capture_fleet(self),
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(
            *state["sizes"], state["compiled_io"], state.get("swivel_slip", 0.0),
            state.get("solver_iterations", SOLVER_ITERATIONS), state.get("anchor_lead", 0.0),
            state.get("implicit_casters", False),
        )  # fmt: skip
        restore_fleet(self, state["state"])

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
        transfer = spec.load_transfer()
        for i in range(self.n_wheels):
            self.wheel[m, i] = wheel_params(spec, i, loads[i], (float(transfer[i, 0]), float(transfer[i, 1])))
        for j, c in enumerate(spec.casters):
            self.caster[m, j] = K.record(
                K.CASTER_PARAMS,
                offset_x=c.position[0] - gx,
                offset_y=c.position[1] - gy,
                drag=c.rolling_resistance * loads[self.n_wheels + j],
                normal_load=loads[self.n_wheels + j],
                trail=c.trail,
                swivel_friction=c.swivel_friction,
                swivel_slip=self.swivel_slip,
                anchor_lead=self.anchor_lead,
                mu_n=c.mu * loads[self.n_wheels + j],
                stick=CASTER_STICK,
            )
            if not self.implicit_casters:
                fork = self.forks[m][j]
                fork.mass = c.mass
                fork.moment = c.swivel_inertia
        mass, inertia = spec.mass, spec.yaw_inertia
        if self.implicit_casters:  # massless forks: their masses ride on the chassis at their swivel axes
            for c in spec.casters:
                mass += c.mass
                inertia += c.mass * ((c.position[0] - gx) ** 2 + (c.position[1] - gy) ** 2)
        self.vehicle[m] = K.record(
            K.VEHICLE_PARAMS,
            mass=mass,
            inertia=inertia,
            slip_ref2=spec.tyre.slip_velocity_ref**2,
            eps2=ROLLING_RESISTANCE_SPEED**2,
            steering_step=spec.steering.resolution,
            steering_rate=spec.steering.rate_limit,
            com_x=gx,
            com_y=gy,
            com_height=spec.com_height,
        )
        body = self.bodies[m]
        body.mass = mass
        body.moment = inertia
        self.specs[m] = spec
        self.reset(m)

    def unload(self, m: int) -> None:
        """Make vehicle ``m`` a slot without a vehicle (as before its first :meth:`load`): no joints."""
        self.specs[m] = None
        self._make_joints(m)

    def reset(
        self, m: int, pose: tuple[float, float, float] = (0.0, 0.0, 0.0), steering: np.ndarray | None = None
    ) -> None:
        """Put vehicle ``m`` at rest at ``pose`` (reference point x, y, yaw), servos at ``steering``."""
        x, y, yaw = (float(v) for v in pose)
        c, s = math.cos(yaw), math.sin(yaw)
        gx, gy = float(self.vehicle[m]["com_x"]), float(self.vehicle[m]["com_y"])
        # Chipmunk's setters themselves (what Pymunk's properties call), without the properties'
        # Python around each one: a reset sets about fifty of them
        _rest(self.bodies[m]._body, x + c * gx - s * gy, y + s * gx + c * gy, yaw)
        if self.n_casters:
            casters = self.caster[m]
            sxs, sys_ = (casters["offset_x"] + gx).tolist(), (casters["offset_y"] + gy).tolist()
            trails = casters["trail"].tolist()
            for j, (fork, anchor) in enumerate(zip(self.forks[m], self.anchors[m], strict=True)):
                sx, sy = sxs[j], sys_[j]  # forks trailing straight behind, at rest
                wx, wy = x + c * sx - s * sy, y + s * sx + c * sy
                _rest(fork._body, wx, wy, yaw)
                _chipmunk.cpBodySetPosition(anchor._body, (wx - trails[j] * c, wy - trails[j] * s))
            K.zero(self.caster_state[m])
            self.caster_state[m]["angle"] = yaw
        self._make_joints(m)
        K.zero(self.wheel_state[m])
        if steering is not None:
            self.wheel_state[m]["servo"] = steering
        w = self.wheel[m]
        K.zero(self.scratch[m])
        self.scratch[m]["steer"] = self.wheel_state[m]["servo"] * w["steering_scale"] + w["steering_offset"]
        self.body[m] = ((x, y, yaw), (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0))

    def _make_joints(self, m: int) -> None:
        """Vehicle ``m``'s caster joints as a new vehicle has them: a pivot at the swivel axis, the
        swivel bearing's friction (a motor at rate 0 with the friction torque as its largest), the
        friction-limited groove at the wheel's contact, each with no impulse to warm-start from
        (so a reset vehicle starts as a new one does).

        A vehicle that has its joints keeps them: their anchors and largest forces are set from
        its spec and their accumulated impulses zeroed, which is what new joints in the same
        order would be to Chipmunk (every other value of a joint is recomputed before each solve;
        ``tests/test_state.py``), at a fraction of the cost of making them."""
        space = self.spaces[m]
        spec = self.specs[m]
        if spec is None or self.implicit_casters or len(self.joints[m]) != len(spec.casters):
            space.remove(*(joint for joints in self.joints[m] for joint in joints))
            self.joints[m] = []
            self._impulses[m] = []
        if spec is None or self.implicit_casters:
            return
        chassis = self.bodies[m]
        made = bool(self.joints[m])
        for j, c in enumerate(spec.casters):
            fork, anchor = self.forks[m][j], self.anchors[m][j]
            row = self.caster[m, j]
            offset = (float(row["offset_x"]), float(row["offset_y"]))
            groove_ends = ((-c.trail - GROOVE_HALF_LENGTH, 0.0), (-c.trail + GROOVE_HALF_LENGTH, 0.0))
            if made:  # Chipmunk's setters, as Pymunk's properties call them
                pivot, swivel, groove = self.joints[m][j]
                _chipmunk.cpPivotJointSetAnchorA(pivot._constraint, offset)
                _chipmunk.cpGrooveJointSetGrooveA(groove._constraint, groove_ends[0])
                _chipmunk.cpGrooveJointSetGrooveB(groove._constraint, groove_ends[1])
                for impulse, size in self._impulses[m][j]:
                    for i in range(size):
                        impulse[i] = 0.0
            else:
                pivot = pymunk.PivotJoint(chassis, fork, offset, (0.0, 0.0))
                swivel = pymunk.SimpleMotor(chassis, fork, 0.0)
                groove = pymunk.GrooveJoint(fork, anchor, *groove_ends, (0.0, 0.0))
                groove.max_bias = 0.0  # the anchor is put back on the contact at every step
            # Coulomb friction: the motor's largest torque; regularised: a torque of caster_contacts
            _chipmunk.cpConstraintSetMaxForce(
                swivel._constraint, c.swivel_friction if row["swivel_slip"] == 0.0 else 0.0
            )
            _chipmunk.cpConstraintSetMaxForce(groove._constraint, c.mu * float(row["normal_load"]))
            if not made:
                # Chipmunk solves the joints in the order added. The resolved solver puts the groove first,
                # so that within one iteration the pivot and the swivel pass its impulse on to the chassis
                # (the light fork between them otherwise holds most of it back; v0: pivot first).
                space.add(*((groove, pivot, swivel) if self.anchor_lead else (pivot, swivel, groove)))
                self.joints[m].append((pivot, swivel, groove))
                self._impulses[m].append(tuple(impulse_pointer(joint) for joint in (pivot, swivel, groove)))

    # --------------------------------------------------------------------- step
    def run(
        self, torque: np.ndarray, target: np.ndarray, dt: float, steps: int, active: np.ndarray | None = None
    ) -> None:
        """``steps`` physics steps of ``dt`` s with the same inputs (a zero-order hold).

        ``torque`` (M, N) float64: commanded motor torques, N m (saturated at each
        wheel's limit, times its motor gain); ``target`` (M, N) float64: the
        steering servos' targets, rad. ``active`` (M,) bool: vehicles to advance
        (default all); the others' spaces are not stepped. Updates :attr:`body` and
        :attr:`caster_state`.
        """
        active = self._all if active is None else active
        io = self.io
        arrays = (self.wheel, self.caster, self.wheel_state, self.vehicle, self.scratch)
        if io.compiled:
            ok = K.physics_period(
                io.handles, io.pointers, io.counts, io.state, io.out, self.records, active,
                torque, target, *arrays, self.body, self.caster_state, self.caster_scratch, dt, steps,
            )  # fmt: skip
            if not ok:
                raise RuntimeError(
                    "a Pymunk batch buffer was reallocated: a space holds more bodies than expected"
                )
            return
        h = io.handles
        for m in np.flatnonzero(active).tolist():
            for _ in range(steps):
                io.read(m)
                K.substep_one(
                    m, io.state[m], h, self.records[m], torque, target, *arrays, self.body, self.caster_state,
                    self.caster_scratch, dt, io.out[m],
                )  # fmt: skip
                io.write_and_step(m, dt)
            io.read(m)
            K.body_state(
                m, io.state[m], h, self.records[m], self.vehicle, self.caster, self.body, self.caster_state
            )
        self.body["time"] += np.where(active, steps * dt, 0.0)
