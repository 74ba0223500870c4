"""The hyperparameter study (agents.tune), its tuned-hyperparameters file and the trial runner
(agents.parallel): search space round trips, pruning inside a training run, resume, and Ray
runs equal to serial ones."""

from __future__ import annotations

import copy
import json
from dataclasses import replace

import numpy as np
import pytest

optuna = pytest.importorskip("optuna")

from agents.config import (  # noqa: E402
    HYPERPARAMS_BY_ACTION_MODE,
    SENSING_KEY,
    VARIANTS,
    TrainConfig,
    hyperparams_for,
    load_tuned_hyperparams,
    merge_tuned_hyperparams,
    parse_overrides,
    untuned_hyperparams_for,
)
from agents.parallel import run_trials  # noqa: E402
from agents.tune import (  # noqa: E402
    TuneConfig,
    finished_trials,
    optimize,
    overrides_from_params,
    params_from_hyperparams,
    run_trial,
    search_space,
    study_name,
    trial_spec,
    write_best,
)

#: Tiny trials: a 10-degree rotation, 2 sub-envs, 256 steps (one rollout), 1 validation episode.
TINY = dict(
    timesteps=256,
    evaluations=2,
    n_eval_episodes=1,
    env="HermiesRotate-v0",
    env_kwarg=("angle_deg=10.0",),
    n_envs=2,
)


def _tiny(tmp_path, name, **kw) -> TuneConfig:
    return TuneConfig(
        **{
            **TINY,
            "storage": f"sqlite:///{tmp_path / name}.db",
            "out": tmp_path / name,
            "docs": tmp_path / "docs",
            **kw,
        }
    )


def _trials(study):
    return [(t.number, t.state, t.params, t.value, t.intermediate_values) for t in finished_trials(study)]


