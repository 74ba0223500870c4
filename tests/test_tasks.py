"""Planned motions against the report's numbers (the digest's 'checked numbers')."""

import math

import numpy as np
import pytest

from hermies_env import tasks
from hermies_env.tasks import Segment
from hermies_env.vehicle import FOUR_WHEEL, HERMIES_III


@pytest.fixture(scope="module")
def exp1():
    return tasks.rotation(HERMIES_III, math.radians(120), (2.0, 2.0))


def test_experiment1_geometry(exp1):
    th = exp1.steering[-1]
    assert th[0] == pytest.approx(-0.6985, abs=5e-5)
    assert th[1] == pytest.approx(-0.8905, abs=5e-5)
    radii = np.hypot(*(HERMIES_III.wheel_positions - [2.0, 2.0]).T)
    assert radii[0] == pytest.approx(3.1100, abs=5e-5)
    assert radii[1] == pytest.approx(2.5728, abs=5e-5)
    assert exp1.goal_ratio == pytest.approx(1.2088, abs=5e-5)
    assert math.sin(th[1]) / math.sin(th[0]) == pytest.approx(1.2088, abs=5e-5)


def test_experiment1_speeds_and_segments(exp1):
    seg = exp1.segments
    assert seg[0].duration == pytest.approx(2.5)
    assert seg[1].speeds[0] == pytest.approx(0.45)
    assert seg[1].speeds[1] == pytest.approx(0.3723, abs=5e-5)
    assert seg[1].duration == pytest.approx(14.47, abs=0.005)
    assert seg[2].duration == pytest.approx(2.15 + 3.0, abs=0.01)
    # the ramps: right wheel at 0.2097, left at 0.2097 / 1.2088 = 0.1735 m/s^2
    acc = exp1.acceleration.max(axis=0)
    assert acc[0] == pytest.approx(0.2097, abs=1e-9)
    assert acc[1] == pytest.approx(0.1735, abs=5e-5)
    assert exp1.final_distance[0] == pytest.approx(6.51, abs=0.005)
    assert exp1.final_distance[0] / exp1.final_distance[1] == pytest.approx(1.2088, abs=1e-4)
    # ramp of 2.15 s covering 0.48 m
    i0 = round(2.5 / exp1.dt)
    i1 = i0 + round(2.15 / exp1.dt)
    assert exp1.distance[i1, 0] - exp1.distance[i0, 0] == pytest.approx(0.48, abs=0.005)


def test_experiment1_pose_is_a_rotation_about_the_centre(exp1):
    assert math.degrees(exp1.planned_rotation) == pytest.approx(120.0, abs=0.1)
    # the reference point stays on its circle about (2, 2)
    d = np.hypot(exp1.pose[:, 0] - 2.0, exp1.pose[:, 1] - 2.0)
    assert np.ptp(d) < 1e-6


def test_negative_rotation_mirrors_speeds_not_steering(exp1):
    neg = tasks.rotation(HERMIES_III, -math.radians(120), (2.0, 2.0))
    np.testing.assert_allclose(neg.steering, exp1.steering)
    np.testing.assert_allclose(neg.velocity, -exp1.velocity)
    assert neg.goal_ratio == pytest.approx(exp1.goal_ratio)


def test_experiment2_straight_move():
    p = tasks.translation(HERMIES_III, tasks.TEN_FEET, math.radians(30))
    assert p.final_distance == pytest.approx([3.05, 3.05], abs=0.005)
    assert p.segments[1].duration == pytest.approx(6.77, abs=0.005)
    np.testing.assert_allclose(p.steering[-1], [0.5236, 0.5236], atol=5e-5)
    assert p.goal_ratio == pytest.approx(1.0)
    assert p.planned_distance == pytest.approx(3.05, abs=0.005)
    assert math.atan2(p.pose[-1, 1], p.pose[-1, 0]) == pytest.approx(math.radians(30), abs=1e-9)


def test_steering_moves_at_the_servo_rate():
    p = tasks.rotation(HERMIES_III, math.radians(120), (2.0, 2.0))
    assert np.abs(p.steering_rate).max() == pytest.approx(HERMIES_III.steering.rate_limit, rel=1e-9)
    # the wheels stand still while steering
    moving = np.abs(p.steering_rate).max(axis=1) > 0
    assert np.all(p.velocity[moving] == 0.0)


def test_four_wheel_rotation_consistent_with_rigid_body():
    p = tasks.rotation(FOUR_WHEEL, math.radians(90), (0.0, 3.0))
    radii = np.hypot(*(FOUR_WHEEL.wheel_positions - [0.0, 3.0]).T)
    np.testing.assert_allclose(
        np.abs(p.final_distance),
        radii * math.radians(90) * p.final_distance[0] / (radii[0] * math.radians(90)),
        rtol=1e-9,
    )
    assert np.abs(p.velocity).max() == pytest.approx(0.45)
    assert math.degrees(p.planned_rotation) == pytest.approx(90.0, abs=0.1)


def test_moving_icr_path_has_time_varying_steering():
    p = tasks.moving_icr_path(HERMIES_III, 4.0, (0.0, 0.4), 0.4)
    cruise = p.velocity[:, 0] > 0.3
    assert np.abs(p.steering_rate[cruise]).max() > 1e-3
    assert np.abs(p.steering_rate).max() <= HERMIES_III.steering.rate_limit + 1e-9
    assert np.abs(p.velocity).max() <= 0.45 + 1e-9
    assert p.planned_distance == pytest.approx(4.0, rel=0.01)


def test_bad_segments_raise():
    with pytest.raises(ValueError, match="duration"):
        Segment(-1.0, (0.0, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="one value per wheel"):
        Segment(1.0, (0.0,), (0.0, 0.0))
    with pytest.raises(ValueError, match="wheel values"):
        tasks.from_segments(HERMIES_III, [Segment(1.0, (0.1, 0.1, 0.1), (0.0, 0.0, 0.0))])
    with pytest.raises(ValueError, match="center"):
        tasks.rotation(HERMIES_III, 1.0, (0.0, 0.3816))
    with pytest.raises(ValueError, match="heading"):
        tasks.translation(HERMIES_III, 1.0, 2.0)
