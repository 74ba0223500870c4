"""Evaluate a policy on an environment, or score it on the comparison's sets.

    python -m experiments.evaluate --policy SPEC --env ID
        [--episodes N] [--seed S] [--out FILE] [--env-kwarg KEY=VALUE ...] [--integer]
    python -m experiments.evaluate --policy SPEC --suite {table3,held_out,stress,all}
        [--interface {torque,motor_driver,sensors}] [--results DIR] [--bootstrap-reps R] [--out FILE]

``SPEC``: a registered controller's name (``independent``, ``force``, ``force_heading``, ...), a
trained model's directory (its interface, sensors included, from its ``config.json``), or
``pkg.module:factory``: ``factory(env)`` (a function or a class, importable from ``sys.path``)
returns any object with SB3's ``predict(obs, state, episode_start, deterministic)``, called on a
batch of observations with its recurrent ``state`` carried between steps.

With ``--env``: episode ``i`` is reset with seed ``S + i``; the metrics are those of
``info["episode_metrics"]``, summarised by their mean with a 95 % bootstrap CI
(``agents.stats``). ``--env-kwarg`` values are Python literals (``direction=-1``,
``center=(1.0,3.0)``, ``vehicle='four_wheel'``). Writes JSON with every episode's metrics and
the summary.

With ``--suite``: the sets of ``agents.comparison.evaluation_sets`` with their seeds (at the sizes
of the committed run in ``--results``, default ``docs/results``), through ``--interface`` (default:
a trained model's own, else ``motor_driver``: the Wheel Driver's setpoints at 20 Hz, as
``force-md``; ``sensors``: that with the gyro, pose fixes and steering correction of the sensor
group). Prints per set the policy's IQM [95 % CI] per metric beside the committed policies', and
its paired differences against ``force-md`` and ``force_heading-md-s`` on the shared conditions
(their per-condition values from the committed ``episodes.csv``).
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
from agents.registry import import_factory, is_import_spec, make_policy, policy_env_kwargs
from agents.suite import (
    COMMITTED,
    SUITES,
    committed_results,
    paired_verdicts,
    score_policy,
    suite_report,
    suite_sets,
)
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


def interfaces() -> dict[str, dict[str, Any]]:
    """``--interface``: the env kwargs of the comparison's interfaces (``experiments.compare``)."""
    from experiments.compare import MOTOR_DRIVER_INTERFACE, SENSOR_INTERFACE

    return {"torque": {}, "motor_driver": dict(MOTOR_DRIVER_INTERFACE), "sensors": dict(SENSOR_INTERFACE)}


def evaluate_suite(
    policy_spec: str,
    suite: str,
    interface: str | None = None,
    results: str | Path = COMMITTED,
    reps: int = 2_000,
) -> dict[str, Any]:
    """``policy_spec`` on the sets of ``suite`` beside the committed results in ``results``
    (:mod:`agents.suite`); returns its rows, paired differences and the printed Markdown."""
    if is_import_spec(policy_spec):
        import_factory(str(policy_spec))  # a wrong spec is an error, not an unsupported policy
    committed = committed_results(results)
    sizes = (committed["held_out"], committed["stress"]) if committed else (50, 15)
    sets = suite_sets(suite, *sizes)
    own = policy_env_kwargs(policy_spec)
    if interface is None:
        kwargs = own if own else interfaces()["motor_driver"]
    elif interface in interfaces():
        kwargs = {**interfaces()[interface], **{k: v for k, v in own.items() if k == "observation_blocks"}}
    else:
        raise ValueError(f"interface must be one of {list(interfaces())}, got {interface!r}")
    name = str(policy_spec)
    scores, rows = score_policy(name, lambda env: make_policy(policy_spec, env), sets, kwargs, reps)
    paired = paired_verdicts(scores, committed, sets, reps=reps)
    md = suite_report(name, rows, paired, committed, sets)
    return {"policy": name, "suite": suite, "interface": {k: repr(v) for k, v in kwargs.items()},
            "rows": rows, "paired": paired, "markdown": md}  # fmt: skip


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--policy",
        required=True,
        help="a controller's name, a trained model's directory, or pkg.module:factory",
    )
    parser.add_argument("--env", help="a registered id, e.g. HermiesRotate-v0 (or --suite)")
    parser.add_argument(
        "--suite", choices=sorted(SUITES), help="the comparison's sets, beside the committed results"
    )
    parser.add_argument("--interface", choices=["torque", "motor_driver", "sensors"], default=None)
    parser.add_argument("--results", type=Path, default=COMMITTED, help="the committed comparison (--suite)")
    parser.add_argument("--bootstrap-reps", type=int, default=2_000)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="JSON file to write")
    parser.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument(
        "--integer", action="store_true", help="classical controllers: the integer Motor Driver"
    )
    args = parser.parse_args(argv)
    if (args.env is None) == (args.suite is None):
        parser.error("give exactly one of --env and --suite")
    if args.suite is not None:
        result = evaluate_suite(args.policy, args.suite, args.interface, args.results, args.bootstrap_reps)
        print(result["markdown"])
        if args.out is not None:
            write_json_atomic(args.out, result)
            print(f"wrote {args.out}")
        return result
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