# ------------------------------------------------------------------- search space
@pytest.mark.parametrize("mode", ["torque", "motor_driver"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_table_values_round_trip_through_the_search_space(variant, mode):
    """The baseline trial trains the table's own hyperparameters: every searched value the table
    has inside the space maps back, through the overrides, onto the same table entry."""
    space = search_space(variant, mode)
    hp = hyperparams_for(variant, "HermiesRandom-v0", None, mode)
    params = params_from_hyperparams(hp, space)
    full = {**{k: d.choices[0] if hasattr(d, "choices") else d.low for k, d in space.items()}, **params}
    rebuilt = hyperparams_for(
        variant, "HermiesRandom-v0", overrides_from_params(full, hp, hp["n_envs"]), mode
    )
    keys = {
        "learning_rate": ("learning_rate",),
        "log_std_init": ("policy_kwargs", "log_std_init"),
        "net_width": ("policy_kwargs", "net_arch"),
    }
    for name in params:
        a, b = hp, rebuilt
        for k in keys.get(name, (name,)):
            a, b = a[k], b[k]
        if name == "learning_rate":  # lin_3e-4 and lin_0.0003
            a, b = float(a.removeprefix("lin_")), float(b.removeprefix("lin_"))
        assert a == b, name
    if "gamma" in params:
        assert rebuilt["normalize"] == hp["normalize"]


def test_overrides_keep_the_batch_within_a_rollout_and_the_discounts_equal():
    space = search_space("residual-force", "torque")
    params = {k: d.choices[-1] if hasattr(d, "choices") else d.high for k, d in space.items()}
    params["n_steps"] = 128
    hp = hyperparams_for("residual-force", "HermiesRandom-v0")
    over = overrides_from_params(params, hp, n_envs=2)
    assert over["batch_size"] == 256  # 512 asked, 128 steps x 2 envs per rollout
    assert over["normalize"]["gamma"] == over["gamma"] == 0.9995
    assert over["learning_rate"] == "lin_0.001"
    assert over["policy_kwargs"]["net_arch"] == {"pi": [256, 256], "vf": [256, 256]}


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc", "recurrent_ppo"])
@pytest.mark.parametrize("variant, mode", [("pure", "motor_driver"), ("residual-force", "torque")])
def test_every_algorithms_table_lies_in_its_search_space_and_round_trips(algo, variant, mode):
    """Each algorithm's space holds its table's values (the baseline trial is the table itself),
    and a trial's overrides land on the keys the algorithm reads."""
    space = search_space(variant, mode, algo)
    hp = hyperparams_for(variant, "HermiesRandom-v0", None, mode, algo)
    params = params_from_hyperparams(hp, space)
    # every searched value found (TD3's layers of 400 and 300 are no single width: the sampler's)
    # (RecurrentPPO searches PPO's space, which lacks the Motor Driver table's gamma of 0.98)
    if algo == "recurrent_ppo":
        assert {"lstm_hidden_size", "learning_rate", "net_width", "log_std_init", "n_steps"} <= set(params)
    else:
        assert set(params) == set(space) - ({"net_width"} if algo == "td3" else set()), set(space) - set(
            params
        )
    rebuilt = hyperparams_for(
        variant, "HermiesRandom-v0", overrides_from_params(params, hp, hp["n_envs"]), mode, algo
    )

    def rate(entry):  # lin_3e-4 and lin_0.0003
        lr = entry["learning_rate"]
        return {**entry, "learning_rate": float(lr.removeprefix("lin_")) if isinstance(lr, str) else lr}

    assert rate(rebuilt) == rate(hp)
    other = {k: d.choices[-1] if hasattr(d, "choices") else d.high for k, d in space.items()}
    over = overrides_from_params(other, hp, hp["n_envs"])
    changed = hyperparams_for(variant, "HermiesRandom-v0", over, mode, algo)
    width = other["net_width"]
    net = changed["policy_kwargs"]["net_arch"]
    assert net == (
        [width, width] if algo != "recurrent_ppo" else {"pi": [width, width], "vf": [width, width]}
    )
    if algo == "recurrent_ppo":
        assert changed["policy_kwargs"]["lstm_hidden_size"] == other["lstm_hidden_size"]
        assert changed["learning_rate"] == f"lin_{other['learning_rate']!r}"
    else:
        assert changed["learning_rate"] == other["learning_rate"] and changed["tau"] == other["tau"]


def test_a_study_of_another_algorithm_has_its_own_name_space_and_tuned_entry(tmp_path):
    ppo, sac = _tiny(tmp_path, "p"), _tiny(tmp_path, "s", algo="sac")
    assert ppo.study_name == "pure-torque" and "algo" not in ppo.settings()
    assert sac.study_name == "sac-pure-torque" and sac.settings()["algo"] == "sac"
    assert set(sac.settings()["search_space"]) == set(search_space("pure", "torque", "sac"))
    with pytest.raises(ValueError, match="algo must be one of"):
        _tiny(tmp_path, "x", algo="dqn")
    spec = trial_spec(sac, optuna.create_study().ask(search_space("pure", "torque", "sac")))
    assert spec.config.algo == "sac"
    tuned = tmp_path / "tuned.json"
    ppo_entry = {"env_id": "HermiesRotate-v0", "overrides": {"n_steps": 128}}
    sac_entry = {"env_id": "HermiesRotate-v0", "overrides": {"tau": 0.01}}
    tuned.write_text(json.dumps({"pure": {"torque": ppo_entry}, "sac": {"pure": {"torque": sac_entry}}}))
    loaded = load_tuned_hyperparams(tuned)
    assert loaded["sac"]["pure"]["torque"]["overrides"] == {"tau": 0.01}
    tables = copy.deepcopy(HYPERPARAMS_BY_ACTION_MODE)
    merge_tuned_hyperparams(loaded, tables)  # PPO's entries only
    assert tables["torque"]["pure"]["HermiesRotate-v0"]["n_steps"] == 128
    assert "tau" not in tables["torque"]["pure"]["HermiesRotate-v0"]
    from agents.algorithms import get_algorithm
    from agents.config import _allowed_new_keys

    sac_tables = copy.deepcopy(get_algorithm("sac").tables)
    merge_tuned_hyperparams(loaded["sac"], sac_tables, _allowed_new_keys(get_algorithm("sac")))
    assert sac_tables["torque"]["pure"]["HermiesRotate-v0"]["tau"] == 0.01
    assert sac_tables["torque"]["pure"]["HermiesRandom-v0"]["tau"] == 0.02  # the other env's kept


# --------------------------------------------------------- tuned hyperparameters
def test_a_tuned_entry_replaces_only_its_table_entry(tmp_path):
    path = tmp_path / "tuned.json"
    overrides = {"n_steps": 128, "policy_kwargs": {"log_std_init": -2.0}}
    path.write_text(
        json.dumps({"pure": {"motor_driver": {"env_id": "HermiesRandom-v0", "overrides": overrides}}})
    )
    tables = copy.deepcopy(HYPERPARAMS_BY_ACTION_MODE)
    merge_tuned_hyperparams(load_tuned_hyperparams(path), tables)
    want = hyperparams_for("pure", "HermiesRandom-v0", overrides, "motor_driver")
    assert tables["motor_driver"]["pure"]["HermiesRandom-v0"] == want
    table = HYPERPARAMS_BY_ACTION_MODE["motor_driver"]["pure"]["HermiesRandom-v0"]
    assert want["policy_kwargs"]["net_arch"] == table["policy_kwargs"]["net_arch"]  # merged, not replaced
    for mode, variant, env_id in [
        ("torque", "pure", "HermiesRandom-v0"),
        ("motor_driver", "pure", "HermiesRotate-v0"),
    ]:
        assert tables[mode][variant][env_id] == HYPERPARAMS_BY_ACTION_MODE[mode][variant][env_id]
    assert load_tuned_hyperparams(tmp_path / "missing.json") == {}
    path.write_text(json.dumps({"pure": {"speed": {"env_id": "HermiesRandom-v0", "overrides": {}}}}))
    with pytest.raises(ValueError, match="action mode"):
        load_tuned_hyperparams(path)


# ------------------------------------------------------------------------ runner
def test_run_trials_serially_returns_results_in_input_order():
    seen = []
    assert run_trials(abs, [-3, 1, -2], serial=True, on_result=lambda i, r: seen.append((i, r))) == [3, 1, 2]
    assert seen == [(0, 3), (1, 1), (2, 2)]
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        run_trials(abs, [1], jobs=0)


def test_ray_tasks_step_their_vector_envs_on_the_cpus_they_reserve(monkeypatch):
    from agents.parallel import task_env_vars

    monkeypatch.delenv("HERMIES_NUM_THREADS", raising=False)
    assert task_env_vars(1.0) == {"HERMIES_NUM_THREADS": "1"}
    assert task_env_vars(0.5) == {"HERMIES_NUM_THREADS": "1"}
    assert task_env_vars(4) == {"HERMIES_NUM_THREADS": "4"}
    monkeypatch.setenv("HERMIES_NUM_THREADS", "3")
    assert task_env_vars(1.0) == {"HERMIES_NUM_THREADS": "3"}


# ------------------------------------------------------------------------ trials
def test_a_pruned_trial_stops_training_at_its_first_report(tmp_path):
    """A pruner that prunes every value stops the run after the untrained evaluation: nothing
    trained, one evaluation on disk, the run not finished."""
    cfg = _tiny(tmp_path, "pruned")
    study = optuna.create_study(direction="maximize")
    trial = study.ask(search_space("pure", "torque"))
    spec = replace(trial_spec(cfg, trial), pruner=optuna.pruners.ThresholdPruner(lower=1e9))
    outcome = run_trial(spec)
    assert outcome.state == "pruned" and outcome.value is None
    assert list(outcome.intermediate) == [0]
    d = spec.config.model_dir()
    with np.load(d / "evaluations.npz") as data:
        assert data["timesteps"].tolist() == [0]
        assert outcome.intermediate[0] == float(np.mean(data["results"][0]))
    assert not json.loads((d / "config.json").read_text())["finished"]


def test_the_study_resumes_where_it_stopped(tmp_path):
    """Two calls (1 trial, then up to 2) give the study one call of 2 trials gives; a third call
    with the same target runs nothing; a trial an interrupted call left running is failed and its
    parameters run again."""
    split = _tiny(tmp_path, "split", trials=1, jobs=1, serial=True)
    optimize(split, log=lambda s: None)
    split.trials = 2
    study = optimize(split, log=lambda s: None)
    whole = optimize(_tiny(tmp_path, "whole", trials=2, jobs=1, serial=True), log=lambda s: None)
    assert _trials(study) == _trials(whole)
    assert [t.state.name for t in finished_trials(study)] == ["COMPLETE", "COMPLETE"]
    assert finished_trials(study)[0].user_attrs["baseline"]
    assert len(optimize(split, log=lambda s: None).trials) == 2

    left = study.ask(search_space("pure", "torque"))  # as a call killed during a trial leaves it
    split.trials = 3
    study = optimize(split, log=lambda s: None)
    states = [t.state.name for t in study.trials]
    assert states == ["COMPLETE", "COMPLETE", "FAIL", "COMPLETE"]
    assert study.trials[3].params == left.params
    assert study.trials[3].user_attrs["requeued_from"] == 2
    assert len(finished_trials(study)) == 3

    entry = write_best(study, split, tmp_path / "tuned.json")
    best = max(finished_trials(study), key=lambda t: t.value)
    assert (entry["trial"], entry["value"]) == (best.number, best.value)
    tuned = load_tuned_hyperparams(tmp_path / "tuned.json")
    assert tuned["pure"]["torque"]["overrides"] == best.user_attrs["overrides"]

    with pytest.raises(ValueError, match="other settings"):
        optimize(_tiny(tmp_path, "split", trials=3, timesteps=512), log=lambda s: None)


# -------------------------------------------------------------------------- Ray
@pytest.fixture(scope="module")
def ray():
    ray = pytest.importorskip("ray")
    yield ray
    ray.shutdown()


def test_a_study_through_ray_equals_the_serial_study(tmp_path, ray):
    """A batch of 2 trials as Ray tasks: the same parameters, intermediate values and values as
    run one after another, and the same training runs (evaluations and model weights) on disk."""
    serial = optimize(_tiny(tmp_path, "serial", trials=2, jobs=2, serial=True), log=lambda s: None)
    remote = optimize(_tiny(tmp_path, "ray", trials=2, jobs=2), log=lambda s: None)
    assert _trials(remote) == _trials(serial)
    from stable_baselines3 import PPO

    for number in (0, 1):
        a, b = tmp_path / "serial" / f"trial{number:04d}", tmp_path / "ray" / f"trial{number:04d}"
        with np.load(a / "evaluations.npz") as ea, np.load(b / "evaluations.npz") as eb:
            for key in ("timesteps", "results", "ep_lengths", "metric_ratio_error_pct"):
                np.testing.assert_array_equal(ea[key], eb[key])
        pa = PPO.load(a / "model.zip", device="cpu").policy.state_dict()
        pb = PPO.load(b / "model.zip", device="cpu").policy.state_dict()
        for key in pa:
            assert (pa[key] == pb[key]).all(), key


# ------------------------------------------- the equal-tuning studies (issue 18 item 3)
@pytest.mark.parametrize(
    "variant, algo",
    [("pure", "ppo"), ("pure", "asym"), ("residual-force", "ppo"), ("residual-independent", "ppo"),
     ("residual-force_heading", "ppo")],
)  # fmt: skip
def test_a_table_shape_study_holds_the_rollout_and_starts_at_the_table_itself(variant, algo):
    """``--shape table``: no rollout-shape parameter is searched, and every searched parameter of
    the default comparison's tables lies in the space, so the enqueued first trial is the table."""
    space = search_space(variant, "motor_driver", algo, "table")
    assert not {"n_steps", "batch_size"} & set(space)
    hp = hyperparams_for(variant, "HermiesRandom-v0", None, "motor_driver", algo)
    params = params_from_hyperparams(hp, space)
    assert set(params) == set(space), set(space) - set(params)
    rebuilt = hyperparams_for(
        variant, "HermiesRandom-v0", overrides_from_params(params, hp, hp["n_envs"]), "motor_driver", algo
    )
    rate = lambda e: {**e, "learning_rate": float(str(e["learning_rate"]).removeprefix("lin_"))}  # noqa: E731
    assert rate(rebuilt) == rate(hp)
    # the rollout is the table's: the pure PPO table's longer one, the wide batch elsewhere
    shape = (64, 64, 512) if (variant, algo) == ("pure", "ppo") else (128, 32, 1024)
    assert (rebuilt["n_envs"], rebuilt["n_steps"], rebuilt["batch_size"]) == shape


def test_a_sensor_only_variant_is_tuned_through_the_sensor_interface(tmp_path):
    with pytest.raises(ValueError, match="sensor interface only"):
        search_space("residual-force_heading", "torque")
    with pytest.raises(ValueError, match="shape must be"):
        search_space("pure", "motor_driver", "ppo", "wide")
    cfg = _tiny(tmp_path, "rfh", variant="residual-force_heading", action_mode="motor_driver", shape="table")
    assert cfg.sensor_kwargs == {
        "wheel_driver_hz": 20.0,
        "sensors": ("gyro", "pose_fix"),
        "steering_correction": 0.05,
    }
    assert cfg.settings()["shape"] == "table" and "shape" not in _tiny(tmp_path, "p").settings()
    spec = trial_spec(cfg, optuna.create_study().ask(cfg.space()))
    assert spec.config.env_kwargs["sensors"] == ("gyro", "pose_fix")
    assert (
        "sensors"
        not in trial_spec(
            _tiny(tmp_path, "q"), optuna.create_study().ask(search_space("pure", "torque"))
        ).config.env_kwargs
    )
    path = tmp_path / "tuned.json"
    entry = {"env_id": "HermiesRandom-v0", "overrides": {"gamma": 0.99}}
    path.write_text(json.dumps({"residual-force_heading": {"motor_driver": entry}}))
    tables = copy.deepcopy(HYPERPARAMS_BY_ACTION_MODE)
    merge_tuned_hyperparams(load_tuned_hyperparams(path), tables)
    assert tables["motor_driver"]["residual-force_heading"]["HermiesRandom-v0"]["gamma"] == 0.99
    path.write_text(json.dumps({"residual-force_heading": {"torque": entry}}))
    with pytest.raises(ValueError, match="no torque table of variant 'residual-force_heading'"):
        merge_tuned_hyperparams(load_tuned_hyperparams(path), copy.deepcopy(HYPERPARAMS_BY_ACTION_MODE))


def test_an_encoder_variant_is_tuned_through_the_sensors_under_an_entry_of_its_own(tmp_path, monkeypatch):
    """``sensing``: ``pure``'s study through the sensor interface (``pure-md-s``), starting from the
    table that arm trains with; its best goes under ``SENSING_KEY``, which only runs through the
    sensors apply, and ``pure-md``'s entry stays as it was."""
    import agents.config as config

    # without an entry through the sensors, whatever the tables' file holds
    monkeypatch.setattr(
        config, "TUNED_HYPERPARAMS", {k: v for k, v in config.TUNED_HYPERPARAMS.items() if k != SENSING_KEY}
    )
    cfg = _tiny(
        tmp_path, "ps", variant="pure", action_mode="motor_driver", shape="table", sensing=True,
        env="HermiesRandom-v0", env_kwarg=(),
    )  # fmt: skip
    assert study_name("pure", "motor_driver", sensing=True) == "pure-motor_driver-s"
    assert cfg.settings()["sensing"] is True and "sensing" not in _tiny(tmp_path, "p").settings()
    assert cfg.sensor_kwargs["sensors"] == ("gyro", "pose_fix")
    assert cfg.base_hyperparams() == hyperparams_for("pure", "HermiesRandom-v0", None, "motor_driver")
    spec = trial_spec(cfg, optuna.create_study().ask(cfg.space()))
    assert spec.config.through_sensors and spec.config.env_kwargs["steering_correction"] == 0.05
    own = _tiny(tmp_path, "st", variant="stack", action_mode="motor_driver", shape="table", sensing=True)
    assert not own.sensing and own.study_name == "stack-motor_driver"  # always through the sensors

    path = tmp_path / "tuned.json"
    encoder = {"env_id": "HermiesRandom-v0", "overrides": {"gamma": 0.97}}
    path.write_text(json.dumps({"pure": {"motor_driver": encoder}}))
    study = optuna.create_study(study_name=cfg.study_name, direction="maximize")
    study.add_trial(
        optuna.trial.create_trial(
            params={}, distributions={}, value=-1.0, user_attrs={"overrides": {"gamma": 0.99, "n_epochs": 3}}
        )
    )
    write_best(study, cfg, path)
    tuned = load_tuned_hyperparams(path)
    assert tuned["pure"]["motor_driver"] == encoder
    entry = tuned[SENSING_KEY]["pure"]["motor_driver"]
    assert entry["overrides"] == {"gamma": 0.99, "n_epochs": 3} and entry["study"] == "pure-motor_driver-s"

    monkeypatch.setattr(config, "TUNED_HYPERPARAMS", tuned)
    plain = hyperparams_for("pure", "HermiesRandom-v0", None, "motor_driver")
    through = hyperparams_for("pure", "HermiesRandom-v0", {"n_epochs": 7}, "motor_driver", sensing=True)
    assert (through["gamma"], through["n_epochs"]) == (0.99, 7) and plain["gamma"] != 0.99
    assert untuned_hyperparams_for("pure", "HermiesRandom-v0", "motor_driver", sensing=True) == plain
    sensors = {k: v for k, v in cfg.sensor_kwargs.items() if k != "wheel_driver_hz"}
    run = TrainConfig(variant="pure", action_mode="motor_driver", env_kwargs=sensors)
    assert run.through_sensors and run.resolved_hyperparams()["gamma"] == 0.99
    assert TrainConfig(variant="pure", action_mode="motor_driver").resolved_hyperparams() == plain
    assert not TrainConfig(variant="stack", action_mode="motor_driver", env_kwargs=sensors).through_sensors
    entry["confirmation"] = {"kept": "table"}  # a table that won: the entry no longer applies
    assert hyperparams_for("pure", "HermiesRandom-v0", None, "motor_driver", sensing=True) == plain

    for section, match in (({"stack": {}}, "'stack' always trains through the sensors"),
                           ({"ppo": {}}, "a key must be a variant of .* that also trains through the encoders"),
                           ({"sac": {"filter": {}}}, "through_sensors: sac: variant must be one of"),
                           ([], "through_sensors must map variants")):  # fmt: skip
        path.write_text(json.dumps({SENSING_KEY: section}))
        with pytest.raises(ValueError, match=match):
            load_tuned_hyperparams(path)


def test_a_study_can_start_from_overrides_of_the_table_under_a_name_of_its_own(tmp_path):
    """``hyperparams``: trial 0 is the table with them and every trial keeps them (its own
    parameters on top, policy_kwargs merged); they and ``name`` make the study another one."""
    base = (
        "gamma:0.995",
        "policy_kwargs:{'log_std_init': -2.5, 'activation_fn': 'tanh'}",
        "n_epochs:3",
        "vf_coef:0.4",
    )
    cfg = replace(_tiny(tmp_path, "o", hyperparams=base), name="interface-torque")
    assert cfg.study_name == "interface-torque" and cfg.base_hyperparams()["gamma"] == 0.995
    assert (
        cfg.settings()["hyperparams"] == list(base) and "hyperparams" not in _tiny(tmp_path, "p").settings()
    )
    params = {"net_width": 32, "log_std_init": -2.0}
    over = cfg.trial_overrides(params)
    assert over["gamma"] == 0.995 and over["n_epochs"] == 3
    assert over["policy_kwargs"]["activation_fn"] == "tanh" and over["policy_kwargs"]["log_std_init"] == -2.0
    assert over["policy_kwargs"]["net_arch"] == {"pi": [32, 32], "vf": [32, 32]}
    spec = trial_spec(cfg, optuna.create_study().ask(cfg.space()))
    assert spec.config.out.parent == tmp_path / "o"
    assert parse_overrides(spec.config.hyperparams)["vf_coef"] == 0.4  # not searched: kept
    first = params_from_hyperparams(cfg.base_hyperparams(), cfg.space())  # trial 0
    assert (first["gamma"], first["n_epochs"], first["log_std_init"]) == (0.995, 3, -2.5)
    with pytest.raises(ValueError, match="name must be"):
        replace(_tiny(tmp_path, "q"), name="a/b")
    with pytest.raises(ValueError, match="not_a_key"):
        _tiny(tmp_path, "r", hyperparams=("not_a_key:1",))


def test_a_study_can_score_a_validation_metric_and_search_the_residual_bound(tmp_path):
    """``objective``: a trial's value and reports are minus the metric's mean absolute value over
    the validation episodes (the study still maximises); ``residual_scales``: the residual
    wrapper's ``scale`` is a categorical parameter, trial 0 the table's own bound. Both are in
    the study's settings only when given, and bad values are refused by name."""
    cfg = _tiny(
        tmp_path,
        "pose",
        variant="residual-force",
        action_mode="motor_driver",
        objective="rotation_error_pct",
        residual_scales=(0.2, 0.05, 0.1),
    )
    space = cfg.space()
    assert space["residual_scale"].choices == (0.05, 0.1, 0.2)
    assert cfg.settings()["objective"] == "rotation_error_pct"
    plain = _tiny(tmp_path, "plain", variant="residual-force", action_mode="motor_driver")
    assert "objective" not in plain.settings() and "residual_scale" not in plain.settings()["search_space"]
    table_scale = cfg.base_hyperparams()["env_wrapper"][0]["agents.residual.ResidualWrapper"]["scale"]
    assert params_from_hyperparams(cfg.base_hyperparams(), space)["residual_scale"] == table_scale
    over = cfg.trial_overrides({"residual_scale": 0.2})
    (wrapper,) = over["env_wrapper"]
    assert wrapper["agents.residual.ResidualWrapper"]["scale"] == 0.2
    assert wrapper["agents.residual.ResidualWrapper"]["base"] == "force"  # the rest of the wrapper kept

    trial = optuna.create_study(direction="maximize").ask(space)
    outcome = run_trial(trial_spec(cfg, trial))
    assert outcome.state == "complete"
    with np.load(trial_spec(cfg, trial).config.model_dir() / "evaluations.npz") as data:
        rotation = np.abs(np.asarray(data["metric_rotation_error_pct"], dtype=float))
        reward = np.asarray(data["results"], dtype=float)
    assert outcome.value == pytest.approx(-np.nanmean(rotation[-1]))
    assert outcome.value != pytest.approx(float(np.mean(reward[-1])))
    assert sorted(outcome.intermediate.values()) == sorted((-np.nanmean(rotation, axis=1)).tolist())
    assert outcome.user_attrs["final_metrics"]["rotation_error_pct"] == pytest.approx(-outcome.value)

    with pytest.raises(ValueError, match="objective must be one of .*'rotation_error_pct'.*got 'pose'"):
        _tiny(tmp_path, "a", objective="pose")
    with pytest.raises(ValueError, match=r"residual_scales must lie in \(0, 2\].*\[0.0\]"):
        _tiny(tmp_path, "b", variant="residual-force", action_mode="motor_driver", residual_scales=(0.0,))
    with pytest.raises(ValueError, match="residual_scales: the variant 'pure' has no residual bound"):
        _tiny(tmp_path, "c", residual_scales=(0.1,))
    with pytest.raises(ValueError, match="residual_scales must differ"):
        _tiny(tmp_path, "d", variant="residual-force", action_mode="motor_driver", residual_scales=(0.1, 0.1))


def test_a_studys_page_names_its_objective_and_whether_the_tables_use_its_best(tmp_path):
    from agents.config import TUNED_HYPERPARAMS_PATH
    from agents.tune import summary_markdown

    cfg = _tiny(tmp_path, "page", trials=1, serial=True, objective="final_position_error_m")
    study = optimize(cfg, log=lambda _: None)
    other = summary_markdown(study, cfg, tmp_path / "elsewhere.json", "cmd")
    assert "| objective | minus the mean absolute validation `final_position_error_m` of the final" in other
    assert "Trial 0: final minus the mean absolute validation `final_position_error_m` **-" in other
    assert "not the tables' `agents/tuned_hyperparams.json`: the tables do not use it" in other
    assert "(merged into `agents/config.py`'s tables at import)" in summary_markdown(
        study, cfg, TUNED_HYPERPARAMS_PATH, "cmd"
    )
    assert "Not written into" in summary_markdown(study, cfg, None, "cmd")
    plain = _tiny(tmp_path, "r", trials=1, serial=True)
    reward = summary_markdown(optimize(plain, log=lambda _: None), plain)
    assert "| objective | mean validation reward of the final evaluation (1 episodes" in reward
    assert "Trial 0: final mean validation reward **" in reward and "mean validation reward" not in other
