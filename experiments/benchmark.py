"""Steps per second of every registered environment, of the native vector env, and of PPO training.

    python -m experiments.benchmark [--seconds 3] [--json FILE] [--vector-env HermiesRandom-v0]
        [--num-envs 1 16 64 256] [--async-max 16] [--ppo-envs 16] [--ppo-steps 128] [--skip-ppo]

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
   ``native_all_cores``, and its ratio to one core, ``all_cores_speedup``).
   ``AsyncVectorEnv`` starts one process per sub-env, so it is only measured up
   to ``--async-max`` sub-envs;
3. PPO's end-to-end training steps per second (rollouts and updates,
   ``torch`` on one thread) on the native vector env against SB3's
   ``SubprocVecEnv``, ``--ppo-envs`` sub-envs each;
4. the classical controllers' cost (``predict`` only) per vehicle-step on the vector env's
   tasks, for a batch of one vehicle and of ``--controller-batch`` vehicles
   (:func:`controller_costs`).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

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
    # native: num_threads=1 (one core, as the other columns); native_all_cores: every core
    columns = (("native", "vector_entry_point", 1), ("sync", "sync", None), ("async", "async", None))
    for m in args.num_envs:
        row: dict = {"num_envs": m}
        for name, mode, threads in (*columns, ("native_all_cores", "vector_entry_point", None)):
            if mode == "async" and m > args.async_max:
                row[name] = None
                continue
            kw = {"num_threads": threads} if mode == "vector_entry_point" else {}
            venv = gym.make_vec(vid, num_envs=m, vectorization_mode=mode, **kw)
            try:
                row[name] = vehicle_steps_per_second(venv, args.seconds)
            finally:
                venv.close()
        ratios = [row["native"] / x if x else float("nan") for x in (single, row["sync"], row["async"])]
        row.update(speedup_vs_single=ratios[0], speedup_vs_sync=ratios[1], speedup_vs_async=ratios[2])
        row["all_cores_speedup"] = row["native_all_cores"] / row["native"]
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

    if args.json is not None:
        write_json_atomic(args.json, out)
    ratio = results["HermiesRotate-v0"] / ref_sps
    print(f"\nHermiesRotate-v0 / {ref_id} = {ratio:.2f}x  (target >= 1.5x)")
    return out


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
