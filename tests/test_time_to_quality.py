"""experiments.time_to_quality: the shapes' overrides, the validation curve's reading, the checks."""

from __future__ import annotations

import numpy as np
import pytest

from agents.config import hyperparams_for, legacy_hyperparams_for, parse_overrides
from experiments.time_to_quality import (
    ENV,
    SHAPES,
    TimeToQualityConfig,
    curve_summary,
    markdown,
    run_config,
    shape_overrides,
)


def test_every_shape_builds_a_table_and_legacy_is_the_old_table():
    today = hyperparams_for("pure", ENV, None, "motor_driver")
    for name in SHAPES:
        hp = hyperparams_for("pure", ENV, parse_overrides(shape_overrides(name)), "motor_driver")
        assert hp["n_envs"] * hp["n_steps"] % hp["batch_size"] == 0, name
    assert hyperparams_for("pure", ENV, parse_overrides(shape_overrides("table")), "motor_driver") == today
    wide = hyperparams_for("pure", ENV, parse_overrides(shape_overrides("wide")), "motor_driver")
    rollout = ("n_envs", "n_steps", "batch_size", "n_timesteps")
    assert tuple(wide[k] for k in rollout) == (128, 32, 1024, 1_000_000)
    rest = lambda hp: {k: v for k, v in hp.items() if k not in (*rollout, "n_epochs")}  # noqa: E731
    assert rest(wide) == rest(today)  # the wide batch differs from today's table in its rollout ...
    assert (wide["n_epochs"], today["n_epochs"]) == (10, 3)  # ... and its epochs
    epochs10 = hyperparams_for(
        "pure", ENV, parse_overrides(shape_overrides("table_epochs10")), "motor_driver"
    )
    assert epochs10 == {**today, "n_epochs": 10}  # the table before its 3 epochs
    legacy = hyperparams_for("pure", ENV, parse_overrides(shape_overrides("legacy")), "motor_driver")
    assert legacy == legacy_hyperparams_for("pure", ENV, "motor_driver")
    assert (legacy["n_envs"], legacy["n_steps"], legacy["batch_size"]) == (16, 256, 256)
    shape = hyperparams_for("pure", ENV, parse_overrides(shape_overrides("legacy_shape")), "motor_driver")
    assert shape["env_kwargs"] == today["env_kwargs"] != legacy["env_kwargs"]  # only the weights differ
    with pytest.raises(ValueError, match="shape must be one of .*got 'tall'"):
        shape_overrides("tall")


def test_the_config_refuses_what_it_cannot_run(tmp_path):
    with pytest.raises(ValueError, match="shape must be one of"):
        TimeToQualityConfig(shapes=("wide", "tall"))
    with pytest.raises(ValueError, match=r"seeds must be in 0..999, got \[1000\]"):
        TimeToQualityConfig(seeds=(1000,))
    with pytest.raises(ValueError, match="target must be > 0"):
        TimeToQualityConfig(target=0.0)
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        TimeToQualityConfig(jobs=0)
    cfg = TimeToQualityConfig(out=tmp_path)
    tc = run_config(cfg, "32x128", 101)
    assert tc.out == tmp_path / "32x128-seed101" and tc.resume and tc.seed == 101
    assert tc.n_eval_episodes == 16 and tc.eval_freq == 65_536


def test_the_curve_gives_the_first_validation_at_the_target(tmp_path):
    path = tmp_path / "evaluations.npz"
    ratio = np.array([[100.0, -120.0], [1.0, -0.5], [0.1, -0.2], [0.3, 0.1]])  # mean |.|: 110, .75, .15, .2
    np.savez(
        path, timesteps=np.array([0, 100, 200, 300]), wall_clock=np.array([5.0, 15.0, 25.0, 40.0]),
        metric_ratio_error_pct=ratio, metric_rotation_error_pct=-ratio,
        metric_final_position_error_m=np.full((4, 2), 0.5),
    )  # fmt: skip
    s = curve_summary(path, 0.2)
    assert s["seconds_to_target"] == 20.0 and s["steps_to_target"] == 200  # from the first validation
    assert s["best_ratio_error_pct"] == pytest.approx(0.15) and s["best_at_steps"] == 200
    assert s["final_ratio_error_pct"] == pytest.approx(0.2) and s[
        "final_rotation_error_pct"
    ] == pytest.approx(0.2)
    assert len(s["curve"]) == 4 and s["curve"][1][:2] == [100, 10.0]
    never = curve_summary(path, 0.1)
    assert never["seconds_to_target"] is None and never["steps_to_target"] is None
    run = {"shape": "wide", "seed": 100, "steps_per_s": 1.0, **never}
    assert "| not reached | not reached |" in markdown(TimeToQualityConfig(), [run], "cmd")
