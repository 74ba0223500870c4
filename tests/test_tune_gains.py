"""The gains study of the classical controllers (agents.gains, experiments.tune_gains) and the tuned
file's ``controllers`` key (agents.config): determinism, resume, the settings check, the entry it
writes, its validation, and the comparison's controllers and residual bases built with it."""

from __future__ import annotations

import json
from dataclasses import asdict

import gymnasium as gym
import pytest

optuna = pytest.importorskip("optuna")

import agents.config as config  # noqa: E402
from agents.config import (  # noqa: E402
    SENSOR_INTERFACE,
    VALIDATION_SEED_BASE,
    load_tuned_hyperparams,
    tuned_controller_kwargs,
)
from agents.gains import GAIN_METRICS, GAIN_STUDIES, GainsConfig, optimize, write_best  # noqa: E402
from controllers.heading import ForceHeadingController, HeadingGains  # noqa: E402
from hermies_env import full_env_id  # noqa: E402


def _cfg(tmp_path, name, **kw) -> GainsConfig:
    """A tiny study: 2 validation episodes a trial."""
    return GainsConfig(
        **{
            "trials": 3,
            "n_eval_episodes": 2,
            "storage": f"sqlite:///{tmp_path / name}.db",
            "docs": tmp_path,
            **kw,
        }
    )


def _quiet(_: str) -> None:
    pass


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    """Two fresh 3-trial studies of the same settings, in their own storages."""
    tmp = tmp_path_factory.mktemp("gains")
    a, b = _cfg(tmp, "a"), _cfg(tmp, "b")
    return tmp, (a, optimize(a, log=_quiet)), (b, optimize(b, log=_quiet))


def _record(study) -> list[tuple]:
    return [(t.number, t.state, t.value, dict(t.params)) for t in study.get_trials()]


def test_two_fresh_studies_give_the_same_trials_the_first_being_the_defaults(studies):
    _, (cfg, a), (_, b) = studies
    assert _record(a) == _record(b)
    assert len({t.value for t in a.trials}) == 3  # three settings, three scores
    first = a.trials[0]
    assert first.user_attrs["baseline"] is True
    assert first.params == {k: getattr(HeadingGains(), k) for k in GAIN_STUDIES["force_heading"].space}
    for t in a.trials:
        assert t.state == optuna.trial.TrialState.COMPLETE
        assert set(GAIN_METRICS) <= set(t.user_attrs) and t.user_attrs["wall_clock_s"] > 0
        assert t.user_attrs["ratio_error_pct"] >= 0  # absolute values
    assert cfg.seeds() == [VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + 1]


def test_the_study_resumes_and_refuses_other_settings(tmp_path):
    cfg = _cfg(tmp_path, "r", trials=2)
    study = optimize(cfg, log=_quiet)
    assert len(study.trials) == 2
    logged: list[str] = []
    assert len(optimize(cfg, log=logged.append).trials) == 2 and logged == []  # the same N: nothing
    study = optimize(_cfg(tmp_path, "r", trials=3), log=logged.append)
    assert len(study.trials) == 3 and len(logged) == 1  # N + 1: one trial
    whole = optimize(_cfg(tmp_path, "whole", trials=3), log=_quiet)
    assert _record(study) == _record(whole)  # stopped and resumed = run at once
    with pytest.raises(ValueError, match="n_eval_episodes"):
        optimize(_cfg(tmp_path, "r", trials=4, n_eval_episodes=3), log=_quiet)
    with pytest.raises(ValueError, match="seed"):
        optimize(_cfg(tmp_path, "r", trials=4, seed=1), log=_quiet)


def test_only_controllers_with_a_study_are_tunable():
    with pytest.raises(ValueError, match=r"\['force_heading'\].*'force'.*keeps the report's gains"):
        GainsConfig(controller="force")
    with pytest.raises(ValueError, match="n_eval_episodes must be >= 1"):
        GainsConfig(n_eval_episodes=0)


def test_write_best_keeps_the_files_other_entries(studies, tmp_path):
    _, (cfg, study), _ = studies
    path = tmp_path / "tuned.json"
    ppo = {"env_id": "HermiesRandom-v0", "overrides": {"n_epochs": 5}}
    sac = {"env_id": "HermiesRandom-v0", "overrides": {"tau": 0.01}}
    path.write_text(json.dumps({"pure": {"motor_driver": ppo}, "sac": {"pure": {"torque": sac}}}))
    entry = write_best(study, cfg, path)
    tuned = load_tuned_hyperparams(path)  # valid
    assert tuned["pure"]["motor_driver"] == ppo and tuned["sac"]["pure"]["torque"] == sac
    best = study.best_trial
    assert entry["trial"] == best.number and entry["value"] == best.value
    assert entry["default_value"] == study.trials[0].value and entry["n_eval_episodes"] == 2
    want = HeadingGains(**{**asdict(HeadingGains()), **best.params})
    assert tuned["controllers"]["force_heading"]["heading_gains"] == asdict(want)
    assert tuned_controller_kwargs("force_heading", tuned) == {"heading_gains": want}
    assert tuned_controller_kwargs("force", tuned) == {}
    # a second study's best replaces the first's entry and keeps the others
    write_best(study, cfg, path)
    assert load_tuned_hyperparams(path)["pure"]["motor_driver"] == ppo


