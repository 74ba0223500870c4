"""How the comparison's metrics and verdicts move over the simulator's unknowns.

The unknowns (:data:`hermies_env.unknowns.UNKNOWNS`: caster friction, rolling resistance and
trail, the load split, the toes, the velocity loop's gains, the motor's limits) are drawn
from their ranges with a space-filling design (:func:`design`: a scrambled Sobol sequence or
a Latin hypercube, ``scipy.stats.qmc``). Every draw runs Table 3's four conditions and the
held-out randomised tasks (:func:`agents.comparison.evaluation_sets`) with every compared
policy through its interface (:class:`Arm`), and writes its episode metrics to a file of its
own as it completes (:func:`run_design`: a run that stops resumes at the first missing draw).

From the draws: per arm, set and metric, the band of the set's mean over the draws and its
Spearman rank correlation with each unknown (:func:`sensitivity_rows`; the unknowns are
ranked by ``|rho|``); and, for pairs of arms, who wins per draw on the true rotation and the
final position error (:func:`verdict_rows`): a verdict holds across the band when the same
arm wins in every draw, and otherwise depends on the unknown that best predicts the sign of
the difference; per learner over its training seeds (:func:`learner_verdicts`), whether every
seed's verdict is the same.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats
from scipy.stats import qmc

from agents.comparison import METRICS, EvalSet, evaluate_on_set, evaluation_sets
from agents.io import write_json_atomic
from hermies_env import full_env_id
from hermies_env.unknowns import MODEL_REVISION, Unknown, unknown_env_kwargs

#: The metrics whose verdicts :func:`verdict_rows` checks across the band.
VERDICT_METRICS = ("rotation_error_pct", "final_position_error_m")
#: The design methods of :func:`design`.
DESIGNS = ("sobol", "lhs")
#: The sets every draw runs (:func:`agents.comparison.evaluation_sets`).
SETS = ("table3", "held_out")
#: The fewest draws for which :func:`sensitivity_rows` flags an unknown as significant.
MIN_DRAWS = 10


@dataclass(frozen=True)
class Arm:
    """One compared policy: its name, how to build it and its interface's env kwargs.

    ``controller``: a classical controller's name (:mod:`controllers.registry`), or ``None``
    for a trained model at ``model_dir``. ``subset``: run it on the first ``subset`` draws only
    (``None``: every draw).
    """

    name: str
    controller: str | None = None
    model_dir: str | None = None
    interface: dict[str, Any] = field(default_factory=dict)
    subset: int | None = None

    def factory(self) -> Callable:
        if self.model_dir is None:
            from controllers import controller_class

            cls = controller_class(self.controller)
            return lambda env: cls.from_env(env)
        model_dir = self.model_dir

        def make(env):
            from agents.training import load_policy

            return load_policy(model_dir, env)

        return make


def design(
    unknowns: Mapping[str, Unknown], n: int, method: str = "sobol", seed: int = 0
) -> list[dict[str, float]]:
    """``n`` draws of every unknown in ``unknowns``, scaled to its ``[low, high]``.

    ``"sobol"``: a scrambled Sobol sequence (its first ``n`` points; balanced when ``n`` is a power
    of two); ``"lhs"``: a Latin hypercube (each unknown's range cut into ``n`` equal strata, one
    draw in each). Deterministic in ``seed``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if method not in DESIGNS:
        raise ValueError(f"method must be one of {list(DESIGNS)}, got {method!r}")
    names = list(unknowns)
    if not names:
        raise ValueError("unknowns must hold at least one unknown")
    d = len(names)
    if method == "sobol":
        sampler = qmc.Sobol(d, scramble=True, seed=seed)
        m = max(0, math.ceil(math.log2(n)))
        unit = sampler.random_base2(m)[:n]
    else:
        unit = qmc.LatinHypercube(d, seed=seed).random(n)
    low = np.array([unknowns[k].low for k in names])
    high = np.array([unknowns[k].high for k in names])
    points = qmc.scale(unit, low, high) if np.all(high > low) else low + unit * (high - low)
    return [{k: float(points[i, j]) for j, k in enumerate(names)} for i in range(n)]


