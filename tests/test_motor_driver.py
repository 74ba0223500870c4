"""Tests for controllers.motor_driver: the float loop and the int32 Motor Driver."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.constraints import constraint_matrix
from controllers.motor_driver import (
    INT16_MAX,
    INT32_MAX,
    SINE_ONE,
    TORQUE_FULL_SCALE,
    FixedGain,
    Int32Checker,
    IntegerMotorDriver,
    MotorDriver,
)
from hermies_env.vehicle import FOUR_WHEEL, HERMIES_III, MotorDriverGains

DT = 0.01


def test_float_motor_driver_formula_and_saturation():
    gains = MotorDriverGains(kp=300.0, ki=50.0, kff=30.0)
    md = MotorDriver(gains, [250.0, 100.0])
    tq = md.torque(
        v_sp=np.array([0.5, -0.2]), d_sp=np.array([1.0, 0.0]), a_sp=np.array([0.2, 0.0]),
        v_enc=np.array([0.4, 0.1]), d_enc=np.array([0.9, 0.1]),
    )  # fmt: skip
    np.testing.assert_allclose(tq, [300 * 0.1 + 50 * 0.1 + 30 * 0.2, 300 * -0.3 + 50 * -0.1])
    clipped, sat = md.saturate(np.array([300.0, -150.0]))
    np.testing.assert_array_equal(clipped, [250.0, -100.0])
    np.testing.assert_array_equal(sat, [1, -1])
    spec = MotorDriver.from_vehicle(HERMIES_III)
    assert spec.kp[0] == HERMIES_III.wheels[0].gains.kp
    with pytest.raises(ValueError, match="torque_limit"):
        MotorDriver(gains, [0.0])
    with pytest.raises(ValueError, match="per wheel"):
        MotorDriver([gains], [1.0, 2.0])


def test_checker_raises_on_int32_overflow_and_tracks_magnitude():
    ck = Int32Checker()
    assert int(ck.mul(INT16_MAX, INT16_MAX)[()]) == INT16_MAX**2
    assert ck.max_magnitude == INT16_MAX**2
    with pytest.raises(OverflowError, match="int32"):
        ck.mul(1 << 16, 1 << 15)
    with pytest.raises(OverflowError):
        ck.add(INT32_MAX, 1)
    with pytest.raises(OverflowError):
        ck.asint(np.array([2**31]))
    with pytest.raises(TypeError):
        ck.mul(1.5, 2)


@given(st.floats(2.0**-15, INT16_MAX))
@settings(max_examples=200, deadline=None, database=None)
def test_fixed_gain_is_16_bit_and_accurate(value):
    g = FixedGain.from_real(value)
    assert 0 < g.q <= INT16_MAX
    assert g.value == pytest.approx(value, rel=2.0**-14)


def test_fixed_gain_rejects_what_does_not_fit():
    with pytest.raises(ValueError, match="16-bit"):
        FixedGain.from_real(40000.0)
    assert FixedGain.from_real(0.0) == FixedGain(0, 0)


def test_integer_units_and_sine_are_the_reports():
    md = IntegerMotorDriver(HERMIES_III, DT)
    mpc = HERMIES_III.wheels[0].metres_per_click
    assert md.velocity_unit[0] == pytest.approx(mpc / DT / 256)
    # 0.45 m/s fits a 16-bit setpoint; 0.80 m/s is the full scale
    assert md.velocity_counts(np.array([0.45, -0.45]))[0] < INT16_MAX
    assert INT16_MAX * md.velocity_unit[0] == pytest.approx(0.80, abs=0.01)
    # two wheels: sine[i] = round(8192 beta_i), and the pair row is (beta1, -beta2)
    th = np.array([-0.6985, -0.8905])
    A = constraint_matrix(HERMIES_III.wheel_positions, th).A
    md.set_constraints(md.pair_coefficients(A))
    beta = np.sin(th) / np.hypot(*np.sin(th))
    np.testing.assert_array_equal(md.sine, np.rint(SINE_ONE * beta))
    # unconstrained (both wheels forward): sine = 0
    md.set_constraints(md.pair_coefficients(np.zeros((1, 2))))
    np.testing.assert_array_equal(md.sine, [0, 0])


def test_integer_torque_matches_float_loop():
    gains = MotorDriverGains(kp=2000.0, ki=400.0, kff=30.0)
    spec = HERMIES_III.with_wheels(gains=gains)
    md = IntegerMotorDriver(spec, DT)
    fl = MotorDriver.from_vehicle(spec)
    mpc = md.metres_per_click
    # wheel moving 50 clicks per tick, setpoint 0.33 m/s after a change of 0.002 m/s
    md.sense(np.array([0, 0]))
    md.drive(md.velocity_counts([0.328, 0.328]), np.array([INT16_MAX, INT16_MAX]))
    md.sense(np.array([50, 50]))
    counts = md.drive(md.velocity_counts([0.330, 0.330]), np.array([INT16_MAX, INT16_MAX]))
    v_sp = md.sp * md.velocity_unit
    a_sp = md.accel * md.acceleration_unit
    d_sp = md.distance_error * mpc / 256 + 50 * mpc  # the setpoint distance the driver integrated
    expected = fl.torque(v_sp, d_sp, a_sp, 50 * mpc / DT, 50 * mpc)
    np.testing.assert_allclose(
        counts * md.torque_unit, expected, atol=3 * md.torque_unit[0] + 1e-3 * abs(expected[0])
    )
    # saturation at the full scale
    counts = md.drive(md.velocity_counts([0.8, -0.8]), np.array([INT16_MAX, INT16_MAX]))
    np.testing.assert_array_equal(counts, [TORQUE_FULL_SCALE, -TORQUE_FULL_SCALE])
    np.testing.assert_array_equal(md.saturated, [1, -1])


def test_setpoint_ramps_at_sp_dot():
    md = IntegerMotorDriver(HERMIES_III, DT)
    for _ in range(5):
        md.sense(np.zeros(2, dtype=np.int64))
        md.drive(np.array([1000, -1000]), np.array([86, 50]))
    np.testing.assert_array_equal(md.sp, [5 * 86, -5 * 50])
    np.testing.assert_array_equal(md.accel, [86, -50])
    with pytest.raises(ValueError, match="sp_dot"):
        md.drive(np.array([0, 0]), np.array([-1, 0]))


def test_constraint_error_accumulates_and_decays_in_integers():
    md = IntegerMotorDriver(HERMIES_III, DT, alpha=10.0)
    th = np.array([-0.6985, -0.8905])
    coef = md.pair_coefficients(constraint_matrix(HERMIES_III.wheel_positions, th).A)
    md.set_constraints(coef)
    enc = np.zeros(2, dtype=np.int64)
    for _ in range(100):  # wheel 1 rolls 72 clicks/tick, wheel 2 60 (the consistent ratio is 1.2088)
        enc += [72, 60]
        md.sense(enc)
    s = md.sine
    assert md.constraint_error[0] == 100 * (s[0] * 72 - s[1] * 60)
    e0 = md.constraint_error_m()[0]
    beta = np.sin(th) / np.hypot(*np.sin(th))
    rounding = 100 * (72 + 60) * 0.5 / SINE_ONE * md.metres_per_click[0]  # sine is good to 1/16384
    assert e0 == pytest.approx(100 * (beta[0] * 72 - beta[1] * 60) * md.metres_per_click[0], abs=rounding)
    md.set_constraints(coef, decay=True)  # at rest: e <- e - alpha dt e per tick (Eq. 53)
    for _ in range(50):
        md.sense(enc)
    assert md.constraint_error_m()[0] == pytest.approx(e0 * (1 - 0.1) ** 50, rel=0.01)
    assert md.alpha_q / 2**12 == pytest.approx(0.1, rel=1e-3)
    # an unconstrained pair forgets its error
    md.set_constraints(np.zeros_like(coef))
    assert md.constraint_error[0] == 0


def test_constraint_error_held_while_pushing_into_saturation():
    md = IntegerMotorDriver(HERMIES_III, DT)
    md.set_constraints(np.array([[8000, -6000]]), force_gain_sign=np.array([[-1.0], [1.0]]))
    md.saturated = np.array([-1, 1])  # as if wheel 1 hit -limit, wheel 2 +limit last tick
    md.sense(np.array([10, 0]))  # increment +80000: its torque effect (-1, +1) pushes further
    assert md.constraint_error[0] == 0
    md.sense(np.array([10, 10]))  # increment -60000 relieves the saturation: integrated
    assert md.constraint_error[0] == -60000


@given(
    st.lists(st.integers(-3000, 3000), min_size=4, max_size=4),
    st.lists(st.floats(-0.8, 0.8), min_size=4, max_size=4),
    st.floats(-1.0, 1.0),
)
@settings(max_examples=60, deadline=None, database=None)
def test_no_int32_overflow_for_any_input_in_range(clicks, speeds, row_entry):
    """Every factor is saturated to 16 bits before it is multiplied: no input in the
    documented ranges (up to 3000 clicks per tick, stiff gains) can overflow."""
    spec = FOUR_WHEEL.with_wheels(gains=MotorDriverGains(kp=6000.0, ki=2000.0, kff=100.0))
    md = IntegerMotorDriver(spec, DT, alpha=10.0)
    rows = np.zeros((len(md.pairs), 4))
    for k, (i, j) in enumerate(md.pairs):
        rows[k, i], rows[k, j] = row_entry, -math.sqrt(1.0 - row_entry**2)
    md.set_constraints(md.pair_coefficients(rows), decay=True)
    enc = np.zeros(4, dtype=np.int64)
    for k in range(30):
        enc = enc + np.array(clicks) * (1 if k % 3 else -1)
        md.sense(enc)
        md.drive(md.velocity_counts(speeds), np.full(4, INT16_MAX))
    assert md.checker.max_magnitude <= INT32_MAX
    assert np.all(np.abs(md.torque) <= TORQUE_FULL_SCALE)
