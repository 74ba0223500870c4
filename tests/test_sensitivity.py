"""The sensitivity study: its design, its resumable runs, its ranking and verdicts, and its CLI."""

import json

import numpy as np
import pytest

import agents.sensitivity as S
from agents.sensitivity import Arm, design, rank_unknowns, run_design, sensitivity_rows, verdict_rows
from hermies_env.unknowns import UNKNOWNS


@pytest.mark.parametrize("method", ["sobol", "lhs"])
def test_design_covers_every_range(method):
    draws = design(UNKNOWNS, 16, method, seed=3)
    assert len(draws) == 16
    for name, u in UNKNOWNS.items():
        x = np.array([d[name] for d in draws])
        assert np.all((x >= u.low) & (x <= u.high)), name
        # 16 space-filling points leave no gap wider than a few sixteenths of the range
        edges = np.sort(np.concatenate([[u.low], x, [u.high]]))
        assert np.max(np.diff(edges)) <= 3.0 / 16 * (u.high - u.low) + 1e-12, name
    if method == "lhs":  # one draw in each sixteenth of each range
        for name, u in UNKNOWNS.items():
            strata = np.floor((np.array([d[name] for d in draws]) - u.low) / (u.high - u.low) * 16)
            assert sorted(np.minimum(strata, 15).astype(int)) == list(range(16)), name
    assert design(UNKNOWNS, 16, method, seed=3) == draws
    assert design(UNKNOWNS, 16, method, seed=4) != draws


def test_design_rejects_bad_input():
    with pytest.raises(ValueError, match="n must be"):
        design(UNKNOWNS, 0)
    with pytest.raises(ValueError, match="method must be one of"):
        design(UNKNOWNS, 4, "grid")


def _synthetic(draws):
    """Results whose metrics are planted functions of the unknowns: ``a``'s rotation error rises
    with the trail; ``a`` beats ``b`` on rotation unless the swivel friction is above 1 N m; ``c``
    loses to both everywhere."""
    rng = np.random.default_rng(0)
    out = []
    for i, v in enumerate(draws):
        rot_a = 10.0 * v["caster_trail"] + 0.01 * rng.standard_normal()
        rot_b = rot_a + (v.get("caster_swivel_friction", 0.5) - 1.0)
        cells = {}
        for arm, rot in (("a", rot_a), ("b", rot_b), ("c", 5.0)):
            metrics = {m.key: [1.0, 1.0] for m in S.METRICS}
            metrics["rotation_error_pct"] = [rot, rot]
            cells[arm] = {s: metrics for s in S.SETS}
        out.append({"draw": i, "values": v, "metrics": cells})
    return out


def test_ranking_finds_a_planted_dependence():
    draws = design(UNKNOWNS, 32, "sobol", seed=1)
    results = _synthetic(draws)
    y = S.draw_means(results, "a", "table3", "rotation_error_pct")
    x = {k: np.array([d[k] for d in draws]) for k in UNKNOWNS}
    name, rho, p = rank_unknowns(x, y)[0]
    assert name == "caster_trail" and rho > 0.99 and p < 1e-10
    rows = {(r["arm"], r["set"], r["metric"]): r for r in sensitivity_rows(results)}
    row = rows[("a", "held_out", "rotation_error_pct")]
    assert row["sensitive_to"] == "caster_trail" and row["unknown_1"] == "caster_trail"
    trail = [d["caster_trail"] for d in draws]
    assert row["min"] == pytest.approx(10 * min(trail), abs=0.05)
    assert row["max"] == pytest.approx(10 * max(trail), abs=0.05)
    assert rows[("c", "table3", "rotation_error_pct")]["sensitive_to"] == ""


