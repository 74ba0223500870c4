"""Table 3's direction asymmetry (cases 1 and 2, force off) across the load-transfer unknowns.

    python -m experiments.asymmetry [--refit]

The report measured -5.49 % (positive rotation) and -5.61 % (negative): case 1 minus case 2 is
+0.12 points. This runs both cases with the report's loops (a 20 Hz Wheel Driver through the 100 Hz
Motor Driver) for each set of values of :data:`hermies_env.unknowns.UNKNOWNS` in :data:`GRID`
(centre-of-mass height, caster support stiffness, the drive wheels' bore moment) and prints the two
ratio errors and their difference. The default preset is the first row.

``--refit``: the bore moment lowers both cases, so at each bore radius of :data:`REFIT_BORE` the two
wheels' toes (``toe_1``, ``toe_2``, inside their +-2 deg range) are fitted again to the report's two
force-off errors (least squares, :func:`refit_toes`), everything else at the preset. It prints the
fitted toes, the difference of cases 1 and 2 against the report's, and all eight cases' ratio errors
(the others not fitted; the report: case 3 -0.20 %, case 4 "about -0.2", 5-6 "more than 8", 7-8
"less than 0.2").
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
import tyro
from scipy.optimize import least_squares

from experiments.paper import TABLE3, report_loops, run_case
from hermies_env.unknowns import UNKNOWNS, unknown_env_kwargs

#: The values tried: today's defaults, the load transfer's corners, the bore moment alone and with it.
GRID: tuple[dict[str, float], ...] = (
    {},
    *({"com_height": h, "caster_support_stiffness": k} for h in (0.4, 0.9) for k in (0.1, 0.25, 0.5)),
    {"bore_radius": 0.015},
    {"bore_radius": 0.03},
    {"bore_radius": 0.04},
    {"bore_radius": 0.03, "com_height": 0.9, "caster_support_stiffness": 0.5},
)
REPORT_DIFFERENCE = -5.49 - (-5.61)
#: The report's force-off errors of cases 1 and 2, %: the refit's targets.
REPORT_FORCE_OFF = (-5.49, -5.61)
#: The bore patch radii (m) at which ``--refit`` fits the toes again (0: the bore moment off).
REFIT_BORE = (0.0, 0.015, 0.03, 0.04)
TOES = ("toe_1", "toe_2")


@dataclass
class Args:
    refit: bool = False
    """Also fit the two toes again to cases 1 and 2 at each bore radius of ``REFIT_BORE``."""


def case_errors(values: dict[str, float], numbers: tuple[int, ...] = (1, 2)) -> tuple[float, ...]:
    """The ratio errors (%) of Table 3's cases ``numbers`` with ``values`` of the unknowns."""
    vehicle = unknown_env_kwargs(values)["vehicle"]
    loops = report_loops()
    cases = [c for c in TABLE3 if c.number in numbers]
    return tuple(
        run_case(c, vehicle, record=False, **loops).episode.metrics["ratio_error_pct"] for c in cases
    )


def direction_errors(values: dict[str, float]) -> tuple[float, float]:
    """Cases 1 and 2's ratio errors (%) with ``values`` of the unknowns."""
    e1, e2 = case_errors(values)
    return e1, e2


def refit_toes(values: dict[str, float], max_nfev: int = 40) -> tuple[dict[str, float], float]:
    """The toes (rad, inside their ranges) that bring cases 1 and 2 closest to the report's
    errors with ``values`` of the other unknowns (least squares from the preset's toes): ``values``
    with them, and the largest miss of the two cases, points."""
    low = [UNKNOWNS[t].low for t in TOES]
    high = [UNKNOWNS[t].high for t in TOES]
    start = np.clip([UNKNOWNS[t].default for t in TOES], np.add(low, 1e-6), np.subtract(high, 1e-6))

    def residual(z: np.ndarray) -> np.ndarray:
        e = direction_errors({**values, **dict(zip(TOES, map(float, z), strict=True))})
        return np.subtract(e, REPORT_FORCE_OFF)

    fit = least_squares(residual, start, bounds=(low, high), diff_step=1e-3, max_nfev=max_nfev)
    return {**values, **dict(zip(TOES, map(float, fit.x), strict=True))}, float(np.max(np.abs(fit.fun)))


def main(argv: list[str] | None = None) -> list[tuple[dict[str, float], float, float]]:
    args = tyro.cli(Args, args=sys.argv[1:] if argv is None else argv, description=__doc__)
    t0 = time.perf_counter()
    rows = []
    print(
        f"| values | case 1 (%) | case 2 (%) | 1 - 2 (points) | share of the report's {REPORT_DIFFERENCE:+.2f} |"
    )
    print("|---|---|---|---|---|")
    for values in GRID:
        e1, e2 = direction_errors(values)
        rows.append((values, e1, e2))
        name = ", ".join(f"{k} = {v:g}" for k, v in values.items()) or "defaults (v0)"
        print(
            f"| {name} | {e1:.3f} | {e2:.3f} | {e1 - e2:+.4f} | {(e1 - e2) / REPORT_DIFFERENCE:.0%} |",
            flush=True,
        )
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.refit:
        t1 = time.perf_counter()
        print("\nThe toes fitted again to cases 1 and 2 at each bore radius (cases 3-8 not fitted):\n")
        print("| bore_radius (m) | toe_1 (deg) | toe_2 (deg) | 1 - 2 (points) | largest miss (points) | "
              + " | ".join(f"case {c.number} (%)" for c in TABLE3) + " |")  # fmt: skip
        print("|---|---|---|---|---|" + "---|" * len(TABLE3))
        for bore in REFIT_BORE:
            values, miss = refit_toes({"bore_radius": bore} if bore else {})
            errors = case_errors(values, tuple(c.number for c in TABLE3))
            rows.append((values, errors[0], errors[1]))
            print(f"| {bore:g} | {np.degrees(values['toe_1']):.3f} | {np.degrees(values['toe_2']):.3f} | "
                  f"{errors[0] - errors[1]:+.4f} | {miss:.3f} | " + " | ".join(f"{e:+.3f}" for e in errors) + " |",
                  flush=True)  # fmt: skip
        print(f"({time.perf_counter() - t1:.0f} s)")
    return rows


if __name__ == "__main__":
    main()
