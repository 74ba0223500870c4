"""Fit the HERMIES-III plant's unknowns to the report's force-OFF cases only.

    python -m experiments.calibrate [--out results/calibration] [--max-evals 60]

The report gives no motor-loop gain, tyre stiffness or alignment data. This
script searches the parameters of :data:`hermies_env.vehicle.CALIBRATION_RANGES`
(inside those physically plausible ranges) so that the independent-wheel
controller reproduces Table 3's cases 1, 2, 5 and 6:

* experiment 1 (cases 1, 2): ratio errors -5.49 % and -5.61 %;
* experiment 2 (cases 5, 6): |ratio error| above 8 % (the report: "more than 8 %").

The loss is the squared error on cases 1 and 2, a hinge below 8.5 % on cases
5 and 6, and a weak pull toward the nominal values (a perfectly aligned vehicle
with a mid-range loop and tyre), which picks the most plausible of the many
parameter sets that fit. The force-on cases (3, 4, 7, 8) are never run here: the
reproduction predicts them. Every evaluation is cached in ``evals.json``, so an
interrupted run resumes; the result goes to ``calibration.json``, and the values
to paste into ``HERMIES_III_CALIBRATION`` are printed last.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from agents.io import write_json_atomic
from experiments.paper import TABLE3, run_case
from hermies_env.vehicle import CALIBRATION_RANGES, HERMIES_III_CALIBRATION, build_hermies_iii

NAMES = tuple(CALIBRATION_RANGES)
#: Where the search starts and what the prior pulls toward.
NOMINAL = {"kp": 2000.0, "slip_velocity_ref": 0.01, "steering_offset_1": 0.0, "steering_offset_2": 0.0}
FORCE_OFF = tuple(c for c in TABLE3 if not c.force_control)
TARGETS = {1: -5.49, 2: -5.61}
EXP2_MIN_ABS = 8.5  # % : "more than 8 %", with a margin
PRIOR_WEIGHT = 0.5


def to_params(z: np.ndarray) -> dict[str, float]:
    """Unit-cube coordinates (clipped) to parameter values; kp and the tyre on a log scale."""
    out = {}
    for zi, name in zip(np.clip(z, 0.0, 1.0), NAMES):
        lo, hi = CALIBRATION_RANGES[name]
        out[name] = float(lo * (hi / lo) ** zi) if lo > 0 else float(lo + (hi - lo) * zi)
    return out


def to_unit(params: dict[str, float]) -> np.ndarray:
    z = []
    for name in NAMES:
        lo, hi = CALIBRATION_RANGES[name]
        v = params[name]
        z.append(math.log(v / lo) / math.log(hi / lo) if lo > 0 else (v - lo) / (hi - lo))
    return np.array(z)


def force_off_errors(params: dict[str, float]) -> dict[int, float]:
    """Ratio error (%) of each force-off case on HERMIES-III with these values."""
    spec = build_hermies_iii(**params)
    return {c.number: run_case(c, spec, record=False).episode.metrics["ratio_error_pct"] for c in FORCE_OFF}


def loss(errors: dict[int, float], params: dict[str, float]) -> float:
    fit = sum((errors[c] - t) ** 2 for c, t in TARGETS.items())
    fit += sum(max(0.0, EXP2_MIN_ABS - abs(errors[c])) ** 2 for c in (5, 6))
    prior = float(np.sum((to_unit(params) - to_unit(NOMINAL)) ** 2))
    return fit + PRIOR_WEIGHT * prior


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("results/calibration"))
    parser.add_argument("--max-evals", type=int, default=60, help="simulation budget (4 episodes each)")
    args = parser.parse_args(argv)
    cache_path = args.out / "evals.json"
    cache: list[dict] = json.loads(cache_path.read_text()) if cache_path.exists() else []
    if cache:
        print(f"resuming: {len(cache)} cached evaluations in {cache_path}")

    def objective(z: np.ndarray) -> float:
        params = to_params(z)
        for rec in cache:
            if all(math.isclose(rec["params"][k], params[k], rel_tol=1e-12, abs_tol=1e-15) for k in NAMES):
                return rec["loss"]
        errors = force_off_errors(params)
        value = loss(errors, params)
        cache.append({"params": params, "errors": {str(k): v for k, v in errors.items()}, "loss": value})
        write_json_atomic(cache_path, cache)
        err_txt = "  ".join(f"case {k}: {v:+6.2f} %" for k, v in errors.items())
        print(
            f"[{len(cache):3d}] loss {value:8.4f}  {err_txt}  "
            + "  ".join(f"{k}={v:.4g}" for k, v in params.items())
        )
        return value

    start = to_unit({**NOMINAL, "steering_offset_1": -0.02, "steering_offset_2": 0.02})
    simplex = [start] + [start + 0.15 * np.eye(len(NAMES))[i] for i in range(len(NAMES))]
    res = minimize(
        objective,
        start,
        method="Nelder-Mead",
        options={
            "maxfev": args.max_evals,
            "initial_simplex": np.array(simplex),
            "xatol": 1e-3,
            "fatol": 1e-3,
        },
    )
    best = min(cache, key=lambda r: r["loss"])
    params = best["params"]
    errors = {int(k): v for k, v in best["errors"].items()}
    ok1 = all(abs(errors[c] - (-5.5)) <= 1.0 for c in (1, 2))
    ok2 = all(abs(errors[c]) > 8.0 for c in (5, 6))
    result = {
        "params": params,
        "ranges": {k: list(v) for k, v in CALIBRATION_RANGES.items()},
        "force_off_errors_pct": {str(k): v for k, v in errors.items()},
        "targets": {"cases 1, 2": "within +-1 point of -5.5 %", "cases 5, 6": "|error| > 8 %"},
        "targets_met": {"experiment 1": ok1, "experiment 2": ok2},
        "evaluations": len(cache),
        "optimizer_message": str(res.message),
        "preset": HERMIES_III_CALIBRATION,
    }
    write_json_atomic(args.out / "calibration.json", result)
    print()
    print(
        f"best of {len(cache)} evaluations: " + ", ".join(f"case {k}: {v:+.2f} %" for k, v in errors.items())
    )
    print(f"targets met: experiment 1 {ok1}, experiment 2 {ok2}")
    print(
        "in range: "
        + ", ".join(
            f"{k} {CALIBRATION_RANGES[k][0]} <= {v:.4g} <= {CALIBRATION_RANGES[k][1]}"
            for k, v in params.items()
        )
    )
    print("HERMIES_III_CALIBRATION = {")
    for k, v in params.items():
        print(f'    "{k}": {v:.6g},')
    print("}")
    return result


if __name__ == "__main__":
    main()