def test_verdicts_hold_or_name_the_unknown():
    draws = design(UNKNOWNS, 32, "sobol", seed=1)
    v = {(r["a"], r["b"], r["set"], r["metric"]): r for r in verdict_rows(_synthetic(draws))}
    ab = v[("a", "b", "table3", "rotation_error_pct")]
    wins = sum(d["caster_swivel_friction"] > 1.0 for d in draws)
    assert ab["verdict"] == "depends" and ab["on"] == "caster_swivel_friction" and ab["a_wins"] == wins
    assert ab["rho"] < -0.99
    assert v[("a", "c", "held_out", "rotation_error_pct")]["verdict"] == "a"
    assert v[("b", "c", "table3", "rotation_error_pct")]["verdict"] == "b"  # b's error up to 1.8, c's 5
    tie = v[("a", "b", "table3", "final_position_error_m")]
    assert tie["a_wins"] == tie["b_wins"] == 0 and tie["diff_max"] == 0.0 and tie["verdict"] == "tie"


def test_learner_verdicts_hold_only_when_every_seed_agrees():
    """Three seeds of learner P against arm b: P@seed0 and P@seed1 win in every draw, P@seed2 in
    some; against c all three win. Per learner: against b it depends, against c it holds."""
    draws = design({k: UNKNOWNS[k] for k in ("caster_trail", "kp")}, 8, "sobol", seed=2)
    results = []
    for i, v in enumerate(draws):
        rot = {
            "b": 2.0,
            "c": 9.0,
            "P@seed0": 1.0,
            "P@seed1": 1.5,
            "P@seed2": 1.0 + 2.0 * (v["kp"] > draws[0]["kp"]),
        }
        cells = {}
        for arm, r in rot.items():
            metrics = {m.key: [1.0] for m in S.METRICS}
            metrics["rotation_error_pct"] = [r]
            cells[arm] = {s: metrics for s in S.SETS}
        results.append({"draw": i, "values": v, "metrics": cells})
    verdicts = verdict_rows(results)
    rows = {(r["learner"], r["vs"], r["set"], r["metric"]): r for r in S.learner_verdicts(verdicts)}
    vs_b = rows[("P", "b", "table3", "rotation_error_pct")]
    above = sum(d["kp"] > draws[0]["kp"] for d in draws)
    assert (vs_b["seeds"], vs_b["seeds_winning"], vs_b["seeds_depending"], vs_b["verdict"]) == (
        3,
        2,
        1,
        "depends",
    )
    assert (vs_b["draws_won"], vs_b["draws_lost"], vs_b["draws"]) == (3 * 8 - above, above, 3 * 8)
    assert rows[("P", "c", "held_out", "rotation_error_pct")]["verdict"] == "P"
    # b listed first in a pair (b vs P@seedN): the same counts, seen from P
    assert rows[("P", "b", "held_out", "rotation_error_pct")]["draws_won"] == 3 * 8 - above
    assert not any(k[1].startswith("P@") for k in rows)  # seeds of one learner are not compared
    ties = rows[("P", "b", "table3", "final_position_error_m")]  # every metric equal: no wins, no losses
    assert (ties["draws_won"], ties["draws_lost"], ties["verdict"]) == (0, 0, "depends")
    assert "Per learner over its training seeds" in S.markdown(
        sensitivity_rows(results), verdicts, len(results)
    )
    one = [r for r in verdicts if "seed1" not in r["a"] + r["b"] and "seed2" not in r["a"] + r["b"]]
    assert S.learner_verdicts(one) == []  # one seed: nothing to aggregate


