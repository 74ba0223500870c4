"""Steps per second of every registered environment, of the native vector env, and of PPO training.

    python -m experiments.benchmark [--seconds 3] [--json FILE] [--vector-env HermiesRandom-v0]
        [--num-envs 1 16 64 256] [--async-max 16] [--ppo-envs 16] [--ppo-steps 128] [--skip-ppo]
        [--train-steps 131072] [--skip-training] [--time-to-quality] [--ttq-cap 900]

All in one run, random actions, every figure measured over about ``--seconds``
of wall time after a warm-up:

1. every registered env, one process, one core, against a Gymnasium reference
   env (MuJoCo ``HalfCheetah-v5`` when mujoco is installed, else ``Pendulum-v1``),
   and the microseconds of one ``HermiesRotate-v0`` step in the compiled kernel,
   in Chipmunk and in Python (:func:`step_costs`);
2. vehicle-steps per second of the native vector env
   (``gym.make_vec(..., vectorization_mode="vector_entry_point")``, one process,
   one core: ``num_threads=1``) at each ``--num-envs`` M, against Gymnasium's
   ``SyncVectorEnv`` and ``AsyncVectorEnv`` over the single env and against the
   single env itself, and the native vector env on every core (``num_threads=None``,
   ``native_all_cores``, and its ratio to one core, ``all_cores_speedup``; the two measured in
   turn three times, medians: :func:`threads_speedup`), and at the largest M what the cores give
   independent work: one one-thread process per core alone and all at once (``hardware``,
   :func:`processes_speedup`), the ceiling of ``all_cores_speedup``.
   ``AsyncVectorEnv`` starts one process per sub-env, so it is only measured up
   to ``--async-max`` sub-envs;
3. PPO's end-to-end training steps per second (rollouts and updates,
   ``torch`` on one thread) on the native vector env against SB3's
   ``SubprocVecEnv``, ``--ppo-envs`` sub-envs each;
4. the classical controllers' cost (``predict`` only) per vehicle-step on the vector env's
   tasks, for a batch of one vehicle and of ``--controller-batch`` vehicles
   (:func:`controller_costs`);
5. SB3 PPO on ``HalfCheetah-v5`` (16 sub-envs x 256 steps, minibatch 256, 10 epochs, one torch
   thread) as the reference (``reference_ppo``);
6. ``experiments.train``'s end-to-end steps/s (as its training record has them, validation
   included) of ``pure`` through the Motor Driver on ``HermiesRandom-v0`` with the table before
   issue 17's wide batches (``legacy``), the wide batch (``wide``: 128 x 32 at 1M, 10 epochs) and
   today's (``new``: ``agents.config.LONG_ROLLOUTS``, 64 x 64 at 2M, 3 epochs), ``--train-steps``
   each (``training``);
7. the per-step cost split of the new table's training (physics, resets, SB3 adapter, policy and
   wrappers, update; ``cost_split``);
8. with ``--time-to-quality`` (long: off by default, each run capped at ``--ttq-cap`` s): the
   wall-clock seconds each table's run takes to a validation ratio error of 0.2 %
   (``time_to_quality``).

``--skip-training`` skips parts 5-8.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import hermies_env
from agents.io import write_json_atomic
from hermies_env.env import DEFAULT_PHYSICS_HZ
from hermies_env.threads import available_cores


def steps_per_second(env: gym.Env, seconds: float, seed: int = 0) -> float:
    """Random-action steps per second over about ``seconds`` of wall time (after a warm-up)."""
    env.action_space.seed(seed)
    env.reset(seed=seed)
    for _ in range(50):  # warm-up: JIT compilation, caches
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(100):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        n += 100
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return n / elapsed


def vehicle_steps_per_second(venv: gym.vector.VectorEnv, seconds: float, seed: int = 0) -> float:
    """Random-action sub-env steps per second of a vector env (autoreset), after a warm-up."""
    venv.action_space.seed(seed)
    venv.reset(seed=seed)
    for _ in range(20):
        venv.step(venv.action_space.sample())
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(10):
            venv.step(venv.action_space.sample())
        n += 10 * venv.num_envs
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return n / elapsed


#: Rounds of :func:`threads_speedup`: one core and every core measured in turn this many times.
THREAD_ROUNDS = 3


def threads_speedup(env_id: str, num_envs: int, seconds: float, rounds: int) -> dict:
    """The native vector env of ``num_envs`` on one core (``num_threads=1``) and on every core,
    measured in turn ``rounds`` times (``seconds`` each, the same episodes every time), so that a
    drift of the machine's speed falls on both alike: the medians (``native``,
    ``native_all_cores``), the median of each round's ratio (``all_cores_speedup``) and every
    round's figures (``native_rounds``, ``native_all_cores_rounds``)."""
    envs = {
        threads: gym.make_vec(
            env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", num_threads=threads
        )  # fmt: skip
        for threads in (1, None)
    }
    figures: dict[int | None, list[float]] = {1: [], None: []}
    try:
        for _ in range(rounds):
            for threads, venv in envs.items():
                figures[threads].append(vehicle_steps_per_second(venv, seconds))
    finally:
        for venv in envs.values():
            venv.close()
    one, every = figures[1], figures[None]
    return {
        "native": float(np.median(one)),
        "native_all_cores": float(np.median(every)),
        "all_cores_speedup": float(np.median([b / a for a, b in zip(one, every, strict=True)])),
        "native_rounds": one,
        "native_all_cores_rounds": every,
    }


