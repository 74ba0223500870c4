"""Many vehicles at once: a native vector env stepping M vehicles in one Pymunk space.

:class:`HermiesVectorEnv` is a :class:`gymnasium.vector.VectorEnv` over ``M``
sub-environments of one :class:`~hermies_env.env.HermiesEnv` class. Every
vehicle's body lives in one shared Pymunk space (the bodies carry no shapes, so
vehicles never collide). One physics step of all vehicles is

1. one ``pymunk.batch.get_space_bodies`` call: every body's angle, velocity and
   angular velocity (field offsets read from ``pymunk.batch.get_body_layout``,
   whose packing changed in Pymunk 7.4, never hard-coded);
2. one compiled call, :func:`hermies_env._kernels.physics_step_batch`, that
   computes every wheel's tyre force for all vehicles at once over the stacked
   packed arrays. (The issue asks for numpy; one Numba call over the stacked
   arrays is that, without a second copy of the tyre model: the call runs the
   single plant's own :func:`~hermies_env._kernels.physics_step` on each
   vehicle, so the numbers are the single env's, operation for operation);
3. one ``pymunk.batch.set_space_bodies`` call: every body's force and torque;
4. one ``space.step``.

Per control step, the rest of :meth:`HermiesEnv.step` (encoders, observation,
reward terms, info; ``HermiesEnv.finish_step``) is evaluated for all vehicles at
once with numpy, mirroring the single env's expressions operation for operation
(``tests/test_vector.py`` checks equality with the single env over whole
episodes): every sub-env's own ``finish_step`` (about 150 us of Python each)
would cost several times the batched physics. Each sub-env stays the source of
truth for what is per-episode: ``reset`` (randomisation, plan),
``episode_metrics``, ``render``; its episode state (step count, encoder
readings, history) is kept current. A sub-env class that overrides the batched
methods is refused (use ``SyncVectorEnv``).

Also here: :func:`to_sb3`, an adapter to a stable-baselines3 ``VecEnv`` (SB3 is
imported only when it is called), and :func:`make_vec_env`, the one call the
training and comparison scripts need.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import gymnasium as gym
import numpy as np
import pymunk.batch as pb
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hermies_env import _kernels as K
from hermies_env.env import HermiesEnv, HermiesRandomEnv, HermiesRotateEnv, HermiesTranslateEnv
from hermies_env.plant import VehiclePlant

__all__ = [
    "HermiesRandomVectorEnv",
    "HermiesRotateVectorEnv",
    "HermiesTranslateVectorEnv",
    "HermiesVectorEnv",
    "make_vec_env",
    "to_sb3",
]

_BF = pb.BodyFields
_STATE_FIELDS = _BF.ANGLE | _BF.VELOCITY | _BF.ANGULAR_VELOCITY  # read before the contact solve
_POSE_FIELDS = _BF.ANGLE | _BF.POSITION  # read after the last substep
_FORCE_FIELDS = _BF.FORCE | _BF.TORQUE  # written for Pymunk to integrate

#: HermiesEnv methods whose work the vector env does in batch: a subclass that
#: overrides one of them cannot be vectorised here (use SyncVectorEnv).
_BATCHED_METHODS = ("step", "prepare_action", "finish_step", "_observation", "_info")


class _BodyBatch:
    """Bulk reads or writes of some body fields of every body in a space (``pymunk.batch``)."""

    def __init__(self, fields: pb.BodyFields) -> None:
        layout = pb.get_body_layout(fields)
        self.fields = fields
        self.stride = layout.float_stride
        self.offset = {field: layout[field][0] for field in layout.fields}
        self.buffer = pb.Buffer()

    def get(self, space) -> np.ndarray:
        """Flat float records of every body, in the space's iteration order."""
        self.buffer.clear()
        pb.get_space_bodies(space, self.fields, self.buffer)
        return np.frombuffer(self.buffer.float_buf(), dtype=np.float64)


