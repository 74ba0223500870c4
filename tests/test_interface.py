"""experiments.interface: the same recipe through both action interfaces, scored over seeds."""

from __future__ import annotations

import json

import pytest

from agents.tune import params_from_hyperparams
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
                             "--tune-trials", "0", "--out", str(tmp_path)])  # fmt: skip
    assert (
        len(record["runs"]) == 4
        and record["tuned_overrides"] == {}
        and {r["mode"] for r in record["runs"]} == set(interface.MODES)
    )
    assert all(len(r["ratio_error_pct"]) == 2 for r in record["runs"])
    iqm = record["summary"]["iqm"]["torque"]["ratio_error_pct"]
    assert iqm["low"] <= iqm["point"] <= iqm["high"]
    d = record["summary"]["paired_torque_minus_motor_driver"]["final_position_error_m"]
    assert d["low"] <= d["point"] <= d["high"]
    assert json.loads((tmp_path / "interface.json").read_text())["summary"] == record["summary"]
    assert "torque - motor_driver, paired" in (tmp_path / "interface.md").read_text()


def test_each_interface_gets_a_study_of_its_own_from_the_recipe(tmp_path, monkeypatch):
    """``--tune-trials``: a study per interface (the protocol's settings, the recipe as trial 0),
    its best trial a third arm, kept only where it beats the recipe's validation reward."""
    for mode in interface.MODES:  # the real recipe lies in the space: each study's trial 0 is it
        cfg = interface.study_config(interface.Args(tune_trials=16, out=tmp_path), mode)
        assert set(params_from_hyperparams(cfg.base_hyperparams(), cfg.space())) == set(cfg.space())
    small = {**interface.recipe(), "n_envs": 2, "n_steps": 32, "batch_size": 64, "n_epochs": 1}
    monkeypatch.setattr(interface, "recipe", lambda: small)
    args = interface.Args(
        seeds=1, timesteps=256, episodes=2, jobs=1, tune_trials=3, out=tmp_path, docs=tmp_path / "docs"
    )
    cfg = interface.study_config(args, "torque")
    assert (cfg.study_name, cfg.timesteps, cfg.trials, cfg.shape) == ("interface-torque", 64, 3, "table")
    assert cfg.base_hyperparams()["n_envs"] == 2 and cfg.base_hyperparams()["n_timesteps"] == 256
    assert cfg.space() == interface.study_config(args, "motor_driver").space()  # one space for both
    record = interface.main(["--seeds", "1", "--timesteps", "256", "--episodes", "2", "--jobs", "1",
                             "--tune-trials", "3", "--out", str(tmp_path), "--docs", str(tmp_path / "docs")])  # fmt: skip
    for mode in interface.MODES:
        assert (tmp_path / "docs" / f"interface-{mode}.md").is_file()
    arms = {r["arm"] for r in record["runs"]}
    tuned = {m for m, o in record["tuned_overrides"].items() if o is not None}
    assert arms == set(interface.MODES) | {f"{m}_tuned" for m in tuned}
    chosen = record["summary"]["chosen"]
    reward = record["summary"]["reward"]
    for mode in interface.MODES:
        assert chosen[mode] in (mode, f"{mode}_tuned")
        assert reward[chosen[mode]] >= reward[mode]


def test_the_chosen_arm_is_the_recipe_unless_its_tuned_arm_wins_on_validation_reward():
    runs = [{"arm": a, "mode": a.removesuffix("_tuned"), "reward": r}
            for a, r in (("torque", -5.0), ("torque_tuned", -4.0), ("motor_driver", -1.0), ("motor_driver_tuned", -1.0))]  # fmt: skip
    assert interface.choose(runs) == {"torque": "torque_tuned", "motor_driver": "motor_driver"}
