"""The batch-first simulation behind every environment: ``M`` vehicles, each on its own plan.

:class:`Simulation` owns a :class:`~hermies_env.fleet.Fleet` (the physics) and
the episode arrays of :mod:`hermies_env.core` (episode state, wheel readings,
padded plan tables, pose history, observations, info rows, rewards, end flags). One
:meth:`Simulation.step` is the whole control step of every active vehicle in one
compiled call (:func:`hermies_env.core.control_step`; for a batch, its vehicles shared
among ``num_threads`` threads, :mod:`hermies_env.threads`), followed, when the
configuration switches any on, by the registered reward terms and observation
blocks (:mod:`hermies_env.rewards`, :mod:`hermies_env.observation`), computed with
numpy over the stepped vehicles. :class:`~hermies_env.env.HermiesEnv` is a view on
one vehicle of a simulation (by default a simulation of one), and
:class:`~hermies_env.vector.HermiesVectorEnv` steps one simulation of ``M``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hermies_env import _kernels as K
from hermies_env import _plan_kernels as PK
from hermies_env import core
from hermies_env.config import EnvConfig
from hermies_env.fleet import Fleet
from hermies_env.observation import OBSERVATION_TABLE
from hermies_env.rewards import REWARD_TABLE, RewardWeights
from hermies_env.sensors import SENSOR_NOISE, draw_noise
from hermies_env.tasks import Plan
from hermies_env.threads import VehicleThreads
from hermies_env.vehicle import VehicleSpec
from hermies_env.views import StepArrays, frozen

_ENTRY_POINTS: dict[Any, Any] = {}
#: The least work of a step that goes to more than one thread, in vehicle physics steps (vehicles
#: times physics steps per env step, about 6 us each on one core here): below it the threads'
#: hand-off (tens of microseconds, more when other processes hold the cores) costs about what
#: the second core gives. The single env (one vehicle) is always stepped on the calling thread.
#: Measured on this 2-core machine, idle, the step alone on two threads against one: Motor
#: Driver at 20 Hz (5 ticks a step) 1.38x at 16 vehicles, 1.79x at 64, 1.93x at 256; torque at
#: 100 Hz (1 tick) 1.11x at 16, 1.48x at 64, 1.60x at 256.
MIN_PARALLEL_WORK = 64


def _entry_point(kernel: Any, args: tuple) -> Any:
    """The compiled entry point of ``kernel`` (:func:`hermies_env.core.control_step` or
    :func:`~hermies_env.core.control_chunks`) for ``args``.

    Their arguments always have the same types (C-contiguous, writeable arrays of fixed dtypes
    and dimensions, the records of :mod:`hermies_env.core`), so the types are resolved (and
    the kernel compiled, or loaded from Numba's cache) once, and later calls skip Numba's type
    resolution of the records (a few microseconds of every step)."""
    entry = _ENTRY_POINTS.get(kernel)
    if entry is None:
        entry = kernel.compile(tuple(kernel.typeof_pyval(a) for a in args))
        _ENTRY_POINTS[kernel] = entry
    return entry


class Simulation:
    """``num_vehicles`` vehicles of the kind ``config`` describes (its wheels, casters, rates,
    action mode, sensors, observation layout and reward terms).

    Attributes
    ----------
    config:
        The :class:`~hermies_env.config.EnvConfig`.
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
        (M, I) float64: each vehicle's info values of its last step (or of its reset),
        slots :attr:`info_slices`.
    reward, terminated:
        (M,) each vehicle's last reward and whether its plan ended with its last step.
    held:
        (M, A) each vehicle's last action.
    term_weights:
        (M, E) each vehicle's weights of the registered reward terms switched on.
    plans:
        The :class:`~hermies_env.tasks.Plan` objects loaded.
    threads:
        The :class:`~hermies_env.threads.VehicleThreads` that step a batch: one thread, the
        caller's, unless replaced (the vector env puts its ``num_threads`` there). The
        results do not depend on it, and it is not part of the simulation's state.
    """

    def __init__(self, config: EnvConfig, num_vehicles: int) -> None:
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be an EnvConfig, got {type(config).__name__}")
        self.config = config
        self.fleet = Fleet(
            num_vehicles, config.n_wheels, config.n_casters, swivel_slip=config.swivel_slip,
            solver_iterations=config.solver_iterations, anchor_lead=config.anchor_lead,
            implicit_casters=config.caster_solver == "implicit",
        )  # fmt: skip
        if not self.fleet.io.compiled:
            raise RuntimeError("the compiled Pymunk link is unavailable: the simulation needs it")
        m, n = self.fleet.num_vehicles, config.n_wheels
        self.num_vehicles, self.n_wheels = m, n
        self.terms = config.reward_weights.terms
        self.blocks = config.observation_blocks
        self.options = core.step_options(config)
        self.episode = np.zeros(m, core.EPISODE)
        self.episode["n_steps"] = 1
        self.readings = np.zeros((m, n), core.WHEEL_READINGS)
        self.torque = np.zeros((m, n))
        self.target = np.zeros((m, n))
        self.plan = np.zeros((m, 2, n), core.PLAN_SAMPLE)
        self.plan_pose = np.zeros((m, 2), core.PLAN_POSE)
        self.history = np.zeros((m, 2, 3))
        self.sensor_noise = np.zeros((m, 2), SENSOR_NOISE)
        self.obs = np.zeros((m, config.layout.size), dtype=np.float32)
        self.info_rows = np.full((m, core.info_size(n, len(self.terms))), math.nan)
        self.reward = np.zeros(m)
        self.terminated = np.zeros(m, dtype=bool)
        self.held = np.zeros((m, config.action_size))
        self.term_weights = np.zeros((m, len(self.terms)))
        self.info_slices = core.info_slices(n, self.terms)
        self.info_spec = core.info_spec(self.info_slices)
        self.plans: list[Plan | None] = [None] * m
        self._all = np.ones(m, dtype=bool)
        self.threads = VehicleThreads(1)

    @property
    def dt(self) -> float:
        """Control period, s (``config.dt``)."""
        return self.config.dt

    # ------------------------------------------------------------------ episodes
    def load(
        self,
        m: int,
        vehicle: VehicleSpec,
        plan: Plan,
        weights: RewardWeights,
        rng: np.random.Generator | None = None,
    ) -> None:
        """Start vehicle ``m``'s episode: ``vehicle`` at rest at the origin on ``plan``.

        ``weights``: the reward weights (the registered terms they switch on must be this
        simulation's). ``rng``: the generator the sensors' noise is drawn from
        (:func:`~hermies_env.sensors.draw_noise`, one row per sample of the plan; ``None``:
        ``numpy.random.default_rng(0)``); nothing is drawn without sensors. Row ``m`` of
        :attr:`obs` and of :attr:`info_rows` hold the state at the reset afterwards.
        """
        self._check_episode(plan, weights)
        self.fleet.load(m, vehicle)
        rows = plan.n_steps + 1
        if (
            rows > self.plan.shape[1]
        ):  # by half at least: a first reset of M vehicles copies them once or twice
            self._grow(max(rows, self.plan.shape[1] * 3 // 2))
        self.plans[m] = plan
        self._write_plan(m, plan)
        pose = self.fleet.pose[m]
        ep = self.episode[m : m + 1]  # a view: field assignments write through
        K.zero(ep)
        ep["n_steps"] = plan.n_steps
        ep["goal_ratio"] = plan.goal_ratio
        ep["rotation"] = plan.progress_kind == "rotation"
        ep["min_metres_per_click"] = min(w.metres_per_click for w in vehicle.wheels)
        ep["start_yaw"] = pose[2]
        ep["weights"] = weights.as_tuple()
        self.term_weights[m] = [w for _, w in weights.extra]
        K.zero(self.readings[m])
        self.held[m] = 0.0
        self.reward[m] = 0.0
        self.terminated[m] = False
        self.torque[m] = 0.0
        self.history[m, 0] = pose
        noise = self.sensor_noise[m]
        sensors = self.config.sensors
        if sensors.any:
            draw_noise(sensors, np.random.default_rng(0) if rng is None else rng, noise[:rows])
            noise[rows:] = 0
        gyro = 0.0
        opts = self.options[0]
        if sensors.gyro is not None:  # one sample at rest
            gyro = core.gyro_sample(0.0, noise[0], opts["gyro_lsb"], opts["gyro_full_scale"])
        core.reset_vehicle(self.physics(), self.episodes(), m, self.options, gyro)
        if self.blocks:
            self._extensions(np.array([m]), rewards=False)

    def _check_episode(self, plan: Plan, weights: RewardWeights) -> None:
        if not isinstance(plan, Plan):
            raise ValueError(f"plan must be a Plan, got {type(plan).__name__}")
        hold = self.config.hold
        if plan.n_steps % hold:
            raise ValueError(
                f"plan has {plan.n_steps} steps, not a multiple of the hold {hold}: use plan.padded({hold})"
            )
        if plan.n_wheels != self.n_wheels:
            raise ValueError(f"plan has {plan.n_wheels} wheels, the vehicles {self.n_wheels}")
        if abs(plan.dt - self.dt) > 1e-12:
            raise ValueError(f"plan was sampled at dt={plan.dt} s, the control period is {self.dt} s")
        if not isinstance(weights, RewardWeights) or weights.terms != self.terms:
            raise ValueError(
                f"weights must be RewardWeights switching on the registered terms {list(self.terms)}, got {weights!r}"
            )

    def _grow(self, rows: int) -> None:
        m = self.num_vehicles
        old = self.plan.shape[1]
        history = np.zeros((m, rows, 3))
        history[:, :old] = self.history
        noise = np.zeros((m, rows), SENSOR_NOISE)
        noise[:, :old] = self.sensor_noise
        self.history, self.sensor_noise = history, noise
        self._write_plans(rows)

    def _write_plans(self, rows: int) -> None:
        """New padded plan tables of ``rows`` rows, each loaded vehicle's written from its plan (the
        others' zero): what :meth:`load` writes at that size, whenever the plan was loaded."""
        m, n = self.num_vehicles, self.n_wheels
        self.plan = np.zeros((m, rows, n), core.PLAN_SAMPLE)
        self.plan_pose = np.zeros((m, rows), core.PLAN_POSE)
        for v, plan in enumerate(self.plans):
            if plan is not None:
                self._write_plan(v, plan)

    def _write_plan(self, m: int, plan: Plan) -> None:
        tables = (plan.velocity, plan.distance, plan.steering, plan.acceleration, plan.steering_rate)
        # the padded tables: rows past the plan's end repeat its last sample
        PK.load_plan(
            *(np.asarray(a, dtype=float) for a in (*tables, plan.pose)), self.plan[m], self.plan_pose[m]
        )

    # The padded plan tables are their plans' (written again from them on unpickling), and the
    # sensors' noise is zero without sensors: a pickle (a checkpoint's training envs) leaves them out.
    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["plan"] = state["plan_pose"] = self.plan.shape[1]
        if not self.config.sensors.any:
            state["sensor_noise"] = self.sensor_noise.shape
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        rows = state.pop("plan")
        del state["plan_pose"]
        if isinstance(state["sensor_noise"], tuple):
            state["sensor_noise"] = np.zeros(state["sensor_noise"], SENSOR_NOISE)
        self.__dict__.update(state)
        self._write_plans(rows)

    # ---------------------------------------------------------------------- step
    def physics(self) -> core.Physics:
        """The :class:`~hermies_env.core.Physics` record of the fleet's current arrays."""
        f = self.fleet
        io = f.io
        return core.Physics(
            io.handles, io.pointers, io.counts, io.state, io.out, f.records,
            f.wheel, f.caster, f.wheel_state, f.vehicle, f.scratch, f.body, f.caster_state, f.caster_scratch,
        )  # fmt: skip

    def episodes(self) -> core.Episodes:
        """The :class:`~hermies_env.core.Episodes` record of this simulation's current arrays."""
        return core.Episodes(
            self.episode, self.readings, self.torque, self.target, self.plan, self.plan_pose, self.history,
            self.sensor_noise, self.obs, self.info_rows, self.reward, self.terminated, self.held,
        )  # fmt: skip

    def step(
        self, action: np.ndarray, active: np.ndarray | None = None, index: np.ndarray | None = None
    ) -> None:
        """One control step of the ``active`` vehicles (default all; ``index``: their indices, if known).

        ``action`` (M, A) float64, finite: torque fractions (A = N) or Motor Driver
        commands (A = 2N), then N steering corrections if the simulation has them, as
        :func:`hermies_env.core.command` reads them; clipped to ``[-1, 1]``. The caller
        makes sure that no active vehicle's plan has ended. The results are in the active
        rows of :attr:`obs`, :attr:`info_rows`, :attr:`reward`, :attr:`terminated`,
        :attr:`episode`, :attr:`readings`, :attr:`torque` and the fleet's arrays.
        """
        active = self._all if active is None else active
        if not (action.flags.c_contiguous and action.dtype == np.float64 and active.flags.c_contiguous):
            action, active = np.ascontiguousarray(action, np.float64), np.ascontiguousarray(active, np.bool_)
        args = (action, active, self.physics(), self.episodes(), self.options)
        config = self.config
        work = self.num_vehicles * config.hold * config.substeps
        if self.threads.num_threads > 1 and self.num_vehicles > 1 and work >= MIN_PARALLEL_WORK:
            threads = self.threads
            ok = threads.run(
                _entry_point(core.control_chunks, (*args, threads.counter, 1)), args, self.num_vehicles
            )
        else:
            ok = _entry_point(core.control_step, args)(*args)
        if not ok:
            raise RuntimeError(
                "a Pymunk batch buffer was reallocated: the space holds more bodies than expected"
            )
        if self.terms or self.blocks:
            self._extensions(np.flatnonzero(active) if index is None else index, rewards=True)

    def step_arrays(self, index: np.ndarray) -> StepArrays:
        """The read-only :class:`~hermies_env.views.StepArrays` of vehicles ``index`` (their last
        step's, or their reset's)."""
        ep = self.episode[index]
        k, n_steps = ep["k"], ep["n_steps"]
        nxt = np.minimum(k + self.config.hold, n_steps)
        rows = self.info_rows[index]
        extra = {REWARD_TABLE[name].info_key for name in self.terms}
        info = {key: frozen(rows[:, sl]) for key, sl in self.info_slices.items() if key not in extra}
        return StepArrays(
            index=frozen(index), k=frozen(k), time=frozen(k * self.dt), readings=frozen(self.readings[index]),
            plan=frozen(self.plan[index, k]), plan_next=frozen(self.plan[index, nxt]),
            pose=frozen(self.fleet.body["pose"][index]), plan_pose=frozen(self.plan_pose["pose"][index, k]),
            action=frozen(self.held[index]), info=info, dt=self.dt, step_dt=self.config.step_dt,
        )  # fmt: skip

    def _extensions(self, index: np.ndarray, rewards: bool) -> None:
        """The registered reward terms (``rewards``; else 0, at a reset) and observation blocks of vehicles ``index``."""
        arrays = self.step_arrays(index)
        s = index.shape[0]
        for j, name in enumerate(self.terms):
            slot = self.info_slices[REWARD_TABLE[name].info_key]
            if not rewards:
                self.info_rows[index, slot] = 0.0
                continue
            value = np.asarray(REWARD_TABLE[name].fn(arrays), dtype=np.float64)
            if value.shape != (s,):
                raise ValueError(f"reward term {name!r} returned shape {value.shape}, expected ({s},)")
            term = self.term_weights[index, j] * value
            self.info_rows[index, slot] = term
            self.reward[index] += term
        layout = self.config.layout
        for name in self.blocks:
            sl = layout.slices[name]
            value = np.asarray(OBSERVATION_TABLE[name].fn(arrays), dtype=np.float32)
            width = sl.stop - sl.start
            if value.shape != (s, width):
                raise ValueError(
                    f"observation block {name!r} returned shape {value.shape}, expected ({s}, {width})"
                )
            self.obs[index, sl] = value

    # ---------------------------------------------------------------- reporting
    def infos(self, index: np.ndarray | list[int]) -> list[dict[str, Any]]:
        """The info dicts of vehicles ``index`` (their last step's, or their reset's; new objects):
        :func:`hermies_env.core.build_infos`, for the single and the vector env alike."""
        return core.build_infos(self.info_rows[index], self.info_spec)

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
