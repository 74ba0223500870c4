"""The confirmation of a tuned entry at the final budget (agents.confirm): its candidates rebuild
the table as written and the tuned table, the record keeps the better one, and an entry whose
table won is no longer applied."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from agents.config import (
    HYPERPARAMS_BY_ACTION_MODE,
    SENSING_KEY,
    TUNED_HYPERPARAMS,
    entry_applies,
    hyperparams_for,
    load_tuned_hyperparams,
    merge_tuned_hyperparams,
    untuned_hyperparams_for,
)
from agents.confirm import (
    ConfirmConfig,
    candidate_hyperparams,
    confirm,
    confirmation_markdown,
    summarise,
    write_confirmation,
)
from agents.training import METRICS

ENV = "HermiesRandom-v0"
OVERRIDES = {"learning_rate": "lin_3e-4", "n_epochs": 5, "policy_kwargs": {"log_std_init": -0.5}}


def _entry(**extra):
    return {"env_id": ENV, "overrides": copy.deepcopy(OVERRIDES), "trial": 7, **extra}


def _confirmation(kept: str) -> dict:
    return {"kept": kept, "timesteps": 1000, "seeds": [100], "table": {"mean": -1.0}, "tuned": {"mean": -2.0}}


def test_a_merge_records_the_replaced_entry_and_skips_one_whose_table_won():
    tables = copy.deepcopy(HYPERPARAMS_BY_ACTION_MODE)
    before = copy.deepcopy(tables["motor_driver"]["pure"][ENV])
    untuned: dict = {}
    merge_tuned_hyperparams({"pure": {"motor_driver": _entry()}}, tables, untuned=untuned)
    assert untuned[("motor_driver", "pure", ENV)] == before
    assert tables["motor_driver"]["pure"][ENV]["n_epochs"] == 5

    tables = copy.deepcopy(HYPERPARAMS_BY_ACTION_MODE)
    untuned = {}
    lost = _entry(confirmation=_confirmation("table"))
    assert (
        not entry_applies(lost)
        and entry_applies(_entry())
        and entry_applies(_entry(confirmation=_confirmation("tuned")))
    )
    merge_tuned_hyperparams({"pure": {"motor_driver": lost}}, tables, untuned=untuned)
    assert tables["motor_driver"]["pure"][ENV] == before and untuned == {}


def test_a_confirmation_that_keeps_neither_is_refused_by_name(tmp_path):
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"pure": {"motor_driver": _entry(confirmation=_confirmation("both"))}}))
    with pytest.raises(
        ValueError, match=r"pure/motor_driver: confirmation.kept must be 'tuned' or 'table', got 'both'"
    ):
        load_tuned_hyperparams(path)


@pytest.mark.parametrize("variant", ["pure", "residual-force"])
def test_the_candidates_rebuild_the_table_as_written_and_the_tuned_table(variant):
    cfg = ConfirmConfig(variant=variant)
    entry = _entry()
    overrides = candidate_hyperparams(cfg, entry)
    table = untuned_hyperparams_for(variant, ENV, "motor_driver")
    assert hyperparams_for(variant, ENV, overrides["table"], "motor_driver") == table
    tuned = hyperparams_for(variant, ENV, overrides["tuned"], "motor_driver")
    assert tuned["n_epochs"] == 5 and tuned["learning_rate"] == "lin_3e-4"
    assert tuned["policy_kwargs"]["log_std_init"] == -0.5
    assert tuned["policy_kwargs"]["net_arch"] == table["policy_kwargs"]["net_arch"]  # merged, not replaced
    assert {k: v for k, v in tuned.items() if k not in OVERRIDES} == {
        k: v for k, v in table.items() if k not in OVERRIDES
    }


@pytest.mark.parametrize("variant", ["residual-force", "stack", "filter"])
def test_an_experiments_table_candidate_is_the_arms_table_as_the_study_enqueued_it(variant, tmp_path):
    """An entry in a file other than the tables' (an experiment: a study scored on the true pose)
    is confirmed against what its study's trial 0 trained, the arm's table with the tables' kept
    entry applied; not against the table as written, which the arm no longer trains."""
    from agents.tune import TuneConfig

    assert TUNED_HYPERPARAMS[variant]["motor_driver"]["confirmation"]["kept"] == "tuned"
    cfg = ConfirmConfig(variant=variant, best_path=tmp_path / "experiment.json")
    overrides = candidate_hyperparams(cfg, _entry())
    table = hyperparams_for(variant, ENV, overrides["table"], "motor_driver")
    trial0 = TuneConfig(variant=variant, action_mode="motor_driver").base_hyperparams()
    assert table == hyperparams_for(variant, ENV, None, "motor_driver") == trial0
    assert table != untuned_hyperparams_for(variant, ENV, "motor_driver")
    md = confirmation_markdown(cfg, summarise(_runs([-1.0], [-0.5]), cfg, _entry()), "cmd", None)
    assert "`table` is the arm's table as the comparison trains it (the study's trial 0)" in md
    tables = ConfirmConfig(variant=variant)  # the tables' own entry: against the table as written
    written = hyperparams_for(variant, ENV, candidate_hyperparams(tables, _entry())["table"], "motor_driver")
    assert written == untuned_hyperparams_for(variant, ENV, "motor_driver")


@pytest.mark.parametrize(
    "variant", ["pure", "residual-independent", "residual-force", "residual-force_heading"]
)
def test_a_committed_entry_applies_exactly_when_its_confirmation_kept_it(variant):
    entry = TUNED_HYPERPARAMS.get(variant, {}).get("motor_driver")
    if entry is None:
        pytest.skip(f"no tuned entry of {variant}/motor_driver")
    table = untuned_hyperparams_for(variant, ENV, "motor_driver")
    today = hyperparams_for(variant, ENV, None, "motor_driver")
    if entry_applies(entry):
        assert today != table and hyperparams_for(variant, ENV, entry["overrides"], "motor_driver") == today
    else:  # the table won its confirmation: today's table is the table as written
        assert entry["confirmation"]["table"]["mean"] > entry["confirmation"]["tuned"]["mean"]
        assert today == table and hyperparams_for(variant, ENV, entry["overrides"], "motor_driver") != today


def _runs(table: list[float], tuned: list[float]) -> list[dict]:
    metrics = dict.fromkeys(METRICS, 1.0)
    return [
        {"candidate": c, "seed": 100 + i, "value": v, "metrics": metrics, "wall_clock_s": 1.0}
        for c, values in (("table", table), ("tuned", tuned))
        for i, v in enumerate(values)
    ]


def test_the_record_keeps_the_tuned_entry_unless_the_table_beats_its_mean():
    cfg = ConfirmConfig(seeds=(100, 101), timesteps=1000)
    lost = summarise(_runs([-10.0, -20.0], [-5.0, -30.0]), cfg, _entry())
    assert lost["table"]["mean"] == -15.0 and lost["tuned"]["mean"] == -17.5 and lost["kept"] == "table"
    tie = summarise(_runs([-10.0, -20.0], [-20.0, -10.0]), cfg, _entry())
    assert tie["kept"] == "tuned"
    md = confirmation_markdown(cfg, lost, "python -m experiments.confirm", None)
    assert "| `table` | -10 | -20 | **-15** |" in md and "**Kept: the table.**" in md


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"seeds": ()}, "seeds must name at least one"),
        ({"seeds": (1000,)}, r"seeds must be in 0..999, got \[1000\]"),
        ({"seeds": (1, 1)}, "seeds must differ"),
        ({"timesteps": 0}, "timesteps must be >= 1, got 0"),
        ({"n_eval_episodes": 0}, "n_eval_episodes must be >= 1, got 0"),
    ],
)
def test_bad_settings_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ConfirmConfig(**kwargs)


def test_a_missing_entry_is_refused_with_what_to_run(tmp_path):
    path = tmp_path / "tuned.json"
    path.write_text("{}")
    with pytest.raises(ValueError, match="no tuned entry of pure/motor_driver .* --write-best"):
        ConfirmConfig(best_path=path).entry()


def test_a_small_confirmation_trains_both_candidates_records_and_resumes(tmp_path):
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"residual-force": {"motor_driver": _entry()}}))
    cfg = ConfirmConfig(
        variant="residual-force", seeds=(100,), timesteps=1024, evaluations=1, n_eval_episodes=1,
        serial=True, out=tmp_path / "runs", best_path=path,
    )  # fmt: skip
    record = confirm(cfg, log=lambda _: None)
    assert record["timesteps"] == 1024 and record["kept"] in ("table", "tuned")
    for name in ("table", "tuned"):
        assert (
            len(record[name]["values"]) == 1
            and (tmp_path / "runs" / name / "seed100" / "evaluations.npz").is_file()
        )
    write_confirmation(cfg, record)
    stored = load_tuned_hyperparams(path)["residual-force"]["motor_driver"]
    assert stored["confirmation"]["kept"] == record["kept"] and stored["overrides"] == OVERRIDES
    again = confirm(cfg, log=lambda _: None)  # resumed: nothing trains again, the same scores
    assert again["table"]["values"] == record["table"]["values"]
    assert again["tuned"]["values"] == record["tuned"]["values"]
    for name in ("table", "tuned"):  # and what the runs cost, not what the resuming call did
        assert again[name]["wall_clock_s"] == record[name]["wall_clock_s"] > 0


def test_a_confirmation_through_the_sensors_trains_there_and_writes_the_sensing_entry(tmp_path):
    """``sensing`` confirms an encoder variant's entry through the sensors (``SENSING_KEY``),
    against the table its ``-md-s`` arm trains with otherwise, and records the outcome there; the
    encoder arm's entry is left as it was."""
    path = tmp_path / "tuned.json"
    encoder = _entry(trial=3)
    path.write_text(
        json.dumps({"pure": {"motor_driver": encoder}, SENSING_KEY: {"pure": {"motor_driver": _entry()}}})
    )
    cfg = ConfirmConfig(variant="pure", sensing=True, out=tmp_path, best_path=path)
    assert cfg.study_name == cfg.page_name == "pure-motor_driver-s" and cfg.out_dir == tmp_path
    assert cfg.entry()["trial"] == 7
    from agents.confirm import _train_config

    tc = _train_config(cfg, "table", 100, {})
    assert (
        tuple(tc.env_kwargs["sensors"]) == ("gyro", "pose_fix")
        and tc.env_kwargs["steering_correction"] == 0.05
        and tc.through_sensors
    )
    assert "sensors" not in _train_config(ConfirmConfig(variant="pure"), "table", 100, {}).env_kwargs
    # the candidates: the table the -md-s arm trains with (this file is not the tables' own, so
    # the tables' kept sensing entry applies, as in the study's trial 0), and it with the overrides
    overrides = candidate_hyperparams(cfg, cfg.entry())
    table = hyperparams_for("pure", ENV, None, "motor_driver", sensing=True)
    assert hyperparams_for("pure", ENV, overrides["table"], "motor_driver", sensing=True) == table
    # for the tables' own sensing entry, the table without it: the encoder arm's
    own = candidate_hyperparams(ConfirmConfig(variant="pure", sensing=True), cfg.entry())["table"]
    assert hyperparams_for("pure", ENV, own, "motor_driver", sensing=True) == hyperparams_for(
        "pure", ENV, None, "motor_driver"
    )
    tuned = hyperparams_for("pure", ENV, overrides["tuned"], "motor_driver", sensing=True)
    assert tuned["n_epochs"] == 5 and tuned["policy_kwargs"]["log_std_init"] == -0.5
    record = summarise(_runs([-1.0], [-2.0]), cfg, cfg.entry())
    write_confirmation(cfg, record)
    stored = load_tuned_hyperparams(path)
    assert stored[SENSING_KEY]["pure"]["motor_driver"]["confirmation"]["kept"] == "table"
    assert stored["pure"]["motor_driver"] == encoder
    md = confirmation_markdown(cfg, record, "cmd", path)
    assert md.startswith(
        "# Confirmation of the study `pure-motor_driver-s` at the final budget through the sensors"
    )
    assert "**Kept: the table.**" in md
    with pytest.raises(ValueError, match="through the sensors .*--write-best --sensing"):
        ConfirmConfig(variant="residual-force", sensing=True, best_path=path).entry()
    # a sensor-only variant always trains through the sensors, under its own entry
    own = ConfirmConfig(variant="residual-force_heading", sensing=True)
    assert not own.sensing and own.page_name == "residual-force_heading-motor_driver"


