"""Record the golden flights: the KPIs and a digest of the time series of six seeded configurations
on both built-in profiles, in process, as ``tests/fixtures/golden_flights.json``.

They pin today's results for a refactor that must not change them (issue 15: one timeline for
every driver). ``tests/test_golden.py`` flies the same configurations in process and through the
FMUs and compares bit for bit. Regenerate only when a change of the results is intended, and say
in the commit which change and why::

    python scripts/record_golden.py
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from tedhr_fmu.orchestrator.configs import parse_config  # noqa: E402
from tedhr_fmu.orchestrator.run import apply_overrides, fly  # noqa: E402
from tedhr_fmu.orchestrator.scenarios import load_scenario  # noqa: E402
from tedhr_fmu.profiles import load_profile  # noqa: E402

CONFIGS = ("hc-A", "fc-A", "fc-ideal", "hc-B", "fc-B", "hcplus-C")
PROFILES = ("paper", "legacy-design")
SEED = 1
FIXTURE = ROOT / "tests" / "fixtures" / "golden_flights.json"


def series_digest(table: np.ndarray) -> str:
    """SHA-256 of the series table as little-endian float64, row-major: equal iff bit-identical."""
    return hashlib.sha256(np.ascontiguousarray(table, dtype="<f8").tobytes()).hexdigest()


def golden_flight(config: str, profile: str, backend: str = "core", progress=None) -> dict:
    """One seeded 60 s flight: its KPIs (floats as their exact repr survive JSON) and series digest.
    In process, without ``progress`` the flight is one compiled call; with it, on the timeline's driver."""
    c = parse_config(config)
    sc = apply_overrides(load_scenario(c.scenario, load_profile(profile)), seed=SEED)
    r = fly(c.controller, sc, backend, progress)
    table = r.table()
    return {"kpis": r.kpis.to_dict(), "rows": int(table.shape[0]), "columns_sha256":
            hashlib.sha256("\n".join(r.column_names()).encode()).hexdigest(), "series_sha256": series_digest(table)}


def main() -> int:
    data = {"seed": SEED, "flights": {p: {c: golden_flight(c, p) for c in CONFIGS} for p in PROFILES}}
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    FIXTURE.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(f"wrote {FIXTURE.relative_to(ROOT)}: {len(PROFILES) * len(CONFIGS)} flights")
    return 0


if __name__ == "__main__":
    sys.exit(main())
