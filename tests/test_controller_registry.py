"""A classical controller added from outside the packages: registered here, run end to end.

The controller is a proportional wheel-speed law through the Motor Driver interface
(``action_mode="motor_driver"``), written against the public registry contract only
(``from_env`` and an SB3-style ``predict``; not a :class:`controllers.WheelPolicy`):
each wheel's velocity setpoint is its planned speed plus ``gain`` times its distance
behind the plan. It runs through ``experiments.evaluate`` on Table 3's first case and
through the comparison's evaluation of classical arms (``experiments.compare``), and the
registry's lookups and validation are checked.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import tyro

from agents.comparison import evaluation_sets
from agents.registry import make_policy
from controllers import (
    CONTROLLERS,
    ForcePositionController,
    controller_class,
    controller_info,
    controller_names,
    register_controller,
    report_controller,
    unregister_controller,
)
from experiments import compare
from experiments.evaluate import evaluate
from hermies_env.motor_driver import MotorDriver

NAME = "proportional"


class ProportionalWheelSpeed:
    """``v_sp_i = plan_velocity_i + gain (plan_distance_i - encoder_distance_i)`` for the env's
    Motor Driver, reached within each tick (the full setpoint rate)."""

    def __init__(self, layout, driver: MotorDriver, gain: float = 2.0) -> None:
        self.layout, self.driver, self.gain = layout, driver, gain

    @classmethod
    def from_env(cls, env, **kwargs):
        base = env.unwrapped
        get = (lambda n: getattr(base, n)) if hasattr(base, "layout") else (lambda n: env.get_attr(n)[0])
        if get("action_mode") != "motor_driver":
            raise ValueError(f"{NAME} commands the Motor Driver: action_mode must be 'motor_driver'")
        return cls(get("layout"), MotorDriver.from_vehicle(get("base_vehicle")), **kwargs)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float64)
        batch = obs.reshape(-1, obs.shape[-1])
        s = self.layout.slices
        lag = batch[:, s["plan_distance"]] - batch[:, s["encoder_distance"]]
        v_sp = batch[:, s["plan_velocity"]] + self.gain * lag
        rate = np.broadcast_to(self.driver.rate_full_scale, v_sp.shape)
        actions = np.stack([self.driver.setpoint_action(v, r) for v, r in zip(v_sp, rate, strict=True)])
        return (actions if obs.ndim == 2 else actions[0]), state


@pytest.fixture
def registered():
    info = register_controller(NAME, ProportionalWheelSpeed, title="proportional wheel-speed law")
    try:
        yield info
    finally:
        unregister_controller(NAME)
    assert NAME not in CONTROLLERS


def test_the_registry_lists_it_after_the_built_in_ones(registered):
    assert controller_names() == ("independent", "force", "force_heading", NAME)
    assert controller_names(compared=True) == ("independent", "force", "force_heading")  # unchanged
    assert controller_names(sensors=False) == ("independent", "force", NAME)
    assert controller_class(NAME) is ProportionalWheelSpeed and CONTROLLERS[NAME] is ProportionalWheelSpeed
    assert controller_info(NAME).title == "proportional wheel-speed law" and not controller_info(NAME).sensors
    assert (report_controller(False), report_controller(True)) == ("independent", "force")


def test_evaluate_on_a_table3_case(registered):
    """``experiments.evaluate --policy proportional`` on Table 3's case 1 (120 deg about (2, 2) m)."""
    md = dict(compare.MOTOR_DRIVER_INTERFACE)
    mine = evaluate(NAME, "HermiesRotate-v0", episodes=1, env_kwargs=md, progress=False)
    ref = evaluate("independent", "HermiesRotate-v0", episodes=1, env_kwargs=md, progress=False)
    assert mine["policy"] == NAME and mine["episodes"] == 1
    got, want = mine["per_episode"][0], ref["per_episode"][0]
    keys = ("ratio_error_pct", "rotation_error_pct", "final_position_error_m", "rms_torque")
    assert all(math.isfinite(got[k]) for k in keys)
    assert got["steps"] == want["steps"]  # the same plan, to its end
    assert abs(got["ratio_error_pct"]) > 1.0  # no force control: the misaligned wheels fight
    assert got["rms_torque"] != pytest.approx(want["rms_torque"], rel=1e-3)  # another law
    assert got["ratio_error_pct"] != pytest.approx(want["ratio_error_pct"], abs=1e-3)


