"""Physical invariants of the plant: friction circle, slip, kinematics, convergence in dt."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hermies_env.plant import VehiclePlant
from hermies_env.vehicle import FOUR_WHEEL, HERMIES_III, Tyre

DT = 1e-3


def ideal(spec):
    """No steering offsets or radius errors: kinematically perfect wheels."""
    return spec.with_wheels(steering_offset=0.0, radius_error=0.0, motor_gain_error=0.0)


@settings(max_examples=25, deadline=None)
@given(
    torque=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
    steer=st.lists(st.floats(-1.5, 1.5), min_size=2, max_size=2),
    mu=st.floats(0.05, 1.2),
)
def test_friction_circle_never_exceeded(torque, steer, mu):
    spec = dataclasses.replace(HERMIES_III, tyre=dataclasses.replace(HERMIES_III.tyre, mu=mu))
    plant = VehiclePlant(spec)
    tau = np.array(torque) * spec.wheels[0].torque_limit
    target = np.array(steer)
    for k in range(400):
        if k == 200:
            tau = -tau  # reverse hard: transients
        plant.step(tau, target, DT)
        f = np.hypot(*plant.contact.force.T)
        assert np.all(f < mu * plant.wheel_loads)
        assert np.all(plant.friction_utilization() < 1.0)
    assert np.all(plant.peak_utilization < 1.0)


def drive_straight(spec, torque, seconds, dt=DT):
    plant = VehiclePlant(spec)
    tau = np.full(spec.n_wheels, torque)
    zero = np.zeros(spec.n_wheels)
    x0 = plant.pose[0]
    for _ in range(round(seconds / dt)):
        plant.step(tau, zero, dt)
    return plant, plant.pose[0] - x0


def test_below_the_limit_slip_is_negligible():
    spec = ideal(HERMIES_III)
    plant, travelled = drive_straight(spec, 40.0, 3.0)
    enc = plant.encoder_distance
    # nominal radius = true radius here: the encoder agrees with the ground travel up to
    # the tyre's compliance (about 200 N of traction per wheel: s = F s_ref / (mu N) ~ 2 mm/s)
    assert travelled > 0.5
    np.testing.assert_allclose(enc, travelled, rtol=6e-3)
    assert np.abs(plant.contact.slip).max() < 3e-3
    assert plant.friction_utilization().max() < 0.1


def test_torque_beyond_the_friction_limit_spins_the_wheel():
    slippery = dataclasses.replace(HERMIES_III, tyre=Tyre(mu=0.05))
    spec = ideal(slippery)
    limit_force = 0.05 * spec.wheel_loads.mean()
    torque = 3.0 * limit_force * spec.wheels[0].radius
    assert torque < spec.wheels[0].torque_limit
    plant, travelled = drive_straight(spec, torque, 2.0)
    enc = plant.encoder_distance
    assert np.all(enc > 2.0 * travelled)  # the encoder runs far ahead of the ground
    assert plant.friction_utilization().min() > 0.95
    # traction saturates at mu N: the chassis cannot beat mu N / m overall
    a_max = 0.05 * spec.wheel_loads.sum() / spec.mass
    assert travelled < 0.5 * a_max * 2.0**2


def rotation_kinematics(spec, center, wheel_speed, seconds=6.0):
    """Steer for a rotation about ``center`` and servo each wheel's spin to its planned speed."""
    rel = spec.wheel_positions - np.asarray(center)
    radii = np.hypot(*rel.T)
    vel = np.stack([-rel[:, 1], rel[:, 0]], axis=1)  # Omega = +1: (-(y - Py), x - Px)
    steer = np.arctan2(vel[:, 1], vel[:, 0])
    speeds = radii / radii.max() * wheel_speed
    flip = np.abs(steer) > math.pi / 2
    steer = np.where(flip, steer - np.sign(steer) * math.pi, steer)
    speeds = np.where(flip, -speeds, speeds)
    plant = VehiclePlant(spec)
    plant.reset(steering=steer)
    R = np.array([w.radius for w in spec.wheels])
    for _ in range(round(seconds / DT)):
        err = speeds / R - plant.spin
        plant.step(np.clip(300.0 * err, -200, 200), steer, DT)  # a stable discrete P loop on spin
    return plant, speeds, radii


