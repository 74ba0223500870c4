"""One configuration record of an env: :class:`EnvConfig`, built and validated once from its kwargs.

:class:`~hermies_env.env.HermiesEnv` builds it (:meth:`EnvConfig.from_kwargs`) and hands
it to its :class:`~hermies_env.simulation.Simulation`; a vector env's sub-envs share one
simulation because their configurations are equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hermies_env.fleet import SOLVER_ITERATIONS
from hermies_env.observation import ObservationLayout
from hermies_env.rewards import RewardWeights
from hermies_env.sensors import SensorSuite

#: What an action commands (``HermiesEnv(action_mode=...)``): per wheel a torque fraction, or the
#: Wheel Driver's velocity target and setpoint rate for the Motor Driver.
ACTION_MODES = ("torque", "motor_driver")
#: The default physics rate, Hz (a multiple of the 100 Hz control rate; see the README's
#: convergence study).
DEFAULT_PHYSICS_HZ = 100.0
#: The steering correction's default rate limit, rad/s: a trim, ten times slower than the
#: servo's 1.0546 rad/s (a full 0.05 rad correction takes 0.5 s).
DEFAULT_STEERING_CORRECTION_RATE = 0.1
#: The largest steering correction allowed, rad (11.5 deg).
MAX_STEERING_CORRECTION = 0.2
#: How the casters' swivel bearings resist turning (``HermiesEnv(swivel_model=...)``):
#: ``"coulomb"``, Coulomb friction (Chipmunk's rate-0 motor with the friction torque as its
#: largest: it sticks and slips at the physics step's resolution); ``"regularised"``, the same
#: torque above :data:`SWIVEL_SLIP_SPEED` and viscous below it, which converges with the rate.
SWIVEL_MODELS = ("coulomb", "regularised")
#: The regularised swivel friction's slip speed, rad/s (:func:`hermies_env._kernels.swivel_torque`):
#: a tenth of the casters' swing rates (speed / trail, 9 rad/s at experiment 1's 0.45 m/s and
#: 5 cm), so a swinging caster feels the full friction torque; below the vehicle's 0.145 rad/s yaw
#: rate of experiment 1, so the bearing creeps (viscous) where Coulomb friction would stick. The
#: smaller the slip speed the closer to Coulomb (and the finer the step it needs); 0.1 keeps
#: random tasks' true rotation within 0.17 points of 4 kHz physics at 100 Hz (0.05: 0.33,
#: 0.02: 0.73; Coulomb: 1.30).
SWIVEL_SLIP_SPEED = 0.1
#: How Chipmunk solves the casters' joints (``HermiesEnv(caster_solver=...)``): ``"v0"``, each
#: contact's anchor where the contact is at the start of the physics step and
#: Chipmunk's default 10 sequential-impulse iterations (:data:`hermies_env.fleet.SOLVER_ITERATIONS`:
#: what ``-v0`` to ``-v2`` do);
#: ``"resolved"``, the anchor where the contact is when Chipmunk solves (it first moves the bodies
#: by their velocities), each caster's groove solved before its pivot and swivel, and
#: :data:`RESOLVED_SOLVER_ITERATIONS` iterations. The first removes a
#: first-order error of the swivel friction's force on the chassis (``speed * dt / trail``: 8 % at
#: 0.4 m/s and 100 Hz); the second lets a sticking swivel's joints settle (the fork is 4 kg on a
#: chassis of hundreds, so each iteration passes little of the groove's impulse on). The README's
#: convergence study measures both. ``"implicit"``: no Chipmunk joints; each caster is a massless
#: fork (its mass rides on the chassis at the swivel axis) whose contact's sideways force, a stiff
#: stick in series with the smaller of the swivel's and the wheel's Coulomb limits, and rolling
#: resistance join the drive wheels' implicit contact solve
#: (:func:`hermies_env._kernels.implicit_caster_rows`), so a sticking swivel is solved with the
#: tyres in one convex step instead of by sequential impulses beside it; Coulomb swivels only.
CASTER_SOLVERS = ("v0", "resolved", "implicit")
#: Chipmunk's iterations per physics step with ``caster_solver="resolved"``, chosen inside a budget
#: of 1.3x v0's vector-env step (1.19x measured; 200 would be 3.0x). With them, at 100 Hz
#: the random tasks' true rotation lies within 0.75 points of 4 kHz physics (one episode with a
#: swivel stuck in a steady turn; the other 19 within 0.15), and more iterations close little of
#: that one (the README's convergence study).
RESOLVED_SOLVER_ITERATIONS = 40
#: What the Motor Driver action's velocity target is measured from (``HermiesEnv(setpoint_reference=...)``):
#: ``"absolute"``, from zero (value ``a`` asks for ``a * velocity_full_scale``); ``"plan"``, from the
#: plan's velocity target for the end of the step (the observation's ``plan_velocity``: ``a = 0``
#: follows the plan, as the independent-wheel controller does).
SETPOINT_REFERENCES = ("absolute", "plan")


@dataclass(frozen=True)
class EnvConfig:
    """Everything an env's simulation is built from (frozen; :meth:`from_kwargs` validates).

    Attributes
    ----------
    n_wheels, n_casters:
        The vehicle's drive wheels ``N`` and casters.
    control_hz, physics_hz, wheel_driver_hz:
        The Motor Driver's rate, the physics rate (a whole multiple) and the rate of ``step``
        (dividing ``control_hz``), Hz.
    dt, physics_dt, step_dt:
        Control period, physics step and env step, s.
    substeps, hold:
        Physics steps per control period; control periods (Motor Driver ticks) per env step.
    wheel_driver_latency, latency_ticks:
        The Wheel Driver's latency, s, and in control periods (0 .. ``hold``).
    action_mode, action_size:
        ``"torque"`` or ``"motor_driver"`` (:data:`ACTION_MODES`); the action's length ``A``.
    observe_ground_truth, sensors, observation_blocks, layout:
        The ground-truth blocks, the :class:`~hermies_env.sensors.SensorSuite`, the registered
        blocks switched on, and the :class:`~hermies_env.observation.ObservationLayout`.
    steering_correction, steering_correction_rate:
        Largest steering correction, rad (``None``: none), and its rate limit, rad/s.
    swivel_model, swivel_slip:
        The casters' swivel friction (:data:`SWIVEL_MODELS`) and its slip speed, rad/s (0 for
        Coulomb friction).
    setpoint_reference:
        What a Motor Driver action's velocity target is measured from (:data:`SETPOINT_REFERENCES`).
    caster_solver, solver_iterations, anchor_lead:
        How the casters are solved (:data:`CASTER_SOLVERS`): Chipmunk's iterations per
        physics step, and 1 if each contact's anchor is placed where the contact is when it
        solves (0: at the start of the step).
    reward_weights:
        The :class:`~hermies_env.rewards.RewardWeights` (registered terms switched on included):
        the env's ``reward_weights`` at construction. An env may take others for its next
        episodes (``env.reward_weights = ...``, ``set_attr``), switching on the same registered
        terms.

    What is drawn or chosen per episode stays with the env, not here: the vehicle (and its
    randomisation), the task and the render mode.
    """

    n_wheels: int
    n_casters: int
    control_hz: float
    physics_hz: float
    wheel_driver_hz: float
    dt: float
    physics_dt: float
    step_dt: float
    substeps: int
    hold: int
    wheel_driver_latency: float
    latency_ticks: int
    action_mode: str
    action_size: int
    observe_ground_truth: bool
    sensors: SensorSuite
    observation_blocks: tuple[str, ...]
    layout: ObservationLayout
    steering_correction: float | None
    steering_correction_rate: float
    reward_weights: RewardWeights
    swivel_model: str = "coulomb"
    setpoint_reference: str = "absolute"
    caster_solver: str = "v0"

    @property
    def swivel_slip(self) -> float:
        """The swivel friction's slip speed, rad/s: 0 for ``"coulomb"``."""
        return SWIVEL_SLIP_SPEED if self.swivel_model == "regularised" else 0.0

    @property
    def solver_iterations(self) -> int:
        """Chipmunk's iterations per physics step (:data:`CASTER_SOLVERS`)."""
        return RESOLVED_SOLVER_ITERATIONS if self.caster_solver == "resolved" else SOLVER_ITERATIONS

    @property
    def anchor_lead(self) -> float:
        """1 if the casters' anchors lead to where the contacts are when Chipmunk solves, else 0."""
        return 1.0 if self.caster_solver == "resolved" else 0.0

    @property
    def mode(self) -> int:
        """The action mode's index in :data:`ACTION_MODES`."""
        return ACTION_MODES.index(self.action_mode)

    @classmethod
    def from_kwargs(
        cls,
        n_wheels: int,
        n_casters: int,
        *,
        control_hz: float,
        physics_hz: float,
        reward_weights: RewardWeights | dict[str, float] | None,
        observe_ground_truth: bool,
        action_mode: str,
        wheel_driver_hz: float | None,
        wheel_driver_latency: float,
        sensors: tuple[str, ...],
        sensor_params: dict[str, Any] | None,
        steering_correction: float | None,
        steering_correction_rate: float,
        observation_blocks: tuple[str, ...],
        swivel_model: str = "coulomb",
        setpoint_reference: str = "absolute",
        caster_solver: str = "v0",
    ) -> EnvConfig:
        """Check the env's kwargs (:class:`~hermies_env.env.HermiesEnv`'s, which gives their
        defaults and meaning; ``ValueError`` naming the argument, its value and what is
        allowed) and derive the periods, the action size and the observation layout."""
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(ACTION_MODES)}, got {action_mode!r}")
        if swivel_model not in SWIVEL_MODELS:
            raise ValueError(f"swivel_model must be one of {list(SWIVEL_MODELS)}, got {swivel_model!r}")
        if not isinstance(caster_solver, str) or caster_solver not in CASTER_SOLVERS:
            raise ValueError(f"caster_solver must be one of {list(CASTER_SOLVERS)}, got {caster_solver!r}")
        if caster_solver == "implicit" and swivel_model != "coulomb":
            raise ValueError(
                f"caster_solver 'implicit' solves the Coulomb swivel: swivel_model must be 'coulomb', got {swivel_model!r}"
            )
        check_setpoint_reference(setpoint_reference, action_mode)
        dt, substeps = _periods(control_hz, physics_hz)
        if wheel_driver_hz is None:
            wheel_driver_hz = control_hz
        hold = _whole_ratio("wheel_driver_hz", control_hz, wheel_driver_hz, divides=True)
        latency_ticks = _latency(wheel_driver_latency, dt, hold)
        if not isinstance(observe_ground_truth, bool | np.bool_):
            raise ValueError(f"observe_ground_truth must be True or False, got {observe_ground_truth!r}")
        suite = SensorSuite.resolve(sensors, sensor_params, dt)
        correction, rate = _correction(steering_correction, steering_correction_rate)
        if isinstance(observation_blocks, str) or not isinstance(observation_blocks, tuple | list):
            raise ValueError(f"observation_blocks must be a tuple of block names, got {observation_blocks!r}")
        layout = ObservationLayout(
            n_wheels,
            bool(observe_ground_truth),
            suite.names,
            correction is not None,
            tuple(observation_blocks),
        )
        size = action_size(n_wheels, action_mode, correction is not None)
        return cls(
            n_wheels=int(n_wheels), n_casters=int(n_casters), control_hz=float(control_hz),
            physics_hz=float(physics_hz), wheel_driver_hz=float(wheel_driver_hz), dt=dt,
            physics_dt=dt / substeps, step_dt=hold * dt, substeps=substeps, hold=hold,
            wheel_driver_latency=float(wheel_driver_latency), latency_ticks=latency_ticks,
            action_mode=action_mode, action_size=size, observe_ground_truth=bool(observe_ground_truth),
            sensors=suite, observation_blocks=layout.extra, layout=layout, steering_correction=correction,
            steering_correction_rate=rate, reward_weights=RewardWeights.resolve(reward_weights),
            swivel_model=swivel_model, setpoint_reference=setpoint_reference, caster_solver=caster_solver,
        )  # fmt: skip


