"""The learning comparison end to end, at a size that only checks the pipeline."""

import json

import pytest

from experiments import compare


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    cfg = compare.CompareConfig(
        quick=True, out=out, seeds=1, variants=("pure",), action_modes=("motor_driver",),
        timesteps=1024, held_out=1, stress=1, jobs=1, bootstrap_reps=200, progress_bar=False,
    )  # fmt: skip
    return out, compare.run(cfg)


def test_entries_name_each_interface():
    cfg = compare.CompareConfig(variants=("pure", "residual-force")).resolved()
    names = [e.name for e in compare.entries(cfg)]
    assert names == [
        "independent", "force", "pure", "residual-force",
        "independent-md", "force-md", "pure-md", "residual-force-md",
    ]  # fmt: skip
    md = {e.name: e for e in compare.entries(cfg)}["force-md"]
    assert md.interface == {"action_mode": "motor_driver", "wheel_driver_hz": 20.0} and not md.learner


def test_compare_trains_and_evaluates_through_the_motor_driver(tiny):
    out, training = tiny
    rows = json.loads((out / "comparison.json").read_text())
    policies = {r["policy"] for r in rows}
    assert policies == {"independent-md", "force-md", "pure-md"}
    (run,) = training["runs"]
    assert run["policy"] == "pure-md" and run["action_mode"] == "motor_driver"
    cfg = json.loads((out / "runs" / "pure-md" / "seed0" / "config.json").read_text())
    assert cfg["env_kwargs"]["action_mode"] == "motor_driver"
    index = {(r["policy"], r["set"], r["metric"]): r for r in rows}
    # the classical controllers through the learners' interface still do what the report says
    assert index[("force-md", "table3", "ratio_error_pct")]["iqm"] < 0.2
    assert index[("independent-md", "table3", "ratio_error_pct")]["iqm"] > 3.0
    assert index[("pure-md", "stress_4wd", "ratio_error_pct")]["n"] == 0  # a 2-wheel policy
    for name in ("iqm.png", "performance_profiles.png", "learning_curves.png", "trajectories.png"):
        assert (out / name).stat().st_size > 0
    assert "pure-md" in training["learning_curves"]