def draw_sets(
    values: Mapping[str, float], sets: Sequence[EvalSet], env_kwargs: Mapping[str, Any] | None = None
) -> list[EvalSet]:
    """``sets`` with every group's env kwargs realising ``values`` (and ``env_kwargs`` added)."""
    out = []
    for s in sets:
        groups = tuple(
            replace(
                g,
                env_kwargs=unknown_env_kwargs(
                    values, full_env_id(g.env_id), **{**(env_kwargs or {}), **g.env_kwargs}
                ),
            )
            for g in s.groups
        )
        out.append(replace(s, groups=groups))
    return out


def run_draw(
    index: int,
    values: Mapping[str, float],
    arms: Sequence[Arm],
    sets: Sequence[EvalSet],
    env_kwargs: Mapping[str, Any] | None = None,
    n_envs: int = 8,
) -> dict[str, Any]:
    """Draw ``index``: every arm (those whose subset holds it) on every set; per arm, set and
    metric the episodes' values (``None`` where the arm cannot act on the set). The stored
    record names the env kwargs it ran with (``repr``, so that any value is stored) and the
    unknowns' model revision (``hermies_env.unknowns.MODEL_REVISION``)."""
    metrics: dict[str, dict[str, dict[str, list[float]] | None]] = {}
    for arm in arms:
        if arm.subset is not None and index >= arm.subset:
            continue
        metrics[arm.name] = {}
        for s in draw_sets(values, sets, env_kwargs):
            episodes = evaluate_on_set(arm.factory(), s, n_envs=n_envs, interface=arm.interface)
            metrics[arm.name][s.name] = (
                None if episodes is None else {m.key: [m.value(e.metrics) for e in episodes] for m in METRICS}
            )
    return {
        "draw": index,
        "values": dict(values),
        "env_kwargs": _kwargs_key(env_kwargs),
        "model_revision": MODEL_REVISION,
        "metrics": metrics,
    }


def _kwargs_key(env_kwargs: Mapping[str, Any] | None) -> dict[str, str]:
    """``env_kwargs`` as stored with a draw: name -> ``repr`` of the value."""
    return {k: repr(v) for k, v in sorted((env_kwargs or {}).items())}


def draw_path(out: Path, index: int) -> Path:
    return Path(out) / "draws" / f"draw_{index:04d}.json"


def load_draw(
    path: Path, values: Mapping[str, float], arms: Sequence[Arm], env_kwargs: Mapping[str, Any] | None = None
) -> dict[str, Any] | None:
    """The stored draw at ``path`` if it was made with ``values``, ``env_kwargs`` and today's
    ``MODEL_REVISION`` and holds every arm due on it (a draw stored before the env kwargs were
    recorded counts as v0's defaults, ``{"swivel_model": "coulomb"}``, what every earlier run used;
    one stored before the revision was, as revision 1)."""
    import json

    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    if data.get("values") != dict(values):
        return None
    stored = data.get("env_kwargs", _kwargs_key({"swivel_model": "coulomb"}))
    if stored != _kwargs_key(env_kwargs) or data.get("model_revision", 1) != MODEL_REVISION:
        return None
    due = [a.name for a in arms if a.subset is None or data["draw"] < a.subset]
    return data if all(name in data["metrics"] for name in due) else None


