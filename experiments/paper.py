"""The report's experiments (Table 3) as data: the eight cases, how to run them, what was measured.

Used by ``experiments.reproduce_paper`` (the main job), ``experiments.calibrate``
and the tests. A case is a registered env id with its kwargs and a controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from agents.evaluation import Episode, run_episode
from controllers import CONTROLLERS, report_controller
from hermies_env.vehicle import VehicleSpec


@dataclass(frozen=True)
class Case:
    """One row of the report's Table 3."""

    number: int
    experiment: int
    direction: int  # +1 positive (counter-clockwise / forward), -1 negative
    force_control: bool
    report_ratio: float | None
    report_error_pct: float | None
    report_note: str = ""

    @property
    def env_id(self) -> str:
        return "hermies_env:HermiesRotate-v0" if self.experiment == 1 else "hermies_env:HermiesTranslate-v0"

    @property
    def controller(self) -> str:
        """The controller's name in :data:`controllers.CONTROLLERS`: force control on or off."""
        return report_controller(self.force_control)

    @property
    def direction_name(self) -> str:
        return "positive" if self.direction > 0 else "negative"


#: Table 3 of the report. Cases 4-8 lost their numbers in the OCR; the text says
#: case 4 is "about -0.2 %", cases 5-6 "more than 8 %", cases 7-8 "less than 0.2 %".
TABLE3: tuple[Case, ...] = (
    Case(1, 1, +1, False, 1.1424, -5.49),
    Case(2, 1, -1, False, 1.1409, -5.61),
    Case(3, 1, +1, True, 1.2064, -0.20),
    Case(4, 1, -1, True, None, None, "about -0.2"),
    Case(5, 2, +1, False, None, None, "|error| > 8"),
    Case(6, 2, -1, False, None, None, "|error| > 8"),
    Case(7, 2, +1, True, None, None, "|error| < 0.2"),
    Case(8, 2, -1, True, None, None, "|error| < 0.2"),
)


@dataclass
class CaseResult:
    case: Case
    episode: Episode
    goal_ratio: float
    signals: list = field(default_factory=list)
    plan_pose: np.ndarray | None = None
    """(T, 3) planned pose ``x, y, yaw`` (m, m, rad) per control step."""
    plan_steering: np.ndarray | None = None
    """(T, N) planned steering angles per control step, rad."""

    @property
    def heading_change_deg(self) -> float:
        """The vehicle's true yaw change over the episode, degrees (NaN without a trace)."""
        if not self.episode.trace:
            return math.nan
        pose = self.episode.trace["pose"]
        return math.degrees(float(pose[-1, 2] - pose[0, 2]))

    def row(self) -> dict[str, Any]:
        m = self.episode.metrics
        ratio = float(self.episode.trace["rotation_ratio"][-1]) if self.episode.trace else math.nan
        return {
            "experiment": self.case.experiment,
            "case": self.case.number,
            "direction": self.case.direction_name,
            "force_control": self.case.force_control,
            "ratio": ratio,
            "goal_ratio": self.goal_ratio,
            "error_pct": m["ratio_error_pct"],
            "rotation_error_pct": m["rotation_error_pct"],
            "final_position_error_m": m["final_position_error_m"],
            "peak_friction_utilization": m["peak_friction_utilization"],
            "rms_torque": m["rms_torque"],
            "heading_change_deg": self.heading_change_deg,
            "report_ratio": self.case.report_ratio,
            "report_error_pct": self.case.report_error_pct,
            "report_note": self.case.report_note,
        }


#: The report's Wheel Driver rate, Hz ("about 20 Hz"), and the delay assumed between its reading
#: the encoders and the Motor Driver's using its setpoints (one Motor Driver tick), s.
REPORT_WHEEL_DRIVER_HZ = 20.0
REPORT_WHEEL_DRIVER_LATENCY = 0.01


def report_loops(
    wheel_driver_hz: float = REPORT_WHEEL_DRIVER_HZ, latency: float | None = None
) -> dict[str, Any]:
    """Env kwargs of the report's two loops: the controller (the Wheel Driver) at
    ``wheel_driver_hz``, its setpoints ``latency`` s late (default: one tick below 100 Hz, none
    at 100 Hz), through the env's 100 Hz Motor Driver; at 100 Hz without latency, ``{}``: the
    controller runs its own Motor Driver every tick (torque actions, the single loop)."""
    if latency is None:
        latency = REPORT_WHEEL_DRIVER_LATENCY if wheel_driver_hz < 100.0 else 0.0
    if wheel_driver_hz >= 100.0 and latency == 0.0:
        return {}
    return {
        "action_mode": "motor_driver",
        "wheel_driver_hz": wheel_driver_hz,
        "wheel_driver_latency": latency,
    }


def make_case_env(case: Case, vehicle: VehicleSpec | str = "hermies_iii", **env_kwargs: Any) -> gym.Env:
    """The env of a case; ``env_kwargs`` (e.g. ``angle_deg`` for a shortened run) pass through."""
    return gym.make(case.env_id, vehicle=vehicle, direction=case.direction, **env_kwargs)


def run_case(
    case: Case,
    vehicle: VehicleSpec | str = "hermies_iii",
    record: bool = True,
    integer: bool = False,
    **env_kwargs: Any,
) -> CaseResult:
    """Run one case with the report's controller (force control on or off).

    ``integer`` runs the controller's Motor Driver as the robot's int32 loop.
    """
    env = make_case_env(case, vehicle, **env_kwargs)
    policy = CONTROLLERS[case.controller].from_env(env, record=record, integer=integer)
    episode = run_episode(policy, env, seed=0, record=record)
    plan = env.unwrapped.plan
    return CaseResult(
        case,
        episode,
        plan.goal_ratio,
        list(policy.history) if record else [],
        plan.pose.copy(),
        plan.steering.copy(),
    )


def pulling_fraction(result: CaseResult, min_speed: float = 0.05) -> float:
    """Fraction of the moving time during which two wheels' torques have opposite signs."""
    sig = result.signals
    if not sig:
        return math.nan
    torque = np.array([s.torque for s in sig])
    speed = np.abs(np.array([s.v_sp for s in sig])).max(axis=1)
    moving = speed > min_speed
    if not moving.any():
        return math.nan
    opposite = (torque.max(axis=1) > 0) & (torque.min(axis=1) < 0)
    return float(opposite[moving].mean())