def test_an_entry_tuned_on_a_metric_is_confirmed_on_that_metric(tmp_path):
    """A study's ``--objective`` travels in its entry (``objective_metric``): the confirmation
    scores each run on minus the metric's mean absolute value, and its page and record say so."""
    import numpy as np

    path = tmp_path / "tuned.json"
    entry = _entry(objective_metric="rotation_error_pct")
    path.write_text(json.dumps({"residual-force": {"motor_driver": entry}}))
    cfg = ConfirmConfig(
        variant="residual-force", seeds=(100,), timesteps=1024, evaluations=1, n_eval_episodes=1,
        serial=True, out=tmp_path / "runs", best_path=path,
    )  # fmt: skip
    record = confirm(cfg, log=lambda _: None)
    assert record["objective_metric"] == "rotation_error_pct"
    assert record["objective"].startswith("final minus the mean absolute validation `rotation_error_pct`")
    for name in ("table", "tuned"):
        with np.load(tmp_path / "runs" / name / "seed100" / "evaluations.npz") as data:
            rotation = np.abs(np.asarray(data["metric_rotation_error_pct"][-1], dtype=float))
        assert record[name]["values"] == [pytest.approx(-float(np.nanmean(rotation)))]
    md = confirmation_markdown(cfg, record, "cmd", None)
    assert "scored on the last evaluation's minus mean absolute `rotation_error_pct` over 1" in md
    plain = summarise(_runs([-1.0], [-2.0]), cfg, _entry())
    assert "objective_metric" not in plain and "mean reward over" in confirmation_markdown(
        cfg, plain, "c", None
    )