def run_design(
    draws: Sequence[Mapping[str, float]],
    arms: Sequence[Arm],
    out: Path,
    n_held_out: int = 50,
    env_kwargs: Mapping[str, Any] | None = None,
    n_envs: int = 8,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Every draw (:func:`run_draw`), each written to ``out/draws/draw_NNNN.json`` when it
    completes; a draw already stored with the same values and arms is read, not rerun."""
    sets = [s for s in evaluation_sets(n_held_out=n_held_out) if s.name in SETS]
    results = []
    t0 = time.perf_counter()
    for i, values in enumerate(draws):
        path = draw_path(out, i)
        stored = load_draw(path, values, arms, env_kwargs)
        if stored is None:
            stored = run_draw(i, values, arms, sets, env_kwargs, n_envs)
            write_json_atomic(path, stored)
            state = "ran"
        else:
            state = "stored"
        results.append(stored)
        if progress is not None:
            elapsed = time.perf_counter() - t0
            progress(f"[{i + 1}/{len(draws)}] draw {i} {state}, {elapsed:.0f} s elapsed")
    return results


def draw_means(results: Sequence[Mapping[str, Any]], arm: str, set_name: str, metric: str) -> np.ndarray:
    """Per draw, the mean of ``metric`` over the set's episodes of ``arm`` (NaN where it did not run)."""
    out = []
    for r in results:
        cell = r["metrics"].get(arm, {}).get(set_name)
        vals = np.array(cell[metric], dtype=float) if cell else np.array([math.nan])
        vals = vals[np.isfinite(vals)]
        out.append(float(vals.mean()) if vals.size else math.nan)
    return np.array(out)


def rank_unknowns(x: Mapping[str, np.ndarray], y: np.ndarray) -> list[tuple[str, float, float]]:
    """``(name, Spearman rho, p-value)`` of ``y`` against each of ``x``, strongest ``|rho|`` first
    (NaN entries of ``y`` left out; an input without spread gets rho 0, p 1)."""
    ok = np.isfinite(y)
    ranked = []
    for name, xs in x.items():
        xs = np.asarray(xs, dtype=float)[ok]
        if ok.sum() < 3 or np.ptp(xs) == 0 or np.ptp(y[ok]) == 0:
            ranked.append((name, 0.0, 1.0))
            continue
        res = stats.spearmanr(xs, y[ok])
        ranked.append((name, float(res.statistic), float(res.pvalue)))
    return sorted(ranked, key=lambda t: -abs(t[1]))


def _unknown_columns(results: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    names = list(results[0]["values"]) if results else []
    return {k: np.array([r["values"][k] for r in results], dtype=float) for k in names}


def _arm_names(results: Sequence[Mapping[str, Any]]) -> list[str]:
    names: list[str] = []
    for r in results:
        names += [a for a in r["metrics"] if a not in names]
    return names


def sensitivity_rows(results: Sequence[Mapping[str, Any]], top: int = 3) -> list[dict[str, Any]]:
    """Per arm, set and metric: the band of the set's mean over the draws (min, 5 %, median,
    95 %, max), the number of draws, and the ``top`` unknowns by Spearman ``|rho|`` with their
    rho and p-value (``sensitive_to``: those with p < 0.05 / the number of unknowns, given at
    least :data:`MIN_DRAWS` draws)."""
    x = _unknown_columns(results)
    rows = []
    for arm in _arm_names(results):
        for set_name in SETS:
            for m in METRICS:
                y = draw_means(results, arm, set_name, m.key)
                ok = y[np.isfinite(y)]
                if not ok.size:
                    continue
                ranked = rank_unknowns(x, y)
                # a rank test's p-value needs a few draws: below MIN_DRAWS nothing is flagged
                alpha = 0.05 / max(1, len(x)) if ok.size >= MIN_DRAWS else 0.0
                row = {
                    "arm": arm, "set": set_name, "metric": m.key, "draws": int(ok.size),
                    "min": float(ok.min()), "p5": float(np.percentile(ok, 5)),
                    "median": float(np.median(ok)), "p95": float(np.percentile(ok, 95)),
                    "max": float(ok.max()),
                    "sensitive_to": ";".join(n for n, _, p in ranked if p < alpha),
                }  # fmt: skip
                for k, (name, rho, p) in enumerate(ranked[:top]):
                    row[f"unknown_{k + 1}"] = name
                    row[f"rho_{k + 1}"] = rho
                    row[f"p_{k + 1}"] = p
                rows.append(row)
    return rows


def verdict_rows(
    results: Sequence[Mapping[str, Any]], pairs: Sequence[tuple[str, str]] | None = None
) -> list[dict[str, Any]]:
    """Per pair of arms ``(a, b)``, set and metric of :data:`VERDICT_METRICS`: over the draws both
    ran, how often ``a``'s set mean is below ``b``'s, the difference's band, and the verdict:
    ``"a"`` / ``"b"`` wins across the band (lower in every draw), ``"tie"`` (equal in every draw),
    or ``"depends"`` with the unknown whose Spearman rho with the difference ``a - b`` is
    strongest (``on``, ``rho``)."""
    arms = _arm_names(results)
    pairs = list(combinations(arms, 2)) if pairs is None else list(pairs)
    x = _unknown_columns(results)
    rows = []
    for a, b in pairs:
        for set_name in SETS:
            for metric in VERDICT_METRICS:
                diff = draw_means(results, a, set_name, metric) - draw_means(results, b, set_name, metric)
                ok = np.isfinite(diff)
                if not ok.any():
                    continue
                d = diff[ok]
                wins, losses = int((d < 0).sum()), int((d > 0).sum())
                if wins == d.size:
                    verdict, on, rho = a, "", math.nan
                elif losses == d.size:
                    verdict, on, rho = b, "", math.nan
                elif wins == losses == 0:
                    verdict, on, rho = "tie", "", math.nan
                else:
                    verdict = "depends"
                    on, rho, _ = rank_unknowns({k: v[ok] for k, v in x.items()}, d)[0]
                rows.append(
                    {
                        "a": a, "b": b, "set": set_name, "metric": metric, "draws": int(d.size),
                        "a_wins": wins, "b_wins": losses, "diff_min": float(d.min()), "diff_median": float(np.median(d)),
                        "diff_max": float(d.max()), "verdict": verdict, "on": on, "rho": rho,
                    }
                )  # fmt: skip
    return rows


def learner_verdicts(verdicts: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The verdicts of :func:`verdict_rows` per learner over its training seeds: for the policy
    arms named ``P@seedN`` (``experiments.sensitivity``'s names for a comparison's run
    directories) against every arm without a seed, per set and metric, how many of ``P``'s seeds
    win across the band, lose across it, or depend on an unknown, and the draws won over all
    seeds. The learner's verdict holds across the band when every seed's does (``verdict``:
    ``P``, the other arm, or ``"depends"``). Learners with one seed are left out."""
    groups: dict[tuple[str, str, str, str], list[tuple[int, int, int, str]]] = {}
    for r in verdicts:
        for me, other, mine, theirs in (
            (r["a"], r["b"], "a_wins", "b_wins"),
            (r["b"], r["a"], "b_wins", "a_wins"),
        ):
            if "@" not in me or "@" in other:
                continue
            outcome = "wins" if r["verdict"] == me else "loses" if r["verdict"] == other else "depends"
            key = (me.split("@")[0], other, r["set"], r["metric"])
            groups.setdefault(key, []).append((int(r[mine]), int(r[theirs]), int(r["draws"]), outcome))
    rows = []
    for (learner, other, set_name, metric), seeds in groups.items():
        if len(seeds) < 2:
            continue
        outcomes = [o for *_, o in seeds]
        n = len(seeds)
        verdict = (
            learner if outcomes.count("wins") == n else other if outcomes.count("loses") == n else "depends"
        )
        rows.append(
            {
                "learner": learner, "vs": other, "set": set_name, "metric": metric, "seeds": n,
                "seeds_winning": outcomes.count("wins"), "seeds_losing": outcomes.count("loses"),
                "seeds_depending": outcomes.count("depends"), "draws_won": sum(w for w, *_ in seeds),
                "draws_lost": sum(v for _, v, *_ in seeds), "draws": sum(d for *_, d, _ in seeds),
                "verdict": verdict,
            }
        )  # fmt: skip
    return rows


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def markdown(sens: Sequence[Mapping[str, Any]], verdicts: Sequence[Mapping[str, Any]], n_draws: int) -> str:
    """The band table (sets, metrics and arms as rows) and the verdict table as Markdown."""
    units = {m.key: m.unit for m in METRICS}
    lines = [
        f"Band over {n_draws} draws of the unknowns (set mean per draw: min / median / max, 5-95 %), "
        f"and the unknowns it moves with (Spearman rho, strongest first; * p < 0.05 / #unknowns, "
        f"flagged from {MIN_DRAWS} draws):\n",
        "| set | metric | arm | min | median | max | 5-95 % | unknowns (rho) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(sens, key=lambda r: (r["set"], r["metric"])):
        sensitive = set(r["sensitive_to"].split(";")) if r["sensitive_to"] else set()
        ranked = ", ".join(
            f"{r[f'unknown_{k}']}{'*' if r[f'unknown_{k}'] in sensitive else ''} ({r[f'rho_{k}']:+.2f})"
            for k in range(1, 4)
            if f"unknown_{k}" in r
        )
        unit = f" ({units[r['metric']]})" if units[r["metric"]] else ""
        lines.append(
            f"| {r['set']} | {r['metric']}{unit} | {r['arm']} | {_fmt(r['min'])} | {_fmt(r['median'])} | "
            f"{_fmt(r['max'])} | {_fmt(r['p5'])}-{_fmt(r['p95'])} | {ranked} |"
        )
    lines += [
        "",
        "Verdicts across the band (a wins a draw when its set mean is lower; a verdict that depends "
        "names the unknown most rank-correlated with a - b, ties of |rho| common below "
        f"{MIN_DRAWS} draws):\n",
        "| set | metric | a vs b | a wins | a - b: min / median / max | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for v in verdicts:
        if v["verdict"] == "depends":
            verdict = f"depends on {v['on']} (rho {v['rho']:+.2f})"
        elif v["verdict"] == "tie":
            verdict = "equal in every draw"
        else:
            verdict = f"{v['verdict']} across the band"
        lines.append(
            f"| {v['set']} | {v['metric']} | {v['a']} vs {v['b']} | {v['a_wins']}/{v['draws']} | "
            f"{_fmt(v['diff_min'])} / {_fmt(v['diff_median'])} / {_fmt(v['diff_max'])} | {verdict} |"
        )
    per_learner = learner_verdicts(verdicts)
    if per_learner:
        lines += [
            "",
            "Per learner over its training seeds (the verdicts above of each seed's policy against the "
            "arms without a seed; across the band when every seed's verdict is):\n",
            "| set | metric | learner vs b | seeds: win / lose / depend | draws won / lost | verdict |",
            "|---|---|---|---|---|---|",
        ]
        for v in per_learner:
            verdict = "depends" if v["verdict"] == "depends" else f"{v['verdict']} across the band"
            lines.append(
                f"| {v['set']} | {v['metric']} | {v['learner']} vs {v['vs']} | {v['seeds_winning']} / "
                f"{v['seeds_losing']} / {v['seeds_depending']} of {v['seeds']} | {v['draws_won']} / "
                f"{v['draws_lost']} of {v['draws']} | {verdict} |"
            )
    return "\n".join(lines) + "\n"


def figure(results: Sequence[Mapping[str, Any]], sens: Sequence[Mapping[str, Any]]):
    """Per verdict metric and set: the arms' bands (box plots of the per-draw set means) and a
    heat map of their Spearman rho with every unknown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = _arm_names(results)
    unknowns = list(_unknown_columns(results))
    panels = [(s, m) for m in VERDICT_METRICS for s in SETS]
    fig, axes = plt.subplots(2, len(panels), figsize=(4.2 * len(panels), 9), squeeze=False)
    fig.subplots_adjust(hspace=0.45)
    x = _unknown_columns(results)
    for col, (set_name, metric) in enumerate(panels):
        data = [draw_means(results, a, set_name, metric) for a in arms]
        ax = axes[0, col]
        ax.boxplot([d[np.isfinite(d)] for d in data], whis=(0, 100))
        ax.set_xticks(range(1, len(arms) + 1), arms, rotation=45, ha="right", fontsize=7)
        ax.set_title(f"{set_name}: {metric}", fontsize=9)
        rho = np.array(
            [[dict((n, r) for n, r, _ in rank_unknowns(x, d)).get(u, 0.0) for u in unknowns] for d in data]
        )
        ax = axes[1, col]
        im = ax.imshow(rho, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
        ax.set_yticks(range(len(arms)), arms if col == 0 else [""] * len(arms), fontsize=7)
        ax.set_xticks(range(len(unknowns)), unknowns, rotation=60, ha="right", fontsize=7)
    fig.colorbar(im, ax=axes[1, :].tolist(), label="Spearman rho with the unknown", shrink=0.8)
    fig.suptitle(f"Metrics over {len(results)} draws of the simulator's unknowns")
    return fig