@dataclass
class _Step:
    """Results of one control step of the sub-envs ``index`` (rows in that order)."""

    index: np.ndarray  # (S,) sub-env indices
    obs: np.ndarray  # (S, D) float32
    reward: np.ndarray  # (S,) float64
    terminated: np.ndarray  # (S,) bool
    truncated: np.ndarray  # (S,) bool
    info: dict[str, np.ndarray]  # per-step info keys, (S, ...) each
    metrics: dict[int, dict[str, float]]  # sub-env index -> episode_metrics, for the terminated

    def env_info(self, row: int) -> dict[str, Any]:
        """Row ``row``'s info as the single env returns it."""
        info: dict[str, Any] = {}
        for key, arr in self.info.items():
            info[key] = arr[row].item() if arr.ndim == 1 else arr[row]
        m = int(self.index[row])
        if m in self.metrics:
            info["episode_metrics"] = self.metrics[m]
        return info


class HermiesVectorEnv(VectorEnv):
    """## Description

    ``num_envs`` vehicles of one :class:`~hermies_env.env.HermiesEnv` class,
    stepped together in one Pymunk space with one compiled tyre-force call per
    physics step (see the module docstring). Each vehicle is its own episode,
    with its own seed, randomised physics and plan.

    ## Action Space

    ``Box(-1, 1, (num_envs, N), float32)``: row ``m`` is sub-env ``m``'s action
    (see :class:`~hermies_env.env.HermiesEnv`). NaN, inf or a wrong shape raise
    ``ValueError`` before anything moves.

    ## Observation Space

    ``Box(float32)`` of shape ``(num_envs, D)``: row ``m`` is sub-env ``m``'s
    observation, the single env's.

    ## Rewards, Starting State, Episode End

    As the single env, per sub-env. ``max_episode_steps`` (``gym.make_vec``
    passes the registration's) truncates as Gymnasium's TimeLimit does.

    ## Autoreset

    Gymnasium 1.x modes (``autoreset_mode``): ``NEXT_STEP`` (default; the step
    after a sub-env's last one resets it, ignores its action and returns its
    reset observation with reward 0, ``terminated = truncated = False`` and the
    reset info), ``SAME_STEP`` (reset at once; ``info["final_obs"]`` and
    ``info["final_info"]`` hold the last step's) or ``DISABLED`` (call
    ``reset(options={"reset_mask": ...})``; stepping a finished sub-env raises).

    ## Info

    Gymnasium's vector format: a dict of arrays with a boolean mask ``_key``
    telling which sub-envs have ``key`` (``episode_metrics`` is a nested dict,
    present for the terminated), exactly as ``SyncVectorEnv`` over the single env.

    ## Arguments

    | argument | default | meaning |
    |---|---|---|
    | ``num_envs`` | 1 | number of vehicles M, >= 1 |
    | ``env_cls`` | ``HermiesEnv`` | the sub-env class (registered ids use their own) |
    | ``max_episode_steps`` | ``None`` | TimeLimit of each sub-env; ``None``: none |
    | ``autoreset_mode`` | ``NEXT_STEP`` | an ``AutoresetMode`` or its value |
    | ``**env_kwargs`` | | passed to every sub-env (``render_mode``: ``None`` or ``"rgb_array"``) |

    Attribute changes of a sub-env (``set_attr``) take effect at its next reset.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        env_cls: type[HermiesEnv] = HermiesEnv,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **env_kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if not (isinstance(env_cls, type) and issubclass(env_cls, HermiesEnv)):
            raise TypeError(f"env_cls must be a HermiesEnv subclass, got {env_cls!r}")
        overridden = [
            name for name in _BATCHED_METHODS if getattr(env_cls, name) is not getattr(HermiesEnv, name)
        ]
        if overridden:
            raise TypeError(
                f"{env_cls.__name__} overrides {overridden}, which the vector env evaluates in batch: "
                "vectorise it with gymnasium.vector.SyncVectorEnv instead"
            )
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int)
            or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be an integer >= 1 or None, got {max_episode_steps!r}")
        try:
            autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError as e:
            modes = [m.value for m in AutoresetMode]
            raise ValueError(f"autoreset_mode must be one of {modes}, got {autoreset_mode!r}") from e
        render_mode = env_kwargs.get("render_mode")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array' for a vector env, got {render_mode!r}")

        self.num_envs = int(num_envs)
        self.envs: list[HermiesEnv] = [env_cls(**env_kwargs) for _ in range(self.num_envs)]
        first = self.envs[0]
        self.env_cls = env_cls
        self.max_episode_steps = max_episode_steps
        self.autoreset_mode = autoreset_mode
        self.render_mode = render_mode
        self.metadata = {
            **self.metadata,
            "autoreset_mode": autoreset_mode,
            "render_fps": first.metadata["render_fps"],
        }
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        m, n = self.num_envs, first.n_wheels
        self.n_wheels = n
        self.dt = first.dt
        self.substeps = first.substeps
        self.physics_dt = first.physics_dt
        self._ground_truth = first.observe_ground_truth
        plant = first.plant
        # the stacked packed arrays of the kernel (layout in hermies_env._kernels)
        self._wp = np.zeros((m, *plant._wp.shape))
        self._cp = np.zeros((m, *plant._cp.shape))
        self._ws = np.zeros((m, *plant.ws.shape))
        self._kc = np.zeros((m, *plant._kc.shape))
        self._scratch = np.zeros((m, *plant._scratch.shape))
        self._steer = np.zeros((m, n))
        # per-vehicle constants of the observation, reward and info
        self._com = np.zeros((m, 2))
        self._clicks_per_rad = np.zeros((m, n))
        self._metres_per_click = np.zeros((m, n))
        self._steer_step = np.zeros((m, 1))
        self._mu_n = np.zeros((m, n))
        self._loads = np.zeros((m, n))
        self._torque_limit = np.zeros((m, n))
        self._min_mpc = np.zeros(m)
        self._weights = np.zeros((m, 4))  # ratio, tracking, effort, slip
        # per-vehicle episode state (HermiesEnv's, kept in step with the sub-envs)
        self._k = np.zeros(m, dtype=np.int64)
        self._n_steps = np.ones(m, dtype=np.int64)
        self._goal = np.zeros(m)
        self._enc = np.zeros((m, n))
        self._enc_vel = np.zeros((m, n))
        self._path = np.zeros(m)
        self._torque_sq = np.zeros(m)
        self._last_pose = np.zeros((m, 3))
        self._time = np.zeros(m)
        self._tables: list[np.ndarray] = [np.zeros((1, 6 * n))] * m
        self._rows = np.zeros((m, 6 * n))  # this step's row of each plan table
        self._obs = np.zeros((m, first.layout.size), dtype=np.float32)
        # vector bookkeeping
        self._done = np.zeros(m, dtype=bool)  # finished at the last step, not yet reset
        self._ready = np.zeros(m, dtype=bool)  # reset at least once
        self._all_true = np.ones(m, dtype=bool)
        self._plants: list[VehiclePlant | None] = [None] * m
        self._space = VehiclePlant.make_space()
        self._state = _BodyBatch(_STATE_FIELDS)
        self._poses = _BodyBatch(_POSE_FIELDS)
        self._forces = _BodyBatch(_FORCE_FIELDS)
        self._force_out = np.zeros(m * self._forces.stride)
        self._forces.buffer.set_float_buf(self._force_out)
        self._record = np.zeros(m, dtype=np.int64)  # body record index of each vehicle
        self._records_stale = True
        for i in range(m):
            self._load(i)

    # ------------------------------------------------------------ sub-env state
    def _load(self, m: int) -> None:
        """Take sub-env ``m``'s plant (into the shared space), vehicle constants and episode state."""
        env = self.envs[m]
        plant = env.plant
        if plant is not self._plants[m]:
            if plant._scratch.shape != self._scratch.shape[1:] or plant._cp.shape != self._cp.shape[1:]:
                raise ValueError(
                    f"sub-env {m}'s vehicle has {plant.n} wheels and {plant._cp.shape[0]} casters; "
                    f"all vehicles of a vector env must match the first ({self.n_wheels} wheels, "
                    f"{self._cp.shape[1]} casters)"
                )
            old = self._plants[m]
            if old is not None and old.body.space is self._space:
                self._space.remove(old.body)
            plant.attach(self._space, self._ws[m], self._scratch[m])
            self._plants[m] = plant
            self._records_stale = True
            self._wp[m] = plant._wp
            self._cp[m] = plant._cp
            kc = self._kc[m]
            kc[:] = plant._kc
            kc[K.K_DT] = self.physics_dt
            kc[K.K_MAX_TURN] = plant._rate * self.physics_dt  # as VehiclePlant.apply
            self._com[m] = plant._com
            self._clicks_per_rad[m] = plant._cpr / (2.0 * math.pi)  # as VehiclePlant.encoder_distance
            self._metres_per_click[m] = plant._mpc
            self._steer_step[m] = plant._steer_q
            self._mu_n[m] = plant._muN
            self._loads[m] = plant.wheel_loads
        w = env.reward_weights
        self._weights[m] = (w.ratio, w.tracking, w.effort, w.slip)
        self._torque_limit[m] = env._torque_limit
        self._min_mpc[m] = env._mpc
        # episode state; copy-on-write: the sub-envs hold views into these arrays
        for name, value in (
            ("_k", env.k),
            ("_enc", env._enc),
            ("_enc_vel", env._enc_vel),
            ("_path", env._path_length),
            ("_torque_sq", env._torque_sq),
            ("_last_pose", env._last_pose),
            ("_time", plant.time),
        ):
            arr = getattr(self, name).copy()
            arr[m] = value
            setattr(self, name, arr)
        plan = env.plan
        t = plan.n_steps
        nxt = np.minimum(np.arange(t + 1) + 1, t)
        # row k: what the observation and reward read at step k (HermiesEnv._observation, finish_step)
        self._tables[m] = np.concatenate(
            [
                plan.velocity[nxt],
                plan.distance[nxt],
                plan.steering[nxt],
                plan.acceleration,
                plan.steering_rate,
                plan.distance,
            ],
            axis=1,
        )
        self._rows[m] = self._tables[m][env.k]
        self._n_steps[m] = t
        self._goal[m] = plan.goal_ratio

    def _map_records(self) -> None:
        """Find each vehicle's record in the space's body order (it changes when bodies come and go)."""
        ids = pb.Buffer()
        pb.get_space_bodies(self._space, _BF.BODY_ID, ids)
        order = np.frombuffer(ids.int_buf(), dtype=np.uintp)
        if order.size != self.num_envs:
            raise RuntimeError(f"the shared space holds {order.size} bodies, expected {self.num_envs}")
        where = {int(body_id): r for r, body_id in enumerate(order)}
        self._record = np.array([where[env.plant.body.id] for env in self.envs], dtype=np.int64)
        self._records_stale = False

    def _reset_env(self, m: int, seed: int | None, options: dict[str, Any] | None) -> tuple[np.ndarray, dict]:
        obs, info = self.envs[m].reset(seed=seed, options=options)
        self._load(m)
        self._obs[m] = obs
        self._done[m] = False
        self._ready[m] = True
        return obs, info

    # ----------------------------------------------------------------- physics
    def _physics(self, torque: np.ndarray, target: np.ndarray, active: np.ndarray) -> np.ndarray:
        """``substeps`` physics steps of the active vehicles; returns every vehicle's (x, y, yaw)."""
        if self._records_stale:
            self._map_records()
        space, state, forces = self._space, self._state, self._forces
        so, fo = state.offset, forces.offset
        layout = (state.stride, so[_BF.ANGLE], so[_BF.VELOCITY], so[_BF.ANGULAR_VELOCITY])
        out = (self._force_out, forces.stride, fo[_BF.FORCE], fo[_BF.TORQUE])
        arrays = (self._wp, self._cp, self._ws, self._kc, self._scratch, self._steer)
        record, step_batch, set_bodies, buffer = (
            self._record,
            K.physics_step_batch,
            pb.set_space_bodies,
            forces.buffer,
        )
        dt = self.physics_dt
        for _ in range(self.substeps):
            step_batch(state.get(space), *layout, record, active, torque, target, *arrays, *out)
            set_bodies(space, _FORCE_FIELDS, buffer)
            space.step(dt)
        self._time = np.where(active, self._time + self.substeps * dt, self._time)  # as VehiclePlant.run
        pose = np.empty((self.num_envs, 3))
        po = self._poses.offset
        K.reference_poses(
            self._poses.get(space),
            self._poses.stride,
            po[_BF.ANGLE],
            po[_BF.POSITION],
            record,
            self._com,
            pose,
        )
        return pose

    def _check_actions(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        shape = (self.num_envs, self.n_wheels)
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise ValueError(
                f"actions must be finite, got NaN/inf for sub-envs {np.flatnonzero(bad).tolist()}"
            )
        return a

    def _step_envs(self, actions: np.ndarray, index: np.ndarray) -> _Step:
        """One control step of the sub-envs ``index`` (checked ``actions``, one row per sub-env)."""
        n = self.n_wheels
        m_all = self.num_envs
        full = index.size == m_all

        def take(x: np.ndarray) -> np.ndarray:
            return x if full else x[index]

        active = self._all_true if full else np.isin(np.arange(m_all), index)
        # HermiesEnv.prepare_action, then the substeps of HermiesEnv.step
        a_all = np.clip(actions, -1.0, 1.0)
        torque_all = a_all * self._torque_limit
        target = np.ascontiguousarray(self._rows[:, 2 * n : 3 * n])  # plan.steering[k + 1]
        pose = take(self._physics(torque_all, target, active))
        a, torque = take(a_all), take(torque_all)

        # HermiesEnv.finish_step, operation for operation
        ws = take(self._ws)
        k = take(self._k) + 1
        enc = np.floor(ws[:, :, K.WS_ANGLE] * take(self._clicks_per_rad)) * take(self._metres_per_click)
        enc_vel = (enc - take(self._enc)) / self.dt
        last = take(self._last_pose)
        path = take(self._path) + np.hypot(pose[:, 0] - last[:, 0], pose[:, 1] - last[:, 1])
        torque_sq = take(self._torque_sq) + (torque * torque).sum(axis=1)  # np.dot(torque, torque)
        time = take(self._time)
        rows = np.empty((index.size, 6 * n))
        tables = self._tables
        for i, (m, km, pm, tm, ts) in enumerate(
            zip(index.tolist(), k.tolist(), path.tolist(), torque_sq.tolist(), time.tolist(), strict=True)
        ):
            rows[i] = tables[m][km]
            env = self.envs[m]
            env.k = km
            env._enc = enc[i]
            env._enc_vel = enc_vel[i]
            env._path_length = pm
            env._last_pose = pose[i]
            env.history.append(pose[i])
            env._torque_sq = tm
            env.plant.time = ts
        # reward terms
        w = take(self._weights)
        p = rows[:, 5 * n :]  # plan.distance[k]
        pn = np.sqrt((p * p).sum(axis=1))  # np.linalg.norm(p)
        with np.errstate(divide="ignore", invalid="ignore"):
            proj = (enc * p).sum(axis=1) / (pn * pn)
            orth = np.where((pn > 0)[:, None], enc - proj[:, None] * p, enc)
        slip = np.hypot(ws[:, :, K.WS_SLIP_X], ws[:, :, K.WS_SLIP_Y])
        terms = {
            "reward_ratio": -w[:, 0] * 100.0 * np.sqrt((orth * orth).sum(axis=1)) / np.maximum(pn, 0.1),
            "reward_tracking": -w[:, 1] * np.mean(np.abs(enc - p), axis=1),
            "reward_effort": -w[:, 2] * np.mean(a * a, axis=1),
            "reward_slip": -w[:, 3] * np.mean(slip, axis=1),
        }
        reward = sum(terms.values())
        terminated = k >= take(self._n_steps)
        if self.max_episode_steps is None:
            truncated = np.zeros(index.size, dtype=bool)
        else:
            truncated = k >= self.max_episode_steps  # TimeLimit: steps since reset == k
        # info (HermiesEnv._info, _ratio)
        min_mpc = take(self._min_mpc)
        goal = take(self._goal)
        with np.errstate(divide="ignore", invalid="ignore"):
            small = np.abs(enc[:, 1]) < min_mpc
            ratio = np.where(small, np.nan, enc[:, 0] / enc[:, 1])
            ratio_err = np.where(small | ~np.isfinite(goal), np.nan, 100.0 * (ratio - goal) / goal)
        force = np.hypot(ws[:, :, K.WS_FX], ws[:, :, K.WS_FY])
        info = {
            "time": k * self.dt,
            "wheel_distance": enc.copy(),
            "rotation_ratio": ratio,
            "ratio_error_pct": ratio_err,
            "pose": pose.copy(),
            "slip_velocity": slip,
            "tyre_force": force,
            "normal_load": take(self._loads).copy(),
            "friction_utilization": force / take(self._mu_n),
            "torque": torque.copy(),
            **terms,
        }
        if n > 2:
            with np.errstate(divide="ignore", invalid="ignore"):
                ok = (np.abs(enc[:, 0]) >= min_mpc) & (np.abs(p[:, 0]) > 1e-9)
                rel = np.where(ok[:, None], (enc / enc[:, :1]) / (p / p[:, :1]) - 1.0, np.nan)
            info["wheel_ratio_error_pct"] = 100.0 * rel
        # observation (HermiesEnv._observation)
        q = take(self._steer_step)
        blocks = [
            enc,
            enc_vel,
            np.round(ws[:, :, K.WS_SERVO] / q) * q,
            rows[:, : 5 * n],
            (k / take(self._n_steps))[:, None],
        ]
        if self._ground_truth:
            blocks += [pose, ws[:, :, K.WS_GROUND]]
        obs = np.concatenate(blocks, axis=1).astype(np.float32)
        metrics = {
            int(index[i]): self.envs[int(index[i])].episode_metrics() for i in np.flatnonzero(terminated)
        }
        # keep the batch state (replace the arrays: sub-envs and infos hold views into the old ones)
        for name, value in (
            ("_k", k),
            ("_enc", enc),
            ("_enc_vel", enc_vel),
            ("_path", path),
            ("_torque_sq", torque_sq),
            ("_last_pose", pose),
            ("_rows", rows),
        ):
            if full:
                setattr(self, name, value)
            else:
                arr = getattr(self, name).copy()
                arr[index] = value
                setattr(self, name, arr)
        return _Step(index, obs, reward, terminated, truncated, info, metrics)

    # --------------------------------------------------------------------- API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the sub-envs (all, or those of ``options["reset_mask"]``).

        ``seed``: ``None``, an int ``s`` (sub-env ``m`` gets ``s + m``) or a list
        of one seed (or ``None``) per sub-env, as ``SyncVectorEnv``.
        """
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + m for m in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"seed must be an int, None or a list of {self.num_envs} seeds, got {len(seeds)}"
                )
        options = dict(options) if options is not None else None
        mask = None if options is None else options.pop("reset_mask", None)
        if mask is None:
            index = range(self.num_envs)
        else:
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {mask!r}"
                )
            if not mask.any():
                raise ValueError("options['reset_mask'] must select at least one sub-env")
            index = np.flatnonzero(mask).tolist()
        infos: dict[str, Any] = {}
        for m in index:
            _, info = self._reset_env(m, seeds[m], options)
            infos = self._add_info(infos, info, m)
        return self._obs.copy(), infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env (autoresetting as ``autoreset_mode`` says); returns batched results."""
        a = self._check_actions(actions)
        if not self._ready.all():
            raise gym.error.ResetNeeded("call reset() before step()")
        m_all = self.num_envs
        infos: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = np.flatnonzero(self._done)
            for m in resetting.tolist():
                _, info = self._reset_env(m, None, None)
                infos = self._add_info(infos, info, m)
            index = (
                np.flatnonzero(~np.isin(np.arange(m_all), resetting)) if resetting.size else np.arange(m_all)
            )
        else:
            if self.autoreset_mode == AutoresetMode.DISABLED and self._done.any():
                raise RuntimeError(
                    f"sub-envs {np.flatnonzero(self._done).tolist()} have finished: reset them with "
                    "reset(options={'reset_mask': mask}) before stepping (autoreset_mode=DISABLED)"
                )
            index = np.arange(m_all)
        rewards = np.zeros(m_all)
        terminated = np.zeros(m_all, dtype=bool)
        truncated = np.zeros(m_all, dtype=bool)
        if index.size:
            r = self._step_envs(a, index)
            self._obs[index] = r.obs
            rewards[index] = r.reward
            terminated[index] = r.terminated
            truncated[index] = r.truncated
            done = r.terminated | r.truncated
            self._done[index] = done
            keep = np.ones(index.size, dtype=bool)
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                for i in np.flatnonzero(done).tolist():
                    m = int(index[i])
                    infos = self._add_info(infos, {"final_obs": r.obs[i], "final_info": r.env_info(i)}, m)
                    _, info = self._reset_env(m, None, None)
                    infos = self._add_info(infos, info, m)
                keep = ~done
            infos = self._add_step_info(infos, r, keep)
        return self._obs.copy(), rewards, terminated, truncated, infos

    def _add_step_info(self, infos: dict[str, Any], r: _Step, keep: np.ndarray) -> dict[str, Any]:
        """Merge the rows ``keep`` of a step's info into ``infos`` (as ``VectorEnv._add_info`` would)."""
        m_all = self.num_envs
        rows = np.flatnonzero(keep)
        index = r.index[rows]
        everyone = index.size == m_all
        for key, arr in r.info.items():
            if key in infos:
                full = infos[key]
                mask = infos[f"_{key}"]
            elif everyone:
                infos[key], infos[f"_{key}"] = arr, self._all_true.copy()
                continue
            else:
                full = np.zeros((m_all, *arr.shape[1:]), dtype=arr.dtype)
                mask = np.zeros(m_all, dtype=bool)
            full[index] = arr[rows]
            mask[index] = True
            infos[key], infos[f"_{key}"] = full, mask
        for i in rows.tolist():
            m = int(r.index[i])
            if m in r.metrics:
                infos = self._add_info(infos, {"episode_metrics": r.metrics[m]}, m)
        return infos

    def render(self) -> tuple[Any, ...] | None:
        """Every sub-env's frame (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        return tuple(env.render() for env in self.envs)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call (or get, if not callable) ``name`` on every sub-env, as ``SyncVectorEnv.call``."""
        out = []
        for env in self.envs:
            attr = getattr(env, name)
            out.append(attr(*args, **kwargs) if callable(attr) else attr)
        return tuple(out)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """``name`` of every sub-env."""
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: Any) -> None:
        """Set ``name`` on every sub-env (a list: one value each); effective at each sub-env's next reset."""
        if not isinstance(values, list | tuple):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"values must be one value or a list of {self.num_envs}, got {len(values)}")
        for env, value in zip(self.envs, values, strict=True):
            setattr(env, name, value)

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.env_cls.__name__}, num_envs={self.num_envs})"