def _rate_worker(conn: Any, env_id: str, num_envs: int, core: int, seconds: float, barrier: Any) -> None:
    """One process of :func:`processes_speedup`: on ``core`` alone, its own one-thread vector env;
    answers each message with a measurement (after ``barrier`` for ``"together"``), until None."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", num_threads=1)
    try:
        vehicle_steps_per_second(venv, min(seconds, 0.5))  # compiled code loaded, caches warm
        conn.send("ready")
        while (message := conn.recv()) is not None:
            if message == "together":
                barrier.wait()
            conn.send(vehicle_steps_per_second(venv, seconds))
    finally:
        venv.close()


def processes_speedup(env_id: str, num_envs: int, seconds: float, rounds: int) -> dict | None:
    """What the machine's cores give independent work, the ceiling of :func:`threads_speedup`:
    one process per core (each pinned to its core, its own one-thread native vector env of
    ``num_envs``), measured alone and then all at once, ``rounds`` times (each round another
    process alone): the medians of the one alone (``alone``) and of the sum of all at once
    (``together``), the median of each round's ratio (``processes_speedup``) and every round's
    figures. None on a single core."""
    import multiprocessing as mp

    cores = (
        sorted(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else list(range(available_cores()))
    )
    if len(cores) < 2:
        return None
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    barrier = ctx.Barrier(len(cores))
    pipes, procs = [], []
    for core in cores:
        parent, child = ctx.Pipe()
        proc = ctx.Process(
            target=_rate_worker, args=(child, env_id, num_envs, core, seconds, barrier), daemon=True
        )
        proc.start()
        pipes.append(parent)
        procs.append(proc)
    alone: list[float] = []
    together: list[float] = []
    try:
        for conn in pipes:
            if conn.recv() != "ready":
                raise RuntimeError("a process of processes_speedup did not start")
        for r in range(rounds):
            pipes[r % len(pipes)].send("alone")
            alone.append(pipes[r % len(pipes)].recv())
            for conn in pipes:
                conn.send("together")
            together.append(sum(conn.recv() for conn in pipes))
    finally:
        for conn in pipes:
            conn.send(None)
        for proc in procs:
            proc.join(timeout=30)
    return {
        "processes": len(cores),
        "num_envs": num_envs,
        "alone": float(np.median(alone)),
        "together": float(np.median(together)),
        "processes_speedup": float(np.median([b / a for a, b in zip(alone, together, strict=True)])),
        "alone_rounds": alone,
        "together_rounds": together,
    }


def step_costs(env_id: str, seconds: float, seed: int = 0) -> dict[str, float]:
    """Microseconds per control step of one env with random actions, split into its parts.

    ``total``: ``env.step`` of the registered env (wrappers included, action
    sampling excluded); ``compiled``: the simulation's one compiled call
    (contact solve, Chipmunk and readings), its argument passing excluded;
    ``chipmunk``: the Chipmunk calls alone (batched reads and writes, space
    steps) for the same space; ``kernel`` = ``compiled`` - ``chipmunk``;
    ``python`` = ``total`` - ``compiled`` (the env's Python, the info dict,
    the wrappers and the call into compiled code).
    """
    from hermies_env import _kernels

    env = gym.make(hermies_env.full_env_id(env_id))
    env.action_space.seed(seed)
    u = env.unwrapped
    sim = u.simulation
    actions = [env.action_space.sample() for _ in range(1000)]

    def timed(step, reset) -> float:
        reset()
        n, t0 = 0, time.perf_counter()
        while True:
            for _ in range(100):
                if step(actions[n % 1000]):
                    reset()
                n += 1
            if time.perf_counter() - t0 >= seconds:
                return (time.perf_counter() - t0) / n * 1e6

    def env_step(a) -> bool:
        _, _, term, trunc, _ = env.step(a)
        return term or trunc

    batch = np.zeros((1, u.n_wheels))

    def sim_step(a) -> bool:
        batch[0] = a
        sim.step(batch)
        return bool(sim.terminated[0])

    io = sim.fleet.io
    h, ptr, counts = io.handles, io.pointers, io.counts
    dt, steps = sim.config.physics_dt, sim.config.substeps

    def chipmunk(a) -> bool:
        _kernels.space_calls(h, ptr, counts, 0, steps, dt)
        return False

    def passing(a) -> bool:
        _kernels.space_calls(h, ptr, counts, 0, 0, dt)  # a compiled call that does nearly nothing
        return False

    def reset() -> None:
        env.reset(seed=seed)

    total = timed(env_step, reset)
    compiled_call = timed(sim_step, reset)
    chip = timed(chipmunk, reset) - timed(passing, reset)
    # the argument passing of the simulation's call: its records against space_calls' 6 arguments
    compiled = compiled_call - _call_overhead(sim)
    return {
        "total": total,
        "compiled": compiled,
        "chipmunk": chip,
        "kernel": compiled - chip,
        "python": total - compiled,
    }


def _call_overhead(sim) -> float:
    """Microseconds to pass the simulation's compiled step its arguments (a compiled no-op that takes them)."""
    from numba import njit

    @njit
    def nop(action, active, physics, episodes, options):
        return True

    args = (sim.held, np.ones(1, bool), sim.physics(), sim.episodes(), sim.options)
    nop(*args)
    # through its compiled entry point, as the simulation calls its step
    call = nop.overloads[tuple(nop.typeof_pyval(a) for a in args)].entry_point
    n, t0 = 20000, time.perf_counter()
    for _ in range(n):
        call(*args)
    return (time.perf_counter() - t0) / n * 1e6


