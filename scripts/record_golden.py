"""Record the golden flights: the KPIs and a sample of the time series of six seeded configurations
on both built-in profiles, in process, as ``tests/fixtures/golden_flights.json``.

They pin the results for refactors that must not change them. ``tests/test_golden.py`` flies the
same configurations in process and through the FMUs and compares with :func:`differences`.

Why tolerances and not bits. The same source gives different last bits on another CPU or with other
library versions: numba compiles for the host CPU (FMA contraction, vector widths), numpy and scipy
pick CPU-specific kernels, and newer releases change their sums' order. On an AVX2/FMA machine the
hc-A flight's e_a differs from an AVX-512 machine's in its 14th digit. Those differences are rounding,
a few ulp per step. The closed loop is stable, so in scenarios A, C and ideal they stay below 1e-12
relative over a 60 s flight, except e_a of a flight that tracks its attitude almost exactly (fc-ideal:
1.7e-9), where acos near zero error magnifies the rounding of the quaternion. Scenario B's Dryden
turbulence (a long filter of seeded noise) carries them further: up to 3.4e-8 relative on a KPI
between this fixture's machine (AVX2/FMA) and the AVX-512 machine of the previous recording, on the
same code. A changed result (a gain, an equation, a 1 us change of the delay) moves KPIs and series by
1e-5 or more (tests/test_golden.py shows one). So across machines the fixture is compared to stated
tolerances, 30x above the largest rounding difference seen and well below a change: :data:`KPI_RTOL`
relative on each KPI, :data:`SERIES_RTOL` of each column's scale on the series. Bit-for-bit equality
is tested only where it is true, between two drivers in one process (tests/test_golden.py).

Regenerate only when a change of the results is intended, and say in the commit which change and why::

    python scripts/record_golden.py
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from tedhr_fmu.orchestrator.configs import parse_config  # noqa: E402
from tedhr_fmu.orchestrator.run import apply_overrides, fly  # noqa: E402
from tedhr_fmu.orchestrator.scenarios import load_scenario  # noqa: E402
from tedhr_fmu.profiles import load_profile  # noqa: E402
from tedhr_fmu.rotations import wrap_angle  # noqa: E402

CONFIGS = ("hc-A", "fc-A", "fc-ideal", "hc-B", "fc-B", "hcplus-C")
PROFILES = ("paper", "legacy-design")
SEED = 1
FIXTURE = ROOT / "tests" / "fixtures" / "golden_flights.json"
SAMPLE_EVERY = 100
"""Rows of the series kept in the fixture: one a second at 100 Hz (and the last one)."""
KPI_RTOL = 1e-6
"""Relative tolerance of a float KPI across machines (rounding moved them by up to 3.4e-8)."""
SERIES_RTOL = 1e-6
"""Tolerance of a sampled series value, relative to its column's largest magnitude in the flight."""


def golden_flight(config: str, profile: str, backend: str = "core", progress=None):
    """One seeded 60 s flight (a :class:`~tedhr_fmu.loop.FlightResult`). In process without
    ``progress`` the flight is one compiled call; with it, on the timeline's driver."""
    c = parse_config(config)
    sc = apply_overrides(load_scenario(c.scenario, load_profile(profile)), seed=SEED)
    return fly(c.controller, sc, backend, progress)


def summary(result) -> dict:
    """What the fixture keeps of a flight: KPIs, the column names, the rows, each column's scale (its
    largest magnitude) and every :data:`SAMPLE_EVERY`-th row of the series table (and the last)."""
    table = result.table()
    rows = sorted(set(range(0, table.shape[0], SAMPLE_EVERY)) | {table.shape[0] - 1})
    with np.errstate(invalid="ignore"):
        scale = np.nanmax(np.abs(table), axis=0) if table.shape[0] else np.zeros(table.shape[1])
    return {"kpis": result.kpis.to_dict(), "columns": result.column_names(), "rows": int(table.shape[0]),
            "scale": [float(x) for x in scale], "sample_rows": rows,
            "samples": [[float(x) for x in table[i]] for i in rows]}


def _close(got: float, want: float, tol: float) -> bool:
    if isinstance(want, bool) or isinstance(got, bool) or isinstance(want, int) and isinstance(got, int):
        return got == want
    if math.isnan(want) or math.isnan(got):
        return math.isnan(want) and math.isnan(got)
    return abs(got - want) <= tol


def differences(got: dict, want: dict) -> list[str]:
    """Where a flight's :func:`summary` differs from the fixture's beyond the tolerances (empty: none).
    Integers, booleans, the column names and the row count must be equal."""
    out = []
    for key in ("columns", "rows", "sample_rows"):
        if got[key] != want[key]:
            out.append(f"{key}: {got[key]!r} != {want[key]!r}")
    if set(got["kpis"]) != set(want["kpis"]):
        out.append(f"KPIs {sorted(got['kpis'])} != {sorted(want['kpis'])}")
    for k in sorted(set(got["kpis"]) & set(want["kpis"])):
        g, w = got["kpis"][k], want["kpis"][k]
        if not _close(g, w, KPI_RTOL * abs(w) if isinstance(w, float) else 0.0):
            out.append(f"KPI {k}: {g!r} != {w!r} (relative tolerance {KPI_RTOL:g})")
    if out:
        return out
    for r, (grow, wrow) in enumerate(zip(got["samples"], want["samples"])):
        for name, g, w, s in zip(want["columns"], grow, wrow, want["scale"]):
            if name.startswith("euler") and _close(float(wrap_angle(g - w)), 0.0, SERIES_RTOL * s):
                continue  # an Euler angle near +-pi flips sign with its last bits: the same attitude
            if not _close(g, w, SERIES_RTOL * s):
                out.append(f"row {want['sample_rows'][r]} {name}: {g!r} != {w!r} (tolerance {SERIES_RTOL:g} x {s:.6g})")
    return out[:20]


def main() -> int:
    data = {"seed": SEED, "kpi_rtol": KPI_RTOL, "series_rtol": SERIES_RTOL,
            "flights": {p: {c: summary(golden_flight(c, p)) for c in CONFIGS} for p in PROFILES}}
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    FIXTURE.write_text(json.dumps(data, indent=0, sort_keys=True) + "\n")
    print(f"wrote {FIXTURE.relative_to(ROOT)}: {len(PROFILES) * len(CONFIGS)} flights")
    return 0


if __name__ == "__main__":
    sys.exit(main())
