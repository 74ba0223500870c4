"""The classical controllers as policies: the independent-wheel baseline and the
force/position controller of the report (Reister & Unseren, Sections 4-6).

Both follow stable-baselines3's calling convention, so evaluation code treats them
exactly like a trained PPO model::

    policy = ForcePositionController.from_env(env)
    obs, _ = env.reset(seed=0)
    action, state = policy.predict(obs, deterministic=True)

* ``predict(observation, state=None, episode_start=None, deterministic=True)``
  takes one observation ``(obs_dim,)`` or a batch ``(n_envs, obs_dim)`` (the
  layout of :mod:`hermies_env.observation`, with or without the ground-truth
  blocks, which are never read; or the env's own layout, sensors included, which
  :meth:`WheelPolicy.from_env` passes) and returns ``(action, None)``: float32 torque
  fractions in ``[-1, 1]``, ``(N,)`` or ``(n_envs, N)`` (with ``steering_correction``,
  N more values: zero, no correction, unless the controller steers). The controllers'
  integrators are kept inside the policy, one set per env of the batch; ``state``
  is ignored and ``None`` is returned (as SB3 does for non-recurrent policies).
  ``episode_start`` (bool, one per env) resets the integrators of the envs where
  it is True before acting; a change of the batch size resets all of them.
  A wrong shape or a NaN/inf raises ``ValueError``. Each control law is written
  once, over a batch (a single observation is a batch of one; see
  :class:`ForcePositionController`).
* The action is ``torque / torque_limit`` of each wheel of the *nominal* spec,
  saturated: the Motor Driver's torque is clipped to ``+-torque_limit`` before it
  is divided (the integer driver clips to ``+-32767`` counts, its full scale).
* ``reset()`` forgets every env's integrators and the recorded history.
* After each call, :attr:`~WheelPolicy.signals` holds the step's internal
  :class:`Signals` (a tuple of them, one per env, for a batch); with
  ``record=True`` each is also appended to :attr:`~WheelPolicy.history`.

A controller knows only the nominal vehicle (``env.unwrapped.base_vehicle``) and
the control period; the true, possibly randomised, vehicle is the plant's secret.
Of the spec it uses the wheel positions, the Motor Driver gains, the torque limits
and the encoder resolution (nominal radius, clicks per revolution); the fields
that describe imperfections of the real wheels (``steering_offset``,
``radius_error``, ``motor_gain_error``) are ignored, as the robot's software could
not know them. Call ``predict`` once per env step and in order: every call
advances the integrators by ``dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces

from controllers.constraints import (
    DEFAULT_TOL,
    constraint_matrix,
    decompose,
    decomposition_rate,
    pair_constraint_rows,
    two_wheel_decompositions,
)
from controllers.motor_driver import TORQUE_FULL_SCALE, IntegerMotorDriver, MotorDriver
from hermies_env import ACTION_MODES
from hermies_env.config import action_size, check_setpoint_reference
from hermies_env.observation import PER_WHEEL_BLOCKS, SCALAR_BLOCKS, Observation, ObservationLayout
from hermies_env.vehicle import VehicleSpec

__all__ = [
    "ForceGains",
    "ForcePositionController",
    "IndependentWheelController",
    "Signals",
    "WheelPolicy",
]

_EMPTY = np.zeros(0)


def _split_batch(layout: ObservationLayout, batch: np.ndarray) -> Observation:
    """A validated float64 batch ``(n_envs, layout.size)`` as one :class:`Observation` of
    ``(n_envs, N)`` blocks (``phase``: ``(n_envs,)``; views into ``batch``)."""
    s = layout.slices
    truth = {}
    if layout.ground_truth:
        truth = {"true_pose": batch[:, s["true_pose"]], "true_ground_speed": batch[:, s["true_ground_speed"]]}
    blocks = {name: batch[:, s[name]] for name in PER_WHEEL_BLOCKS}
    extra = {
        name: batch[:, s[name].start] if name in SCALAR_BLOCKS else batch[:, s[name]]
        for name in layout.blocks
    }
    return Observation(**blocks, phase=batch[:, s["phase"].start], **truth, **extra)


class Signals(NamedTuple):
    """A controller's internal signals for one step of one env (for logging and figures).

    ``K'`` = number of selected constraints, ``M = N - K'`` = pseudovelocities.
    The independent controller has ``K' = M = 0`` (empty ``u1``, ``u2``, ``e``, ``eps``).
    """

    t: float
    """Time of the observation since the episode start, s."""
    u1: np.ndarray
    """(K',) constraint "forces" (accelerations), m/s^2 (Eq. 49; ``u1 = -lambda``)."""
    u2: np.ndarray
    """(M,) pseudo-acceleration command ``v_dot`` (Eq. 51)."""
    e: np.ndarray
    """(K',) cumulative constraint errors, m (Eq. 48)."""
    e_dot: np.ndarray
    """(K',) their rates, m/s (Eqs. 48, 53)."""
    eps: np.ndarray
    """(M,) cumulative pseudovelocity error (Eq. 50)."""
    v: np.ndarray
    """(M,) measured pseudovelocity ``B q_dot`` (Eq. 20)."""
    v_goal: np.ndarray
    """(M,) its target ``B q_dot_G`` (Eq. 52)."""
    tau: np.ndarray
    """(N,) commanded wheel accelerations, m/s^2 (Eq. 43; the plan's for the independent controller)."""
    tau_fdot: np.ndarray
    """(N,) the ``F_dot v`` part of ``tau``, m/s^2."""
    torque: np.ndarray
    """(N,) motor torque sent, after saturation, N*m."""
    torque_command: np.ndarray
    """(N,) the Motor Driver's torque before saturation, N*m."""
    v_sp: np.ndarray
    """(N,) Motor Driver velocity setpoint, m/s."""
    d_sp: np.ndarray
    """(N,) Motor Driver distance setpoint, m (float driver; NaN for the integer driver)."""
    saturated: np.ndarray
    """(N,) +1/-1 where the torque saturated this step, else 0."""
    pairs: tuple[tuple[int, int], ...]
    """The wheel pair of each element of ``u1``, ``e`` (0-based)."""
    stopping: bool
    """True while the pseudovelocity target is zero (Eq. 53's decay is on)."""
    e_pairs: np.ndarray
    """(P,) cumulative constraint error of every wheel pair (lexicographic order), m."""


@dataclass(frozen=True)
class ForceGains:
    """Gains of the force/position controller (Eqs. 49, 51, 53).

    ``u1 = -(k1 e_dot + k2 e)`` and ``u2 = vG_dot + kv (vG - v) + keps eps``. With
    the kinematic model ``q_ddot = tau`` both errors obey
    ``x_ddot + k x_dot + k' x = 0`` (see :class:`ForcePositionController`), so each
    pair is a natural frequency ``sqrt(k')`` and damping ratio ``k / (2 sqrt(k'))``.

    Defaults, chosen by sweeping the gains on the simulator (HERMIES-III with
    +-0.02 rad steering misalignment, the report's two experiments; the
    resulting figures are in the docstring of ``tests/test_controllers.py``):

    * constraint loop at 20 rad/s, critically damped (``k1 = 40 1/s``,
      ``k2 = 400 1/s^2``). The ratio error fell steadily with the bandwidth
      (rotation: 0.50 % at 2.5 rad/s, 0.17 % at 5, 0.026 % at 10, 0.004 % at 20,
      0.001 % at 30) while the step-to-step torque jitter, set by the encoder's
      6.3 mm/s velocity quantisation through ``k1`` and the Motor Driver's
      ``kp``, rose from 11 to 14 to 17 N*m; 20 rad/s is ``omega dt = 0.2`` at
      100 Hz, well inside the discrete loop's stability, and no torque
      saturated. (At the report's 20 Hz Wheel Driver one would halve it.)
    * pseudovelocity loop at 2 rad/s, critically damped (``kv = 4 1/s``,
      ``keps = 4 1/s^2``): slow against the chassis-loaded velocity loop of the
      Motor Driver (``(mass / N) r / kp``, 0.04 s to 0.27 s for kp = 2000 to 300
      N*m/(m/s)); it removes the lag of the plain velocity loop (rotation error
      -2.2 % -> -0.1 % on the aligned vehicle) and 1-8 1/s all work.

    Attributes
    ----------
    k1:
        Constraint-error rate gain, 1/s, >= 0.
    k2:
        Constraint-error gain, 1/s^2, >= 0.
    kv:
        Pseudovelocity-error gain, 1/s, >= 0.
    keps:
        Cumulative pseudovelocity-error gain, 1/s^2, >= 0.
    alpha:
        Decay rate of the constraint errors while the pseudovelocity target is
        zero, 1/s (Eq. 53; the report used 10), >= 0 and <= 1/dt.
    stop_speed:
        The pseudovelocity target counts as zero when every planned wheel speed
        along the free directions, ``|F vG|``, is below this, m/s (> 0). The
        default 1e-4 m/s lies far below the smallest nonzero plan speed (one ramp
        step, 0.1735 m/s^2 * 0.01 s = 1.7 mm/s) and far above float32 round-off.
    """

    k1: float = 40.0
    k2: float = 400.0
    kv: float = 4.0
    keps: float = 4.0
    alpha: float = 10.0
    stop_speed: float = 1e-4

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"ForceGains.{f.name} must be finite and >= 0, got {v!r}")
        if self.stop_speed <= 0:
            raise ValueError(f"ForceGains.stop_speed must be > 0 m/s, got {self.stop_speed!r}")

    @classmethod
    def zero(cls, **changes: float) -> ForceGains:
        """All feedback gains zero: the controller then feeds the plan forward only."""
        return cls(**{"k1": 0.0, "k2": 0.0, "kv": 0.0, "keps": 0.0, **changes})