@pytest.mark.parametrize("spec, center", [(HERMIES_III, (2.0, 2.0)), (FOUR_WHEEL, (0.0, 3.0))])
def test_consistent_wheel_speeds_give_the_planned_rigid_motion(spec, center):
    spec = ideal(spec)
    plant, speeds, radii = rotation_kinematics(spec, center, 0.3)
    # every wheel's rolling speed divided by its radius to the centre is the yaw rate (Eq. 1)
    R = np.array([w.radius for w in spec.wheels])
    np.testing.assert_allclose(plant.twist[2], R * plant.spin / (np.sign(speeds) * radii), rtol=0.01)
    assert plant.twist[2] == pytest.approx(0.3 / radii.max(), rel=0.05)  # the P loop lags a little
    # the chassis' instantaneous centre of rotation is the planned one
    x, y, yaw = plant.pose
    vx, vy, w = plant.twist
    icr_world = np.array([x - vy / w, y + vx / w])
    c, s = math.cos(yaw), math.sin(yaw)
    icr_body = np.array([[c, s], [-s, c]]) @ (icr_world - [x, y])
    np.testing.assert_allclose(icr_body, center, atol=0.03)
    np.testing.assert_allclose(plant.contact.ground_speed, R * plant.spin, rtol=0.01)


def spin_up(dt, seconds=0.3):
    """A stiff, saturating transient: hard torque on a slippery floor, then ease off."""
    spec = ideal(dataclasses.replace(HERMIES_III, tyre=Tyre(mu=0.3, slip_velocity_ref=0.005)))
    plant = VehiclePlant(spec)
    steer = np.array([0.3, -0.2])
    tau = np.array([200.0, 150.0])
    for k in range(round(seconds / dt)):
        plant.step(tau if k * dt < seconds / 2 else 0.2 * tau, steer, dt)
    return np.concatenate([plant.pose, plant.twist, plant.spin])


def test_the_implicit_update_converges_as_dt_shrinks():
    dts = [2e-3, 1e-3, 5e-4, 2.5e-4]
    ref = spin_up(6.25e-5)
    errs = [np.abs(spin_up(dt) - ref).max() for dt in dts]
    assert all(np.isfinite(errs))
    for a, b in zip(errs, errs[1:]):  # halving dt (about) halves the error
        assert b < 0.75 * a
    assert errs[-1] < 0.05 * np.abs(ref).max()


def test_saturated_contact_does_not_chatter():
    spec = ideal(dataclasses.replace(HERMIES_III, tyre=Tyre(mu=0.1, slip_velocity_ref=0.005)))
    plant = VehiclePlant(spec)
    tau = np.full(2, 0.9 * spec.wheels[0].torque_limit)
    forces = []
    for _ in range(500):
        plant.step(tau, np.zeros(2), 2e-3)
        forces.append(plant.contact.force[:, 0].copy())
    f = np.array(forces[100:])
    # steady at the friction limit, with no step-to-step flips
    assert np.all(f > 0.9 * 0.1 * plant.wheel_loads)
    assert np.abs(np.diff(f, axis=0)).max() < 0.01 * f.max()


def test_steering_servo_rate_limit_and_quantised_reading():
    plant = VehiclePlant(HERMIES_III)
    target = np.array([1.0, -0.5])
    for _ in range(100):
        plant.step(np.zeros(2), target, DT)
    q = HERMIES_III.steering.resolution
    assert plant.servo_angle[0] == pytest.approx(0.1 * HERMIES_III.steering.rate_limit, abs=q)
    reading = plant.steering_reading
    np.testing.assert_allclose(reading / q, np.round(reading / q), atol=1e-9)
    for _ in range(2000):
        plant.step(np.zeros(2), target, DT)
    # the servo settles on the encoder value nearest the target
    assert np.all(np.abs(plant.servo_angle - target) <= q / 2 + 1e-12)


