"""Table 3's direction asymmetry (cases 1 and 2, force off) across the load-transfer unknowns.

    python -m experiments.asymmetry

The report measured -5.49 % (positive rotation) and -5.61 % (negative): case 1 minus case 2 is
+0.12 points. This runs both cases with the report's loops (a 20 Hz Wheel Driver through the 100 Hz
Motor Driver) for each set of values of :data:`hermies_env.unknowns.UNKNOWNS` in :data:`GRID`
(centre-of-mass height, caster support stiffness, the drive wheels' bore moment) and prints the two
ratio errors and their difference. The default preset is the first row.
"""

from __future__ import annotations

import time

from experiments.paper import TABLE3, report_loops, run_case
from hermies_env.unknowns import unknown_env_kwargs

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


def direction_errors(values: dict[str, float]) -> tuple[float, float]:
    """Cases 1 and 2's ratio errors (%) with ``values`` of the unknowns."""
    vehicle = unknown_env_kwargs(values)["vehicle"]
    loops = report_loops()
    cases = [c for c in TABLE3 if c.number in (1, 2)]
    e1, e2 = (run_case(c, vehicle, record=False, **loops).episode.metrics["ratio_error_pct"] for c in cases)
    return e1, e2


def main() -> list[tuple[dict[str, float], float, float]]:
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
    return rows


if __name__ == "__main__":
    main()