class HermiesRotateVectorEnv(HermiesVectorEnv):
    """``HermiesRotate-v0``, ``num_envs`` at once (arguments of :class:`~hermies_env.env.HermiesRotateEnv`)."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, env_cls=HermiesRotateEnv, **kwargs)


class HermiesTranslateVectorEnv(HermiesVectorEnv):
    """``HermiesTranslate-v0``, ``num_envs`` at once (arguments of :class:`~hermies_env.env.HermiesTranslateEnv`)."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, env_cls=HermiesTranslateEnv, **kwargs)


class HermiesRandomVectorEnv(HermiesVectorEnv):
    """``HermiesRandom-v0``, ``num_envs`` at once (arguments of :class:`~hermies_env.env.HermiesRandomEnv`)."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, env_cls=HermiesRandomEnv, **kwargs)


# ------------------------------------------------------------ stable-baselines3
@cache
def _sb3_adapter_class() -> type:
    """The SB3 adapter class, defined on first use so that SB3 stays an optional dependency."""
    from stable_baselines3.common.vec_env import VecEnv

    class HermiesSB3VecEnv(VecEnv):
        """A :class:`HermiesVectorEnv` as a stable-baselines3 ``VecEnv``.

        SB3 semantics: a finished sub-env is reset in the same step; its last
        observation is ``infos[m]["terminal_observation"]``,
        ``infos[m]["TimeLimit.truncated"]`` tells a time-limit truncation;
        ``infos`` is a list of the single env's info dicts; rewards are float32.
        ``seed(s)`` seeds sub-env ``m`` with ``s + m`` at the next ``reset()``.
        The vector env's own autoreset mode is not used.
        """

        def __init__(self, venv: HermiesVectorEnv) -> None:
            venv = venv.unwrapped
            if not isinstance(venv, HermiesVectorEnv):
                raise TypeError(f"venv must be a HermiesVectorEnv, got {type(venv).__name__}")
            self.venv = venv
            super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
            self._actions: np.ndarray | None = None

        def reset(self) -> np.ndarray:
            v = self.venv
            for m in range(self.num_envs):
                _, self.reset_infos[m] = v._reset_env(m, self._seeds[m], self._options[m] or None)
            self._reset_seeds()
            self._reset_options()
            return v._obs.copy()

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = actions

        def step_wait(self):
            v = self.venv
            if not v._ready.all():
                raise gym.error.ResetNeeded("call reset() before step()")
            r = v._step_envs(v._check_actions(self._actions), np.arange(self.num_envs))
            obs = r.obs
            dones = r.terminated | r.truncated
            infos = [r.env_info(i) for i in range(self.num_envs)]
            for info, term, trunc in zip(infos, r.terminated.tolist(), r.truncated.tolist(), strict=True):
                info["TimeLimit.truncated"] = trunc and not term
            for m in np.flatnonzero(dones).tolist():
                infos[m]["terminal_observation"] = obs[m].copy()
                obs[m], self.reset_infos[m] = v._reset_env(m, None, None)
            v._obs[:] = obs
            return obs, r.reward.astype(np.float32), dones, infos

        def close(self) -> None:
            self.venv.close()

        def get_attr(self, attr_name: str, indices=None) -> list[Any]:
            return [getattr(self.venv.envs[i], attr_name) for i in self._get_indices(indices)]

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            for i in self._get_indices(indices):
                setattr(self.venv.envs[i], attr_name, value)

        def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
            return [
                getattr(self.venv.envs[i], method_name)(*method_args, **method_kwargs)
                for i in self._get_indices(indices)
            ]

        def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
            return [False for _ in self._get_indices(indices)]  # the sub-envs are bare

        def get_images(self) -> list[np.ndarray | None]:
            return list(self.venv.render() or [None] * self.num_envs)

    HermiesSB3VecEnv.__module__ = __name__
    HermiesSB3VecEnv.__qualname__ = "HermiesSB3VecEnv"
    return HermiesSB3VecEnv


def __getattr__(name: str) -> Any:
    if name == "HermiesSB3VecEnv":
        return _sb3_adapter_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def to_sb3(venv: HermiesVectorEnv):
    """``venv`` (e.g. from ``gym.make_vec(..., vectorization_mode="vector_entry_point")``) as an SB3 ``VecEnv``."""
    return _sb3_adapter_class()(venv)


def make_vec_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    native: bool = True,
    *,
    subprocess: bool = False,
    **env_kwargs: Any,
):
    """``n_envs`` copies of a registered env as a stable-baselines3 ``VecEnv``, episode statistics logged.

    Parameters
    ----------
    env_id:
        A registered id, with or without the ``hermies_env:`` prefix.
    n_envs:
        Number of sub-envs, >= 1.
    seed:
        Sub-env ``i`` is seeded ``seed + i`` at the first reset (``None``: random).
    native:
        ``True``: the native :class:`HermiesVectorEnv` (one process, one space)
        through :func:`to_sb3`, wrapped in ``VecMonitor``. ``False``: SB3's own
        ``make_vec_env`` (a ``Monitor`` per sub-env) with ``DummyVecEnv``, or
        ``SubprocVecEnv`` if ``subprocess``.
    subprocess:
        Only with ``native=False``: one process per sub-env.
    **env_kwargs:
        Passed to every sub-env.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    if native and subprocess:
        raise ValueError("subprocess=True needs native=False (the native vector env runs in this process)")
    if ":" not in env_id:
        env_id = f"hermies_env:{env_id}"  # so that subprocesses register the envs too
    if native:
        venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **env_kwargs)
        vec_env = VecMonitor(to_sb3(venv))
        if seed is not None:
            vec_env.seed(seed)
        return vec_env
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env

    return sb3_make_vec_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        vec_env_cls=SubprocVecEnv if subprocess else DummyVecEnv,
        env_kwargs=env_kwargs,
    )
