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
        "independent-md", "force-md", "pure-md", "residual-force-md", "pure-asym-md",
        "force_heading-md-s", "pure-md-s",  # the sensor group: no residual learner there
    ]  # fmt: skip
    by_name = {e.name: e for e in compare.entries(cfg)}
    md = by_name["force-md"]
    assert md.interface == {"action_mode": "motor_driver", "wheel_driver_hz": 20.0} and not md.learner
    sensing = by_name["pure-md-s"]
    assert sensing.learner and sensing.interface == {**md.interface, **sensing.sensor_kwargs}
    assert sensing.sensor_kwargs == {"sensors": ("gyro", "pose_fix"), "steering_correction": 0.05}
    no_sensors = compare.CompareConfig(variants=("pure",), sensor_group=False).resolved()
    assert not any(e.sensing for e in compare.entries(no_sensors))


def test_compare_trains_and_evaluates_through_the_motor_driver(tiny):
    out, training = tiny
    rows = json.loads((out / "comparison.json").read_text())
    policies = {r["policy"] for r in rows}
    assert policies == {"independent-md", "force-md", "pure-md", "pure-asym-md", "force_heading-md-s", "pure-md-s"}
    assert [r["policy"] for r in training["runs"]] == ["pure-md", "pure-asym-md", "pure-md-s"]
    assert all(r["action_mode"] == "motor_driver" for r in training["runs"])
    cfg = json.loads((out / "runs" / "pure-md" / "seed0" / "config.json").read_text())
    assert cfg["env_kwargs"]["action_mode"] == "motor_driver" and "sensors" not in cfg["env_kwargs"]
    cfg = json.loads((out / "runs" / "pure-md-s" / "seed0" / "config.json").read_text())
    assert (
        cfg["env_kwargs"]["sensors"] == ["gyro", "pose_fix"]
        and cfg["env_kwargs"]["steering_correction"] == 0.05
    )
    index = {(r["policy"], r["set"], r["metric"]): r for r in rows}
    # the classical controllers through the learners' interface still do what the report says
    assert index[("force-md", "table3", "ratio_error_pct")]["iqm"] < 0.2
    assert index[("independent-md", "table3", "ratio_error_pct")]["iqm"] > 3.0
    assert index[("pure-md", "stress_4wd", "ratio_error_pct")]["n"] == 0  # a 2-wheel policy
    # the sensor group's classical controller sees and closes the rotation error that force leaves
    heading = index[("force_heading-md-s", "table3", "rotation_error_pct")]["iqm"]
    assert heading < 0.5 * index[("force-md", "table3", "rotation_error_pct")]["iqm"]
    assert index[("force_heading-md-s", "table3", "ratio_error_pct")]["iqm"] < 0.2
    for name in ("iqm.png", "performance_profiles.png", "learning_curves.png", "trajectories.png"):
        assert (out / name).stat().st_size > 0
    assert "pure-md" in training["learning_curves"]