def ppo_steps_per_second(vec_env, seconds: float, n_steps: int) -> float:
    """PPO's environment steps per second, rollouts and updates together, over whole iterations."""
    from stable_baselines3 import PPO

    rollout = n_steps * vec_env.num_envs
    model = PPO(
        "MlpPolicy", vec_env, n_steps=n_steps, batch_size=min(256, rollout), n_epochs=4, seed=0, device="cpu"
    )
    model.learn(rollout)  # warm-up: one iteration
    start, t0 = model.num_timesteps, time.perf_counter()
    while True:
        model.learn(rollout, reset_num_timesteps=False)
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return (model.num_timesteps - start) / elapsed


def controller_costs(env_id: str, batch: int, seconds: float, seed: int = 0) -> dict[str, dict[str, float]]:
    """Microseconds of ``predict`` per vehicle-step of each registered classical controller that
    needs no sensors (:func:`controllers.controller_names`), driving a native vector env of
    ``env_id`` (torque actions, 100 Hz) with 1 and with ``batch`` vehicles."""
    from controllers import CONTROLLERS, controller_names

    out: dict[str, dict[str, float]] = {}
    for name in controller_names(sensors=False):
        out[name] = {}
        for m in sorted({1, batch}):
            venv = gym.make_vec(
                hermies_env.full_env_id(env_id), num_envs=m, vectorization_mode="vector_entry_point"
            )
            try:
                policy = CONTROLLERS[name].from_env(venv)
                obs, _ = venv.reset(seed=seed)
                start = np.ones(m, dtype=bool)
                spent, steps, t_end = 0.0, 0, time.perf_counter() + seconds
                while time.perf_counter() < t_end:
                    t0 = time.perf_counter()
                    action, _ = policy.predict(obs, episode_start=start)
                    spent += time.perf_counter() - t0
                    obs, _, terminated, truncated, _ = venv.step(action)
                    start = terminated | truncated
                    steps += m
                out[name][str(m)] = 1e6 * spent / steps
            finally:
                venv.close()
    return out