def _entry(**gains) -> dict:
    return {"heading_gains": gains, "trial": 3, "value": -1.0}


@pytest.mark.parametrize(
    ("controllers", "message"),
    [
        ({"nope": _entry(k_yaw=1.0)}, r"controller must be one of .*'nope'"),
        (
            {"force_heading": _entry(k_yawn=1.0)},
            r"k_yawn = 1.0 is not a field of HeadingGains; allowed: \['k_yaw'",
        ),
        (
            {"force_heading": _entry(k_yaw=-1.0)},
            r"controllers.force_heading: heading_gains: HeadingGains.k_yaw .*-1.0",
        ),
        (
            {"force_heading": _entry(max_scale_change=0.95)},
            r"max_scale_change must lie in \[0, 0.9\], got 0.95",
        ),
        ({"force": _entry(k_yaw=1.0)}, r"heading_gains is not a keyword of ForcePositionController"),
        (
            {"force_heading": {"gainz": {}}},
            r"unknown key\(s\) \['gainz'\]; allowed: the gains \['heading_gains'\]",
        ),
        (
            {"force_heading": {"heading_gains": 3}},
            r"heading_gains must be a dict of the fields of HeadingGains \['k_yaw'",
        ),
    ],
)
def test_a_bad_controllers_entry_is_refused_naming_it(tmp_path, controllers, message):
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"controllers": controllers}))
    with pytest.raises(ValueError, match=message):
        load_tuned_hyperparams(path)


TUNED = HeadingGains(
    k_yaw=5.0, k_yaw_i=1.0, k_position=2.0, k_position_i=0.5, yaw_length=2.0, max_scale_change=0.3
)


@pytest.fixture
def tuned_file(monkeypatch):
    """agents.config's loaded entries with a force_heading entry (as if the file had it)."""
    tuned = {"controllers": {"force_heading": {"heading_gains": asdict(TUNED), "trial": 7}}}
    monkeypatch.setattr(config, "TUNED_HYPERPARAMS", tuned)
    return tuned


def _sensor_env():
    return gym.make(full_env_id("HermiesRandom-v0"), **SENSOR_INTERFACE)


def test_tuned_controller_kwargs_reads_the_loaded_file(tuned_file):
    assert tuned_controller_kwargs("force_heading") == {"heading_gains": TUNED}
    assert tuned_controller_kwargs("independent") == {}
    assert tuned_controller_kwargs("force_heading", {}) == {}  # no entry: the class defaults


def test_the_comparison_and_the_residual_bases_run_the_tuned_gains(tuned_file):
    from agents.features import FilterEstimate
    from agents.registry import make_policy
    from agents.residual import ResidualAction, ResidualWrapper, make_base_controller
    from agents.rollouts import make_eval_vec_env
    from experiments.compare import _policy_factory

    env = _sensor_env()
    venv = make_eval_vec_env("HermiesRandom-v0", 2, **SENSOR_INTERFACE)
    try:
        assert _policy_factory("force_heading", None)(env).heading_gains == TUNED  # force_heading-md-s
        assert _policy_factory("force_heading", None)(venv).heading_gains == TUNED
        assert make_policy("force_heading", env).heading_gains == TUNED  # experiments.evaluate --policy
        wrapped = ResidualWrapper(env, base="force_heading", scale=0.05)  # residual-force_heading
        assert wrapped.residual.controller.heading_gains == TUNED
        action = ResidualAction.for_env(
            {"base": "force_heading", "scale": 0.05}, venv
        )  # VecResidual, loading
        assert action.controller.heading_gains == TUNED
        assert FilterEstimate(env).probe.heading_gains == TUNED
        base = make_base_controller("force_heading", env.unwrapped.base_vehicle, env.unwrapped.step_dt)
        assert base.heading_gains == TUNED
        # a controller constructed directly keeps the class defaults
        assert ForceHeadingController.from_env(env).heading_gains == HeadingGains()
        # the report's controller has no entry: its gains are the report's
        assert _policy_factory("force", None)(env).__class__.__name__ == "ForcePositionController"
    finally:
        env.close()
        venv.close()


def test_without_an_entry_the_comparison_runs_the_class_defaults(monkeypatch):
    from experiments.compare import _policy_factory

    monkeypatch.setattr(config, "TUNED_HYPERPARAMS", {})
    env = _sensor_env()
    try:
        assert _policy_factory("force_heading", None)(env).heading_gains == HeadingGains()
    finally:
        env.close()


def test_the_cli_writes_the_summary_with_the_command_and_the_compute(tmp_path):
    from experiments.tune_gains import main

    best = tmp_path / "tuned.json"
    args = ["--trials", "1", "--n-eval-episodes", "1", "--storage", f"sqlite:///{tmp_path}/cli.db",
            "--docs", str(tmp_path), "--write-best", "--best-path", str(best), "--note", "a tiny study"]  # fmt: skip
    main(args)
    text = (tmp_path / "gains-force_heading.md").read_text()
    assert "python -m experiments.tune_gains --trials 1 --n-eval-episodes 1" in text
    assert "a tiny study" in text and "summed over the trials" in text and "this call" in text
    assert "| defaults | 0 |" in text and "complete (defaults)" in text
    entry = load_tuned_hyperparams(best)["controllers"]["force_heading"]
    assert entry["heading_gains"] == asdict(HeadingGains()) and entry["value"] == entry["default_value"]
