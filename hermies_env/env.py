"""Gymnasium environments: drive a vehicle with slipping, steerable wheels along a plan."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hermies_env import tasks
from hermies_env.core import ACTION_MODES
from hermies_env.observation import ObservationLayout
from hermies_env.plant import VehiclePlant
from hermies_env.randomization import Randomization
from hermies_env.sensors import SensorSuite
from hermies_env.simulation import Simulation
from hermies_env.state import EnvState, capture_env, restore_env
from hermies_env.tasks import Plan
from hermies_env.vehicle import VehicleSpec, resolve_vehicle

TaskFactory = Callable[[VehicleSpec, np.random.Generator, float], Plan]

#: The default physics rate, Hz (a multiple of the 100 Hz control rate; see the README's
#: convergence study).
DEFAULT_PHYSICS_HZ = 100.0
#: The steering correction's default rate limit, rad/s: a trim, ten times slower than the
#: servo's 1.0546 rad/s (a full 0.05 rad correction takes 0.5 s).
DEFAULT_STEERING_CORRECTION_RATE = 0.1
#: The largest steering correction allowed, rad (11.5 deg).
MAX_STEERING_CORRECTION = 0.2


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward's named terms (each term is <= 0).

    Attributes
    ----------
    ratio:
        Per percent of constraint violation: the encoder distances' deviation
        from the planned wheel-distance *direction*, relative to the planned
        distance (for two wheels, about the rotation-ratio error).
    tracking:
        Per metre of mean |encoder distance - planned distance|.
    effort:
        Per unit of mean squared action (torque fraction).
    slip:
        Per m/s of mean true contact slip speed (ground truth the policy does
        not observe).
    """

    ratio: float = 0.02
    tracking: float = 1.0
    effort: float = 0.05
    slip: float = 1.0

    def __post_init__(self) -> None:
        for name in ("ratio", "tracking", "effort", "slip"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise ValueError(f"reward weight {name} must be a number >= 0, got {v!r}")
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"reward weight {name} must be >= 0, got {v!r}")

    @classmethod
    def resolve(cls, weights: RewardWeights | dict[str, float] | None) -> RewardWeights:
        """``weights`` as a :class:`RewardWeights` (``None``: the defaults; a dict: its fields)."""
        if weights is None:
            return cls()
        if isinstance(weights, cls):
            return weights
        if isinstance(weights, dict):
            unknown = sorted(set(weights) - {"ratio", "tracking", "effort", "slip"})
            if unknown:
                raise ValueError(
                    f"reward_weights has unknown keys {unknown}; allowed: ratio, tracking, effort, slip"
                )
            return cls(**weights)
        raise ValueError(f"reward_weights must be a RewardWeights, a dict or None, got {weights!r}")

    def as_tuple(self) -> tuple[float, float, float, float]:
        """(ratio, tracking, effort, slip)."""
        return (self.ratio, self.tracking, self.effort, self.slip)