def test_a_page_says_when_its_entry_is_not_in_the_tables_file(tmp_path):
    cfg = ConfirmConfig(variant="residual-force", best_path=tmp_path / "elsewhere.json")
    md = confirmation_markdown(cfg, summarise(_runs([-1.0], [-0.5]), cfg, _entry()), "cmd", None)
    assert "not the tables' `agents/tuned_hyperparams.json`: the comparison's tables do not use it" in md
    assert "**Kept: the tuned entry.** Its mean is at least the table's.\n" in md
    plain = ConfirmConfig(variant="residual-force")
    assert "do not use it" not in confirmation_markdown(
        plain, summarise(_runs([-1.0], [-0.5]), plain, _entry()), "cmd", None
    )


def test_a_named_study_is_confirmed_under_its_own_name(tmp_path):
    """An entry written by ``experiments.tune --name N`` is confirmed as study ``N``: its runs in
    ``results/confirm/N`` and its page ``N-confirmation.md``, so that the confirmation of a second
    study of the same variant (here scored on the true rotation) neither reuses the first one's
    runs nor overwrites its page. Without a named entry the default name stands."""
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"pure": {"motor_driver": _entry(study="pure-motor_driver-pose")}}))
    cfg = ConfirmConfig(variant="pure", best_path=path)
    assert cfg.study_name == cfg.page_name == "pure-motor_driver-pose"
    assert cfg.out_dir == Path("results") / "confirm" / "pure-motor_driver-pose"
    md = confirmation_markdown(cfg, summarise(_runs([-1.0], [-2.0]), cfg, cfg.entry()), "cmd", None)
    assert md.startswith("# Confirmation of the study `pure-motor_driver-pose` at the final budget")
    assert ConfirmConfig(variant="pure", best_path=tmp_path / "none.json").page_name == "pure-motor_driver"