#: The rows of issue 17: the reference PPO's shape, the training env and the quality target.
REFERENCE_PPO = {"n_envs": 16, "n_steps": 256, "batch_size": 256, "n_epochs": 10}
TRAIN_ENV = "HermiesRandom-v0"
#: Validation ratio error (mean |error| over the validation episodes, %) of the time-to-quality row.
QUALITY_RATIO_ERROR_PCT = 0.2


def reference_ppo_steps_per_second(seconds: float) -> dict | None:
    """SB3 PPO on MuJoCo's ``HalfCheetah-v5``: 16 sub-envs x 256 steps, minibatch 256, 10 epochs, one
    torch thread (SB3's ``DummyVecEnv``), over whole iterations after one as warm-up; None without
    mujoco."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env

    try:
        venv = sb3_make_vec_env("HalfCheetah-v5", n_envs=REFERENCE_PPO["n_envs"], seed=0)
    except Exception:  # mujoco missing or broken
        return None
    try:
        shape = {k: v for k, v in REFERENCE_PPO.items() if k != "n_envs"}
        model = PPO("MlpPolicy", venv, seed=0, device="cpu", **shape)
        rollout = REFERENCE_PPO["n_envs"] * REFERENCE_PPO["n_steps"]
        model.learn(rollout)
        start, t0 = model.num_timesteps, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            model.learn(rollout, reset_num_timesteps=False)
        return {"id": "HalfCheetah-v5", **REFERENCE_PPO,
                "steps_per_s": (model.num_timesteps - start) / (time.perf_counter() - t0)}  # fmt: skip
    finally:
        venv.close()


#: The ``pure`` motor-driver tables the benchmark trains: the one before issue 17, the wide batch
#: that replaced it, and today's (:func:`table_overrides`).
TABLES = ("legacy", "wide", "new")


def epochs_before() -> str:
    """The ``--hyperparams`` item of the epochs the ``pure`` motor-driver table had before its
    :data:`agents.config.PURE_MOTOR_DRIVER_EPOCHS` (the legacy table's, which the wide batch kept)."""
    from agents.config import legacy_hyperparams_for

    return f"n_epochs:{legacy_hyperparams_for('pure', TRAIN_ENV, 'motor_driver')['n_epochs']!r}"


def table_overrides(table: str) -> tuple[str, ...]:
    """``--hyperparams`` items that turn today's ``pure`` motor-driver entry into ``table``'s
    (``new``: none; ``wide``: the wide batch's rollout, budget and 10 epochs it had before
    ``agents.config.LONG_ROLLOUTS``; ``legacy``: :func:`agents.config.legacy_hyperparams_for`)."""
    from agents.config import WIDE_BUDGETS, WIDE_ROLLOUT, hyperparams_for, legacy_hyperparams_for

    if table == "new":
        return ()
    if table == "wide":
        rollout = tuple(f"{k}:{v!r}" for k, v in WIDE_ROLLOUT.items())
        return (*rollout, epochs_before(), f"n_timesteps:{WIDE_BUDGETS['motor_driver']['pure']!r}")
    if table != "legacy":
        raise ValueError(f"table must be new, wide or legacy, got {table!r}")
    new = hyperparams_for("pure", TRAIN_ENV, action_mode="motor_driver")
    old = legacy_hyperparams_for("pure", TRAIN_ENV, "motor_driver")
    return tuple(f"{k}:{v!r}" for k, v in old.items() if new.get(k) != v)


class _StopAfter:
    """An SB3 callback factory: stop training once ``seconds`` of wall time have passed."""

    def __new__(cls, seconds: float):
        from stable_baselines3.common.callbacks import BaseCallback

        class StopAfter(BaseCallback):
            def _on_training_start(self) -> None:
                self.t_end = time.perf_counter() + seconds

            def _on_step(self) -> bool:
                return time.perf_counter() < self.t_end

        return StopAfter()


def train_run(table: str, timesteps: int | None, out: Path, *, cap_s: float | None = None,
              eval_freq: int | None = None) -> dict:  # fmt: skip
    """One ``experiments.train`` run of ``pure`` through the Motor Driver on ``HermiesRandom-v0``
    with ``table`` (``new`` or ``legacy``), its default validation (5 episodes) included, stopped
    after ``cap_s`` seconds if given: its end-to-end steps/s as the training record has it, and
    the validation curve's first wall-clock second at a ratio error <= 0.2 % (None: not reached)."""
    from agents.config import TrainConfig
    from agents.training import train

    tc = TrainConfig(variant="pure", action_mode="motor_driver", env=TRAIN_ENV, timesteps=timesteps,
                     out=out, hyperparams=table_overrides(table), progress_bar=False,
                     eval_freq=eval_freq, checkpoint_freq=10**9)  # fmt: skip
    from experiments.time_to_quality import curve_summary  # it imports this module's table_overrides

    r = train(tc, callbacks=[_StopAfter(cap_s)] if cap_s else ())
    first = curve_summary(out / "evaluations.npz", QUALITY_RATIO_ERROR_PCT)["seconds_to_target"]
    with np.load(out / "evaluations.npz") as ev:
        err = np.abs(ev["metric_ratio_error_pct"]).mean(axis=1)
        curve = [
            [int(t), float(w), float(e)]
            for t, w, e in zip(ev["timesteps"], ev["wall_clock"], err, strict=True)
        ]
    return {"table": table, "timesteps": r.timesteps, "wall_clock_s": r.wall_clock_s,
            "eval_wall_clock_s": r.eval_wall_clock_s, "steps_per_s": r.steps_per_s,
            "seconds_to_quality": first, "curve": curve}  # fmt: skip


#: The profiled functions of the per-step cost split (``file:name`` endings; the compiled step by name).
_SPLIT = {
    "physics": ("control_chunks", "control_step"),  # the threaded and the one-thread entry
    "step_envs": "vector.py:step_envs",
    "reset_env": "vector.py:reset_env",
    "step_wait": "vec_env.py:step_wait",
    "rollouts": "on_policy_algorithm.py:collect_rollouts",
    "update": "ppo.py:train",
}


def _split_times(stats: dict) -> dict[str, float]:
    """Per :data:`_SPLIT` key, the profile's cumulative seconds (the compiled step: its own), and
    ``resets_in_step``: the resets that SB3's adapter runs inside ``step_wait`` (autoreset)."""
    out = dict.fromkeys((*_SPLIT, "resets_in_step"), 0.0)
    for (file, _, name), (_, _, tottime, cumtime, callers) in stats.items():
        label = name if file == "~" else f"{Path(file).name}:{name}"
        for part, end in _SPLIT.items():
            if part == "physics" and file == "~" and any(e in label for e in end):
                out[part] += tottime
            elif part != "physics" and label.endswith(end):
                out[part] += cumtime
        if label.endswith(_SPLIT["reset_env"]):
            out["resets_in_step"] += sum(c[3] for k, c in callers.items() if k[2] == "step_wait")
    return out


def cost_split(timesteps: int, out: Path) -> dict:
    """Microseconds per environment step of one short training run of the new ``pure``
    motor-driver table (no validation, one thread), from a profile: physics (the compiled
    step), env (the vector env's Python around it), resets (the episode draws and their tables
    during the rollouts), the SB3 adapter (infos, terminal observations), the policy's forward
    passes with the normalisation and rollout buffer, PPO's update, and the rest (setup, the
    first reset, saving)."""
    import cProfile
    import pstats

    from agents.config import TrainConfig
    from agents.training import train

    tc = TrainConfig(variant="pure", action_mode="motor_driver", env=TRAIN_ENV, timesteps=timesteps,
                     out=out, progress_bar=False, n_eval_episodes=0, checkpoint_freq=10**9)  # fmt: skip
    profile = cProfile.Profile()
    threads = os.environ.get("HERMIES_NUM_THREADS")
    os.environ["HERMIES_NUM_THREADS"] = "1"  # the physics in this thread, where the profile sees it
    try:
        profile.enable()
        r = train(tc)
        profile.disable()
    finally:
        if threads is None:
            del os.environ["HERMIES_NUM_THREADS"]
        else:
            os.environ["HERMIES_NUM_THREADS"] = threads
    t = _split_times(pstats.Stats(profile).stats)
    split = {
        "physics": t["physics"],
        "env": t["step_envs"] - t["physics"],
        "resets": t["resets_in_step"],
        "adapter": t["step_wait"] - t["step_envs"] - t["resets_in_step"],
        "policy_and_rollout": t["rollouts"] - t["step_wait"],
        "update": t["update"],
    }
    split["other"] = r.wall_clock_s - sum(split.values())
    return {"timesteps": r.timesteps, "wall_clock_s": r.wall_clock_s,
            "us_per_step": {k: 1e6 * v / r.timesteps for k, v in split.items()}}  # fmt: skip


def reference_env() -> tuple[str, gym.Env]:
    try:
        return "HalfCheetah-v5", gym.make("HalfCheetah-v5")
    except Exception:  # mujoco missing or broken
        return "Pendulum-v1", gym.make("Pendulum-v1")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=3.0, help="wall time per measurement")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    parser.add_argument(
        "--vector-env", default="HermiesRandom-v0", choices=hermies_env.ENV_IDS, help="env of parts 2 and 3"
    )
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 16, 64, 256], help="vector sizes M")
    parser.add_argument(
        "--async-max", type=int, default=16, help="largest M for AsyncVectorEnv (a process each)"
    )
    parser.add_argument("--ppo-envs", type=int, default=16, help="sub-envs of the PPO comparison")
    parser.add_argument("--ppo-steps", type=int, default=128, help="PPO n_steps (per sub-env and rollout)")
    parser.add_argument("--skip-ppo", action="store_true", help="skip part 3")
    parser.add_argument(
        "--controller-batch", type=int, default=64, help="batch size of part 4 (the controllers' cost)"
    )
    parser.add_argument("--train-steps", type=int, default=131_072,
                        help="steps of each experiments.train run of part 6 (old and new table)")  # fmt: skip
    parser.add_argument(
        "--skip-training", action="store_true", help="skip parts 5-7 (reference PPO, training, split)"
    )
    parser.add_argument("--time-to-quality", action="store_true",
                        help="part 8: seconds to a 0.2 %% validation ratio error, old and new table (long)")  # fmt: skip
    parser.add_argument("--ttq-cap", type=float, default=900.0, help="wall-clock cap per part-8 run (s)")
    args = parser.parse_args(argv)
    if min(args.num_envs) < 1 or args.ppo_envs < 1 or args.ppo_steps < 2 or args.controller_batch < 1:
        parser.error("--num-envs, --ppo-envs and --controller-batch must be >= 1, --ppo-steps >= 2")

    # 1. single envs
    results: dict[str, float] = {}
    for env_id in hermies_env.ENV_IDS:
        env = gym.make(hermies_env.full_env_id(env_id))
        results[env_id] = steps_per_second(env, args.seconds)
        print(
            f"{env_id:24s} {results[env_id]:10.0f} steps/s  (100 Hz control, {DEFAULT_PHYSICS_HZ:g} Hz physics)"
        )
    ref_id, ref = reference_env()
    ref_sps = steps_per_second(ref, args.seconds)
    print(f"{ref_id:24s} {ref_sps:10.0f} steps/s  (reference)")
    print(f"HermiesRotate-v0 / {ref_id} = {results['HermiesRotate-v0'] / ref_sps:.2f}x")
    out: dict = {"envs": results, "reference": {"id": ref_id, "steps_per_s": ref_sps}}
    costs = step_costs("HermiesRotate-v0", args.seconds)
    print(
        "HermiesRotate-v0 per step (us): "
        + ", ".join(f"{k} {v:.1f}" for k, v in costs.items())
        + "  (kernel = contact solve and readings, compiled)"
    )
    out["step_costs_us"] = costs

    # 2. vector envs
    vid = hermies_env.full_env_id(args.vector_env)
    single = results[args.vector_env]
    cores = available_cores()
    print(
        f"\n{args.vector_env}: vehicle-steps/s (one process unless async; native on one core and on {cores})"
    )
    print(
        f"{'M':>5s} {'native':>9s} {'sync':>9s} {'async':>9s} {'all cores':>9s}"
        "   native / single, sync, async; all cores / native"
    )
    rows = []
    # native: num_threads=1 (one core, as the other columns); native_all_cores: every core, the two
    # measured in turn (:func:`threads_speedup`)
    columns = (("sync", "sync"), ("async", "async"))
    for m in args.num_envs:
        row: dict = {"num_envs": m, **threads_speedup(vid, m, args.seconds, THREAD_ROUNDS)}
        for name, mode in columns:
            if mode == "async" and m > args.async_max:
                row[name] = None
                continue
            venv = gym.make_vec(vid, num_envs=m, vectorization_mode=mode)
            try:
                row[name] = vehicle_steps_per_second(venv, args.seconds)
            finally:
                venv.close()
        ratios = [row["native"] / x if x else float("nan") for x in (single, row["sync"], row["async"])]
        row.update(speedup_vs_single=ratios[0], speedup_vs_sync=ratios[1], speedup_vs_async=ratios[2])
        rows.append(row)
        cells = " ".join(
            f"{row[k]:9.0f}" if row[k] is not None else f"{'-':>9s}"
            for k in ("native", "sync", "async", "native_all_cores")
        )
        print(
            f"{m:5d} {cells}   "
            + ", ".join(f"{r:5.1f}x" if r == r else "   - " for r in ratios)
            + f"; {row['all_cores_speedup']:4.2f}x"
        )
    out["vector"] = {"env_id": args.vector_env, "single_steps_per_s": single, "rows": rows, "cores": cores}
    # what the cores give independent processes, at the largest M: the threads' ceiling
    hardware = processes_speedup(vid, max(args.num_envs), args.seconds, THREAD_ROUNDS)
    if hardware is not None:
        out["vector"]["hardware"] = hardware
        print(
            f"  {hardware['processes']} one-thread processes at once, one per core, M = {hardware['num_envs']}: "
            f"{hardware['processes_speedup']:4.2f}x one alone (the cores' ceiling for the threads above)"
        )

    # 3. PPO end to end
    if not args.skip_ppo:
        import torch

        from agents.vec_env import make_vec_env

        torch.set_num_threads(1)
        ppo: dict = {"env_id": args.vector_env, "n_envs": args.ppo_envs, "n_steps": args.ppo_steps}
        for name, kw in (("native", {"native": True}), ("subproc", {"native": False, "subprocess": True})):
            vec_env = make_vec_env(args.vector_env, n_envs=args.ppo_envs, seed=0, **kw)
            try:
                ppo[name] = ppo_steps_per_second(vec_env, args.seconds, args.ppo_steps)
            finally:
                vec_env.close()
        ppo["speedup"] = ppo["native"] / ppo["subproc"]
        print(
            f"\nPPO {args.vector_env}, {args.ppo_envs} envs: native {ppo['native']:.0f} steps/s, "
            f"SubprocVecEnv {ppo['subproc']:.0f} steps/s ({ppo['speedup']:.1f}x; torch on 1 thread, "
            f"{os.cpu_count()} cores)"
        )
        out["ppo"] = ppo

    # 4. classical controllers
    costs = controller_costs(args.vector_env, args.controller_batch, args.seconds)
    print(f"\nclassical controllers on {args.vector_env}, predict per vehicle-step (us):")
    for name, row in costs.items():
        print(f"  {name:12s} " + ", ".join(f"M = {m}: {us:.0f}" for m, us in row.items()))
    out["controllers_us"] = {"env_id": args.vector_env, **costs}

    if not args.skip_training:
        out.update(_training_parts(args, ref_sps))

    if args.json is not None:
        write_json_atomic(args.json, out)
    ratio = results["HermiesRotate-v0"] / ref_sps
    print(f"\nHermiesRotate-v0 / {ref_id} = {ratio:.2f}x  (target >= 1.5x)")
    return out