class HermiesEnv(gym.Env):
    """## Description

    A top-down rigid vehicle on ``N >= 2`` steerable drive wheels whose tyres
    can slip (Pymunk chassis, friction-circle tyres, wheel spin states,
    casters), after the HERMIES-III report of Reister and Unseren (ORNL). The
    vehicle must execute a planned motion (a segment table: rotation about a
    centre, a straight move or a moving-ICR path). Steering follows the plan
    (exogenous, as in the report); the policy commands the drive-wheel torques.
    Independently controlled wheels violate the rigid-body constraints and
    fight; the report's force/position controller (``controllers``) fixes that
    through this same interface.

    ## Action Space

    ``action_mode="torque"`` (the default): ``Box(-1, 1, (N,), float32)``, the
    motor torque command of each drive wheel as a fraction of its torque limit
    (wheel order as in the vehicle spec; for HERMIES-III wheel 1 is the right,
    wheel 2 the left).

    ``action_mode="motor_driver"``: ``Box(-1, 1, (2 N,), float32)``, what the
    report's Wheel Driver sends the robot's 100 Hz Motor Driver
    (:mod:`hermies_env.motor_driver`), which turns it into the torques:

    | index | meaning | unit | -1 | +1 |
    |---|---|---|---|---|
    | ``0 .. N-1`` | velocity target ``sp`` of wheel ``i`` | m/s | ``-velocity_full_scale`` | ``+velocity_full_scale`` |
    | ``N .. 2N-1`` | setpoint rate ``sp_dot`` of wheel ``i`` | m/s^2 | 0 | ``rate_full_scale`` |

    (full scales: the spec's ``MotorDriverGains``, 0.8 m/s and 4 m/s^2 by
    default). Either way, values outside ``[-1, 1]`` are clipped (the motor and
    the setpoint saturate); NaN, inf or a wrong shape raise ``ValueError``.

    With ``steering_correction=c`` (rad) the action gains N values at its end
    (``Box(-1, 1, (2 N,))`` or ``(3 N,)``): value ``a`` of wheel ``i`` asks for a
    correction ``a c`` of its planned steering angle. The correction moves toward
    it at ``steering_correction_rate`` (rad/s, default 0.1) and is added to the
    plan's angle; the servo aims at the sum as at the plan (quantised to its
    encoder step, at its rate limit). The observation then reports the corrections.

    ## Observation Space

    ``Box(float32)`` of ``8 N + 1`` values: what the robot measures and the plan
    (see :mod:`hermies_env.observation` for the table of blocks, units and
    bounds). With ``observe_ground_truth=True``, ``3 + N`` ground-truth values
    follow (true pose, true wheel ground speeds). Then, when switched on: the gyro
    (``gyro_rate``, 1 value), the plan's pose (``plan_pose``, 3, with any sensor),
    the pose fix (``pose_fix`` and ``pose_fix_age``, 4) and the steering
    corrections (N); :mod:`hermies_env.sensors` defines the sensors' readings.

    ## Rewards

    ``reward = reward_ratio + reward_tracking + reward_effort + reward_slip``,
    each term in ``info``:

    | term | value |
    |---|---|
    | ``reward_ratio`` | ``-w.ratio * 100 * |q - (q.p) p / |p|^2| / max(|p|, 0.1 m)`` |
    | ``reward_tracking`` | ``-w.tracking * mean_i |q_i - p_i|`` (m) |
    | ``reward_effort`` | ``-w.effort * mean_i a_i^2`` (``a``: the torque as a fraction of the limit) |
    | ``reward_slip`` | ``-w.slip * mean_i |s_i|`` (m/s, true slip) |

    with ``q`` the encoder distances, ``p`` the planned distances and ``a`` the action.

    ## Starting State

    At rest at the origin, steering straight ahead; the plan starts with the
    wheels steered at rest. ``HermiesRandom-v0`` draws task and physics from
    the ``reset`` seed.

    ## Episode End

    ``terminated`` when the plan is complete; ``truncated`` from the
    ``max_episode_steps`` of the registration (TimeLimit). At termination
    ``info["episode_metrics"]`` holds ``ratio_error_pct``,
    ``rotation_error_pct`` (true rotation about the planned centre, or the true
    distance, against the plan), ``final_position_error_m``,
    ``peak_friction_utilization`` and ``rms_torque`` (N*m).

    ## Arguments

    | argument | default | meaning |
    |---|---|---|
    | ``vehicle`` | ``"hermies_iii"`` | a ``VehicleSpec`` or a preset name |
    | ``task`` | rotation of 120 deg about (2, 2) | a ``Plan``, or a factory ``(vehicle, rng, dt) -> Plan`` |
    | ``control_hz`` | 100 | the Motor Driver's rate |
    | ``physics_hz`` | 100 | a multiple of ``control_hz`` (the README's convergence study) |
    | ``randomization`` | ``None`` | a ``Randomization``: redraw the vehicle at every reset |
    | ``reward_weights`` | ``RewardWeights()`` | or a dict of its fields |
    | ``observe_ground_truth`` | ``False`` | append pose and wheel ground speeds |
    | ``render_mode`` | ``None`` | ``"rgb_array"`` or ``"human"`` |
    | ``action_mode`` | ``"torque"`` | or ``"motor_driver"`` (see Action Space) |
    | ``wheel_driver_hz`` | ``control_hz`` | the rate of ``step``: each action holds for ``control_hz / wheel_driver_hz`` Motor Driver ticks (the report's Wheel Driver: 20 Hz) |
    | ``wheel_driver_latency`` | 0 | s, whole control periods up to one step: until then the previous action holds |
    | ``sensors`` | ``()`` | names from ``("gyro", "pose_fix")`` (:mod:`hermies_env.sensors`) |
    | ``sensor_params`` | ``None`` | ``{name: GyroSpec / PoseFixSpec or a dict of its fields}`` for sensors switched on |
    | ``steering_correction`` | ``None`` | largest steering correction, rad, in (0, 0.2]: N more action values (see Action Space) |
    | ``steering_correction_rate`` | 0.1 | the correction's rate limit, rad/s, > 0 |

    ## Version History

    * v0: initial version. The default ``physics_hz`` is 100 Hz (one implicit physics
      step per control step) since the batch-first core; it was 1000 Hz. Every Table 3
      metric moves by less than 0.003 points of ratio error, 0.02 points of rotation
      error and 8 mm of final position (``python -m experiments.convergence``).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        vehicle: VehicleSpec | str = "hermies_iii",
        task: Plan | TaskFactory | None = None,
        control_hz: float = 100.0,
        physics_hz: float = DEFAULT_PHYSICS_HZ,
        randomization: Randomization | None = None,
        reward_weights: RewardWeights | dict[str, float] | None = None,
        observe_ground_truth: bool = False,
        render_mode: str | None = None,
        action_mode: str = "torque",
        wheel_driver_hz: float | None = None,
        wheel_driver_latency: float = 0.0,
        sensors: tuple[str, ...] = (),
        sensor_params: dict[str, Any] | None = None,
        steering_correction: float | None = None,
        steering_correction_rate: float = DEFAULT_STEERING_CORRECTION_RATE,
    ) -> None:
        self.base_vehicle = resolve_vehicle(vehicle)
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(ACTION_MODES)}, got {action_mode!r}")
        self.action_mode = action_mode
        check_rate("control_hz", control_hz)
        check_rate("physics_hz", physics_hz)
        ratio = physics_hz / control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"physics_hz must be a whole multiple of control_hz, got physics_hz={physics_hz} "
                f"and control_hz={control_hz}"
            )
        self.control_hz = float(control_hz)
        self.physics_hz = float(physics_hz)
        self.dt = 1.0 / self.control_hz
        self.substeps = int(round(ratio))
        self.physics_dt = self.dt / self.substeps
        if wheel_driver_hz is None:
            wheel_driver_hz = control_hz
        check_rate("wheel_driver_hz", wheel_driver_hz)
        hold = control_hz / wheel_driver_hz
        if abs(hold - round(hold)) > 1e-9 or round(hold) < 1:
            raise ValueError(
                f"wheel_driver_hz must divide control_hz, got wheel_driver_hz={wheel_driver_hz} and "
                f"control_hz={control_hz}"
            )
        self.wheel_driver_hz = float(wheel_driver_hz)
        self.hold = int(round(hold))
        self.step_dt = self.hold * self.dt
        latency = _check_number("wheel_driver_latency", wheel_driver_latency)
        self.latency_ticks = int(round(latency / self.dt))
        if (
            latency < 0
            or self.latency_ticks > self.hold
            or abs(self.latency_ticks * self.dt - latency) > 1e-9
        ):
            raise ValueError(
                f"wheel_driver_latency must be a whole number of {self.dt} s control periods in [0, "
                f"{self.step_dt}] s (one Wheel Driver period), got {wheel_driver_latency!r}"
            )
        self.wheel_driver_latency = float(latency)
        if task is None:
            task = tasks.rotation(self.base_vehicle, dt=self.dt)
        if isinstance(task, Plan):
            if abs(task.dt - self.dt) > 1e-12:
                raise ValueError(f"task was sampled at dt={task.dt} s, the control period is {self.dt} s")
            if task.n_wheels != self.base_vehicle.n_wheels:
                raise ValueError(f"task has {task.n_wheels} wheels, the vehicle {self.base_vehicle.n_wheels}")
        elif not callable(task):
            raise ValueError(f"task must be a Plan or a callable (vehicle, rng, dt) -> Plan, got {task!r}")
        self.task = task
        if randomization is not None and not isinstance(randomization, Randomization):
            raise ValueError(f"randomization must be a Randomization or None, got {randomization!r}")
        self.randomization = randomization
        self.reward_weights = RewardWeights.resolve(reward_weights)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.render_mode = render_mode
        if not isinstance(observe_ground_truth, bool | np.bool_):
            raise ValueError(f"observe_ground_truth must be True or False, got {observe_ground_truth!r}")
        self.observe_ground_truth = bool(observe_ground_truth)
        self.sensors = SensorSuite.resolve(sensors, sensor_params, self.dt)
        if steering_correction is not None:
            steering_correction = _check_number("steering_correction", steering_correction)
            if not 0.0 < steering_correction <= MAX_STEERING_CORRECTION:
                raise ValueError(
                    f"steering_correction must lie in (0, {MAX_STEERING_CORRECTION}] rad or be None, "
                    f"got {steering_correction!r}"
                )
        self.steering_correction = steering_correction
        rate = _check_number("steering_correction_rate", steering_correction_rate)
        if rate <= 0:
            raise ValueError(f"steering_correction_rate must be > 0 rad/s, got {steering_correction_rate!r}")
        self.steering_correction_rate = rate

        n = self.base_vehicle.n_wheels
        self.n_wheels = n
        self.layout = ObservationLayout(
            n, self.observe_ground_truth, self.sensors.names, steering_correction is not None
        )
        low, high = self.layout.bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_size = (n if action_mode == "torque" else 2 * n) + (
            0 if steering_correction is None else n
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.action_size,), dtype=np.float32)
        self.vehicle = self.base_vehicle
        self.plan: Plan = (
            task if isinstance(task, Plan) else task(self.vehicle, np.random.default_rng(0), self.dt)
        ).padded(self.hold)
        self._renderer = None
        self._shared = False
        self._action = np.zeros((1, self.action_size))
        self.attach(self.make_simulation(1), 0)
        self._shared = False

    # ------------------------------------------------------------ the simulation
    def make_simulation(self, num_vehicles: int) -> Simulation:
        """A :class:`~hermies_env.simulation.Simulation` of ``num_vehicles`` vehicles of this env's kind."""
        return Simulation(
            num_vehicles,
            self.n_wheels,
            len(self.base_vehicle.casters),
            self.dt,
            self.substeps,
            self.observe_ground_truth,
            action_mode=self.action_mode,
            hold=self.hold,
            latency=self.latency_ticks,
            sensors=self.sensors,
            steering_correction=self.steering_correction,
            steering_correction_rate=self.steering_correction_rate,
        )

    def attach(self, simulation: Simulation, slot: int) -> None:
        """Become vehicle ``slot`` of ``simulation`` (a vector env's), with this env's current episode.

        Afterwards the owner of ``simulation`` steps it; this env's ``step``
        refuses, while ``reset``, ``episode_metrics``, ``render`` and the state
        views (:attr:`k`, :attr:`plant`, :attr:`history`) work on the slot.
        """
        if not isinstance(simulation, Simulation):
            raise ValueError(f"simulation must be a Simulation, got {type(simulation).__name__}")
        if not 0 <= slot < simulation.num_vehicles:
            raise ValueError(f"slot must lie in [0, {simulation.num_vehicles}), got {slot!r}")
        if (
            simulation.n_wheels != self.n_wheels
            or simulation.dt != self.dt
            or simulation.substeps != self.substeps
            or simulation.layout != self.layout
            or simulation.action_size != self.action_size
        ):
            raise ValueError(
                "simulation must have this env's wheel count, control period, substeps, observation "
                "layout and action size"
            )
        self._sim = simulation
        self._slot = int(slot)
        self._shared = True
        self.plant = VehiclePlant(fleet=simulation.fleet, index=self._slot)
        simulation.load(self._slot, self.vehicle, self.plan, self.reward_weights.as_tuple())

    @property
    def simulation(self) -> Simulation:
        """The simulation this env is a vehicle of (its own, unless attached to a vector env's)."""
        return self._sim

    @property
    def space(self):
        """The Pymunk space the vehicle lives in."""
        return self._sim.fleet.spaces[self._slot]

    @property
    def k(self) -> int:
        """Control periods (Motor Driver ticks, plan samples) since the reset: ``hold`` per step."""
        return int(self._sim.episode[self._slot]["k"])

    @property
    def history(self) -> np.ndarray:
        """(k + 1, 3) the true pose (x, y, yaw) after every step since the reset (row 0: at the reset)."""
        return self._sim.pose_history(self._slot)

    @property
    def torque_limit(self) -> np.ndarray:
        """(N,) each wheel's torque limit, N m: the action's scale."""
        return self._sim.fleet.wheel[self._slot]["torque_limit"].copy()

    def observation(self) -> np.ndarray:
        """The current observation (a copy)."""
        return self._sim.obs[self._slot].copy()

    def episode_metrics(self) -> dict[str, float]:
        """The episode's summary so far (complete once the plan has terminated)."""
        return self._sim.episode_metrics(self._slot)

    def draw_episode(self, rng: np.random.Generator) -> tuple[VehicleSpec, Plan]:
        """The vehicle and plan of a new episode: the randomised vehicle (if this env randomises)
        and the task's plan for it, drawn from ``rng`` in that order."""
        vehicle = self.vehicle
        if self.randomization is not None:
            vehicle = self.randomization.sample_vehicle(self.base_vehicle, rng)
        plan = (
            self.plan if isinstance(self.task, Plan) else self.task(vehicle, rng, self.dt).padded(self.hold)
        )
        return vehicle, plan

    # -------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.vehicle, self.plan = self.draw_episode(self.np_random)
        self._sim.load(self._slot, self.vehicle, self.plan, self.reward_weights.as_tuple(), self.np_random)
        info = {"goal_ratio": self.plan.goal_ratio, "plan_kind": self.plan.kind}
        if self.render_mode == "human":
            self.render()
        return self.observation(), info

    def step(self, action):
        a = check_action(action, self.action_size)
        if self._shared:
            raise RuntimeError(
                "this env is a vehicle of a vector env's simulation: step the vector env instead"
            )
        sim = self._sim
        if sim.terminated(0):
            raise RuntimeError("step() called after the plan terminated: call reset()")
        self._action[0] = a
        sim.step(self._action)
        terminated = sim.terminated(0)
        info = sim.info(0)
        if terminated:
            info["episode_metrics"] = sim.episode_metrics(0)
        if self.render_mode == "human":
            self.render()
        return sim.obs[0].copy(), sim.reward(0), terminated, False, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from hermies_env.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.render_mode)
        return self._renderer.draw(self)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


    # ------------------------------------------------------------------ state
    def get_state(self) -> EnvState:
        """The env's whole state (:class:`hermies_env.state.EnvState`): physics (bodies, joint
        impulses), Motor Driver, sensors, episode, generator, vehicle and plan. ``set_state`` on
        an env built with the same arguments continues from it exactly, as often as asked."""
        return capture_env(self)

    def set_state(self, state: EnvState) -> None:
        """Continue from ``state`` (from ``get_state`` of an env built like this one);
        ``ValueError`` naming what differs, and nothing changed, otherwise."""
        restore_env(self, state)

