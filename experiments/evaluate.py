"""Evaluate a policy on an environment: per-metric means with 95 % confidence intervals.

    python -m experiments.evaluate --policy {independent,force,PATH} --env ID
        [--episodes N] [--seed S] [--out FILE] [--env-kwarg KEY=VALUE ...] [--integer]

Episode ``i`` is reset with seed ``S + i``; the metrics are those of
``info["episode_metrics"]``. ``--env-kwarg`` values are Python literals
(``direction=-1``, ``center=(1.0,3.0)``, ``vehicle='four_wheel'``). Writes JSON
with every episode's metrics and the summary.
"""

from __future__ import annotations

import argparse
import ast
import time
from pathlib import Path
from typing import Any

import gymnasium as gym

from agents.evaluation import run_episode, summarize
from agents.io import write_json_atomic
from agents.registry import make_policy, policy_env_kwargs
from hermies_env import full_env_id


def parse_kwargs(items: list[str]) -> dict[str, Any]:
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"--env-kwarg must look like KEY=VALUE, got {item!r}")
        try:
            out[key] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            out[key] = raw  # a bare string, e.g. vehicle=four_wheel
    return out


def evaluate(
    policy_spec: str,
    env_id: str,
    episodes: int = 10,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    integer: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env_id = full_env_id(env_id)
    env_kwargs = {**policy_env_kwargs(policy_spec), **(env_kwargs or {})}
    env = gym.make(env_id, **env_kwargs)
    kwargs = {"integer": True} if integer else {}
    policy = make_policy(policy_spec, env, **kwargs)
    seeds = range(seed, seed + episodes)
    try:
        from tqdm import tqdm

        it = tqdm(seeds, desc=f"{policy_spec} on {env_id}", unit="ep", disable=not progress)
    except ImportError:
        it = seeds
    t0 = time.perf_counter()
    eps = [run_episode(policy, env, seed=s) for s in it]
    elapsed = time.perf_counter() - t0
    steps = sum(e.steps for e in eps)
    return {
        "policy": str(policy_spec),
        "env": env_id,
        "env_kwargs": {k: repr(v) for k, v in env_kwargs.items()},
        "episodes": episodes,
        "seed": seed,
        "summary": summarize(eps),
        "per_episode": [
            {"seed": e.seed, "reward": e.total_reward, "steps": e.steps, **e.metrics} for e in eps
        ],
        "steps_per_s": steps / elapsed,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy", required=True, help="independent, force, or the path of a trained model")
    parser.add_argument("--env", required=True, help="a registered id, e.g. HermiesRotate-v0")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="JSON file to write")
    parser.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument(
        "--integer", action="store_true", help="classical controllers: the integer Motor Driver"
    )
    args = parser.parse_args(argv)
    result = evaluate(
        args.policy, args.env, args.episodes, args.seed, parse_kwargs(args.env_kwarg), args.integer
    )
    print(f"{result['policy']} on {result['env']}, {args.episodes} episodes from seed {args.seed}:")
    for metric, s in result["summary"].items():
        print(
            f"  {metric:28s} {s['mean']:10.4f}   95% CI [{s['ci_low']:.4f}, {s['ci_high']:.4f}]   n={s['n']}"
        )
    if args.out is not None:
        write_json_atomic(args.out, result)
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
