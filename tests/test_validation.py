"""Bad constructor arguments raise ValueError naming the argument, before any arithmetic uses them."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hermies_env import HermiesEnv, HermiesRandomEnv, HermiesRotateEnv, HermiesTranslateEnv

#: Values no numeric argument may take: zero, negatives, NaN, infinities and wrong types.
BAD_NUMBERS = st.one_of(
    st.just(0),
    st.just(0.0),
    st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False),
    st.just(math.nan),
    st.just(math.inf),
    st.just(-math.inf),
    st.just(True),
    st.just("100"),
    st.just(None),
    st.just([1.0]),
    st.just(np.array([2.0, 3.0])),
)

#: (env class, argument): every argument that is a positive number.
POSITIVE = [
    (HermiesEnv, "control_hz"),
    (HermiesEnv, "physics_hz"),
    (HermiesRotateEnv, "control_hz"),
    (HermiesRotateEnv, "angle_deg"),
    (HermiesTranslateEnv, "control_hz"),
    (HermiesTranslateEnv, "distance"),
    (HermiesRandomEnv, "control_hz"),
    (HermiesRandomEnv, "physics_hz"),
]


@settings(max_examples=60, deadline=None)
@given(which=st.sampled_from(POSITIVE), value=BAD_NUMBERS)
def test_positive_number_arguments(which, value):
    cls, name = which
    with pytest.raises(ValueError, match=name):
        cls(**{name: value})


@settings(max_examples=40, deadline=None)
@given(
    which=st.sampled_from([HermiesRotateEnv, HermiesTranslateEnv]),
    value=st.one_of(
        st.integers().filter(lambda d: d not in (1, -1)),
        st.sampled_from([0.5, math.nan, True, False, "1", None]),
    ),
)
def test_direction_is_plus_or_minus_one(which, value):
    with pytest.raises(ValueError, match="direction"):
        which(direction=value)


@settings(max_examples=40, deadline=None)
@given(
    value=st.one_of(
        st.sampled_from([(math.nan, 2.0), (2.0, math.inf), ("a", 2.0), (1.0,), (1.0, 2.0, 3.0), None, 5.0]),
        st.tuples(st.floats(allow_nan=True), st.just(math.nan)),
    )
)
def test_center_is_a_finite_pair(value):
    with pytest.raises(ValueError, match="center"):
        HermiesRotateEnv(center=value)


@settings(max_examples=30, deadline=None)
@given(
    value=st.one_of(
        st.floats(min_value=90.0001, max_value=1e6),
        st.floats(max_value=-90.0),
        BAD_NUMBERS.filter(
            lambda v: not isinstance(v, float | int) or isinstance(v, bool) or not math.isfinite(v)
        ),
    )
)
def test_heading_lies_in_the_open_quadrant(value):
    with pytest.raises(ValueError, match="heading_deg"):
        HermiesTranslateEnv(heading_deg=value)


@settings(max_examples=30, deadline=None)
@given(
    name=st.sampled_from(["ratio", "tracking", "effort", "slip"]),
    value=st.one_of(st.floats(max_value=-1e-9), st.sampled_from([math.nan, math.inf, "1", None, True])),
)
def test_reward_weights_are_non_negative_numbers(name, value):
    with pytest.raises(ValueError, match=name):
        HermiesEnv(reward_weights={name: value})


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"reward_weights": {"speed": 1.0}}, "reward_weights"),
        ({"reward_weights": 3}, "reward_weights"),
        ({"observe_ground_truth": "yes"}, "observe_ground_truth"),
        ({"render_mode": "ascii"}, "render_mode"),
        ({"randomization": {"mu": (0.1, 0.2)}}, "randomization"),
        ({"vehicle": "tricycle"}, "vehicle"),
        ({"vehicle": 3}, "vehicle"),
        ({"task": "rotate"}, "task"),
        ({"control_hz": 100, "physics_hz": 150}, "physics_hz"),
    ],
)
def test_other_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        HermiesEnv(**kwargs)


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(
        ["mu", "payload_mass", "rotation_deg", "icr_distance", "radius_error", "path_length"]
    ),
    value=st.sampled_from([(math.nan, 1.0), (1.0, math.inf), ("a", "b"), (2.0, 1.0), None, 1.0, (True, 2.0)]),
)
def test_randomization_ranges(name, value):
    from hermies_env import Randomization

    with pytest.raises(ValueError, match=name):
        Randomization(**{name: value})


@settings(max_examples=30, deadline=None)
@given(
    name=st.sampled_from(["radius", "spin_inertia", "torque_limit", "radius_error", "steering_offset"]),
    value=st.sampled_from([math.nan, math.inf, "0.2", None, True, -1.0]),
)
def test_vehicle_parts(name, value):
    from hermies_env import DriveWheel

    with pytest.raises(ValueError, match=name):
        DriveWheel(position=(0.0, 0.3), **{name: value})
