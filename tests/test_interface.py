"""experiments.interface: the same recipe through both action interfaces, scored over seeds."""

from __future__ import annotations

import json

import pytest

from experiments import interface


def test_both_interfaces_share_the_recipe_and_differ_in_the_action_mode_only(tmp_path):
    args = interface.Args(seeds=1, timesteps=64, episodes=2, jobs=1, out=tmp_path)
    torque, md = (interface.train_config(args, m, 0) for m in interface.MODES)
    assert torque.hyperparams == md.hyperparams and torque.action_mode == "torque"
    assert md.env_kwargs["action_mode"] == "motor_driver"
    recipe = interface.recipe()
    assert recipe["env_kwargs"]["wheel_driver_hz"] == 20.0 and "n_timesteps" not in recipe
    with pytest.raises(ValueError, match="seeds must be >= 1"):
        interface.Args(seeds=0)


def test_a_tiny_run_writes_its_intervals_and_paired_differences(tmp_path, monkeypatch):
    small = {**interface.recipe(), "n_envs": 2, "n_steps": 32, "batch_size": 64, "n_epochs": 1}
    monkeypatch.setattr(interface, "recipe", lambda: small)
    record = interface.main(["--seeds", "2", "--timesteps", "64", "--episodes", "2", "--jobs", "1",
                             "--out", str(tmp_path)])  # fmt: skip
    assert len(record["runs"]) == 4 and {r["mode"] for r in record["runs"]} == set(interface.MODES)
    assert all(len(r["ratio_error_pct"]) == 2 for r in record["runs"])
    iqm = record["summary"]["iqm"]["torque"]["ratio_error_pct"]
    assert iqm["low"] <= iqm["point"] <= iqm["high"]
    d = record["summary"]["paired_torque_minus_motor_driver"]["final_position_error_m"]
    assert d["low"] <= d["point"] <= d["high"]
    assert json.loads((tmp_path / "interface.json").read_text())["summary"] == record["summary"]
    assert "torque - motor_driver, paired" in (tmp_path / "interface.md").read_text()