def _training_parts(args: argparse.Namespace, ref_env_sps: float) -> dict:
    """Parts 5-8: the reference PPO, experiments.train end to end with the old and the new table,
    the per-step cost split and (``--time-to-quality``) the seconds to a 0.2 % ratio error."""
    import tempfile

    import torch

    torch.set_num_threads(1)
    out: dict = {}
    ref = reference_ppo_steps_per_second(args.seconds)
    out["reference_ppo"] = ref
    if ref is not None:
        print(
            f"\nSB3 PPO on HalfCheetah-v5 (16 x 256, minibatch 256, 10 epochs): {ref['steps_per_s']:.0f} steps/s"
        )
    with tempfile.TemporaryDirectory() as tmp:
        train: dict = {}
        for table in TABLES:
            r = train_run(table, args.train_steps, Path(tmp) / f"train_{table}")
            train[table] = {k: v for k, v in r.items() if k != "curve"}
            vs = f" = {r['steps_per_s'] / ref['steps_per_s']:.2f}x the reference PPO" if ref else ""
            print(f"experiments.train pure-md, {table} table: {r['steps_per_s']:.0f} steps/s end to end "
                  f"(validation {r['eval_wall_clock_s']:.1f} of {r['wall_clock_s']:.1f} s){vs}")  # fmt: skip
        train["speedup"] = train["new"]["steps_per_s"] / train["legacy"]["steps_per_s"]
        out["training"] = train
        split = cost_split(min(args.train_steps, 65_536), Path(tmp) / "split")
        out["cost_split"] = split
        print("per environment step (us), new table, no validation: "
              + ", ".join(f"{k} {v:.1f}" for k, v in split["us_per_step"].items()))  # fmt: skip
        if args.time_to_quality:
            out["time_to_quality"] = _time_to_quality(args.ttq_cap, Path(tmp))
    return out


def _time_to_quality(cap_s: float, tmp: Path) -> dict:
    """Part 8: each table's run (its own budget and schedule), capped at ``cap_s`` seconds."""
    ttq: dict = {"target_ratio_error_pct": QUALITY_RATIO_ERROR_PCT, "cap_s": cap_s}
    for table in TABLES:
        ttq[table] = train_run(table, None, tmp / f"ttq_{table}", cap_s=cap_s, eval_freq=20_480)
        r = ttq[table]
        t = r["seconds_to_quality"]
        best = min(c[2] for c in r["curve"])
        why = (
            f"{cap_s:.0f} s"
            if r["wall_clock_s"] >= cap_s
            else f"its budget ({r['timesteps']:,} steps, {r['wall_clock_s']:.0f} s)"
        )
        print(f"pure-md, {table} table: " + (f"{t:.0f} s to a validation ratio error <= 0.2 %" if t is not None
              else f"not at 0.2 % within {why}; its best validation ratio error {best:.3g} %"))  # fmt: skip
    a, b = ttq["legacy"]["seconds_to_quality"], ttq["new"]["seconds_to_quality"]
    ttq["speedup"] = a / b if a and b else None
    return ttq


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
