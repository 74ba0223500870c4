"""The whole state of a simulation: captured, restored and branched from (Brax's ``State``,
MuJoCo's ``mj_getState`` / ``mj_setState``).

Everything the next step reads is in one frozen record:

* :class:`FleetState` (the physics, :class:`~hermies_env.fleet.Fleet`): its structured
  arrays (wheel and caster parameters and states, the Newton solve's carried values such
  as the last step's steering angles, the chassis' reported state with the lagged joint
  force), the vehicle specs, every Pymunk body's state (position, angle, velocity,
  angular velocity, force, torque, mass, moment), the impulse every Chipmunk constraint
  accumulated over the last step (the solver's warm start, :func:`constraint_impulse`),
  and each space's last time step (which scales that warm start) and time stamp;
* :class:`SimulationState` (a :class:`~hermies_env.simulation.Simulation`): every numpy
  array it holds (episode, readings, commands, Motor Driver and sensor state, plans,
  history, observations, info rows: found generically, whatever their names), its
  generators, its plans, its fleet's state, and its scalar settings (checked on restore);
* :class:`EnvState` (an env, single or vector): the simulation's state and, per vehicle,
  its episode (the env's generator, vehicle and plan), plus the vector env's flags.

A state is restored with ``set_state`` on an env built with the same arguments (or on the
one it came from) and continues exactly as the original would; it is never modified by a
restore, so it can be restored any number of times. Restoring into an incompatible env or
simulation raises ``ValueError`` naming what differs. ``pickle`` and ``copy.deepcopy`` of
a :class:`~hermies_env.fleet.Fleet` go through :class:`FleetState` too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pymunk

if TYPE_CHECKING:
    from hermies_env.fleet import Fleet
    from hermies_env.simulation import Simulation
    from hermies_env.tasks import Plan
    from hermies_env.vehicle import VehicleSpec

__all__ = [
    "BODY_STATE",
    "EnvState",
    "EpisodeState",
    "FleetState",
    "SimulationState",
    "constraint_impulse",
    "impulse_pointer",
    "set_constraint_impulse",
]

#: One Pymunk body's state (what Chipmunk integrates and what it is integrated with).
BODY_STATE = np.dtype(
    [
        ("position", np.float64, (2,)),  # m
        ("angle", np.float64),  # rad
        ("velocity", np.float64, (2,)),  # m/s
        ("angular_velocity", np.float64),  # rad/s
        ("force", np.float64, (2,)),  # N
        ("torque", np.float64),  # N m
        ("mass", np.float64),  # kg (inf: kinematic)
        ("moment", np.float64),  # kg m^2
    ]
)

# --- Chipmunk's accumulated constraint impulses ----------------------------------------
# Chipmunk warm-starts its solver from the impulse each constraint accumulated over the last
# step (``jAcc``), which Pymunk reads (``Constraint.impulse``, its length) but does not write, and
# does not pickle. The structs are opaque to Pymunk's cffi declarations, so ``jAcc`` is reached
# at its byte offset in Chipmunk 7's struct layouts (``chipmunk_structs.h``: the base
# ``cpConstraint`` is 104 bytes on 64-bit builds), checked against ``cpConstraintGetImpulse`` on
# a stepped probe before first use (:func:`_check_layouts`).
#: constraint class: (byte offset of ``jAcc``, number of doubles)
_IMPULSE_LAYOUT: dict[type, tuple[int, int]] = {
    pymunk.PivotJoint: (200, 2),  # anchorA, anchorB, r1, r2 (cpVect), k (cpMat2x2), then jAcc
    pymunk.GrooveJoint: (256, 2),  # grv_n, grv_a, grv_b, anchorB, grv_tn, clamp, r1, r2, k, jAcc
    pymunk.SimpleMotor: (120, 1),  # rate, iSum, jAcc
}
_checked: list[bool] = []


def impulse_pointer(constraint: pymunk.Constraint) -> tuple[Any, int]:
    """(a ``double *`` to ``constraint``'s accumulated impulse in Chipmunk's struct, its number
    of doubles), valid while the constraint lives; ``ValueError`` for an unsupported class."""
    from pymunk._chipmunk import ffi

    layout = _IMPULSE_LAYOUT.get(type(constraint))
    if layout is None:
        names = sorted(t.__name__ for t in _IMPULSE_LAYOUT)
        raise ValueError(
            f"constraint must be one of {names} to save its state, got {type(constraint).__name__}"
        )
    if not _checked:
        _check_layouts()
    offset, size = layout
    return ffi.cast("double *", ffi.cast("char *", constraint._constraint) + offset), size


def constraint_impulse(constraint: pymunk.Constraint) -> np.ndarray:
    """(2,) the impulse Chipmunk accumulated on ``constraint`` over its last step (``jAcc``; a
    motor's is a scalar, in slot 0), N s."""
    ptr, size = impulse_pointer(constraint)
    out = np.zeros(2)
    for i in range(size):
        out[i] = ptr[i]
    return out


def set_constraint_impulse(constraint: pymunk.Constraint, impulse: np.ndarray) -> None:
    """Make ``impulse`` (as :func:`constraint_impulse` returns it) ``constraint``'s accumulated
    impulse: the next step warm-starts from it."""
    ptr, size = impulse_pointer(constraint)
    for i in range(size):
        ptr[i] = float(impulse[i])


def _check_layouts() -> None:
    """Step a probe of every supported constraint and compare the impulse at the assumed offset
    with Chipmunk's own ``cpConstraintGetImpulse``; ``RuntimeError`` if this Pymunk build lays
    its structs out otherwise."""
    from pymunk._chipmunk import ffi, lib

    space = pymunk.Space()
    space.gravity = (0.0, -10.0)
    a, b = pymunk.Body(1.0, 1.0), pymunk.Body(2.0, 3.0)
    b.position, b.velocity, a.angular_velocity = (1.0, 0.3), (0.2, 1.0), 0.7
    probes = (
        pymunk.PivotJoint(space.static_body, a, (0.0, 0.0), (0.0, 0.0)),
        pymunk.SimpleMotor(a, b, 0.3),
        pymunk.GrooveJoint(a, b, (-1.0, 0.0), (2.0, 0.0), (0.0, 0.0)),
    )
    space.add(a, b, *probes)
    space.step(0.01)
    for probe in probes:
        offset, size = _IMPULSE_LAYOUT[type(probe)]
        ptr = ffi.cast("double *", ffi.cast("char *", probe._constraint) + offset)
        read = math.sqrt(ptr[0] * ptr[0] + ptr[1] * ptr[1]) if size == 2 else abs(ptr[0])  # cpvlength
        if read == 0.0 or read != lib.cpConstraintGetImpulse(probe._constraint):
            raise RuntimeError(
                f"this Pymunk build ({pymunk.version}) does not lay out {type(probe).__name__} as Chipmunk 7 "
                "does: its solver state cannot be saved"
            )
    _checked.append(True)


def _frozen(a: np.ndarray) -> np.ndarray:
    # a copy into zeros: numpy copies structured records field by field, so a plain copy leaves
    # the aligned records' padding bytes as the allocator found them (and tobytes() differs)
    a = np.asarray(a)
    out = np.zeros_like(a)
    out[...] = a
    out.flags.writeable = False
    return out


# --- the fleet ---------------------------------------------------------------------
@dataclass(frozen=True)
class FleetState:
    """The physical state of a :class:`~hermies_env.fleet.Fleet` (read-only arrays).

    ``sizes``: (M, N, C). ``arrays``: copies of the fleet's :attr:`~hermies_env.fleet.Fleet.STATE_ARRAYS`.
    ``specs``: each vehicle's spec (``None``: never loaded). ``bodies``: (M, 1 + 2C)
    :data:`BODY_STATE` of each chassis, its forks, then its anchors. ``impulses``: per vehicle,
    (3C, 2) the accumulated impulse of each of its constraints in the order the fleet made them.
    ``time_steps``, ``stamps``: (M,) each space's last time step, s, and its step counter.

    Nothing else of Chipmunk's carries from one step to the next here: the spaces never put a
    body to sleep (their sleep time threshold is infinite), the bodies have no shapes (no
    contacts, no cached arbiters), a body's velocity bias is zero between steps, and every
    other value of a joint is recomputed before each solve.
    """

    sizes: tuple[int, int, int]
    arrays: Mapping[str, np.ndarray]
    specs: tuple[VehicleSpec | None, ...]
    bodies: np.ndarray
    impulses: tuple[np.ndarray, ...]
    time_steps: np.ndarray
    stamps: np.ndarray


def _fleet_bodies(fleet: Fleet, m: int) -> list[pymunk.Body]:
    return [fleet.bodies[m], *fleet.forks[m], *fleet.anchors[m]]


def capture_fleet(fleet: Fleet) -> FleetState:
    """The fleet's whole state (copies)."""
    from pymunk._chipmunk import lib

    m_all = fleet.num_vehicles
    bodies = np.zeros((m_all, 1 + 2 * fleet.n_casters), BODY_STATE)
    impulses = []
    for m in range(m_all):
        for r, b in enumerate(_fleet_bodies(fleet, m)):
            bodies[m, r] = (
                b.position,
                b.angle,
                b.velocity,
                b.angular_velocity,
                b.force,
                b.torque,
                b.mass,
                b.moment,
            )
        joints = [j for group in fleet.joints[m] for j in group]
        impulses.append(_frozen(np.array([constraint_impulse(j) for j in joints]).reshape(len(joints), 2)))
    return FleetState(
        sizes=(fleet.num_vehicles, fleet.n_wheels, fleet.n_casters),
        arrays={name: _frozen(getattr(fleet, name)) for name in fleet.STATE_ARRAYS},
        specs=tuple(fleet.specs),
        bodies=_frozen(bodies),
        impulses=tuple(impulses),
        time_steps=_frozen([lib.cpSpaceGetCurrentTimeStep(s._space) for s in fleet.spaces]),
        stamps=_frozen(np.array([lib.cpSpaceGetTimestamp(s._space) for s in fleet.spaces], dtype=np.int64)),
    )


def check_fleet(fleet: Fleet, state: FleetState) -> None:
    """``ValueError`` unless ``fleet`` has the sizes of the fleet of ``state``."""
    if not isinstance(state, FleetState):
        raise ValueError(f"state must be a FleetState, got {type(state).__name__}")
    sizes = (fleet.num_vehicles, fleet.n_wheels, fleet.n_casters)
    if sizes != state.sizes:
        raise ValueError(
            f"the fleet has (vehicles, wheels, casters) = {sizes}, the state {state.sizes}: incompatible envs"
        )


def restore_fleet(fleet: Fleet, state: FleetState) -> None:
    """Make ``fleet`` continue as the fleet ``state`` was captured from (:func:`check_fleet` first).

    A vehicle whose spec is not the state's is loaded with it first (its bodies' masses
    and its joints, new); then every array, body, joint impulse and space clock is set.
    """
    from pymunk._chipmunk import lib

    check_fleet(fleet, state)
    for m, spec in enumerate(state.specs):
        if spec is None:
            fleet.unload(m)
        elif fleet.specs[m] is not spec:
            fleet.load(m, spec)  # the vehicle's bodies' masses and its joints, new
    for name in fleet.STATE_ARRAYS:
        np.copyto(getattr(fleet, name), state.arrays[name])
    for m in range(fleet.num_vehicles):
        for b, s in zip(_fleet_bodies(fleet, m), state.bodies[m], strict=True):
            if b.body_type == pymunk.Body.DYNAMIC:
                b.mass, b.moment = float(s["mass"]), float(s["moment"])
            b.angle = float(s["angle"])
            b.position = tuple(s["position"].tolist())
            b.velocity = tuple(s["velocity"].tolist())
            b.angular_velocity = float(s["angular_velocity"])
            b.force = tuple(s["force"].tolist())
            b.torque = float(s["torque"])
        joints = [j for group in fleet.joints[m] for j in group]
        for j, impulse in zip(joints, state.impulses[m], strict=True):
            set_constraint_impulse(j, impulse)
        space = fleet.spaces[m]._space
        lib.cpSpaceSetCurrentTimeStep(space, float(state.time_steps[m]))
        lib.cpSpaceSetTimestamp(space, int(state.stamps[m]))


# --- the simulation ------------------------------------------------------------------
#: Types of an object's settings: its attributes compared (not restored) by a restore, with its
#: frozen dataclasses (the vehicle preset, the sensors, the randomisation, the reward weights).
_SETTING_TYPES = (bool, int, float, str, type(None))
#: Attributes that change with the episode (restored as :class:`EpisodeState`), or that record
#: how the env was made (Gymnasium's ``spec``), not settings.
_NOT_SETTINGS = ("_np_random_seed", "vehicle", "plan", "spec")


def _is_setting(name: str, value: Any) -> bool:
    if name in _NOT_SETTINGS:
        return False
    if isinstance(value, _SETTING_TYPES):
        return True
    params = getattr(type(value), "__dataclass_params__", None)
    return params is not None and params.frozen


def _parts(obj: Any) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, np.random.Generator]]:
    """``obj``'s scalar settings, numpy arrays and generators, found by type among its attributes."""
    settings, arrays, generators = {}, {}, {}
    for name, value in vars(obj).items():
        if isinstance(value, np.ndarray):
            arrays[name] = value
        elif isinstance(value, np.random.Generator):
            generators[name] = value
        elif _is_setting(name, value):
            settings[name] = value
    return settings, arrays, generators


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # records holding arrays
        return repr(a) == repr(b)