def test_steering_offset_is_invisible_to_the_encoder():
    spec = HERMIES_III.with_wheels(steering_offset=0.0).with_wheel(0, steering_offset=0.02)
    plant = VehiclePlant(spec)
    for _ in range(1000):
        plant.step(np.zeros(2), np.array([0.3, 0.3]), DT)
    assert plant.steering_reading[0] == pytest.approx(plant.steering_reading[1])
    assert plant.steering_angle[0] - plant.steering_angle[1] == pytest.approx(0.02)


def test_radius_error_makes_the_encoder_disagree_with_ground_travel():
    spec = ideal(HERMIES_III).with_wheels(radius_error=0.02)
    plant, travelled = drive_straight(spec, 40.0, 3.0)
    np.testing.assert_allclose(plant.encoder_distance * 1.02, travelled, rtol=6e-3)


def test_motor_gain_error_scales_the_delivered_torque():
    spec = ideal(HERMIES_III).with_wheel(0, motor_gain_error=0.1)
    plant = VehiclePlant(spec)
    plant.step(np.array([50.0, 50.0]), np.zeros(2), DT)
    np.testing.assert_allclose(plant.motor_torque, [55.0, 50.0])


def test_fast_run_equals_stepping():
    spec = HERMIES_III
    a, b = VehiclePlant(spec), VehiclePlant(spec)
    rng = np.random.default_rng(0)
    for _ in range(50):
        tau = rng.uniform(-100, 100, 2)
        target = rng.uniform(-0.5, 0.5, 2)
        a.run(tau, target, DT, 10)
        for _ in range(10):
            b.step(tau, target, DT)
    np.testing.assert_array_equal(a.ws, b.ws)
    np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(a.twist, b.twist)


def test_casters_are_pymunk_bodies_that_turn_to_trail():
    """Each caster is a fork body jointed to the chassis (pivot, swivel friction, friction-limited
    groove at its wheel): driving forward, the forks trail straight behind their swivel axes;
    after the direction of travel reverses they swing round by half a turn to trail again."""
    spec = ideal(HERMIES_III)
    plant = VehiclePlant(spec)
    space = plant.space
    assert len(space.constraints) == 3 * len(spec.casters) >= 4
    fleet = plant.fleet
    swivel = lambda: fleet.caster_state[0]["swivel"].copy()  # noqa: E731
    zero = np.zeros(2)
    # a little sideways first (the wheels at 20 deg), so that the forks must turn
    for _ in range(150):
        plant.step(np.full(2, 60.0), np.full(2, 0.35), 0.01)
    assert np.all(np.abs(swivel() - 0.35) < 0.1), swivel()  # trailing the motion (about 20 deg)
    for _ in range(400):  # straight ahead
        plant.step(np.full(2, 40.0), zero, 0.01)
    assert np.all(np.abs(swivel()) < 0.05), swivel()
    assert np.all(fleet.caster_state[0]["rolling_speed"] > 0.1)
    for _ in range(600):  # reverse
        plant.step(np.full(2, -40.0), zero, 0.01)
    assert plant.twist[0] < -0.1
    assert np.all(np.abs(np.abs(swivel()) - np.pi) < 0.05), swivel()  # turned round to trail
    assert np.all(fleet.caster_state[0]["rolling_speed"] > 0.1)  # rolling forward along the new heading


# ------------------------------------------------------------------ alternatives to a steering zero error
@settings(max_examples=20, deadline=None)
@given(
    kappa=st.floats(0.1, 10.0),
    offset=st.floats(-0.1, 0.1),
    compliance=st.floats(0.0, 5e-4),
    torque=st.floats(-1.0, 1.0),
    steer=st.floats(-1.2, 1.2),
)
def test_friction_limit_holds_for_every_alternative(kappa, offset, compliance, torque, steer):
    """Anisotropic tyres (a friction ellipse inside the circle), offset contacts and compliant
    steering never push a tyre's force past mu N."""
    spec = dataclasses.replace(
        HERMIES_III, tyre=dataclasses.replace(HERMIES_III.tyre, lateral_stiffness_ratio=kappa)
    ).with_wheels(contact_offset=offset, steering_compliance=compliance)
    plant = VehiclePlant(spec)
    tau = np.array([torque, -torque]) * spec.wheels[0].torque_limit
    for k in range(300):
        plant.step(tau if k < 150 else -tau, np.array([steer, -steer]), 0.01)
        f = np.hypot(*plant.contact.force.T)
        assert np.all(f <= plant.friction_limit * (1 + 1e-9))