def check_setpoint_reference(setpoint_reference: Any, action_mode: str) -> None:
    """``ValueError`` naming ``setpoint_reference`` unless it is one of :data:`SETPOINT_REFERENCES`,
    and ``"absolute"`` unless ``action_mode`` is ``"motor_driver"`` (a torque has no setpoint)."""
    if not isinstance(setpoint_reference, str) or setpoint_reference not in SETPOINT_REFERENCES:
        raise ValueError(
            f"setpoint_reference must be one of {list(SETPOINT_REFERENCES)}, got {setpoint_reference!r}"
        )
    if setpoint_reference != "absolute" and action_mode != "motor_driver":
        raise ValueError(
            f"setpoint_reference={setpoint_reference!r} measures the Motor Driver's velocity target: "
            f"it needs action_mode='motor_driver', got action_mode={action_mode!r}"
        )


def action_size(n_wheels: int, action_mode: str, steering_correction: bool) -> int:
    """Length of an action: ``N`` torque fractions or ``2 N`` Motor Driver commands
    (``action_mode``), then ``N`` steering corrections if ``steering_correction``."""
    return (n_wheels if action_mode == "torque" else 2 * n_wheels) + (n_wheels if steering_correction else 0)


def check_rate(name: str, value: Any) -> float:
    """``value`` as a rate in Hz; ``ValueError`` naming ``name`` unless it is a finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number of Hz > 0, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be > 0 Hz, got {value!r}")
    return float(value)


def check_number(name: str, value: Any, positive: bool = False) -> float:
    """``value`` as a finite float (``positive``: > 0); ``ValueError`` naming ``name`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"{name} must be {'> 0' if positive else 'finite'}, got {value!r}")
    return float(value)


def _periods(control_hz: Any, physics_hz: Any) -> tuple[float, int]:
    check_rate("control_hz", control_hz)
    check_rate("physics_hz", physics_hz)
    substeps = _whole_ratio("physics_hz", physics_hz, control_hz, divides=False)
    return 1.0 / float(control_hz), substeps


def _whole_ratio(name: str, a: Any, b: Any, divides: bool) -> int:
    """``a / b`` as a whole number >= 1 (``ValueError`` naming ``name`` otherwise)."""
    check_rate(name, b if divides else a)
    ratio = a / b
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        if divides:
            raise ValueError(
                f"wheel_driver_hz must divide control_hz, got wheel_driver_hz={b} and control_hz={a}"
            )
        raise ValueError(
            f"physics_hz must be a whole multiple of control_hz, got physics_hz={a} and control_hz={b}"
        )
    return int(round(ratio))


def _latency(wheel_driver_latency: Any, dt: float, hold: int) -> int:
    latency = check_number("wheel_driver_latency", wheel_driver_latency)
    ticks = int(round(latency / dt))
    if latency < 0 or ticks > hold or abs(ticks * dt - latency) > 1e-9:
        raise ValueError(
            f"wheel_driver_latency must be a whole number of {dt} s control periods in [0, "
            f"{hold * dt}] s (one Wheel Driver period), got {wheel_driver_latency!r}"
        )
    return ticks


def _correction(correction: Any, rate: Any) -> tuple[float | None, float]:
    if correction is not None:
        correction = check_number("steering_correction", correction)
        if not 0.0 < correction <= MAX_STEERING_CORRECTION:
            raise ValueError(
                f"steering_correction must lie in (0, {MAX_STEERING_CORRECTION}] rad or be None, "
                f"got {correction!r}"
            )
    r = check_number("steering_correction_rate", rate)
    if r <= 0:
        raise ValueError(f"steering_correction_rate must be > 0 rad/s, got {rate!r}")
    return correction, r
