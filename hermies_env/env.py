"""Gymnasium environments: drive a vehicle with slipping, steerable wheels along a plan."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hermies_env import tasks
from hermies_env.config import (
    DEFAULT_PHYSICS_HZ,
    DEFAULT_STEERING_CORRECTION_RATE,
    MAX_STEERING_CORRECTION,
    EnvConfig,
    check_number,
    check_rate,
)
from hermies_env.plant import VehiclePlant
from hermies_env.randomization import Randomization
from hermies_env.rewards import RewardWeights, reward_table_markdown
from hermies_env.simulation import Simulation
from hermies_env.state import EnvState, capture_env, restore_env
from hermies_env.tasks import Plan
from hermies_env.vehicle import VehicleSpec, resolve_vehicle

__all__ = [
    "DEFAULT_PHYSICS_HZ",
    "DEFAULT_STEERING_CORRECTION_RATE",
    "MAX_STEERING_CORRECTION",
    "HermiesEnv",
    "HermiesRandomEnv",
    "HermiesRotateEnv",
    "HermiesTranslateEnv",
    "RewardWeights",
    "check_action",
    "check_rate",
]

TaskFactory = Callable[[VehicleSpec, np.random.Generator, float], Plan]

#: Set while a vector env builds its sub-envs: they get no simulation of their own (it attaches them).
_DEFER_SIMULATION: ContextVar[bool] = ContextVar("hermies_defer_simulation", default=False)


@contextmanager
def deferred_simulation() -> Iterator[None]:
    """Within it, a new :class:`HermiesEnv` builds no simulation: the caller must
    :meth:`~HermiesEnv.attach` it to one (as :class:`~hermies_env.vector.HermiesVectorEnv` does)."""
    token = _DEFER_SIMULATION.set(True)
    try:
        yield
    finally:
        _DEFER_SIMULATION.reset(token)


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
    default). With ``setpoint_reference="plan"`` (the default of ``-v2`` through the
    Motor Driver) the velocity target is measured from the plan's instead: value ``a``
    of wheel ``i`` asks for ``v_i + a * velocity_full_scale``, clipped to
    ``+-velocity_full_scale``, where ``v_i`` is the plan's velocity for the end of the
    step (the observation's ``plan_velocity``), so ``a = 0`` follows the plan. Either
    way, values outside ``[-1, 1]`` are clipped (the motor and the setpoint
    saturate); NaN, inf or a wrong shape raise ``ValueError``.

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
    corrections (N); :mod:`hermies_env.sensors` defines the sensors' readings. Last, the
    registered blocks named in ``observation_blocks``
    (:func:`~hermies_env.observation.register_observation_block`), in that order.
    ``env.layout`` (:class:`~hermies_env.observation.ObservationLayout`) gives every
    block's offset; ``env.config`` (:class:`~hermies_env.config.EnvConfig`) the whole
    configuration, validated once from the arguments.

    ## Rewards

    ``reward = sum_k reward_<k>``, each term in ``info`` (``reward_<k> = w.k * term_k``,
    ``w``: ``reward_weights``), from the table :data:`hermies_env.rewards.REWARD_TABLE`
    (built in: ratio, tracking, effort, slip; more from
    :func:`~hermies_env.rewards.register_reward_term`, switched on by naming them in
    ``reward_weights``):

    {reward_table}

    with ``q`` the encoder distances, ``p`` the planned distances and ``a`` the action.

    ## Starting State

    At rest at the origin, steering straight ahead; the plan starts with the
    wheels steered at rest. ``HermiesRandom-v0`` draws task and physics from
    the ``reset`` seed. ``reset``'s info has ``step``'s keys, in the same order, at the
    state at the reset (reward terms 0), then ``goal_ratio`` and ``plan_kind``.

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
    | ``reward_weights`` | ``RewardWeights()`` | or a dict of weights by term name |
    | ``observe_ground_truth`` | ``False`` | append pose and wheel ground speeds |
    | ``render_mode`` | ``None`` | ``"rgb_array"`` or ``"human"`` |
    | ``action_mode`` | ``"torque"`` | or ``"motor_driver"`` (see Action Space) |
    | ``wheel_driver_hz`` | ``control_hz`` | the rate of ``step``: each action holds for ``control_hz / wheel_driver_hz`` Motor Driver ticks (the report's Wheel Driver: 20 Hz) |
    | ``wheel_driver_latency`` | 0 | s, whole control periods up to one step: until then the previous action holds |
    | ``sensors`` | ``()`` | names from ``("gyro", "pose_fix")`` (:mod:`hermies_env.sensors`) |
    | ``sensor_params`` | ``None`` | ``{name: GyroSpec / PoseFixSpec or a dict of its fields}`` for sensors switched on |
    | ``steering_correction`` | ``None`` | largest steering correction, rad, in (0, 0.2]: N more action values (see Action Space) |
    | ``steering_correction_rate`` | 0.1 | the correction's rate limit, rad/s, > 0 |
    | ``observation_blocks`` | ``()`` | registered blocks to append (:func:`~hermies_env.observation.register_observation_block`) |
    | ``swivel_model`` | ``"coulomb"`` | the casters' swivel friction: ``"coulomb"`` or ``"regularised"`` (:data:`~hermies_env.config.SWIVEL_MODELS`) |
    | ``caster_solver`` | ``"v0"`` | how the casters are solved: Chipmunk's joints, ``"v0"`` or ``"resolved"`` (``-v3``'s default), or ``"implicit"``, massless forks in the contact solve (``-v4``'s default; Coulomb swivels only) (:data:`~hermies_env.config.CASTER_SOLVERS`) |
    | ``setpoint_reference`` | ``"absolute"`` | ``"plan"``: a Motor Driver action's velocity target is measured from the plan's (see Action Space; ``action_mode="motor_driver"`` only) |

    ## Version History

    * v0: initial version. The default ``physics_hz`` is 100 Hz (one implicit physics
      step per control step) since the batch-first core; it was 1000 Hz. Against 4000 Hz
      physics, Table 3's metrics move by at most 0.017 points of ratio error, 0.029 points
      of rotation error and 6.4 mm of final position; random tasks' by up to 0.28 points of
      ratio error, 1.3 points of rotation error and 2.9 cm (the casters' Coulomb swivel
      friction; the README's convergence table, ``python -m experiments.convergence --caster-solver v0``;
      ``physics_hz=500``, ``swivel_model="regularised"`` or ``caster_solver="resolved"`` for
      better).
    * v1: the defaults a standard learner learns from (``hermies_env.ENV_VERSIONS["v1"]``; the
      physics, the tasks, the spaces' meaning and ``-v0`` are unchanged). (1) The observation
      ends with the ``tracking_error`` block (per wheel, planned minus encoder distance, m,
      soft-clipped at 0.1 m; ``8 N + 1 + N`` values): the error to close is otherwise a
      millimetre difference of two values that grow to metres, which ``VecNormalize`` scales
      away. (2) ``reward_weights`` tracking 10 and ratio 0.2 (v0: 1 and 0.02): with v0's
      weights the ``slip`` and ``effort`` terms drown the position signal a policy must learn.
      (3) With ``action_mode="motor_driver"``, ``wheel_driver_hz=20``, the report's Wheel Driver
      rate (v0: 100 Hz): at 100 Hz the Motor Driver's rate limit filters most exploration noise
      away. These are what the project's own PPO table used (``agents/config.py``). Measured
      (``python -m experiments.learnable``: stable-baselines3's PPO with its default
      hyperparameters, 8 sub-envs, ``VecNormalize``, 300k steps, seed 0, Rotate through the
      Motor Driver): v1 -2.06 % ratio error, -21 % true rotation error, 1.29 m from the goal;
      v0, same seed and budget: -3.24 %, -53 %, 3.09 m. Better; seed 0 is one of v1's two seeds
      of five above 1 % (the v2 entry has all five). A kwarg passed to
      ``gym.make`` replaces the version's default of that name as a whole.
    * v2: v1 with, through the Motor Driver, ``setpoint_reference="plan"``: an action's velocity
      target is measured from the plan's (value ``a`` asks for ``v_plan + a *
      velocity_full_scale``; see Action Space), so the zero action follows the plan as the
      independent-wheel controller does. On v1 a policy must first learn to reproduce the
      plan's velocity from its observation before it can learn to correct it. Torque actions,
      the physics, the tasks, the spaces and v0 and v1 are unchanged; controllers built with
      ``from_env`` send the same setpoints on either version. Measured (``python -m
      experiments.learnable``, as for v1, seeds 0-4): absolute ratio error 1.20 / 0.43 / 0.71 /
      0.50 / 0.55 % against v1's 2.06 / 0.59 / 0.34 / 0.004 / 4.58 % (at most 1 % in four seeds
      of five against three), final position 0.83-1.08 m against 1.08-1.95 m, nearer the goal
      in every seed; seeds 5-9 0.54 / 0.03 / 0.17 / 1.33 / 0.32 % (8 of 10 at most 1 %). With
      CleanRL's PPO settings (``--recipe cleanrl``, seeds 0-4) every seed is at 0.07 % or less.
    * v3: v2 with ``caster_solver="resolved"``: Chipmunk solves the casters' joints with each
      contact's anchor where the contact is when it solves (v0 left it ``speed * dt`` behind,
      which made a slipping swivel's sideways force 8 % short at 0.4 m/s), the groove first and
      40 iterations instead of 10 (a sticking swivel's light fork passes the groove's impulse on
      slowly). At 100 Hz against 4 kHz, random tasks' true rotation moves by at most 0.75 points
      (one episode at the stick limit; the other 19 within 0.15; v0: 1.31, 1.15 and 0.47 points in
      three), Table 3's by at most 0.05; the vector env's step costs 1.19x v0's. The spaces, the
      tasks and every other default are v2's; v0 to v2 are unchanged (the README's convergence
      study, ``python -m experiments.convergence --caster-solver resolved``).
    * v4: v2 with ``caster_solver="implicit"``: no Chipmunk joints; each caster is a massless
      fork (its mass rides on the chassis at the swivel axis) whose contact's sideways force (a
      stick in series with the smaller of the swivel's ``T_s / trail`` and the wheel's ``mu N``)
      and rolling resistance join the drive wheels' implicit contact solve, so a sticking swivel is
      solved with the tyres in one convex step. On v3 the one random task whose swivel hovers at
      the stick limit stayed 0.75 points of true rotation off 4 kHz physics at 100 Hz, and its
      answer moved with Chipmunk's iteration count at every rate (sequential impulses that have not
      converged hold the stick like a spring); with the implicit casters it converges with the rate
      (the README's convergence study, ``python -m experiments.convergence --caster-solver
      implicit``). The spaces, the tasks and every other default are v2's; v0 to v3 are unchanged.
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
        observation_blocks: tuple[str, ...] = (),
        swivel_model: str = "coulomb",
        setpoint_reference: str = "absolute",
        caster_solver: str = "v0",
    ) -> None:
        self.base_vehicle = resolve_vehicle(vehicle)
        self.config = EnvConfig.from_kwargs(
            self.base_vehicle.n_wheels, len(self.base_vehicle.casters), control_hz=control_hz,
            physics_hz=physics_hz, reward_weights=reward_weights, observe_ground_truth=observe_ground_truth,
            action_mode=action_mode, wheel_driver_hz=wheel_driver_hz, wheel_driver_latency=wheel_driver_latency,
            sensors=sensors, sensor_params=sensor_params, steering_correction=steering_correction,
            steering_correction_rate=steering_correction_rate, observation_blocks=observation_blocks,
            swivel_model=swivel_model, setpoint_reference=setpoint_reference, caster_solver=caster_solver,
        )  # fmt: skip
        self.task = self._check_task(task)
        if randomization is not None and not isinstance(randomization, Randomization):
            raise ValueError(f"randomization must be a Randomization or None, got {randomization!r}")
        self.randomization = randomization
        self.reward_weights = self.config.reward_weights
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.render_mode = render_mode
        low, high = self.layout.bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.action_size,), dtype=np.float32)
        self.vehicle = self.base_vehicle
        self.plan: Plan = (
            self.task
            if isinstance(self.task, Plan)
            else self.task(self.vehicle, np.random.default_rng(0), self.dt)
        ).padded(self.hold)
        self._renderer = None
        self._action = np.zeros((1, self.action_size))
        self._index = np.zeros(1, dtype=np.intp)  # the vehicle stepped by step(): row 0 of its own simulation
        self._rows = slice(0, 1)
        self._shared = False
        if not _DEFER_SIMULATION.get():
            self.attach(Simulation(self.config, 1), 0)
            self._shared = False

    def _check_task(self, task: Any) -> Plan | TaskFactory:
        if task is None:
            return tasks.rotation(self.base_vehicle, dt=self.dt)
        if isinstance(task, Plan):
            if abs(task.dt - self.dt) > 1e-12:
                raise ValueError(f"task was sampled at dt={task.dt} s, the control period is {self.dt} s")
            if task.n_wheels != self.n_wheels:
                raise ValueError(f"task has {task.n_wheels} wheels, the vehicle {self.n_wheels}")
        elif not callable(task):
            raise ValueError(f"task must be a Plan or a callable (vehicle, rng, dt) -> Plan, got {task!r}")
        return task

    # ------------------------------------------------------------ the simulation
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
        if simulation.config != self.config:
            raise ValueError(
                f"simulation must have this env's configuration, got {simulation.config} for {self.config}"
            )
        self._sim = simulation
        self._slot = int(slot)
        self._shared = True
        self.plant = VehiclePlant(fleet=simulation.fleet, index=self._slot)
        simulation.load(self._slot, self.vehicle, self.plan, self.reward_weights)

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
        self._sim.load(self._slot, self.vehicle, self.plan, self.reward_weights, self.np_random)
        info = self._sim.infos(slice(self._slot, self._slot + 1))[0]
        info["goal_ratio"] = self.plan.goal_ratio
        info["plan_kind"] = self.plan.kind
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
        if sim.terminated[0]:
            raise RuntimeError("step() called after the plan terminated: call reset()")
        self._action[0] = a
        sim.step(self._action, index=self._index)
        terminated = bool(sim.terminated[0])
        info = sim.infos(self._rows)[0]
        if terminated:
            info["episode_metrics"] = sim.episode_metrics(0)
        if self.render_mode == "human":
            self.render()
        return sim.obs[0].copy(), float(sim.reward[0]), terminated, False, info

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


def _check_direction(direction: Any) -> int:
    if isinstance(direction, bool) or direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    return int(direction)


#: HermiesEnv's attributes that read its configuration (:class:`~hermies_env.config.EnvConfig`).
CONFIG_ATTRIBUTES = (
    "action_mode", "control_hz", "physics_hz", "dt", "substeps", "physics_dt", "wheel_driver_hz", "hold",
    "step_dt", "wheel_driver_latency", "latency_ticks", "observe_ground_truth", "sensors", "steering_correction",
    "steering_correction_rate", "n_wheels", "layout", "action_size", "observation_blocks", "setpoint_reference",
    "caster_solver",
)  # fmt: skip


def _config_property(name: str) -> property:
    return property(lambda self: getattr(self.config, name), doc=f"``config.{name}`` (:class:`EnvConfig`).")


for _name in CONFIG_ATTRIBUTES:
    setattr(HermiesEnv, _name, _config_property(_name))
HermiesEnv.__doc__ = HermiesEnv.__doc__.replace(
    "{reward_table}", "\n    ".join(reward_table_markdown().splitlines())
)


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
        angle_deg = check_number("angle_deg", angle_deg, positive=True)
        try:
            center = tuple(check_number(f"center[{i}]", c) for i, c in enumerate(center))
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
        distance = check_number("distance", distance, positive=True)
        heading_deg = check_number("heading_deg", heading_deg)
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
