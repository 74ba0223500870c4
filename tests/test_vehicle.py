"""The vehicle description: validation, derived quantities, presets."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hermies_env.vehicle import (
    FOUR_WHEEL,
    GRAVITY,
    HERMIES_III,
    Chassis,
    DriveWheel,
    Payload,
    Tyre,
    VehicleSpec,
    resolve_vehicle,
)


def test_hermies_preset_matches_the_report():
    v = HERMIES_III
    assert v.mass == pytest.approx(800.0)
    assert (v.chassis.length, v.chassis.width) == (1.6, 1.3)
    assert v.n_wheels == 2 and len(v.casters) == 4
    np.testing.assert_allclose(v.wheel_positions, [[0, -0.3816], [0, 0.3816]])
    assert v.steering.rate_limit == 1.0546
    assert v.steering.resolution == pytest.approx(np.pi / 2 / 1024)


def test_four_wheel_numbering():
    p = FOUR_WHEEL.wheel_positions
    c, d = p[1]
    np.testing.assert_allclose(p, [[c, -d], [c, d], [-c, -d], [-c, d]])


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.0, 300.0),
    st.floats(-0.5, 0.5),
    # inside the support polygon: the loads are bilinear in mass and offset, and at the box's
    # corners (300 kg, +-0.5, +-0.35 m) the least one is 4.4 N; at +-0.375 m a caster lifts
    st.floats(-0.35, 0.35),
)
def test_static_loads_balance_weight_and_moments(mass, ox, oy):
    v = dataclasses.replace(HERMIES_III, payload=Payload(mass=mass, offset=(ox, oy)))
    loads = v.normal_loads_all()
    pts = np.vstack([v.wheel_positions, [c.position for c in v.casters]])
    W = v.mass * GRAVITY
    assert loads.sum() == pytest.approx(W)
    gx, gy = v.center_of_mass
    assert loads @ pts[:, 0] == pytest.approx(W * gx, abs=1e-6 * W)
    assert loads @ pts[:, 1] == pytest.approx(W * gy, abs=1e-6 * W)
    assert np.all(loads > 0)


def test_payload_offset_shifts_load():
    left = dataclasses.replace(HERMIES_III, payload=Payload(160.0, (0.0, 0.3)))
    assert left.wheel_loads[1] > left.wheel_loads[0]


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: Chassis(mass=0.0, length=1, width=1), "chassis.mass"),
        (lambda: Tyre(mu=-0.2), "tyre.mu"),
        (lambda: DriveWheel(position=(0, 0), radius=-1), "wheel.radius"),
        (lambda: DriveWheel(position=(0, float("nan"))), "wheel.position"),
        (lambda: HERMIES_III.with_wheel(1, position=(0.0, -0.3816)), "coincide"),
        (lambda: dataclasses.replace(HERMIES_III, wheels=HERMIES_III.wheels[:1]), "at least 2"),
        (lambda: dataclasses.replace(HERMIES_III, payload=Payload(5000.0, (3.0, 0.0))), "support polygon"),
        (lambda: resolve_vehicle("bogus"), "vehicle must be"),
    ],
)
def test_bad_values_raise_naming_the_field(build, field):
    with pytest.raises(ValueError, match=field):
        build()


def test_any_layout():
    spec = VehicleSpec(
        name="tri",
        chassis=Chassis(mass=300.0, length=1.2, width=1.0),
        wheels=tuple(DriveWheel(position=(0.5 * np.cos(a), 0.5 * np.sin(a))) for a in (0.0, 2.1, 4.2)),
    )
    assert spec.n_wheels == 3
    assert spec.wheel_loads.sum() == pytest.approx(300.0 * GRAVITY)


def test_calibration_presets_load_from_package_data():
    from hermies_env import vehicle as v

    assert v.DEFAULT_HYPOTHESIS in v.FITTED_CALIBRATIONS
    assert v.HERMIES_III_CALIBRATION == v.FITTED_CALIBRATIONS[v.DEFAULT_HYPOTHESIS]
    for name, values in v.FITTED_CALIBRATIONS.items():
        assert set(values) <= set(v.HYPOTHESES[name]), name
        spec = v.PRESETS[f"hermies_iii_{name}"]
        assert spec.wheels[0].gains.kp == pytest.approx(values["kp"])
        assert spec.tyre.slip_velocity_ref == pytest.approx(values["slip_velocity_ref"])


def test_hermies_iii_preset_needs_gain_and_tyre_and_leaves_the_rest_nominal():
    from hermies_env import vehicle as v

    with pytest.raises(ValueError, match="slip_velocity_ref"):
        v.hermies_iii_preset({"kp": 1000.0})
    spec = v.hermies_iii_preset({"kp": 1000.0, "slip_velocity_ref": 0.01})
    assert all(w.steering_offset == 0.0 and w.contact_offset == 0.0 for w in spec.wheels)
    assert spec.tyre.lateral_stiffness_ratio == 1.0
    with pytest.raises(ValueError, match="steering_compliance"):
        v.hermies_iii_preset({"kp": 1000.0, "slip_velocity_ref": 0.01, "steering_compliance": 1.0})


def test_static_loads_are_solved_once_and_handed_out_as_copies():
    """A spec is frozen, so its static loads are solved once and kept; each call hands out a copy
    (changing it changes nothing), and a spec with no centre-of-mass height transfers no load."""
    spec = HERMIES_III
    loads = spec.normal_loads_all()
    loads[:] = -1.0
    again = spec.normal_loads_all()
    assert np.all(again > 0) and again.sum() == pytest.approx(spec.mass * GRAVITY, rel=1e-12)
    assert np.array_equal(spec.load_transfer(), np.zeros((spec.n_wheels + len(spec.casters), 2)))
    tall = dataclasses.replace(spec, com_height=0.6)
    assert np.abs(tall.load_transfer()).max() > 0.0
    np.testing.assert_array_equal(tall.normal_loads_all(), again)  # the height moves no static load
