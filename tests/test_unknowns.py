"""The unmeasured parameters (hermies_env.unknowns): validated ranges, defaults that reproduce
today's episodes bit for bit, and values that reach the vehicle on all three envs."""

import math

import gymnasium as gym
import numpy as np
import pymunk
import pytest

from hermies_env.randomization import Randomization
from hermies_env.unknowns import (
    UNKNOWNS,
    ShiftedRandomization,
    apply_unknowns,
    check_values,
    default_values,
    unknown_env_kwargs,
)
from hermies_env.vehicle import HERMIES_III

ENVS = ("HermiesRotate-v0", "HermiesTranslate-v0", "HermiesRandom-v0")


def run(env_id, steps=150, seed=3, **kwargs):
    """Pose history and observations of ``steps`` steps of a fixed torque pattern."""
    env = gym.make(f"hermies_env:{env_id}", **kwargs)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(steps):
        a = np.full(env.action_space.shape, 0.4 if k < steps // 2 else -0.3, dtype=np.float32)
        a[1::2] *= 0.8
        obs, *_ = env.step(a)
        out.append(obs)
    return env.unwrapped.history.copy(), np.array(out), env.unwrapped.vehicle


def test_the_table_is_consistent():
    assert UNKNOWNS, "no unknowns"
    for name, u in UNKNOWNS.items():
        assert u.name == name
        assert u.low < u.high and u.low <= u.default <= u.high
        assert u.source and u.doc and u.unit
    # the defaults are the default preset's values: applying them changes nothing
    assert apply_unknowns(HERMIES_III, default_values()) == HERMIES_III
    assert UNKNOWNS["caster_swivel_friction"].default == HERMIES_III.casters[0].swivel_friction
    assert UNKNOWNS["kp"].default == HERMIES_III.wheels[0].gains.kp
    assert UNKNOWNS["toe_1"].default == HERMIES_III.wheels[0].steering_offset


@pytest.mark.parametrize(
    "values, match",
    [
        ({"caster_trail": 0.2}, r"caster_trail must lie in \[0.03, 0.08\] m, got 0.2"),
        ({"kp": -1.0}, r"kp must lie in \[200.0, 6000.0\]"),
        ({"ki": math.nan}, "ki must lie in"),
        ({"ki": "1"}, "ki must be a number"),
        ({"ki": True}, "ki must be a number"),
        ({"bogus": 1.0}, "unknown parameter 'bogus'"),
    ],
)
def test_bad_values_are_refused_by_name(values, match):
    with pytest.raises(ValueError, match=match):
        check_values(values)
    with pytest.raises(ValueError, match=match):
        unknown_env_kwargs(values)


def test_each_value_reaches_its_field():
    mid = {name: 0.5 * (u.low + u.high) for name, u in UNKNOWNS.items()}
    spec = apply_unknowns("hermies_iii", mid)
    assert all(c.swivel_friction == mid["caster_swivel_friction"] for c in spec.casters)
    assert all(c.rolling_resistance == mid["caster_rolling_resistance"] for c in spec.casters)
    assert all(c.trail == mid["caster_trail"] for c in spec.casters)
    assert all(c.support_stiffness == mid["caster_support_stiffness"] for c in spec.casters)
    assert [w.steering_offset for w in spec.wheels] == [mid["toe_1"], mid["toe_2"]]
    for g in ("kp", "ki", "kff"):
        assert all(getattr(w.gains, g) == mid[g] for w in spec.wheels)
    assert all(w.torque_limit == mid["torque_limit"] for w in spec.wheels)
    assert all(w.no_load_speed == pytest.approx(1.0 / mid["motor_speed_droop"]) for w in spec.wheels)
    # the support stiffness moves the static load split toward the drive wheels
    assert spec.wheel_loads.sum() < HERMIES_III.wheel_loads.sum()  # 0.3 > 0.25: casters carry more
    assert math.isinf(apply_unknowns(spec, {"motor_speed_droop": 0.0}).wheels[0].no_load_speed)


@pytest.mark.parametrize("env_id", ENVS)
def test_defaults_reproduce_todays_episode_bit_for_bit(env_id):
    pose, obs, _ = run(env_id)
    pose2, obs2, _ = run(env_id, **unknown_env_kwargs(default_values(), env_id=env_id))
    np.testing.assert_array_equal(pose, pose2)
    np.testing.assert_array_equal(obs, obs2)


@pytest.mark.parametrize("env_id", ENVS)
def test_a_value_changes_the_episode(env_id):
    pose, _, _ = run(env_id)
    pose2, _, vehicle = run(env_id, **unknown_env_kwargs({"kp": 600.0, "caster_trail": 0.07}, env_id=env_id))
    assert vehicle.wheels[0].gains.kp == 600.0 and vehicle.casters[0].trail == 0.07
    assert np.abs(pose - pose2).max() > 1e-4


def test_toe_shifts_the_random_envs_draw():
    """On HermiesRandom the toe composes with the randomisation: every draw moves by value - default."""
    d1 = UNKNOWNS["toe_1"].default
    kwargs = unknown_env_kwargs({"toe_1": d1 + 0.01, "caster_trail": 0.04}, env_id="HermiesRandom-v0")
    assert isinstance(kwargs["randomization"], ShiftedRandomization)
    assert kwargs["vehicle"].casters[0].trail == 0.04
    rng = np.random.default_rng(5)
    plain = Randomization().sample_vehicle(kwargs["vehicle"], np.random.default_rng(5))
    shifted = kwargs["randomization"].sample_vehicle(kwargs["vehicle"], rng)
    assert shifted.wheels[0].steering_offset == pytest.approx(plain.wheels[0].steering_offset + 0.01)
    assert shifted.wheels[1].steering_offset == plain.wheels[1].steering_offset
    assert shifted.tyre.mu == plain.tyre.mu and shifted.payload == plain.payload
    # on a fixed-task env the toe is the wheel's offset itself
    fixed = unknown_env_kwargs({"toe_1": 0.01}, env_id="HermiesRotate-v0")
    assert "randomization" not in fixed and fixed["vehicle"].wheels[0].steering_offset == 0.01


# ------------------------------------------------------------------ the new force terms
from dataclasses import replace  # noqa: E402

from hypothesis import Phase, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hermies_env import _kernels as K  # noqa: E402
from hermies_env.config import CASTER_SOLVERS, RESOLVED_SOLVER_ITERATIONS  # noqa: E402
from hermies_env.fleet import Fleet  # noqa: E402
from hermies_env.plant import VehiclePlant  # noqa: E402
from hermies_env.vehicle import FOUR_WHEEL  # noqa: E402

TANGENT = np.zeros(2)  # HERMIES-III's wheels (on the y axis) roll along the tangent of a turn in place


def coast_in_place(spec, seconds=1.0, dt=0.01, w0=0.3):
    """Spin the chassis at ``w0`` rad/s about the axle's middle, wheels steered for it, no torque."""
    plant = VehiclePlant(spec)
    plant.reset(steering=TANGENT)
    plant.body.angular_velocity = w0
    ts = [0.0] * spec.n_wheels
    rates, bores = [], []
    for _ in range(round(seconds / dt)):
        plant.step(np.array(ts), TANGENT, dt)
        rates.append(plant.twist[2])
        bores.append(plant.ws["bore"].copy())
    return np.array(rates), np.array(bores)


def test_the_bore_moment_opposes_a_pure_rotation():
    base = replace(HERMIES_III, casters=())
    base = replace(
        base,
        chassis=replace(base.chassis, center=(0.0, 0.0)),
        payload=replace(base.payload, offset=(0.0, 0.0)),
    )
    base = base.with_wheels(steering_offset=0.0)
    off, bore_off = coast_in_place(base)
    on, bore_on = coast_in_place(apply_unknowns(base, {"bore_radius": 0.015}))
    assert np.all(bore_off == 0.0)
    assert np.all(on < off) and on[50] < 0.9 * off[50]  # the rotation slows faster
    w = on > 1e-3
    assert np.all(bore_on[w] < 0.0)  # against the yaw rate
    # at most the patch's Coulomb moment (2/3) mu N a
    limit = (2.0 / 3.0) * base.tyre.mu * base.wheel_loads * 0.015
    assert np.all(np.abs(bore_on) <= limit * (1 + 1e-12))
    assert np.abs(bore_on).max() > 0.3 * limit.min()


def drive(spec, torque, steps=150, dt=0.01, steer=None):
    plant = VehiclePlant(spec)
    target = np.zeros(spec.n_wheels) if steer is None else steer
    loads, limits = [], []
    for _ in range(steps):
        plant.step(np.full(spec.n_wheels, torque), target, dt)
        loads.append(plant.support_loads)
        limits.append(plant.step_friction_limit)
    return plant, np.array(loads), np.array(limits)


def test_load_transfer_moves_load_backward_under_forward_acceleration():
    """FOUR_WHEEL (wheels at x = +-0.6 m) accelerating forward: the rear wheels gain what the front ones
    lose, the total stays the weight, and each tyre's friction limit follows its load."""
    spec = replace(FOUR_WHEEL, com_height=0.6)
    plant, loads, limits = drive(spec, 150.0, steps=60)
    static = spec.normal_loads_all()
    ax = plant.fleet.body[0]["accel"][0]
    assert ax > 0.5
    np.testing.assert_allclose(loads.sum(axis=1), spec.mass * 9.81, rtol=1e-12)
    front, rear = loads[-1, :2] - static[:2], loads[-1, 2:] - static[2:]
    assert np.all(front < 0) and np.all(rear > 0)
    # the moment balance: sum dN x = -m h a_x
    dn = loads[-1] - static
    assert dn @ spec.wheel_positions[:, 0] == pytest.approx(-spec.mass * 0.6 * ax, rel=1e-9)
    np.testing.assert_allclose(
        limits[-1], spec.tyre.mu * loads[-2], rtol=1e-9
    )  # the last step used the load before
    # off: every support keeps its static load, bit for bit
    _, loads0, limits0 = drive(FOUR_WHEEL, 150.0, steps=60)
    assert np.array_equal(loads0[-1], FOUR_WHEEL.normal_loads_all())
    assert np.array_equal(limits0[-1], FOUR_WHEEL.tyre.mu * FOUR_WHEEL.wheel_loads)


def test_load_transfer_with_casters_conserves_the_weight():
    spec = apply_unknowns(HERMIES_III, {"com_height": 0.7})
    _, loads, _ = drive(spec, 200.0, steps=80)
    np.testing.assert_allclose(loads.sum(axis=1), spec.mass * 9.81, rtol=1e-12)
    dn = loads[40] - spec.normal_loads_all()
    casters_x = np.array([c.position[0] for c in spec.casters])
    assert np.all(dn[2:][casters_x < 0] > 0) and np.all(dn[2:][casters_x > 0] < 0)


def kinetic_energy(plant):
    """Chassis, caster forks and drive-wheel spins, J (the implicit casters' forks are massless:
    their masses ride on the chassis)."""
    e = 0.0
    for b in [plant.body, *plant.fleet.forks[plant.index]]:
        if b.body_type == pymunk.Body.DYNAMIC:
            e += 0.5 * b.mass * b.velocity.dot(b.velocity) + 0.5 * b.moment * b.angular_velocity**2
    spin_inertia = np.array([w.spin_inertia for w in plant.spec.wheels])
    return e + float(0.5 * spin_inertia @ plant.ws["spin"] ** 2)


def carcass_energy(plant):
    """What the relaxing tyres' carcasses and the implicit casters' sticks hold, ``k |q|^2 / 2``
    summed, J."""
    k = plant.fleet.wheel[plant.index]["carcass_stiffness"]
    ws = plant.ws
    held = plant.fleet.caster_state[plant.index]["held_force"]
    stick = plant.fleet.caster[plant.index]["stick"] / 0.01  # its stiffness at the test's 10 ms step
    return float(
        0.5 * k @ (ws["deflection_x"] ** 2 + ws["deflection_y"] ** 2) + np.sum(0.5 * held**2 / stick)
    )


def unit_strategy():
    return st.fixed_dictionaries({name: st.floats(0.0, 1.0) for name in UNKNOWNS})


@settings(max_examples=20, deadline=None, phases=(Phase.explicit, Phase.reuse, Phase.generate))
@example(
    u={
        **{name: 0.5 for name in UNKNOWNS},
        "caster_swivel_friction": 0.0,
        "bore_radius": 1.0,
        "com_height": 1.0,
    },
    torque=[0.8, -0.3],
    steer=[0.4, -0.2],
    mu=0.5,
    solver="resolved",
)
@example(
    u={**{name: 0.5 for name in UNKNOWNS}, "bore_radius": 1.0, "com_height": 1.0},
    torque=[0.8, -0.3],
    steer=[0.4, -0.2],
    mu=0.5,
    solver="implicit",
)
@given(
    u=unit_strategy(),
    torque=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
    steer=st.lists(st.floats(-1.2, 1.2), min_size=2, max_size=2),
    mu=st.floats(0.15, 1.0),
    solver=st.sampled_from(CASTER_SOLVERS),
)
def test_every_unknown_in_its_range_keeps_the_friction_limit_and_the_energy_balance(
    u, torque, steer, mu, solver
):
    """All unknowns drawn from their ranges, with every caster solver (v0's, the resolved one or the
    implicit one, ``hermies_env.config.CASTER_SOLVERS``): no tyre force above mu N of its step's
    load at any step of a drive with a hard reversal; and coasting (zero torque, steering held)
    never gains energy (the bodies' kinetic energy and what the relaxing tyres' carcasses and the
    implicit casters' sticks hold)."""
    values = {n: UNKNOWNS[n].low + f * (UNKNOWNS[n].high - UNKNOWNS[n].low) for n, f in u.items()}
    spec = apply_unknowns(HERMIES_III, values)
    spec = replace(spec, tyre=replace(spec.tyre, mu=mu))
    kwargs = {
        "v0": {},
        "resolved": {"solver_iterations": RESOLVED_SOLVER_ITERATIONS, "anchor_lead": 1.0},
        "implicit": {"implicit_casters": True},
    }[solver]
    fleet = Fleet(1, spec.n_wheels, len(spec.casters), **kwargs)
    plant = VehiclePlant(spec, fleet=fleet)
    tau = np.array(torque) * spec.wheels[0].torque_limit
    target = np.array(steer)
    loads = plant.support_loads[:2]
    for k in range(200):
        plant.step(tau if k < 100 else -tau, target, 0.01)
        f = np.hypot(*plant.contact.force.T)
        assert np.all(f <= plant.step_friction_limit * (1 + 1e-9))
        # the step's limit is mu times the load of the acceleration before it (a wheel keeps 0.1 %)
        np.testing.assert_allclose(
            plant.step_friction_limit, mu * np.maximum(loads, 1e-3 * plant.wheel_loads), rtol=1e-9
        )
        loads = plant.support_loads[:2]
    energy = [kinetic_energy(plant) + carcass_energy(plant)]
    for _ in range(150):
        plant.step(np.zeros(2), target, 0.01)
        energy.append(kinetic_energy(plant) + carcass_energy(plant))
    gained = np.diff(energy)
    # Chipmunk's swivel friction is a motor constraint whose impulse is capped at T_f dt per step;
    # as a fork sticks, the solver's warm-started impulse can hand a fork near rest relative to the
    # chassis at most (T_f dt)^2 / (2 I_fork) (seen: up to 2.4 % of that, 1.5 % of a near-rest
    # vehicle's energy); with the swivels frictionless every coasting step loses energy, the new
    # terms (bore moment, load transfer, the carcass) included
    # (the implicit casters have no fork to kick, and their step is one convex minimisation: passive
    # up to where Newton stops, a velocity step of 1e-11 m/s, seen: 7e-11 of the energy)
    swivel_kick = sum(
        (values["caster_swivel_friction"] * 0.01) ** 2 / (2.0 * fork.moment)
        for fork in plant.fleet.forks[plant.index]
    )
    if solver == "implicit":
        slack = 1e-9 * energy[0]
    else:
        slack = 1e-3 * energy[0] + swivel_kick if values["caster_swivel_friction"] > 0.0 else 0.0
    assert np.all(gained <= slack + 1e-12), (gained.max(), energy[0], swivel_kick, values)


def test_relaxation_is_a_first_order_lag_of_time_constant_sigma_over_v():
    """A step of lateral rim slip (small: the law's linear part) from an undeflected carcass: the
    force builds up as backward Euler's first-order lag of time constant ``relaxation_length /
    relaxation_speed`` and settles on the slip law's own force."""
    tyre = replace(HERMIES_III.tyre, relaxation_length=0.05)
    limit, s_ref, dt = 2400.0, tyre.slip_velocity_ref, 1e-3
    k = tyre.carcass_stiffness(limit)
    tau = tyre.relaxation_length / tyre.relaxation_speed
    slip = 0.01 * s_ref
    qx = qy = 0.0
    forces = []
    for _ in range(2000):
        fx, fy, *_, qx, qy, _ = K.carcass_force_and_stiffness(limit, s_ref**2, k, dt, qx, qy, 0.0, slip)
        forces.append(fy)
        assert math.isclose(math.hypot(fx, fy), k * math.hypot(qx, qy), rel_tol=1e-12)
    steady = K.tyre_force(limit, s_ref**2, 0.0, slip)[1]
    n = np.arange(1, 2001)
    np.testing.assert_allclose(np.array(forces) / steady, 1.0 - (1.0 + dt / tau) ** -n, rtol=1e-3, atol=1e-4)
    assert math.isclose(forces[-1], steady, rel_tol=1e-6)


def test_relaxation_keeps_the_steady_force_and_its_stiffness_is_the_forces_jacobian():
    """The carcass's Jacobian (what the implicit solve uses) is the finite difference of its force,
    at small and saturated slips; and a torque step from rest settles on the same traction with or
    without relaxation."""
    limit, sr2, k, dt = 2400.0, 1e-4, 2.0e6, 0.01
    for qx, qy, sx, sl in [(0.0, 0.0, 0.002, -0.001), (1e-4, -3e-4, 0.3, 0.1), (-1e-3, 5e-4, -2.0, 0.5)]:
        f = K.carcass_force_and_stiffness(limit, sr2, k, dt, qx, qy, sx, sl)
        h = 1e-7 * (1.0 + abs(sx) + abs(sl))
        fxp = K.carcass_force_and_stiffness(limit, sr2, k, dt, qx, qy, sx + h, sl)
        fxm = K.carcass_force_and_stiffness(limit, sr2, k, dt, qx, qy, sx - h, sl)
        flp = K.carcass_force_and_stiffness(limit, sr2, k, dt, qx, qy, sx, sl + h)
        flm = K.carcass_force_and_stiffness(limit, sr2, k, dt, qx, qy, sx, sl - h)
        kxx, kxy, kyy = f[2], f[3], f[4]
        np.testing.assert_allclose(
            [kxx, kxy], [(fxp[0] - fxm[0]) / (2 * h), (fxp[1] - fxm[1]) / (2 * h)], rtol=1e-5, atol=1e-3
        )
        np.testing.assert_allclose(
            [kxy, kyy], [(flp[0] - flm[0]) / (2 * h), (flp[1] - flm[1]) / (2 * h)], rtol=1e-5, atol=1e-3
        )
        # the potential's gradient is -dt F (its finite difference)
        np.testing.assert_allclose((fxp[7] - fxm[7]) / (2 * h), -dt * f[0], rtol=1e-5, atol=1e-6)
        assert math.hypot(f[0], f[1]) < limit
    forces = {}
    for sigma in (0.0, 0.05, 0.1):
        plant = VehiclePlant(apply_unknowns(HERMIES_III, {"relaxation_length": sigma}))
        for _ in range(300):
            plant.step(np.array([60.0, 60.0]), np.zeros(2), 0.01)
        forces[sigma] = plant.contact.force[:, 0].sum()
    np.testing.assert_allclose([forces[0.05], forces[0.1]], forces[0.0], rtol=0.02)