def test_the_comparison_runs_it_as_a_classical_arm(registered):
    cfg = compare.CompareConfig(
        quick=True, variants=(), action_modes=("motor_driver",), sensor_group=False,
        controllers=("independent", NAME), jobs=1, eval_envs=4, extra_arms=(),
    ).resolved()  # fmt: skip
    assert [e.name for e in compare.entries(cfg)] == ["independent-md", f"{NAME}-md"]
    table3 = [s for s in evaluation_sets(1, 1) if s.name == "table3"]
    scores = compare.evaluate_all(cfg, [], table3)
    mine, ref = scores[(f"{NAME}-md", "table3")], scores[("independent-md", "table3")]
    assert mine.supported and mine.values["ratio_error_pct"].shape == (1, 4)  # Table 3's four conditions
    for metric in ("ratio_error_pct", "rms_torque", "final_position_error_m"):
        assert np.isfinite(mine.values[metric]).all()
        assert not np.allclose(mine.values[metric], ref.values[metric], rtol=1e-3)
    # torque actions: it refuses (ValueError from from_env), so the comparison marks it unsupported
    torque = compare.CompareConfig(
        quick=True, variants=(), action_modes=("torque",), sensor_group=False, controllers=(NAME,), jobs=1
    ).resolved()  # fmt: skip
    assert not compare.evaluate_all(torque, [], table3)[(NAME, "table3")].supported
    # the command line names it the same way
    parsed = tyro.cli(compare.CompareConfig, args=["--controllers", "independent", NAME])
    assert parsed.resolved().controllers == ("independent", NAME)


def test_default_arms_stay_the_built_in_ones(registered):
    cfg = compare.CompareConfig(variants=("pure",)).resolved()
    assert cfg.controllers == ("independent", "force", "force_heading")
    assert [e.name for e in compare.entries(cfg) if not e.learner] == [
        "independent", "force", "independent-md", "force-md", "force_heading-md-s",
    ]  # fmt: skip


def test_lookups_name_the_allowed_controllers(registered):
    for call in (
        lambda: controller_class("pid"),
        lambda: controller_info("pid"),
        lambda: compare.CompareConfig(controllers=("pid",)).resolved(),
    ):
        with pytest.raises(ValueError, match=f"one of .*'independent'.*'{NAME}'.*got 'pid'"):
            call()
    env = gym.make("hermies_env:HermiesRotate-v0")
    with pytest.raises(ValueError, match=f"'{NAME}'.*'pid'"):
        make_policy("pid", env)


def test_registration_is_validated(registered):
    with pytest.raises(ValueError, match="already registered"):
        register_controller(NAME, ProportionalWheelSpeed)
    for bad in ("", "two words", "a/b", 3):
        with pytest.raises(ValueError, match="name must be a non-empty str"):
            register_controller(bad, ProportionalWheelSpeed)
    with pytest.raises(ValueError, match="must be a class"):
        register_controller("other", ProportionalWheelSpeed(None, None))

    class NoFromEnv:
        def predict(self, observation, state=None, episode_start=None, deterministic=True): ...

    class NarrowPredict:
        @classmethod
        def from_env(cls, env): ...

        def predict(self, observation): ...

    with pytest.raises(ValueError, match="from_env"):
        register_controller("other", NoFromEnv)
    with pytest.raises(ValueError, match="SB3-style predict"):
        register_controller("other", NarrowPredict)
    with pytest.raises(ValueError, match="force_control=True is already controller 'force'"):
        register_controller("other", ForcePositionController, force_control=True)
    with pytest.raises(ValueError, match="sensors must be a bool"):
        register_controller("other", ForcePositionController, sensors="yes")
    with pytest.raises(ValueError, match="built-in"):
        unregister_controller("force")
    assert "other" not in CONTROLLERS
    # replace=True keeps the place in the order and takes the new entry
    register_controller(NAME, ProportionalWheelSpeed, title="P law", replace=True)
    assert controller_names()[-1] == NAME and controller_info(NAME).title == "P law"
