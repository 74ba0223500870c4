"""The batch-first simulation behind every environment: ``M`` vehicles, each on its own plan.

:class:`Simulation` owns a :class:`~hermies_env.fleet.Fleet` (the physics) and
the episode arrays of :mod:`hermies_env.core` (episode state, wheel readings,
padded plan tables, pose history, observations). One :meth:`Simulation.step` is
the whole control step of every active vehicle in one compiled call
(:func:`hermies_env.core.control_step`). :class:`~hermies_env.env.HermiesEnv` is
a view on one vehicle of a simulation (by default a simulation of one), and
:class:`~hermies_env.vector.HermiesVectorEnv` steps one simulation of ``M``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hermies_env import core
from hermies_env.fleet import Fleet
from hermies_env.observation import ObservationLayout
from hermies_env.sensors import SENSOR_NOISE, SensorSuite, draw_noise
from hermies_env.tasks import Plan
from hermies_env.vehicle import VehicleSpec


class Simulation:
    """``num_vehicles`` vehicles with ``n_wheels`` drive wheels and ``n_casters`` casters each.

    Parameters
    ----------
    num_vehicles, n_wheels, n_casters:
        Sizes ``M``, ``N``, ``C`` (every vehicle loaded must have ``N`` and ``C``).
    dt:
        Control period, s (> 0).
    substeps:
        Physics steps per control period (>= 1).
    ground_truth:
        Observations carry the ground-truth blocks.
    compiled_io:
        See :class:`~hermies_env.fleet.SpaceIO` (``None``: compiled when available).
    action_mode:
        ``"torque"`` or ``"motor_driver"`` (:func:`hermies_env.core.command`).
    hold:
        Motor Driver ticks per step (>= 1): each action holds for ``hold`` control periods.
    latency:
        Ticks (0 .. ``hold``) before an action takes effect; until then the previous one holds.
    sensors:
        The :class:`~hermies_env.sensors.SensorSuite` (default: none).
    steering_correction:
        Largest steering correction, rad (``None``: the action has no correction values).
    steering_correction_rate:
        The correction's rate limit, rad/s (> 0 with a correction).

    Attributes
    ----------
    fleet:
        The physics.
    episode:
        (M,) :data:`~hermies_env.core.EPISODE`.
    readings:
        (M, N) :data:`~hermies_env.core.WHEEL_READINGS`.
    torque, target:
        (M, N) the last step's commanded torques (N m) and steering targets (rad).
    plan, plan_pose:
        (M, R, N) :data:`~hermies_env.core.PLAN_SAMPLE` and (M, R)
        :data:`~hermies_env.core.PLAN_POSE`: the plans, padded to ``R`` samples.
    history:
        (M, R, 3) the pose after each control step (row 0: at the reset).
    obs:
        (M, D) float32 observations (row ``m`` current after :meth:`load` and
        after each step of vehicle ``m``).
    sensor_noise:
        (M, R) :data:`~hermies_env.sensors.SENSOR_NOISE`: each episode's sensor noise,
        drawn by :meth:`load`.
    options:
        (1,) :data:`~hermies_env.core.STEP_OPTIONS`.
    info_rows:
        (M, I) float64: each vehicle's last step's info values, reward and end
        flag (slots: :func:`hermies_env.core.info_slices`, ``core.I_REWARD``,
        ``core.I_TERMINATED``).
    plans:
        The :class:`~hermies_env.tasks.Plan` objects loaded.
    """

    def __init__(
        self,
        num_vehicles: int,
        n_wheels: int,
        n_casters: int,
        dt: float,
        substeps: int,
        ground_truth: bool = False,
        compiled_io: bool | None = None,
        action_mode: str = "torque",
        hold: int = 1,
        latency: int = 0,
        sensors: SensorSuite | None = None,
        steering_correction: float | None = None,
        steering_correction_rate: float = 0.0,
    ) -> None:
        if isinstance(dt, bool) or not isinstance(dt, float | int) or not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.fleet = Fleet(num_vehicles, n_wheels, n_casters, compiled_io)
        m, n = self.fleet.num_vehicles, self.fleet.n_wheels
        self.num_vehicles, self.n_wheels = m, n
        self.dt = float(dt)
        self.substeps = int(substeps)
        if isinstance(hold, bool) or not isinstance(hold, int | np.integer) or hold < 1:
            raise ValueError(f"hold must be an integer >= 1, got {hold!r}")
        if isinstance(latency, bool) or not isinstance(latency, int | np.integer) or not 0 <= latency <= hold:
            raise ValueError(f"latency must be an integer in [0, hold={hold}], got {latency!r}")
        self.hold = int(hold)
        self.latency = int(latency)
        self.physics_dt = self.dt / self.substeps
        self.ground_truth = bool(ground_truth)
        if action_mode not in core.ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(core.ACTION_MODES)}, got {action_mode!r}")
        self.action_mode = action_mode
        self._mode = core.ACTION_MODES.index(action_mode)
        self.sensors = SensorSuite() if sensors is None else sensors
        if not isinstance(self.sensors, SensorSuite):
            raise ValueError(f"sensors must be a SensorSuite or None, got {sensors!r}")
        if self.sensors.any and abs(self.sensors.dt - self.dt) > 1e-12:
            raise ValueError(
                f"sensors were resolved for dt={self.sensors.dt} s, the control period is {self.dt} s"
            )
        corrected = steering_correction is not None
        if corrected and not (math.isfinite(steering_correction) and steering_correction > 0):
            raise ValueError(f"steering_correction must be > 0 rad or None, got {steering_correction!r}")
        if corrected and not (math.isfinite(steering_correction_rate) and steering_correction_rate > 0):
            raise ValueError(f"steering_correction_rate must be > 0 rad/s, got {steering_correction_rate!r}")
        self.steering_correction = float(steering_correction) if corrected else None
        self.action_size = (n if self._mode == core.TORQUE else 2 * n) + (n if corrected else 0)
        self.held = np.zeros((m, self.action_size))
        self.layout = ObservationLayout(n, self.ground_truth, self.sensors.names, corrected)
        self.options = core.step_options(
            self.layout,
            self.sensors,
            self.steering_correction or 0.0,
            steering_correction_rate if corrected else 0.0,
        )
        self.episode = np.zeros(m, core.EPISODE)
        self.episode["n_steps"] = 1
        self.readings = np.zeros((m, n), core.WHEEL_READINGS)
        self.torque = np.zeros((m, n))
        self.target = np.zeros((m, n))
        self.plan = np.zeros((m, 2, n), core.PLAN_SAMPLE)
        self.plan_pose = np.zeros((m, 2), core.PLAN_POSE)
        self.history = np.zeros((m, 2, 3))
        self.sensor_noise = np.zeros((m, 2), SENSOR_NOISE)
        self.obs = np.zeros((m, self.layout.size), dtype=np.float32)
        self.info_rows = np.full((m, core.info_size(n)), math.nan)
        self.info_slices = core.info_slices(n)
        self._scalar_info = [(k, v) for k, v in self.info_slices.items() if isinstance(v, int)]
        self._vector_info = [(k, v) for k, v in self.info_slices.items() if isinstance(v, slice)]
        self.plans: list[Plan | None] = [None] * m
        self._all = np.ones(m, dtype=bool)

    # ------------------------------------------------------------------ episodes
    def load(
        self,
        m: int,
        vehicle: VehicleSpec,
        plan: Plan,
        weights: tuple[float, float, float, float],
        rng: np.random.Generator | None = None,
    ) -> None:
        """Start vehicle ``m``'s episode: ``vehicle`` at rest at the origin on ``plan``.

        ``weights``: the reward weights (ratio, tracking, effort, slip). ``rng``: the
        generator the sensors' noise is drawn from (:func:`~hermies_env.sensors.draw_noise`,
        one row per sample of the plan; ``None``: ``numpy.random.default_rng(0)``); nothing
        is drawn without sensors. Row ``m`` of :attr:`obs` is the first observation afterwards.
        """
        if not isinstance(plan, Plan):
            raise ValueError(f"plan must be a Plan, got {type(plan).__name__}")
        if plan.n_steps % self.hold:
            raise ValueError(
                f"plan has {plan.n_steps} steps, not a multiple of the hold {self.hold}: use plan.padded({self.hold})"
            )
        if plan.n_wheels != self.n_wheels:
            raise ValueError(f"plan has {plan.n_wheels} wheels, the vehicles {self.n_wheels}")
        if abs(plan.dt - self.dt) > 1e-12:
            raise ValueError(f"plan was sampled at dt={plan.dt} s, the control period is {self.dt} s")
        self.fleet.load(m, vehicle)
        rows = plan.n_steps + 1
        if rows > self.plan.shape[1]:
            self._grow(rows)
        core.load_plan(plan, self.plan[m], self.plan_pose[m])
        self.plans[m] = plan
        pose = self.fleet.pose[m]
        ep = self.episode[m : m + 1]  # a view: field assignments write through
        ep[0] = 0
        ep["n_steps"] = plan.n_steps
        ep["goal_ratio"] = plan.goal_ratio
        ep["rotation"] = plan.progress_kind == "rotation"
        ep["min_metres_per_click"] = min(w.metres_per_click for w in vehicle.wheels)
        ep["start_yaw"] = pose[2]
        ep["weights"] = weights
        self.readings[m] = 0
        self.held[m] = 0.0
        self.info_rows[m] = math.nan
        self.info_rows[m, core.I_TERMINATED] = 0.0
        self.torque[m] = 0.0
        self.history[m, 0] = pose
        noise = self.sensor_noise[m]
        if self.sensors.any:
            draw_noise(self.sensors, np.random.default_rng(0) if rng is None else rng, noise[:rows])
            noise[rows:] = 0
        gyro = 0.0
        opts = self.options[0]
        if self.sensors.gyro is not None:  # one sample at rest
            gyro = core.gyro_sample(0.0, noise[0], opts["gyro_lsb"], opts["gyro_full_scale"])
        core.observe(
            self.readings[m], self.fleet.wheel_state[m], self.fleet.vehicle[m]["steering_step"], self.plan[m],
            0, plan.n_steps, self.hold, self.dt, pose, self.ground_truth, self.obs[m],
        )  # fmt: skip
        core.observe_options(
            opts, self.readings[m], self.plan_pose[m], self.history[m], noise, 0, plan.n_steps, self.hold,
            self.dt, gyro, self.obs[m],
        )  # fmt: skip

    def _grow(self, rows: int) -> None:
        m, n = self.num_vehicles, self.n_wheels
        old = self.plan.shape[1]
        plan = np.zeros((m, rows, n), core.PLAN_SAMPLE)
        plan[:, :old] = self.plan
        plan_pose = np.zeros((m, rows), core.PLAN_POSE)
        plan_pose[:, :old] = self.plan_pose
        history = np.zeros((m, rows, 3))
        history[:, :old] = self.history
        noise = np.zeros((m, rows), SENSOR_NOISE)
        noise[:, :old] = self.sensor_noise
        self.plan, self.plan_pose, self.history, self.sensor_noise = plan, plan_pose, history, noise

    def set_weights(self, m: int, weights: tuple[float, float, float, float]) -> None:
        """Change vehicle ``m``'s reward weights from its next step on."""
        self.episode["weights"][m] = weights

    # ---------------------------------------------------------------------- step
    def step(self, action: np.ndarray, active: np.ndarray | None = None) -> None:
        """One control step of the ``active`` vehicles (default all).

        ``action`` (M, A) float64, finite: torque fractions (A = N) or Motor Driver
        commands (A = 2N), then N steering corrections if the simulation has them, as
        :func:`hermies_env.core.command` reads them; clipped to ``[-1, 1]``. The caller makes sure that no active vehicle's plan has ended.
        The results are in the active rows of :attr:`obs`, :attr:`episode`,
        :attr:`readings`, :attr:`torque` and the fleet's arrays.
        """
        active = self._all if active is None else active
        f = self.fleet
        io = f.io
        if io.compiled:
            ok = core.control_step(
                self._mode, action, self.held, active, io.handles, io.pointers, io.counts, io.state, io.out,
                f.records,
                f.wheel, f.caster, f.wheel_state, f.vehicle, f.scratch, f.body, f.caster_state,
                self.episode, self.readings, self.torque, self.target, self.plan, self.history, self.obs,
                self.info_rows, self.dt, self.substeps, self.hold, self.latency, self.ground_truth,
                self.options, self.plan_pose, self.sensor_noise,
            )  # fmt: skip
            if not ok:
                raise RuntimeError(
                    "a Pymunk batch buffer was reallocated: the space holds more bodies than expected"
                )
            return
        opts = self.options[0]
        for t in range(self.hold):
            core.command(
                self._mode, self.held if t < self.latency else action, active, f.wheel, self.episode, self.plan,
                self.readings, self.torque, self.target, self.dt, opts,
            )  # fmt: skip
            f.run(self.torque, self.target, self.physics_dt, self.substeps, active)
            core.finish_ticks(
                active, f.wheel_state, f.wheel, f.body, self.episode, self.readings, self.torque, self.plan,
                self.history, self.dt, self.info_rows, t == 0, opts, self.sensor_noise,
            )  # fmt: skip
        core.finish_steps(
            active, f.wheel_state, f.vehicle, f.body, self.episode, self.readings, self.plan, self.hold, self.dt,
            self.ground_truth, self.obs, self.info_rows, opts, self.plan_pose, self.history, self.sensor_noise,
        )  # fmt: skip
        self.held[active] = action[active]

    # ---------------------------------------------------------------- reporting
    def reward(self, m: int) -> float:
        """Vehicle ``m``'s reward of its last step."""
        return float(self.info_rows[m, core.I_REWARD])

    def terminated(self, m: int) -> bool:
        """Whether vehicle ``m``'s plan ended with its last step."""
        return bool(self.info_rows[m, core.I_TERMINATED])

    def info(self, m: int) -> dict[str, Any]:
        """Vehicle ``m``'s per-step info of its last step (new objects), as the single env reports it."""
        row = self.info_rows[m]
        values = row.tolist()
        info: dict[str, Any] = {key: values[i] for key, i in self._scalar_info}
        for key, sl in self._vector_info:
            info[key] = row[sl].copy()
        return info

    def episode_metrics(self, m: int) -> dict[str, float]:
        """Vehicle ``m``'s episode summary so far (:func:`hermies_env.core.episode_metrics`)."""
        return core.episode_metrics(
            self.episode[m],
            self.readings[m],
            self.fleet.body[m]["pose"],
            self.plan_pose[m],
            self.fleet.wheel_state[m]["peak_utilization"],
        )

    def pose_history(self, m: int) -> np.ndarray:
        """(k + 1, 3) vehicle ``m``'s poses since its reset (a view)."""
        return self.history[m, : int(self.episode[m]["k"]) + 1]
