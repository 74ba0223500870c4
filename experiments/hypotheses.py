"""Calibration as model comparison: what each explanation of the force-off errors predicts.

The report gives no motor-loop gain, tyre data or alignment, and the force-off cases
(Table 3, cases 1, 2, 5, 6) can be fitted by several physical causes
(:data:`hermies_env.vehicle.HYPOTHESES`: a steering zero error, compliant steering
with an anisotropic tyre, an offset contact patch, a steering encoder's scale error,
or a mix). This module fits each to those four cases only (:func:`fit`), profiles the
direction the force-off cases cannot fix (the Motor Driver's gain against the tyre's
compliance: :func:`profile`), and runs what each fit predicts for what it was not fitted
to (:func:`predict`): the force-on cases, the true rotation, the straight move's heading
change, torques and friction use. ``experiments.calibrate`` is the command.

Coordinates: each parameter is searched in the unit interval of its range (kp, the tyre
compliance and the stiffness ratio on a log scale), so the optimiser never leaves the
plausible ranges.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from experiments.paper import (
    REPORT_WHEEL_DRIVER_HZ,
    REPORT_WHEEL_DRIVER_LATENCY,
    TABLE3,
    CaseResult,
    report_loops,
    run_case,
)
from hermies_env.vehicle import (
    CALIBRATION_RANGES,
    CALIBRATIONS_FILE,
    HERMIES_III_CALIBRATION,
    HYPOTHESES,
    NOMINAL_CALIBRATION,
    hermies_iii_preset,
)

#: Where a search starts and what its prior pulls toward: a mid-range loop and tyre, aligned.
NOMINAL: dict[str, float] = {"kp": 2000.0, "slip_velocity_ref": 0.01, **NOMINAL_CALIBRATION}
#: Parameters searched on a log scale.
LOG_SCALE = ("kp", "slip_velocity_ref", "lateral_stiffness_ratio")
FORCE_OFF = tuple(c for c in TABLE3 if not c.force_control)
FORCE_ON = tuple(c for c in TABLE3 if c.force_control)
#: The report's force-off errors (cases 1, 2) and the floor of "more than 8 %" (cases 5, 6, with a margin).
TARGETS = {1: -5.49, 2: -5.61}
EXP2_MIN_ABS = 8.5
PRIOR_WEIGHT = 0.5
#: A fit is as good as the best when its loss without the prior is within this of the best's.
EQUALLY_GOOD = 0.05
#: The report's measured force-on error of case 3, %.
REPORT_CASE3 = -0.20


def to_unit(params: dict[str, float], names: Sequence[str] | None = None) -> np.ndarray:
    """Parameter values to unit-interval coordinates (``names``: default the params' keys)."""
    names = list(params) if names is None else list(names)
    z = []
    for name in names:
        lo, hi = CALIBRATION_RANGES[name]
        v = params[name]
        z.append(math.log(v / lo) / math.log(hi / lo) if name in LOG_SCALE else (v - lo) / (hi - lo))
    return np.array(z)


def to_params(z: np.ndarray, names: Sequence[str] | None = None) -> dict[str, float]:
    """Unit-interval coordinates (clipped) to parameter values (``names``: default the default
    preset's, :data:`hermies_env.vehicle.HERMIES_III_CALIBRATION`)."""
    names = list(HERMIES_III_CALIBRATION) if names is None else names
    out = {}
    for zi, name in zip(np.clip(z, 0.0, 1.0), names, strict=True):
        lo, hi = CALIBRATION_RANGES[name]
        out[name] = float(lo * (hi / lo) ** zi) if name in LOG_SCALE else float(lo + (hi - lo) * zi)
    return out


def fit_loss(errors: dict[int, float]) -> float:
    """How far the force-off errors are from the report's: squared error on cases 1, 2, a hinge
    below 8.5 % in size on cases 5, 6."""
    value = sum((errors[c] - t) ** 2 for c, t in TARGETS.items())
    return value + sum(max(0.0, EXP2_MIN_ABS - abs(errors[c])) ** 2 for c in (5, 6))


def loss(errors: dict[int, float], params: dict[str, float]) -> float:
    """:func:`fit_loss` plus a weak pull of the fitted values toward :data:`NOMINAL` (which picks
    the most plausible of the many values that fit)."""
    prior = float(np.sum((to_unit(params) - to_unit({k: NOMINAL[k] for k in params})) ** 2))
    return fit_loss(errors) + PRIOR_WEIGHT * prior


def force_off_errors(params: dict[str, float]) -> dict[int, float]:
    """Ratio error (%) of each force-off case on HERMIES-III with exactly these values.

    Run with the controller's own Motor Driver every tick: the independent controller's
    setpoints are the plan's, so a 20 Hz Wheel Driver gives the same errors (-5.523 % on
    case 1 both ways, the toe preset) at a fraction of the cost."""
    spec = hermies_iii_preset(params)
    return {c.number: run_case(c, spec, record=False).episode.metrics["ratio_error_pct"] for c in FORCE_OFF}


@dataclass
class Fit:
    """One fitted set of values."""

    hypothesis: str
    params: dict[str, float]
    errors: dict[int, float]
    loss: float
    fit_loss: float
    fixed: dict[str, float] = field(default_factory=dict)
    evaluations: int = 0

    @property
    def targets_met(self) -> bool:
        e = self.errors
        return all(abs(e[c] + 5.5) <= 1.0 for c in (1, 2)) and all(abs(e[c]) > 8.0 for c in (5, 6))

    def at_edges(self, tol: float = 0.02) -> list[str]:
        """The free parameters within ``tol`` (of their range's width) of a bound."""
        z = to_unit(self.params)
        return [n for n, zi in zip(self.params, z) if n not in self.fixed and (zi < tol or zi > 1 - tol)]


Evaluate = Callable[[dict[str, float]], dict[int, float]]


def fit(
    hypothesis: str,
    evaluate: Evaluate = force_off_errors,
    fixed: dict[str, float] | None = None,
    max_evals: int = 45,
    start: dict[str, float] | None = None,
) -> Fit:
    """Fit ``hypothesis``' free parameters (those not in ``fixed``) to the force-off cases by
    Nelder-Mead in unit coordinates, from ``start`` (default: nominal values with a small
    initial guess of the cause)."""
    if hypothesis not in HYPOTHESES:
        raise ValueError(f"hypothesis must be one of {sorted(HYPOTHESES)}, got {hypothesis!r}")
    fixed = dict(fixed or {})
    names = [n for n in HYPOTHESES[hypothesis] if n not in fixed]
    guess = {**NOMINAL, **_initial_guess(hypothesis), **(start or {})}
    z0 = to_unit({n: guess[n] for n in names})
    seen: dict[tuple, tuple[float, dict[int, float], dict[str, float]]] = {}

    def objective(z: np.ndarray) -> float:
        params = {**to_params(z, names), **fixed}
        params = {n: params[n] for n in HYPOTHESES[hypothesis]}
        key = tuple(round(params[n], 12) for n in HYPOTHESES[hypothesis])
        if key not in seen:
            errors = evaluate(params)
            seen[key] = (loss(errors, params), errors, params)
        return seen[key][0]

    simplex = [z0] + [np.clip(z0 + 0.15 * np.eye(len(names))[i], 0, 1) for i in range(len(names))]
    minimize(
        objective,
        z0,
        method="Nelder-Mead",
        options={"maxfev": max_evals, "initial_simplex": np.array(simplex), "xatol": 1e-3, "fatol": 1e-4},
    )
    best_loss, errors, params = min(seen.values(), key=lambda r: r[0])
    return Fit(hypothesis, params, errors, best_loss, fit_loss(errors), fixed, len(seen))


def _initial_guess(hypothesis: str) -> dict[str, float]:
    """A start on the side of each cause that lowers the ratio (the force-off errors are negative)."""
    return {
        "toe": {"steering_offset_1": -0.02, "steering_offset_2": 0.02},
        "compliance": {"steering_compliance": 2e-4, "lateral_stiffness_ratio": 1.0},
        "offset": {"contact_offset_1": 0.03, "contact_offset_2": -0.03},
        "encoder_scale": {"steering_scale_error_1": -0.02, "steering_scale_error_2": 0.02},
        "mixed": {"steering_offset_1": -0.015, "steering_offset_2": 0.015, "steering_compliance": 1e-4},
    }[hypothesis]


#: The Motor Driver gains of a profile: the loop gain the force-off cases trade against the tyre.
PROFILE_KP = (500.0, 1500.0, 4500.0)


def profile(hypothesis: str, evaluate: Evaluate = force_off_errors, kp_values=PROFILE_KP, **kw) -> list[Fit]:
    """Fits of ``hypothesis`` with the Motor Driver gain held at each of ``kp_values``."""
    return [fit(hypothesis, evaluate, fixed={"kp": kp}, **kw) for kp in kp_values]


#: What :func:`predict` returns, with the labels of the tables.
PREDICTIONS = (
    ("case3_ratio_error_pct", "force-on ratio error, case 3 (%)"),
    ("case4_ratio_error_pct", "case 4 (%)"),
    ("case7_ratio_error_pct", "case 7 (%)"),
    ("rotation_error_pct_off", "true rotation error, force off (%)"),
    ("rotation_error_pct_on", "true rotation error, force on (%)"),
    ("heading_change_deg_off", "heading change of the straight move, force off (deg)"),
    ("heading_change_deg_on", "force on (deg)"),
    ("peak_torque_on", "peak torque, force on (N m)"),
    ("peak_friction_on", "peak friction use, force on"),
)


def predictions_of(results: dict[int, CaseResult]) -> dict[str, float]:
    """The :data:`PREDICTIONS` of recorded runs of cases 1, 3, 4, 5, 7, 8 (by number)."""
    out = {f"case{n}_ratio_error_pct": results[n].episode.metrics["ratio_error_pct"] for n in (3, 4, 7, 8)}
    out["rotation_error_pct_off"] = results[1].episode.metrics["rotation_error_pct"]
    out["rotation_error_pct_on"] = results[3].episode.metrics["rotation_error_pct"]
    out["heading_change_deg_off"] = results[5].heading_change_deg
    out["heading_change_deg_on"] = results[7].heading_change_deg
    out["peak_torque_on"] = float(np.abs(results[3].episode.trace["torque"]).max())
    out["peak_friction_on"] = results[3].episode.metrics["peak_friction_utilization"]
    return out


def predict(
    params: dict[str, float],
    wheel_driver_hz: float = REPORT_WHEEL_DRIVER_HZ,
    latency: float = REPORT_WHEEL_DRIVER_LATENCY,
) -> dict[str, float]:
    """What a fit predicts for what it was not fitted to, with the report's two loops (the Wheel
    Driver at ``wheel_driver_hz`` through the 100 Hz Motor Driver, its commands ``latency`` s late):

    * ``force_on_ratio_error_pct`` of cases 3, 4, 7, 8 (``case3`` ... keys);
    * ``rotation_error_pct_off`` / ``_on``: the true rotation of experiment 1 against the plan,
      without (case 1) and with (case 3) force control;
    * ``heading_change_deg_off`` / ``_on``: the yaw change of the 10 ft "straight" move (cases 5, 7);
    * ``peak_torque_on``: the largest |torque| of case 3, N m; ``peak_friction_on``: its largest
      friction use.
    """
    spec = hermies_iii_preset(params)
    kw = report_loops(wheel_driver_hz, latency)
    results = {
        c.number: run_case(c, spec, record=True, **kw) for c in TABLE3 if c.number in (1, 3, 4, 5, 7, 8)
    }
    return predictions_of(results)


def calibration_bands() -> tuple[dict[str, list[float]], str] | None:
    """The bands of every prediction across all equally good fits, and the default hypothesis,
    as the last calibration wrote them into the package data (None before any full run)."""
    data = json.loads(CALIBRATIONS_FILE.read_text())
    bands = data.get("bands", {}).get("all")
    return None if bands is None else (bands, data["default"])


def band(values: Sequence[float]) -> tuple[float, float]:
    """(lowest, highest) of ``values``."""
    return float(min(values)), float(max(values))