def _check_parts(what: str, obj: Any, settings: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
    """``ValueError`` naming the first setting or array of ``obj`` that differs from the state's.

    An array may differ in size beyond its first axis (the rows a simulation grows for
    longer plans) but not in dtype or dimensions.
    """
    here, here_arrays, _ = _parts(obj)
    for name in sorted(set(here) | set(settings)):
        a, b = here.get(name, "<missing>"), settings.get(name, "<missing>")
        if not _same(a, b):
            raise ValueError(
                f"the {what}'s {name} differs from the state's: {a!r} here, {b!r} there (incompatible envs)"
            )
    if set(here_arrays) != set(arrays):
        raise ValueError(f"the {what}'s arrays are {sorted(here_arrays)}, the state's {sorted(arrays)}")
    for name, value in arrays.items():
        a = here_arrays[name]
        if a.dtype != value.dtype or a.ndim != value.ndim or a.shape[:1] != value.shape[:1]:
            raise ValueError(
                f"the {what}'s {name} has shape {a.shape} and dtype {a.dtype}, the state's {value.shape} and "
                f"{value.dtype}: incompatible envs"
            )


def _restore_arrays(obj: Any, arrays: Mapping[str, np.ndarray]) -> None:
    """Copy ``arrays`` into ``obj``'s (in place, or as new arrays where the sizes differ)."""
    for name, value in arrays.items():
        a = getattr(obj, name)
        if a.shape == value.shape:
            np.copyto(a, value)
        else:
            setattr(obj, name, np.array(value))


@dataclass(frozen=True)
class SimulationState:
    """The state of a :class:`~hermies_env.simulation.Simulation`.

    ``settings``: its scalar attributes (sizes, periods, modes), which a restore requires to
    be equal. ``arrays``: read-only copies of every numpy array attribute (whatever its
    name). ``generators``: the bit-generator state of every ``numpy.random.Generator``
    attribute. ``plans``: the plans loaded. ``fleet``: the physics.
    """

    settings: Mapping[str, Any]
    arrays: Mapping[str, np.ndarray]
    generators: Mapping[str, dict]
    plans: tuple[Plan | None, ...]
    fleet: FleetState


def capture_simulation(sim: Simulation) -> SimulationState:
    """The simulation's whole state (copies)."""
    settings, arrays, generators = _parts(sim)
    return SimulationState(
        settings=settings,
        arrays={k: _frozen(v) for k, v in arrays.items()},
        generators={k: g.bit_generator.state for k, g in generators.items()},
        plans=tuple(sim.plans),
        fleet=capture_fleet(sim.fleet),
    )


def check_simulation(sim: Simulation, state: SimulationState) -> None:
    """``ValueError`` (naming the setting or array) unless ``sim`` is built like the simulation of ``state``."""
    if not isinstance(state, SimulationState):
        raise ValueError(f"state must be a SimulationState, got {type(state).__name__}")
    _check_parts("simulation", sim, state.settings, state.arrays)
    _, _, generators = _parts(sim)
    if set(generators) != set(state.generators):
        raise ValueError(
            f"the simulation's generators are {sorted(generators)}, the state's {sorted(state.generators)}"
        )
    check_fleet(sim.fleet, state.fleet)


def restore_simulation(sim: Simulation, state: SimulationState) -> None:
    """Make ``sim`` continue as the simulation ``state`` was captured from (checked first:
    :func:`check_simulation`)."""
    check_simulation(sim, state)
    _restore_arrays(sim, state.arrays)
    _, _, generators = _parts(sim)
    for name, g in state.generators.items():
        generators[name].bit_generator.state = g
    sim.plans[:] = state.plans
    restore_fleet(sim.fleet, state.fleet)


# --- the envs --------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeState:
    """One env's (or sub-env's) episode: its generator's state and seed, its vehicle and its plan."""

    rng: dict | None
    seed: int | None
    vehicle: VehicleSpec
    plan: Plan


@dataclass(frozen=True)
class EnvState:
    """The whole state of a :class:`~hermies_env.env.HermiesEnv` or a
    :class:`~hermies_env.vector.HermiesVectorEnv`, as their ``get_state`` returns it.

    ``kind``: the env's class name. ``settings``: its scalar attributes (rates, modes, sizes),
    compared on restore. ``arrays``: its own numpy arrays (the vector env's per-sub-env
    flags: finished, reset at least once). ``simulation``: the simulation's state.
    ``episodes``: one :class:`EpisodeState` per vehicle (one for a single env).
    """

    kind: str
    settings: Mapping[str, Any]
    arrays: Mapping[str, np.ndarray]
    simulation: SimulationState
    episodes: tuple[EpisodeState, ...]


def _episode_envs(env: Any) -> list[Any]:
    return list(env.envs) if hasattr(env, "envs") else [env]


def capture_env(env: Any) -> EnvState:
    """The whole state of a single env (not a vector env's sub-env) or of a vector env."""
    if getattr(env, "_shared", False):
        raise RuntimeError("this env is a vehicle of a vector env's simulation: get the vector env's state")
    settings, arrays, _ = _parts(env)
    episodes = []
    for e in _episode_envs(env):
        rng = e._np_random
        episodes.append(
            EpisodeState(
                None if rng is None else rng.bit_generator.state, e._np_random_seed, e.vehicle, e.plan
            )
        )
    return EnvState(
        kind=type(env).__name__,
        settings=settings,
        arrays={k: _frozen(v) for k, v in arrays.items()},
        simulation=capture_simulation(env.simulation),
        episodes=tuple(episodes),
    )


def restore_env(env: Any, state: EnvState) -> None:
    """Make ``env`` continue as the env ``state`` was captured from; ``ValueError`` naming what
    differs if ``env`` is not built like that one (nothing is changed then)."""
    if getattr(env, "_shared", False):
        raise RuntimeError("this env is a vehicle of a vector env's simulation: set the vector env's state")
    if not isinstance(state, EnvState):
        raise ValueError(f"state must be an EnvState (from get_state()), got {type(state).__name__}")
    if state.kind != type(env).__name__:
        raise ValueError(f"the state is of a {state.kind}, this env is a {type(env).__name__}")
    _check_parts("env", env, state.settings, state.arrays)
    check_simulation(env.simulation, state.simulation)
    _restore_arrays(env, state.arrays)
    restore_simulation(env.simulation, state.simulation)
    for e, episode in zip(_episode_envs(env), state.episodes, strict=True):
        _restore_episode(e, episode)


def _restore_episode(env: Any, state: EpisodeState) -> None:
    rng = None
    if state.rng is not None:
        rng = np.random.Generator(getattr(np.random, state.rng["bit_generator"])())
        rng.bit_generator.state = state.rng
    env._np_random, env._np_random_seed = rng, state.seed
    env.vehicle, env.plan = state.vehicle, state.plan
