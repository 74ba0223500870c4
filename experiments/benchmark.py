"""Steps per second of every registered environment against a Gymnasium reference env.

    python -m experiments.benchmark [--seconds 3] [--json FILE]

Random actions, one process, one core. The reference is MuJoCo ``HalfCheetah-v5``
when mujoco is installed, else ``Pendulum-v1``. The ratio (our
``HermiesRotate-v0`` over the reference) is printed last.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import hermies_env
from experiments._io import write_json_atomic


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
    args = parser.parse_args(argv)

    results: dict[str, float] = {}
    for env_id in hermies_env.ENV_IDS:
        env = gym.make(f"hermies_env:{env_id}")
        results[env_id] = steps_per_second(env, args.seconds)
        print(f"{env_id:24s} {results[env_id]:10.0f} steps/s  (100 Hz control, 1 kHz physics)")
    ref_id, ref = reference_env()
    ref_sps = steps_per_second(ref, args.seconds)
    print(f"{ref_id:24s} {ref_sps:10.0f} steps/s  (reference)")
    out = {"envs": results, "reference": {"id": ref_id, "steps_per_s": ref_sps}}
    if args.json is not None:
        write_json_atomic(args.json, out)
    ratio = results["HermiesRotate-v0"] / ref_sps
    print(f"HermiesRotate-v0 / {ref_id} = {ratio:.2f}x")
    return out


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
