"""The unmeasured parameters (hermies_env.unknowns): validated ranges, defaults that reproduce
today's episodes bit for bit, and values that reach the vehicle on all three envs."""

import math

import gymnasium as gym
import numpy as np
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