# ----------------------------------------------------------------------------
# the policy interface
# ----------------------------------------------------------------------------


class WheelPolicy:
    """Base class: SB3-style ``predict`` over per-env controller state (see the module docstring).

    Parameters
    ----------
    vehicle:
        The nominal vehicle spec (wheel positions, Motor Driver gains, torque limits,
        encoder resolution).
    dt:
        Control period, s (the env's ``dt``), > 0.
    integer:
        Emulate the robot's integer Motor Driver (:class:`IntegerMotorDriver`)
        instead of the floating-point :class:`MotorDriver`.
    record:
        Append every step's :class:`Signals` to :attr:`history`.
    action_mode:
        What the actions command, as the env's ``action_mode``: ``"torque"``
        (torque fractions: the controller runs the Motor Driver itself) or
        ``"motor_driver"`` (the setpoint and its rate, for the env's Motor Driver;
        float Motor Driver only). :meth:`from_env` takes the env's.
    observation_layout:
        The observations' :class:`~hermies_env.observation.ObservationLayout`
        (``None``: the plain or the ground-truth layout, told apart by size).
        :meth:`from_env` takes the env's.
    steering_correction:
        The env's largest steering correction, rad (``None``: its actions have none);
        the actions then end with N correction values. :meth:`from_env` takes the env's.
    setpoint_reference:
        What the env measures a Motor Driver action's velocity target from
        (:data:`~hermies_env.config.SETPOINT_REFERENCES`): ``"absolute"``, or ``"plan"``, where
        the action holds the setpoint minus the observation's ``plan_velocity`` (a setpoint
        more than ``velocity_full_scale`` from the plan's is clipped to that distance).
        :meth:`from_env` takes the env's.
    """

    def __init__(
        self,
        vehicle: VehicleSpec,
        dt: float,
        *,
        integer: bool = False,
        record: bool = False,
        action_mode: str = "torque",
        observation_layout: ObservationLayout | None = None,
        steering_correction: float | None = None,
        setpoint_reference: str = "absolute",
    ) -> None:
        if not isinstance(vehicle, VehicleSpec):
            raise ValueError(f"vehicle must be a VehicleSpec, got {type(vehicle).__name__}")
        if not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.vehicle = vehicle
        self.dt = float(dt)
        self.n_wheels = vehicle.n_wheels
        self.positions = vehicle.wheel_positions
        self.integer = bool(integer)
        self.record = bool(record)
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(ACTION_MODES)}, got {action_mode!r}")
        if action_mode == "motor_driver" and self.integer:
            raise ValueError(
                "action_mode='motor_driver' sends setpoints to the env's floating-point Motor Driver: "
                "it cannot be combined with integer=True"
            )
        check_setpoint_reference(setpoint_reference, action_mode)
        self.action_mode = action_mode
        self.setpoint_reference = setpoint_reference
        self.motor_driver = MotorDriver.from_vehicle(vehicle)
        self.torque_limit = self.motor_driver.torque_limit
        if observation_layout is None:
            layout = ObservationLayout(self.n_wheels)
            with_truth = ObservationLayout(self.n_wheels, ground_truth=True)  # accepted, never read
            self._layouts: dict[int, ObservationLayout] = {layout.size: layout, with_truth.size: with_truth}
        elif not isinstance(observation_layout, ObservationLayout):
            raise ValueError(
                f"observation_layout must be an ObservationLayout or None, got {observation_layout!r}"
            )
        elif observation_layout.n_wheels != self.n_wheels:
            raise ValueError(
                f"observation_layout is for {observation_layout.n_wheels} wheels, the vehicle has {self.n_wheels}"
            )
        else:
            layout = observation_layout
            self._layouts = {layout.size: layout}
        self.layout = layout
        low, high = layout.bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        if steering_correction is not None and not (
            math.isfinite(steering_correction) and steering_correction > 0
        ):
            raise ValueError(f"steering_correction must be > 0 rad or None, got {steering_correction!r}")
        self.steering_correction = None if steering_correction is None else float(steering_correction)
        #: the length of the Motor Driver part of an action (the steering corrections follow)
        self.base_action_size = action_size(self.n_wheels, action_mode, False)
        size = action_size(self.n_wheels, action_mode, steering_correction is not None)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(size,), dtype=np.float32)
        self._states: Any = None  # the batch's integrators (the subclass's, see _batch)
        self.signals: Signals | tuple[Signals, ...] | None = None
        self.history: list[Signals | tuple[Signals, ...]] = []

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any):
        """A controller for ``env``: its nominal ``base_vehicle`` and the period of its steps,
        ``step_dt`` (the control period, or the Wheel Driver's with ``wheel_driver_hz``).

        ``env`` is a (wrapped) :class:`~hermies_env.env.HermiesEnv` or a Gymnasium
        vector env of them (``SyncVectorEnv``, ``gym.make_vec``): then predict on
        the batch of observations and pass ``episode_start`` = the previous step's
        ``terminated | truncated`` (with next-step autoreset, the observation after
        that is the first of a new episode), as SB3 does. ``kwargs`` go to the
        constructor; ``action_mode`` defaults to the env's.
        """
        base = env.unwrapped
        if hasattr(base, "base_vehicle"):
            vehicle, dt, mode = base.base_vehicle, base.step_dt, base.action_mode
            layout, correction = base.layout, base.steering_correction
            reference = base.setpoint_reference
        elif hasattr(env, "get_attr"):  # a vector env: the sub-envs share one nominal vehicle
            vehicles, dts = env.get_attr("base_vehicle"), env.get_attr("step_dt")
            if any(v != vehicles[0] for v in vehicles) or any(d != dts[0] for d in dts):
                raise ValueError("the sub-envs of env must share one base_vehicle and step_dt")
            vehicle, dt, mode = vehicles[0], dts[0], env.get_attr("action_mode")[0]
            layout, correction = env.get_attr("layout")[0], env.get_attr("steering_correction")[0]
            reference = env.get_attr("setpoint_reference")[0]
        else:
            raise ValueError(f"env must be a HermiesEnv or a vector env of them, got {env!r}")
        kwargs.setdefault("action_mode", mode)
        kwargs.setdefault("observation_layout", layout)
        kwargs.setdefault("steering_correction", correction)
        if kwargs["action_mode"] == "motor_driver":
            kwargs.setdefault("setpoint_reference", reference)
        policy = cls(vehicle, dt, **kwargs)
        space = getattr(env, "single_observation_space", getattr(env, "observation_space", None))
        shape = getattr(space, "shape", None)
        if shape is not None and (len(shape) != 1 or shape[0] not in policy._layouts):
            raise ValueError(
                f"env's observation shape {shape} does not match a {policy.n_wheels}-wheel layout"
            )
        return policy

    def reset(self) -> None:
        """Forget every env's integrators, the last signals and the history."""
        self._states = None
        self.signals = None
        self.history = []

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """The action for an observation (or a batch); see the module docstring.

        ``state`` and ``deterministic`` exist for SB3 compatibility: the
        controllers are deterministic and keep their state internally.
        """
        obs = np.asarray(observation)
        if obs.ndim == 1:
            batch, single = obs[None, :], True
        elif obs.ndim == 2:
            batch, single = obs, False
        else:
            raise ValueError(f"observation must have shape (obs_dim,) or (n_envs, obs_dim), got {obs.shape}")
        n_envs = batch.shape[0]
        if n_envs < 1:
            raise ValueError("observation batch must hold at least one observation")
        layout = self._layouts.get(batch.shape[1])
        if layout is None:
            sizes = sorted(self._layouts)
            expected = (
                f"{sizes[0]} values ({sizes[1]} with ground truth)"
                if len(sizes) == 2
                else f"{sizes[0]} values"
            )
            raise ValueError(
                f"observation must have {expected} for {self.n_wheels} wheels, got {batch.shape[1]}"
            )
        batch = np.array(batch, dtype=np.float64)  # a copy: nothing the caller owns is kept
        finite = np.isfinite(batch).all(axis=1)
        if not finite.all():
            layout.split(batch[np.flatnonzero(~finite)[0]])  # raises the ValueError naming the indices
        starts = np.zeros(n_envs, dtype=bool)
        if episode_start is not None:
            es = np.asarray(episode_start, dtype=bool).reshape(-1)
            if es.size != n_envs:
                raise ValueError(
                    f"episode_start must hold {n_envs} values, got shape {np.shape(episode_start)}"
                )
            starts = es
        actions, sigs = self._act(_split_batch(layout, batch), starts)
        extra = self.action_space.shape[0] - actions.shape[1]
        if extra:  # the steering corrections of a controller that does not steer
            actions = np.concatenate([actions, np.zeros((n_envs, extra), dtype=np.float32)], axis=1)
        self.signals = sigs[0] if single else tuple(sigs)
        if self.record:
            self.history.append(self.signals)
        return (actions[0] if single else actions), None

    # ---------------------------------------------------------------- hooks
    def _act(self, obs: Observation, starts: np.ndarray) -> tuple[np.ndarray, list[Signals]]:
        """Actions ``(n_envs, base_action_size)`` and the Signals of one step of a batch.

        ``obs`` holds the batch's blocks (``(n_envs, N)``, see :func:`_split_batch`);
        ``starts`` (bool, ``(n_envs,)``) marks the envs whose integrators restart. A single
        observation is a batch of one.
        """
        raise NotImplementedError

    def _batch(self, starts: np.ndarray, at_rest: Any) -> Any:
        """The batch's state (``at_rest(n_envs)`` for a new batch size; the envs of ``starts``
        restarted), with a fresh :class:`IntegerMotorDriver` for every new or restarted env
        when ``integer``."""
        st = self._states
        if st is None or len(st) != starts.size:
            st = self._states = at_rest(starts.size)
            st.drivers = [self._new_driver() for _ in range(starts.size)] if self.integer else None
        elif True in starts.tolist():  # (faster than starts.any() for a batch of one)
            st.restart(starts)
            for m in np.flatnonzero(starts).tolist() if self.integer else ():
                st.drivers[m] = self._new_driver()
        return st

    def _new_driver(self) -> IntegerMotorDriver:
        return IntegerMotorDriver(self.vehicle, self.dt)

    @property
    def motor_drivers(self) -> tuple[IntegerMotorDriver, ...]:
        """The integer Motor Drivers of the last batch, one per env (``integer=True``; empty
        otherwise or before the first call). A restarted env gets a new one."""
        st = self._states
        return tuple(st.drivers) if st is not None and st.drivers is not None else ()

    # -------------------------------------------------------------- helpers
    def _float_torque(self, v_sp, d_sp, a_sp, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(torque command, saturated torque, saturation sign) of the float Motor Driver."""
        cmd = self.motor_driver.torque(v_sp, d_sp, a_sp, obs.encoder_velocity, obs.encoder_distance)
        torque, sat = self.motor_driver.saturate(cmd)
        return cmd, torque, sat

    def _action(
        self, torque: np.ndarray, v_sp: np.ndarray, a_sp: np.ndarray, plan_velocity: np.ndarray
    ) -> np.ndarray:
        """The action: ``torque`` as fractions of the limits (``action_mode="torque"``), or the
        setpoint ``v_sp`` with a rate that lets it move by ``a_sp`` this tick (``"motor_driver"``:
        a margin of 1e-5 of it plus 1e-6 m/s^2 keeps the float32 action from cutting it short),
        measured from the observation's ``plan_velocity`` with ``setpoint_reference="plan"``."""
        if self.action_mode == "torque":
            return np.clip(torque / self.torque_limit, -1.0, 1.0).astype(np.float32)
        if self.setpoint_reference == "plan":
            v_sp = v_sp - plan_velocity
        rate = np.abs(a_sp) * (1.0 + 1e-5) + 1e-6
        if v_sp.ndim == 1:
            return self.motor_driver.setpoint_action(v_sp, rate)
        return np.stack([self.motor_driver.setpoint_action(v, r) for v, r in zip(v_sp, rate, strict=True)])

    @staticmethod
    def _integer_torque(
        md: IntegerMotorDriver, sp: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Drive the integer Motor Driver to setpoint counts ``sp`` within the tick.

        The Wheel Driver runs at the Motor Driver's rate here, so ``sp_dot`` is the
        whole change: the setpoint reaches ``sp`` in one tick. Returns (torque
        command before clipping, saturated torque (N*m), saturation sign, action).
        """
        sp_dot = np.abs(sp - md.sp)
        counts = md.drive(sp, sp_dot)
        torque = md.torque_nm()
        cmd = md.torque_command * md.torque_unit
        return cmd, torque, md.saturated.copy(), (counts / TORQUE_FULL_SCALE).astype(np.float32)

    def _integer_batch(self, drivers: list[IntegerMotorDriver], v_sp: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`_integer_torque` of every env to the setpoints ``v_sp`` (E, N), m/s, stacked."""
        rows = [self._integer_torque(md, md.velocity_counts(v)) for md, v in zip(drivers, v_sp, strict=True)]
        if len(rows) == 1:  # a batch of one: views of the fresh arrays (np.stack costs 7 us each)
            return tuple(x[None] for x in rows[0])
        return tuple(np.stack(x) for x in zip(*rows, strict=True))


# ----------------------------------------------------------------------------
# independent wheels (force control off)
# ----------------------------------------------------------------------------


@dataclass
class _IndependentBatch:
    """Every env's step count (the independent controller has no integrators of its own)."""

    k: np.ndarray  # (E,)
    drivers: list[IntegerMotorDriver] | None = None  # integer=True: one per env

    @classmethod
    def at_rest(cls, n_envs: int) -> _IndependentBatch:
        return cls(k=np.zeros(n_envs, dtype=np.int64))

    def restart(self, envs: np.ndarray) -> None:
        self.k = np.where(envs, 0, self.k)

    def __len__(self) -> int:
        return self.k.size


class IndependentWheelController(WheelPolicy):
    """Each wheel tracks its own plan through its Motor Driver: the report's "force control off".

    ``torque_i = kp (plan_velocity_i - v_enc_i) + ki (plan_distance_i - d_enc_i)
    + kff plan_acceleration_i`` (the float :class:`MotorDriver`), or the same loop
    in integers (``integer=True``: ``sp = plan_velocity`` in counts, ``sine = 0``:
    unconstrained). The controller has no integrators of its own: its setpoints
    are the plan's, so there is nothing to wind up. A batch is computed at once (a
    single observation is a batch of one); ``integer=True`` runs one
    :class:`~controllers.motor_driver.IntegerMotorDriver` per env.

    Parameters: see :class:`WheelPolicy`.
    """

    def _act(self, obs: Observation, starts: np.ndarray) -> tuple[np.ndarray, list[Signals]]:
        st = self._batch(starts, _IndependentBatch.at_rest)
        k = st.k
        st.k = k + 1
        # the plan is the setpoint (views of predict's own copy of the batch)
        v_sp, d_sp, tau = obs.plan_velocity, obs.plan_distance, obs.plan_acceleration
        if st.drivers is None:
            cmd, torque, sat = self._float_torque(v_sp, d_sp, tau, obs)
            actions = self._action(torque, v_sp, tau, obs.plan_velocity)
        else:
            for md, d in zip(st.drivers, obs.encoder_distance, strict=True):
                md.sense(md.encoder_clicks(d))
            cmd, torque, sat, actions = self._integer_batch(st.drivers, v_sp)
            d_sp = np.full_like(v_sp, np.nan)
        zeros = np.zeros_like(torque)
        sigs = [
            Signals(
                t=t, u1=_EMPTY, u2=_EMPTY, e=_EMPTY, e_dot=_EMPTY, eps=_EMPTY, v=_EMPTY, v_goal=_EMPTY,
                tau=tau[m], tau_fdot=zeros[m], torque=torque[m], torque_command=cmd[m], v_sp=v_sp[m],
                d_sp=d_sp[m], saturated=sat[m], pairs=(), stopping=False, e_pairs=_EMPTY,
            )
            for m, t in enumerate((k * self.dt).tolist())
        ]  # fmt: skip
        return actions, sigs


# ----------------------------------------------------------------------------
# force/position control (the report)
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Geometry:
    """Everything that depends on the steering angles only (cached between steps)."""

    A: np.ndarray  # (K', N) selected unit rows
    B: np.ndarray  # (M, N)
    F: np.ndarray  # (N, M)
    F_dot: np.ndarray  # (N, M)
    B_dot: np.ndarray  # (M, N)
    rows: np.ndarray  # (P, N) unit rows of every pair, zero where empty
    nonempty: np.ndarray  # (P,) bool
    selected: np.ndarray  # (K',) indices into the pairs
    pairs: tuple[tuple[int, int], ...]  # the selected pairs


@dataclass(frozen=True)
class _BatchGeometry:
    """:class:`_Geometry` of every env of a batch, over a leading axis of E envs.

    Padded to the largest counts: ``K' <= N - 1`` selected rows and ``M = N - K' <= N``
    pseudovelocities; the rows of ``A``, ``B``, ``B_dot`` and the columns of ``F``,
    ``F_dot`` beyond an env's ``K'`` or ``M`` are zero, so every product of the
    control law gives zeros there.
    """

    A: np.ndarray  # (E, N - 1, N)
    B: np.ndarray  # (E, N, N)
    F: np.ndarray  # (E, N, N)
    F_dot: np.ndarray  # (E, N, N)
    B_dot: np.ndarray  # (E, N, N)
    rows: np.ndarray  # (E, P, N) unit rows of every pair, zero where empty
    nonempty: np.ndarray  # (E, P) bool
    selected: np.ndarray  # (E, N - 1) indices into the pairs, 0 beyond K'
    active: np.ndarray  # (E, N - 1) bool: the row is one of the env's K'
    rank: np.ndarray  # (E,) K'
    pairs: tuple[tuple[tuple[int, int], ...], ...]  # each env's selected pairs


def _padded(geo: _Geometry, n: int) -> tuple:
    """One env's :class:`_Geometry` as the fields of a :class:`_BatchGeometry` row (all but pairs)."""
    k, m = geo.A.shape[0], geo.B.shape[0]
    a, b, b_dot = np.zeros((n - 1, n)), np.zeros((n, n)), np.zeros((n, n))
    f, f_dot = np.zeros((n, n)), np.zeros((n, n))
    a[:k], b[:m], b_dot[:m], f[:, :m], f_dot[:, :m] = geo.A, geo.B, geo.B_dot, geo.F, geo.F_dot
    selected = np.zeros(n - 1, dtype=np.int64)
    selected[:k] = geo.selected
    return a, b, f, f_dot, b_dot, geo.rows, geo.nonempty, selected, np.arange(n - 1) < k, k


def _mv(mat: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``mat @ x`` for every env: ``(E, a, b) @ (E, b) -> (E, a)`` (each env's product as numpy's ``@``)."""
    return (mat @ x[:, :, None])[:, :, 0]


def _vm(x: np.ndarray, mat: np.ndarray) -> np.ndarray:
    """``x @ mat`` for every env: ``(E, a) @ (E, a, b) -> (E, b)``."""
    return (x[:, None, :] @ mat)[:, 0, :]


@dataclass
class _ForceBatch:
    """The integrators of every env of a batch, one row each (padded as :class:`_BatchGeometry`).

    State arrays are replaced, never written in place, so that the Signals of past
    steps keep their values.
    """

    k: np.ndarray  # (E,) steps since the episode start
    e_pairs: np.ndarray  # (E, P) m
    eps: np.ndarray  # (E, N), zero beyond the env's M
    F_prev: np.ndarray  # (E, N, N) of the previous step; zero before the first (nothing to carry)
    n_free: np.ndarray  # (E,) M of the previous step, 0 before the first
    v_sp: np.ndarray  # (E, N) m/s
    d_sp: np.ndarray  # (E, N) m
    saturated: np.ndarray  # (E, N) previous step
    geometry: _BatchGeometry | None = None  # the last step's, reused while the steering stays
    steering: tuple[np.ndarray, np.ndarray] | None = None  # the (angles, rates) it was built from
    slots: list[tuple[bytes, tuple]] | None = None  # N > 2: each env's padded geometry and its key
    drivers: list[IntegerMotorDriver] | None = None  # integer=True: one per env

    @classmethod
    def at_rest(cls, n_envs: int, n_wheels: int, n_pairs: int) -> _ForceBatch:
        n = n_wheels
        return cls(
            k=np.zeros(n_envs, dtype=np.int64), e_pairs=np.zeros((n_envs, n_pairs)), eps=np.zeros((n_envs, n)),
            F_prev=np.zeros((n_envs, n, n)), n_free=np.zeros(n_envs, dtype=np.int64), v_sp=np.zeros((n_envs, n)),
            d_sp=np.zeros((n_envs, n)), saturated=np.zeros((n_envs, n), dtype=np.int64),
        )  # fmt: skip

    def restart(self, envs: np.ndarray) -> None:
        """Put the envs where ``envs`` (bool, (E,)) is True back at rest."""
        for name in ("k", "e_pairs", "eps", "F_prev", "n_free", "v_sp", "d_sp", "saturated"):
            x = getattr(self, name)
            setattr(self, name, np.where(envs.reshape(-1, *([1] * (x.ndim - 1))), 0, x).astype(x.dtype))

    def __len__(self) -> int:
        return self.k.size


class ForcePositionController(WheelPolicy):
    """The report's force/position controller on the Motor Driver (Eqs. 43, 48-53).

    Every step, from the observation:

    1. **Geometry** from the *target* steering ``plan_steering`` (the report's
       experiments; ``steering="measured"`` uses ``steering_measured``):
       ``A = constraint_matrix(...).A`` (K' x N, unit rows), ``B, F = decompose(A)``
       and ``F_dot`` from ``plan_steering_rate`` (:func:`decomposition_rate`).
    2. **Pseudovelocity** (Eqs. 20, 50, 52): ``v = B q_dot`` with ``q_dot`` the
       encoder velocities, ``vG = B q_dot_G`` with ``q_dot_G = plan_velocity``,
       ``eps += (vG - v) dt`` (``eps(0) = 0``).
    3. **Constraint error** (Eq. 48): ``e_dot = A q_dot``, ``e += e_dot dt``
       (``e(0) = 0``); while the target is zero (``|F vG| < stop_speed``, Eq. 53)
       ``e_dot = A q_dot - alpha e``.
    4. **Forces and motion** (Eqs. 49, 51): ``u1 = -(k1 e_dot + k2 e)``,
       ``u2 = vG_dot + kv (vG - v) + keps eps`` with the target's rate
       ``vG_dot = B a_G + B_dot q_dot_G`` (``a_G = plan_acceleration``). Eq. 51 was
       lost in the OCR; this is the natural reading (a PI law on ``eps`` with the
       planned acceleration fed forward). ``B_dot q_dot_G`` vanishes for two
       wheels (``B`` is a unit row) and for constant steering; for N > 2 wheels on
       a moving-ICR plan it makes the feed-forward exact: with it,
       ``F vG_dot + F_dot vG = a_G`` for a consistent plan.
    5. **Decoupling** (Eq. 43): ``tau = A^T u1 + F u2 + F_dot v`` (m/s^2).
    6. **Motor Driver**: ``v_sp += tau dt`` and ``d_sp += (v_sp_old + v_sp) dt / 2``
       from rest, then the same Motor Driver as :class:`IndependentWheelController`:
       ``torque = kp (v_sp - v_enc) + ki (d_sp - d_enc) + kff tau``, saturated.

    Signs (derivation). With the kinematic model ``q_ddot = tau`` and constant
    steering, ``e_ddot = A q_ddot = A A^T u1 + A F u2 + A F_dot v = A A^T u1``
    (``A F = 0``; ``F_dot = 0``). For two wheels ``A`` is one unit row, so
    ``A A^T = 1`` and ``e_ddot = u1 = -k1 e_dot - k2 e``: ``e`` decays for any
    ``k1, k2 > 0``. For ``K' > 1``, ``G = A A^T`` is symmetric positive definite
    (unit rows, full rank) and ``e_ddot + k1 G e_dot + k2 G e = 0`` still decays:
    ``V = e_dot^T G^-1 e_dot / 2 + k2 |e|^2 / 2`` has ``V_dot = -k1 |e_dot|^2``.
    With time-varying steering ``A F_dot v = -A_dot F v`` cancels the drift of the
    rows along the motion, leaving ``e_ddot = A_dot E e_dot + A A^T u1``.
    Likewise ``v_dot = B q_ddot = u2`` (``B F = I``, ``B A^T = 0`` for the
    report's ``B``, whose row is orthogonal to ``A``), so ``d(vG - v)/dt = vG_dot - u2``
    and, with ``eps_dot = vG - v``, ``eps_ddot + kv eps_dot + keps eps = 0``: the
    plus signs of Eq. 51 make ``eps`` decay. Eq. 49 is printed without a sign and
    the report states no convention; with ``tau = A^T u1`` the minus sign is the
    one that makes ``e`` decay (``u1 = +(k1 e_dot + k2 e)`` would give
    ``e_ddot = k1 e_dot + k2 e``, unstable). ``-u1`` is the report's ``lambda``.

    With all four feedback gains zero, ``tau = F (B a_G + B_dot q_dot_G) + F_dot B q_dot``;
    for a kinematically consistent plan at constant steering this is
    ``F B a_G = a_G`` (``a_G`` lies in the free directions, ``E A + F B = I``), so
    ``v_sp`` integrates exactly to the plan's velocity and the controller reduces
    to the independent one (with time-varying steering, to within the ``F_dot v``
    term's use of the measured ``v``).

    Degenerate configurations (``decompose``'s fallback, ``K' < N - 1``: e.g. both
    HERMIES wheels forward, or no constraint at all) give ``K'`` (possibly 0)
    forces and ``M = N - K'`` pseudovelocities. State across changes of ``K'`` or
    of the selected rows: the constraint error is kept **per wheel pair**, for
    every pair (``e_pairs``), and integrated whether or not the pair is selected;
    ``e`` is the selected pairs' entries, so a pair keeps its error while it stays
    non-empty, a newly selected pair brings its own history, and a pair whose row
    becomes empty (it constrains nothing) is reset to zero. ``eps`` is carried
    through the change of basis as the same wheel-space vector,
    ``eps <- B_new F_old eps`` (every step: the identity for constant steering,
    and it also absorbs sign flips of ``F``).

    Anti-windup: conditional integration on the previous step's saturation sign
    ``s`` (+1/-1 for a wheel whose torque was clipped, else 0), for every
    integrator: ``v_sp_i`` is held while ``s_i tau_i > 0``; ``d_sp_i`` keeps its
    error ``d_sp_i - d_enc_i`` while ``s_i (v_sp_i - v_enc_i) > 0``; a selected
    pair's ``e_p`` is held while its increment, through ``tau = -k2 A^T e``,
    pushes the saturated wheels further (``sum_i s_i (-k2 A_pi) de_p > 0``); and
    ``eps_m`` likewise through ``tau = keps F eps``. Integration resumes as soon as
    the increment would relieve the saturation.

    ``integer=True`` runs the Motor Driver's 100 Hz loop in int32
    (:class:`~controllers.motor_driver.IntegerMotorDriver`): the constraint
    errors accumulate there from encoder clicks through the ``sine``
    coefficients (``8192 beta_i`` for two wheels; general N through each pair's
    two coefficients), as do the velocity error, the distance error and the
    torque; the Wheel Driver (this class: geometry, ``u1``, ``u2``, ``tau``,
    ``v_sp``) stays in floating point and sends ``sp = v_sp`` in counts each tick.

    Batches. The law is written once, for a batch of E envs in one vectorised pass
    (:meth:`_step_batch`; a single observation is a batch of one): every quantity above
    gets a leading axis, ``A``, ``B``, ``F`` are padded to ``K' <= N - 1`` rows and
    ``M <= N`` pseudovelocities with zeros beyond each env's own counts, so each env's
    actions and Signals are those it gets on its own (measured: the actions bit for bit,
    the Signals within 1e-12, ``tests/test_batched_controllers.py``). The geometry of
    two-wheel vehicles comes from the closed forms in one call
    (:func:`~controllers.constraints.two_wheel_decompositions`, degenerate
    configurations included); for N > 2 wheels the pivoted-QR row selection stays
    per env (:meth:`geometry`, kept while an env's steering does not change), and
    the rest of the law is vectorised. ``integer=True`` gives each env its own
    :class:`~controllers.motor_driver.IntegerMotorDriver` (:attr:`~WheelPolicy.motor_drivers`),
    called env by env where the law hands over to it; the rest is the same pass.

    Parameters
    ----------
    vehicle, dt:
        See :class:`WheelPolicy`.
    gains:
        :class:`ForceGains` (default: the documented defaults).
    steering:
        ``"target"`` (default, as in the report's experiments) or ``"measured"``:
        the angles the geometry (A, B, F) is built from. ``F_dot`` always uses
        the planned steering rate.
    anti_windup:
        Conditional integration as described above (default). ``False`` integrates
        regardless of saturation (for comparison only).
    options:
        :class:`WheelPolicy`'s keywords (``integer``, ``record``, ``action_mode``,
        ``observation_layout``, ``steering_correction``), listed there once.
    """

    def __init__(
        self,
        vehicle: VehicleSpec,
        dt: float,
        *,
        gains: ForceGains | None = None,
        steering: str = "target",
        anti_windup: bool = True,
        **options: Any,
    ) -> None:
        super().__init__(vehicle, dt, **options)
        self.anti_windup = bool(anti_windup)
        gains = ForceGains() if gains is None else gains
        if not isinstance(gains, ForceGains):
            raise ValueError(f"gains must be a ForceGains, got {type(gains).__name__}")
        if gains.alpha * self.dt > 1.0:
            raise ValueError(f"gains.alpha * dt must be <= 1, got {gains.alpha} * {self.dt}")
        if steering not in ("target", "measured"):
            raise ValueError(f"steering must be 'target' or 'measured', got {steering!r}")
        self.gains = gains
        self.steering = steering
        _, self.all_pairs = pair_constraint_rows(self.positions, np.zeros(self.n_wheels))
        self.all_pairs = tuple(self.all_pairs)
        self._pair_index = {p: k for k, p in enumerate(self.all_pairs)}
        self._cache_key: bytes | None = None
        self._cache: _Geometry | None = None

    def _new_driver(self) -> IntegerMotorDriver:
        return IntegerMotorDriver(self.vehicle, self.dt, alpha=self.gains.alpha, anti_windup=self.anti_windup)

    # ------------------------------------------------------------ geometry
    def geometry(self, steering: np.ndarray, steering_rate: np.ndarray) -> _Geometry:
        """A, B, F, F_dot and every pair's row at the given steering (cached for repeats)."""
        steering = np.asarray(steering, dtype=np.float64)
        steering_rate = np.asarray(steering_rate, dtype=np.float64)
        key = steering.tobytes() + steering_rate.tobytes()
        if key == self._cache_key and self._cache is not None:
            return self._cache
        if np.any(steering_rate != 0.0):
            rate = decomposition_rate(self.positions, steering, steering_rate)
            cs, dec, f_dot, b_dot = rate.constraints, rate.decomposition, rate.F_dot, rate.B_dot
        else:
            cs = constraint_matrix(self.positions, steering)
            dec = decompose(cs.A)
            f_dot, b_dot = np.zeros_like(dec.F), np.zeros_like(dec.B)
        raw, _ = pair_constraint_rows(self.positions, steering)
        norms = np.linalg.norm(raw, axis=1)
        nonempty = norms >= DEFAULT_TOL
        rows = np.where(nonempty[:, None], raw / np.where(nonempty, norms, 1.0)[:, None], 0.0)
        selected = np.array([self._pair_index[p] for p in cs.pairs], dtype=np.int64)
        geo = _Geometry(
            A=np.asarray(cs.A), B=np.asarray(dec.B), F=np.asarray(dec.F), F_dot=np.asarray(f_dot), B_dot=np.asarray(b_dot),
            rows=rows, nonempty=nonempty, selected=selected, pairs=tuple(cs.pairs),
        )  # fmt: skip
        self._cache_key, self._cache = key, geo
        return geo

    # ----------------------------------------------------- the whole batch
    def _act(self, obs: Observation, starts: np.ndarray) -> tuple[np.ndarray, list[Signals]]:
        n, p = self.n_wheels, len(self.all_pairs)
        return self._step_batch(self._batch(starts, lambda e: _ForceBatch.at_rest(e, n, p)), obs)

    def _batch_geometry(
        self, st: _ForceBatch, steering: np.ndarray, steering_rate: np.ndarray
    ) -> _BatchGeometry:
        """:meth:`geometry` of every env: closed forms for two wheels, env by env for more.

        Two wheels: :func:`~controllers.constraints.two_wheel_decompositions`, one
        vectorised call (:meth:`geometry`'s arithmetic, so its numbers). More
        wheels: the pivoted-QR row selection is not vectorised; each env's
        :meth:`geometry` is padded and kept until its steering changes. Either way
        the batch is reused while no env's steering changes.
        """
        if st.steering is not None and all(map(np.array_equal, st.steering, (steering, steering_rate))):
            return st.geometry
        n, e = self.n_wheels, steering.shape[0]
        if n == 2:
            d = two_wheel_decompositions(self.positions, steering, steering_rate)
            constrained = d.rank == 1
            geo = _BatchGeometry(
                A=d.A, B=d.B, F=d.F, F_dot=d.F_dot, B_dot=d.B_dot, rows=d.A, nonempty=constrained[:, None],
                selected=np.zeros((e, 1), dtype=np.int64), active=constrained[:, None], rank=d.rank,
                pairs=tuple(self.all_pairs if c else () for c in constrained.tolist()),
            )  # fmt: skip
        else:
            if st.slots is None or len(st.slots) != e:
                st.slots = [(b"", ())] * e
            for m in range(e):
                key = steering[m].tobytes() + steering_rate[m].tobytes()
                if st.slots[m][0] != key:
                    g = self.geometry(steering[m], steering_rate[m])
                    st.slots[m] = (key, (*_padded(g, n), g.pairs))
            cols = list(zip(*(slot for _, slot in st.slots), strict=True))
            geo = _BatchGeometry(*(np.stack(c) for c in cols[:-1]), pairs=tuple(cols[-1]))
        st.geometry, st.steering = geo, (steering.copy(), steering_rate.copy())
        return geo

    def _float_errors(
        self, st: _ForceBatch, geo: _BatchGeometry, stopping: np.ndarray, s: np.ndarray, q_dot: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Every pair's constraint error and its rate (Eqs. 48, 53), (E, P) each, integrated in
        floating point from the encoder velocities ``q_dot``; ``s``: last step's saturation."""
        g, dt = self.gains, self.dt
        sel, active = geo.selected, geo.active
        e_prev = np.where(geo.nonempty, st.e_pairs, 0.0)
        e_dot_pairs = _mv(geo.rows, q_dot)
        e_dot_pairs = np.where(stopping[:, None], e_dot_pairs - g.alpha * e_prev, e_dot_pairs)
        de = e_dot_pairs * dt
        envs = np.arange(sel.shape[0])[:, None]
        push = active & (_vm(s, -g.k2 * geo.A.transpose(0, 2, 1)) * de[envs, sel] > 0.0)
        if push.any():
            env, row = np.nonzero(push)
            de[env, sel[env, row]] = 0.0
        return e_prev + de, de / dt

    def _integer_errors(
        self, drivers: list[IntegerMotorDriver], geo: _BatchGeometry, stopping: np.ndarray, o: Observation
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(encoder velocities (E, N), pair errors (E, P), their rates (E, P)) from each env's
        integer Motor Driver, which accumulates the errors from the encoder clicks through the
        ``sine`` coefficients of the pair rows (its own anti-windup on ``-k2 A^T``)."""
        dt, n, p = self.dt, self.n_wheels, len(self.all_pairs)
        q_dot, e_prev, e_pairs = (
            np.empty((len(drivers), n)),
            np.empty((len(drivers), p)),
            np.empty((len(drivers), p)),
        )
        for m, md in enumerate(drivers):
            k = int(geo.rank[m])
            force_sign = np.zeros((n, p))
            force_sign[:, geo.selected[m, :k]] = -self.gains.k2 * geo.A[m, :k].T
            md.set_constraints(
                md.pair_coefficients(geo.rows[m]), decay=bool(stopping[m]), force_gain_sign=force_sign
            )
            e_prev[m] = md.constraint_error_m()
            q_dot[m] = md.sense(md.encoder_clicks(o.encoder_distance[m])) * md.metres_per_click / dt
            e_pairs[m] = md.constraint_error_m()
        return q_dot, e_pairs, (e_pairs - e_prev) / dt

    def _step_batch(self, st: _ForceBatch, o: Observation) -> tuple[np.ndarray, list[Signals]]:
        """One step of the law (the class docstring) for every env of the batch (``o``: ``(E, N)``
        blocks), over padded arrays (see :class:`_BatchGeometry`)."""
        g = self.gains
        dt, n = self.dt, self.n_wheels
        t = (st.k * dt).tolist()
        st.k = st.k + 1
        theta = o.plan_steering if self.steering == "target" else o.steering_measured
        geo = self._batch_geometry(st, theta, o.plan_steering_rate)
        A, B, F, sel, active = geo.A, geo.B, geo.F, geo.selected, geo.active
        s = st.saturated if self.anti_windup else np.zeros_like(st.saturated)  # last step's

        q_dot_goal = o.plan_velocity
        v_goal = _mv(B, q_dot_goal)  # Eq. 52
        stopping = np.max(np.abs(_mv(F, v_goal)), axis=1) < g.stop_speed

        # constraint errors of every pair (Eqs. 48, 53)
        if st.drivers is None:
            q_dot = o.encoder_velocity
            e_pairs, e_dot_pairs = self._float_errors(st, geo, stopping, s, q_dot)
        else:
            q_dot, e_pairs, e_dot_pairs = self._integer_errors(st.drivers, geo, stopping, o)
        envs = np.arange(sel.shape[0])[:, None]
        e = np.where(active, e_pairs[envs, sel], 0.0)
        e_dot = np.where(active, e_dot_pairs[envs, sel], 0.0)

        # pseudovelocity and its cumulative error (Eqs. 20, 50), carried through basis changes
        v = _mv(B, q_dot)
        deps = (v_goal - v) * dt
        deps = np.where(_vm(s, g.keps * F) * deps > 0.0, 0.0, deps)
        eps = _mv(B, _mv(st.F_prev, st.eps)) + deps

        # forces, motion, decoupling (Eqs. 49, 51, 43)
        u1 = -(g.k1 * e_dot + g.k2 * e)
        v_goal_dot = _mv(B, o.plan_acceleration) + _mv(geo.B_dot, q_dot_goal)  # d(B q_dot_G)/dt
        u2 = v_goal_dot + g.kv * (v_goal - v) + g.keps * eps
        tau_fdot = _mv(geo.F_dot, v)
        tau = _mv(A.transpose(0, 2, 1), u1) + _mv(F, u2) + tau_fdot

        # the Motor Driver's setpoints, integrated from rest (anti-windup: hold while pushing)
        v_sp_prev = st.v_sp
        v_sp = np.where(s * tau > 0.0, v_sp_prev, v_sp_prev + tau * dt)
        if st.drivers is None:
            d_sp = st.d_sp + 0.5 * (v_sp_prev + v_sp) * dt
            d_sp = np.where(s * (v_sp - q_dot) > 0.0, st.d_sp + q_dot * dt, d_sp)
            cmd, torque, sat = self._float_torque(v_sp, d_sp, tau, o)
            actions = self._action(torque, v_sp, (v_sp - v_sp_prev) / dt, o.plan_velocity)
        else:  # the distance error lives in the integer driver
            d_sp = np.full_like(v_sp, np.nan)
            cmd, torque, sat, actions = self._integer_batch(st.drivers, v_sp)
        st.e_pairs, st.eps, st.F_prev, st.n_free = e_pairs, eps, F, n - geo.rank
        st.v_sp, st.d_sp, st.saturated = v_sp, d_sp, sat

        # each env's Signals, on copies of the state (its arrays are the next step's inputs)
        e_pairs, eps, v_sp, d_sp, sat = e_pairs.copy(), eps.copy(), v_sp.copy(), d_sp.copy(), sat.copy()
        sigs = [
            Signals(
                t=t[m], u1=u1[m, :k], u2=u2[m, : n - k], e=e[m, :k], e_dot=e_dot[m, :k], eps=eps[m, : n - k],
                v=v[m, : n - k], v_goal=v_goal[m, : n - k], tau=tau[m], tau_fdot=tau_fdot[m], torque=torque[m],
                torque_command=cmd[m], v_sp=v_sp[m], d_sp=d_sp[m], saturated=sat[m], pairs=geo.pairs[m],
                stopping=stop, e_pairs=e_pairs[m],
            )
            for m, (k, stop) in enumerate(zip(geo.rank.tolist(), stopping.tolist(), strict=True))
        ]  # fmt: skip
        return actions, sigs