def test_design_runs_resume(tmp_path, monkeypatch):
    calls = []

    def fake_run_draw(index, values, arms, sets, env_kwargs=None, n_envs=8):
        calls.append(index)
        record = {"draw": index, "env_kwargs": S._kwargs_key(env_kwargs), "model_revision": S.MODEL_REVISION}
        return _synthetic([values])[0] | record

    monkeypatch.setattr(S, "run_draw", fake_run_draw)
    draws = design({k: UNKNOWNS[k] for k in ("caster_trail", "kp")}, 3, "lhs")
    arms = [Arm("a", "independent"), Arm("b", "force"), Arm("c", "force")]
    first = run_design(draws, arms, tmp_path, n_held_out=1)
    assert calls == [0, 1, 2] and len(list((tmp_path / "draws").iterdir())) == 3
    again = run_design(draws, arms, tmp_path, n_held_out=1)
    assert calls == [0, 1, 2] and again == json.loads(json.dumps(first))
    changed = [draws[0], {**draws[1], "kp": draws[1]["kp"] + 1.0}, draws[2]]
    run_design(changed, arms, tmp_path, n_held_out=1)
    assert calls == [0, 1, 2, 1]  # only the draw whose values changed runs again
    run_design(changed, [*arms, Arm("d", "force", subset=1)], tmp_path, n_held_out=1)
    assert calls == [0, 1, 2, 1, 0]  # a new arm due on draw 0 only
    run_design(changed, arms, tmp_path, n_held_out=1, env_kwargs={"caster_solver": "resolved"})
    assert calls == [0, 1, 2, 1, 0, 0, 1, 2]  # other physics: every draw runs again
    run_design(changed, arms, tmp_path, n_held_out=1, env_kwargs={"caster_solver": "resolved"})
    assert len(calls) == 8
    # a draw made with another revision of the force models (or before it was stored) runs again
    path = S.draw_path(tmp_path, 2)
    old = json.loads(path.read_text())
    del old["model_revision"]
    path.write_text(json.dumps(old))
    run_design(changed, arms, tmp_path, n_held_out=1, env_kwargs={"caster_solver": "resolved"})
    assert calls[8:] == [2]


def test_cli_quick_path_on_a_tiny_design(tmp_path):
    from experiments.sensitivity import main

    out = tmp_path / "sens"
    argv = ["--draws", "2", "--held-out", "1", "--controllers", "independent", "--unknowns", "caster_trail"]
    summary = main([*argv, "--out", str(out)])
    assert summary["arms"] == ["independent", "independent-md"]
    for name in ("sensitivity.md", "sensitivity.csv", "verdicts.csv", "sensitivity.json", "sensitivity.png"):
        assert (out / name).stat().st_size > 0, name
    stored = [json.loads((out / "draws" / f"draw_000{i}.json").read_text()) for i in range(2)]
    assert [s["values"] for s in stored] == summary["draws"]
    trails = [d["caster_trail"] for d in summary["draws"]]
    assert all(UNKNOWNS["caster_trail"].low <= t <= UNKNOWNS["caster_trail"].high for t in trails)
    rows = {(r["arm"], r["set"], r["metric"]): r for r in summary["sensitivity"]}
    row = rows[("independent", "held_out", "rotation_error_pct")]
    per_draw = [np.mean(s["metrics"]["independent"]["held_out"]["rotation_error_pct"]) for s in stored]
    assert row["draws"] == 2 and row["min"] == pytest.approx(min(per_draw))
    assert row["max"] == pytest.approx(max(per_draw)) and row["max"] > row["min"]  # the trail moves it
    assert len(stored[0]["metrics"]["independent"]["table3"]["rotation_error_pct"]) == 4


def test_a_comparison_run_directory_names_its_policy_and_names_must_differ():
    from pathlib import Path

    from experiments.sensitivity import policy_name

    assert policy_name(Path("docs/results/runs/pure-md/seed0")) == "pure-md@seed0"
    assert policy_name(Path("results/train/my_run")) == "my_run"
    assert policy_name(Path("seed3")) == "seed3"
    from experiments.sensitivity import Args, arms

    run = Path(__file__).parent.parent / "docs" / "results" / "runs" / "pure-md" / "seed0"
    named = arms(Args(controllers=("independent",), policy=(run,)))
    assert [a.name for a in named] == ["independent", "independent-md", "pure-md@seed0"]
    with pytest.raises(ValueError, match=r"two arms are named \['pure-md@seed0'\]"):
        arms(Args(controllers=("independent",), policy=(run, run)))