def check_rate(name: str, value: Any) -> float:
    """``value`` as a rate in Hz; ``ValueError`` naming ``name`` unless it is a finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number of Hz > 0, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be > 0 Hz, got {value!r}")
    return float(value)


def check_action(action: Any, size: int) -> np.ndarray:
    """``action`` as a float64 array of shape (size,); ``ValueError`` for a wrong shape or a NaN/inf."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"action must be an array of {size} numbers, got {action!r}") from e
    if a.shape != (size,):
        raise ValueError(f"action must have shape ({size},), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return a


def _check_number(name: str, value: Any, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"{name} must be {'> 0' if positive else 'finite'}, got {value!r}")
    return float(value)


def _check_direction(direction: Any) -> int:
    if isinstance(direction, bool) or direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    return int(direction)


# ---------------------------------------------------------------- registered
class HermiesRotateEnv(HermiesEnv):
    """Experiment 1 of the report: rotate 120 deg about (2 m, 2 m).

    Extra arguments: ``direction`` (+1 counter-clockwise, -1 clockwise),
    ``center`` (m, vehicle frame), ``angle_deg`` (magnitude, degrees).
    """

    def __init__(
        self,
        direction: int = 1,
        center: tuple[float, float] = (2.0, 2.0),
        angle_deg: float = 120.0,
        vehicle: VehicleSpec | str = "hermies_iii",
        control_hz: float = 100.0,
        **kwargs: Any,
    ) -> None:
        direction = _check_direction(direction)
        angle_deg = _check_number("angle_deg", angle_deg, positive=True)
        try:
            center = tuple(_check_number(f"center[{i}]", c) for i, c in enumerate(center))
        except TypeError as e:
            raise ValueError(f"center must be a pair (x, y) in metres, got {center!r}") from e
        if len(center) != 2:
            raise ValueError(f"center must be a pair (x, y) in metres, got {center!r}")
        dt = 1.0 / check_rate("control_hz", control_hz)
        spec = resolve_vehicle(vehicle)
        plan = tasks.rotation(spec, direction * math.radians(angle_deg), center, dt=dt)
        super().__init__(vehicle=spec, task=plan, control_hz=control_hz, **kwargs)


class HermiesTranslateEnv(HermiesEnv):
    """Experiment 2 of the report: move 10 ft (3.048 m) with the wheels at 30 deg.

    Extra arguments: ``direction`` (+1 forward along the wheels, -1 back),
    ``distance`` (m, magnitude), ``heading_deg`` (wheel angle, degrees).
    """

    def __init__(
        self,
        direction: int = 1,
        distance: float = tasks.TEN_FEET,
        heading_deg: float = 30.0,
        vehicle: VehicleSpec | str = "hermies_iii",
        control_hz: float = 100.0,
        **kwargs: Any,
    ) -> None:
        direction = _check_direction(direction)
        distance = _check_number("distance", distance, positive=True)
        heading_deg = _check_number("heading_deg", heading_deg)
        if not -90.0 < heading_deg <= 90.0:
            raise ValueError(f"heading_deg must lie in (-90, 90], got {heading_deg!r}")
        dt = 1.0 / check_rate("control_hz", control_hz)
        spec = resolve_vehicle(vehicle)
        plan = tasks.translation(spec, direction * distance, math.radians(heading_deg), dt=dt)
        super().__init__(vehicle=spec, task=plan, control_hz=control_hz, **kwargs)


class _RandomTask:
    """Picklable task factory drawing from a :class:`Randomization`."""

    def __init__(self, randomization: Randomization) -> None:
        self.randomization = randomization

    def __call__(self, vehicle: VehicleSpec, rng: np.random.Generator, dt: float) -> Plan:
        return self.randomization.sample_plan(vehicle, rng, dt)


class HermiesRandomEnv(HermiesEnv):
    """The training distribution: random rotations, straight moves and moving-ICR
    paths on a vehicle with randomised friction, payload, wheel radii, steering
    alignment and motor gains, all drawn from ``reset(seed=...)``.

    Extra argument: ``randomization`` (a :class:`Randomization`; default ranges).
    """

    def __init__(self, randomization: Randomization | None = None, **kwargs: Any) -> None:
        randomization = randomization if randomization is not None else Randomization()
        super().__init__(task=_RandomTask(randomization), randomization=randomization, **kwargs)
