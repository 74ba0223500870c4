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
from hermies_env.observation import ObservationLayout
from hermies_env.plant import VehiclePlant
from hermies_env.randomization import Randomization
from hermies_env.tasks import Plan
from hermies_env.vehicle import VehicleSpec, resolve_vehicle

TaskFactory = Callable[[VehicleSpec, np.random.Generator, float], Plan]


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
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"reward weight {name} must be >= 0, got {v!r}")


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

    ``Box(-1, 1, (N,), float32)``: motor torque command of each drive wheel as a
    fraction of its torque limit (wheel order as in the vehicle spec; for
    HERMIES-III wheel 1 is the right, wheel 2 the left). Values outside
    ``[-1, 1]`` are clipped (the motor saturates); NaN, inf or a wrong shape
    raise ``ValueError``.

    ## Observation Space

    ``Box(float32)`` of ``8 N + 1`` values: what the robot measures and the plan
    (see :mod:`hermies_env.observation` for the table of blocks, units and
    bounds). With ``observe_ground_truth=True``, ``3 + N`` ground-truth values
    follow (true pose, true wheel ground speeds).

    ## Rewards

    ``reward = reward_ratio + reward_tracking + reward_effort + reward_slip``,
    each term in ``info``:

    | term | value |
    |---|---|
    | ``reward_ratio`` | ``-w.ratio * 100 * |q - (q.p) p / |p|^2| / max(|p|, 0.1 m)`` |
    | ``reward_tracking`` | ``-w.tracking * mean_i |q_i - p_i|`` (m) |
    | ``reward_effort`` | ``-w.effort * mean_i a_i^2`` |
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
    | ``physics_hz`` | 1000 | a multiple of ``control_hz`` |
    | ``randomization`` | ``None`` | a ``Randomization``: redraw the vehicle at every reset |
    | ``reward_weights`` | ``RewardWeights()`` | or a dict of its fields |
    | ``observe_ground_truth`` | ``False`` | append pose and wheel ground speeds |
    | ``render_mode`` | ``None`` | ``"rgb_array"`` or ``"human"`` |

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        vehicle: VehicleSpec | str = "hermies_iii",
        task: Plan | TaskFactory | None = None,
        control_hz: float = 100.0,
        physics_hz: float = 1000.0,
        randomization: Randomization | None = None,
        reward_weights: RewardWeights | dict[str, float] | None = None,
        observe_ground_truth: bool = False,
        render_mode: str | None = None,
    ) -> None:
        self.base_vehicle = resolve_vehicle(vehicle)
        for name, hz in (("control_hz", control_hz), ("physics_hz", physics_hz)):
            if not math.isfinite(hz) or hz <= 0:
                raise ValueError(f"{name} must be > 0 Hz, got {hz!r}")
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
        if reward_weights is None:
            reward_weights = RewardWeights()
        elif isinstance(reward_weights, dict):
            reward_weights = RewardWeights(**reward_weights)
        self.reward_weights = reward_weights
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.observe_ground_truth = bool(observe_ground_truth)

        n = self.base_vehicle.n_wheels
        self.n_wheels = n
        self.layout = ObservationLayout(n, self.observe_ground_truth)
        low, high = self.layout.bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)
        self.vehicle = self.base_vehicle
        self.plant = VehiclePlant(self.vehicle)
        self.plan: Plan = (
            task if isinstance(task, Plan) else task(self.vehicle, np.random.default_rng(0), self.dt)
        )
        self._renderer = None
        self._reset_episode()

    # ---------------------------------------------------------------- helpers
    def _reset_episode(self) -> None:
        n = self.n_wheels
        self.k = 0
        self._enc = np.zeros(n)
        self._enc_vel = np.zeros(n)
        self._torque_sq = 0.0
        self._path_length = 0.0
        self._last_pose = self.plant.pose
        self.history: list[np.ndarray] = [self._last_pose.copy()]
        self._torque_limit = np.array([w.torque_limit for w in self.vehicle.wheels])
        self._mpc = min(w.metres_per_click for w in self.vehicle.wheels)

    def _observation(self) -> np.ndarray:
        p = self.plan
        k = self.k
        nxt = min(k + 1, p.n_steps)
        blocks = [
            self._enc,
            self._enc_vel,
            self.plant.steering_reading,
            p.velocity[nxt],
            p.distance[nxt],
            p.steering[nxt],
            p.acceleration[k],
            p.steering_rate[k],
            [k / p.n_steps],
        ]
        if self.observe_ground_truth:
            blocks += [self.plant.pose, self.plant.contact.ground_speed]
        return np.concatenate(blocks).astype(np.float32)

    def _ratio(self, q: np.ndarray) -> tuple[float, float]:
        """(rotation ratio, its error in percent against the plan's goal)."""
        if abs(q[1]) < self._mpc:
            return math.nan, math.nan
        ratio = float(q[0] / q[1])
        goal = self.plan.goal_ratio
        return ratio, 100.0 * (ratio - goal) / goal if math.isfinite(goal) else math.nan

    def _info(self, action, torque, terms, pose, contact, slip_speed) -> dict[str, Any]:
        plant = self.plant
        q = self._enc
        ratio, ratio_err = self._ratio(q)
        force = np.hypot(contact.force[:, 0], contact.force[:, 1])
        info: dict[str, Any] = {
            "time": self.k * self.dt,
            "wheel_distance": q.copy(),
            "rotation_ratio": ratio,
            "ratio_error_pct": ratio_err,
            "pose": pose.copy(),
            "slip_velocity": slip_speed,
            "tyre_force": force,
            "normal_load": plant.wheel_loads.copy(),
            "friction_utilization": force / plant.friction_limit,
            "torque": torque.copy(),
            **terms,
        }
        if self.n_wheels > 2:
            p = self.plan.distance[self.k]
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = (
                    (q / q[0]) / (p / p[0]) - 1.0
                    if abs(q[0]) >= self._mpc and abs(p[0]) > 1e-9
                    else np.full(self.n_wheels, np.nan)
                )
            info["wheel_ratio_error_pct"] = 100.0 * rel
        return info

    def episode_metrics(self) -> dict[str, float]:
        """The episode's summary so far (complete once the plan has terminated)."""
        plan = self.plan
        pose = self.plant.pose
        planned_end = plan.pose[min(self.k, plan.n_steps)]
        if plan.progress_kind == "rotation":
            planned = plan.pose[min(self.k, plan.n_steps), 2]
            achieved = pose[2] - self.history[0][2]
        else:
            planned = float(np.hypot(*np.diff(plan.pose[: self.k + 1, :2], axis=0).T).sum())
            achieved = self._path_length
        progress = 100.0 * (achieved - planned) / planned if abs(planned) > 1e-9 else math.nan
        _, ratio_err = self._ratio(self._enc)
        steps = max(self.k, 1)
        return {
            "ratio_error_pct": ratio_err,
            "rotation_error_pct": progress,
            "final_position_error_m": float(np.hypot(*(pose[:2] - planned_end[:2]))),
            "peak_friction_utilization": float(self.plant.peak_utilization.max()),
            "rms_torque": math.sqrt(self._torque_sq / (steps * self.n_wheels)),
        }

    # -------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.randomization is not None:
            self.vehicle = self.randomization.sample_vehicle(self.base_vehicle, self.np_random)
            self.plant = VehiclePlant(self.vehicle)
        else:
            self.plant.reset()
        if not isinstance(self.task, Plan):
            self.plan = self.task(self.vehicle, self.np_random, self.dt)
        self._reset_episode()
        info = {"goal_ratio": self.plan.goal_ratio, "plan_kind": self.plan.kind}
        if self.render_mode == "human":
            self.render()
        return self._observation(), info

    def step(self, action):
        a, torque = self.prepare_action(action)
        # simulate the substeps (zero-order hold on torque and steering target)
        self.plant.run(torque, self.plan.steering[self.k + 1], self.physics_dt, self.substeps)
        return self.finish_step(a, torque)

    # The two halves of ``step`` around the physics, so that a vector env can step
    # many plants at once in between (hermies_env.vector).
    def prepare_action(self, action) -> tuple[np.ndarray, np.ndarray]:
        """Validate an action; return it clipped to [-1, 1] and as motor torques (N*m)."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.n_wheels,):
            raise ValueError(f"action must have shape ({self.n_wheels},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        if self.k >= self.plan.n_steps:
            raise RuntimeError("step() called after the plan terminated: call reset()")
        a = np.clip(a, -1.0, 1.0)
        return a, a * self._torque_limit

    @property
    def steering_target(self) -> np.ndarray:
        """The servos' target during the current control step, rad."""
        return self.plan.steering[self.k + 1]

    def finish_step(self, a: np.ndarray, torque: np.ndarray):
        """After the physics of one control step: observe, reward, info (the rest of ``step``)."""
        plant = self.plant
        self.k += 1
        # observe
        enc = plant.encoder_distance
        self._enc_vel = (enc - self._enc) / self.dt
        self._enc = enc
        pose = plant.pose
        self._path_length += float(np.hypot(*(pose[:2] - self._last_pose[:2])))
        self._last_pose = pose
        self.history.append(pose)
        self._torque_sq += float(np.dot(torque, torque))
        # reward terms
        w = self.reward_weights
        p = self.plan.distance[self.k]
        pn = float(np.linalg.norm(p))
        orth = enc - (enc @ p) / (pn * pn) * p if pn > 0 else enc
        contact = plant.contact
        slip_speed = np.hypot(contact.slip[:, 0], contact.slip[:, 1])
        n = self.n_wheels
        terms = {
            "reward_ratio": -w.ratio * 100.0 * float(np.linalg.norm(orth)) / max(pn, 0.1),
            "reward_tracking": -w.tracking * (float(np.abs(enc - p).sum()) / n),
            "reward_effort": -w.effort * (float((a * a).sum()) / n),
            "reward_slip": -w.slip * (float(slip_speed.sum()) / n),
        }
        reward = sum(terms.values())
        # info
        terminated = self.k >= self.plan.n_steps
        info = self._info(a, torque, terms, pose, contact, slip_speed)
        if terminated:
            info["episode_metrics"] = self.episode_metrics()
        if self.render_mode == "human":
            self.render()
        return self._observation(), float(reward), terminated, False, info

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
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {direction!r}")
        if not math.isfinite(angle_deg) or angle_deg <= 0:
            raise ValueError(f"angle_deg must be > 0, got {angle_deg!r}")
        spec = resolve_vehicle(vehicle)
        plan = tasks.rotation(spec, direction * math.radians(angle_deg), tuple(center), dt=1.0 / control_hz)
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
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {direction!r}")
        if not math.isfinite(distance) or distance <= 0:
            raise ValueError(f"distance must be > 0 m, got {distance!r}")
        spec = resolve_vehicle(vehicle)
        plan = tasks.translation(spec, direction * distance, math.radians(heading_deg), dt=1.0 / control_hz)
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
