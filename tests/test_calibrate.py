"""experiments.calibrate reports by default and rewrites the package's presets only with --write-preset."""

import json

import pytest

from experiments import calibrate
from experiments import hypotheses as H
from hermies_env.vehicle import CALIBRATIONS_FILE


def quick_errors(params):
    """Force-off ratio errors (%) as a smooth function of the parameters: a fit in milliseconds."""
    shift = sum(params.values()) * 1e-4
    return {1: -5.5 + shift, 2: -5.6 + shift, 5: 9.0 - shift, 6: 9.1 - shift}


def quick_predict(params):
    return {key: 0.1 * i + 1e-3 * params["kp"] for i, (key, _) in enumerate(H.PREDICTIONS)}


@pytest.fixture
def quick_fits(monkeypatch, tmp_path):
    """The real Nelder-Mead fit and main() with a cheap model instead of the simulations, and the
    presets file moved to a copy (so that no outcome of a test can touch the package's)."""
    real_fit = H.fit
    monkeypatch.setattr(H, "fit", lambda hypothesis, **kw: real_fit(hypothesis, quick_errors, **kw))
    monkeypatch.setattr(H, "predict", quick_predict)
    presets = tmp_path / "calibrations.json"
    presets.write_bytes(CALIBRATIONS_FILE.read_bytes())
    monkeypatch.setattr(calibrate, "CALIBRATIONS_FILE", presets)
    return presets


def run(tmp_path, *flags):
    out = tmp_path / "out"
    args = ["--out", str(out), "--jobs", "1", "--max-evals", "4", "--hypotheses", "toe", *flags]
    return out, calibrate.main(args)


def test_default_run_reports_and_leaves_the_presets_untouched(quick_fits, tmp_path):
    package = CALIBRATIONS_FILE.read_bytes()
    before = quick_fits.read_bytes()
    out, result = run(tmp_path)
    assert quick_fits.read_bytes() == before
    assert CALIBRATIONS_FILE.read_bytes() == package
    # the report is written to the output directory as before
    report = json.loads((out / "calibration.json").read_text())
    assert report["default"] == result["default"] == "toe"
    assert len(report["tasks"]) == len(H.PROFILE_KP) + 1  # the profile fits and the free fit
    assert (out / "calibration.md").read_text().startswith("| | `toe` |")
    # the former opt-out flag is accepted and changes nothing
    run(tmp_path, "--no-write-presets")
    assert quick_fits.read_bytes() == before


def test_write_preset_rewrites_the_presets_with_the_fits(quick_fits, tmp_path):
    _, result = run(tmp_path, "--write-preset")
    written = json.loads(quick_fits.read_text())
    assert written["default"] == "toe"
    assert list(written["fits"]) == ["toe"]
    assert written["fits"]["toe"]["params"] == result["fits"]["toe"]["params"]
    assert written["fits"]["toe"]["fit_loss"] == pytest.approx(result["fits"]["toe"]["fit_loss"])