def test_lateral_stiffness_ratio_scales_the_cornering_stiffness():
    """A small lateral slip: the force per unit slip across is kappa times the one along."""
    out = {}
    for kappa in (1.0, 2.0):
        spec = ideal(
            dataclasses.replace(
                HERMIES_III, tyre=dataclasses.replace(HERMIES_III.tyre, lateral_stiffness_ratio=kappa)
            )
        )
        plant = VehiclePlant(spec)
        plant.reset(steering=np.array([0.3, 0.3]))
        plant.body.velocity = (0.0005, 0.0)  # moving forward while the wheels point 0.3 rad off
        plant.step(np.zeros(2), np.array([0.3, 0.3]), 1e-4)
        c = plant.contact
        out[kappa] = -c.force[0, 1] / c.slip[0, 1]
    assert out[2.0] / out[1.0] == pytest.approx(2.0 / np.sqrt(2.0), rel=0.05)  # kappa times c = 1/sqrt(kappa)


def test_steering_scale_error_and_compliance_move_the_true_angle():
    spec = ideal(HERMIES_III).with_wheels(steering_scale_error=0.02)
    plant = VehiclePlant(spec)
    for _ in range(200):
        plant.step(np.zeros(2), np.array([0.5, 0.5]), 0.01)
    np.testing.assert_allclose(plant.steering_reading, 0.5, atol=spec.steering.resolution)
    np.testing.assert_allclose(plant.steering_angle, 1.02 * plant.servo_angle)
    # the aligning moment turns a compliant wheel toward its slip (against the lateral force)
    soft = VehiclePlant(ideal(HERMIES_III).with_wheels(steering_compliance=2e-4))
    soft.reset(steering=np.array([0.3, 0.3]))
    soft.body.velocity = (0.2, 0.0)
    soft.step(np.zeros(2), np.array([0.3, 0.3]), 0.01)
    deflection = soft.ws["compliance"]
    lateral = soft.contact.force[:, 1]
    assert np.all(np.sign(deflection) == -np.sign(lateral)) and np.all(np.abs(deflection) > 1e-5)


def test_motor_torque_falls_to_zero_at_the_no_load_speed():
    spec = ideal(HERMIES_III).with_wheels(no_load_speed=4.0)
    plant = VehiclePlant(spec)
    for _ in range(1500):
        plant.step(np.full(2, 250.0), np.zeros(2), 0.01)
    assert np.all(plant.spin < 4.0) and np.all(plant.spin > 3.0)
    assert np.all(plant.motor_torque < 0.25 * 250.0)


def test_the_python_io_steps_exactly_as_the_compiled_loop():
    """Fleet(compiled_io=False) (Pymunk's Python batch functions and Space.step around the same
    kernels) gives the compiled loop's numbers bit for bit, inactive vehicles included."""
    from hermies_env.fleet import Fleet

    fleets = [Fleet(2, 2, len(HERMIES_III.casters), compiled_io=c) for c in (True, False)]
    assert [f.io.compiled for f in fleets] == [True, False]
    for f in fleets:
        for m in range(2):
            f.load(m, HERMIES_III)
    rng = np.random.default_rng(0)
    for t in range(100):
        torque, target = rng.uniform(-50.0, 50.0, (2, 2)), rng.uniform(-0.3, 0.3, (2, 2))
        active = np.array([True, t % 3 != 0])
        for f in fleets:
            f.run(torque, target, 0.002, 5, active)
        for name in ("body", "wheel_state", "caster_state"):
            assert getattr(fleets[0], name).tobytes() == getattr(fleets[1], name).tobytes(), (t, name)
    assert np.abs(fleets[0].body["joint_force"]).max() > 0.0  # the casters' joints took part
