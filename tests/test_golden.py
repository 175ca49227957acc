"""Golden flights: six seeded configurations on both built-in profiles, recorded by
``scripts/record_golden.py`` (tests/fixtures/golden_flights.json), flown again in process and
through the FMUs: KPIs and every sample of the time series (a SHA-256 of the float64 table)
must be the same bit for bit. They pin the results for refactors of the timeline (issue 15); a
change of results must be intended, explained, and recorded anew."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("record_golden", ROOT / "scripts" / "record_golden.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)

FIXTURE = json.loads(golden.FIXTURE.read_text())


@pytest.mark.parametrize("profile", golden.PROFILES)
@pytest.mark.parametrize("config", golden.CONFIGS)
def test_in_process_flight_is_the_golden_one(config, profile):
    """In process, the whole flight one compiled call (what a campaign with --backend core flies)."""
    assert golden.golden_flight(config, profile, "core") == FIXTURE["flights"][profile][config]


@pytest.mark.parametrize("profile", golden.PROFILES)
@pytest.mark.parametrize("config", golden.CONFIGS)
def test_driver_flight_is_the_golden_one(config, profile):
    """In process on the timeline's driver (a progress callback keeps the flight out of the one compiled
    call): the compiled sides step by step from Python."""
    seconds = []
    assert golden.golden_flight(config, profile, "core", seconds.append) == FIXTURE["flights"][profile][config]
    assert len(seconds) == 60 and seconds[0] == 0.0


@pytest.mark.parametrize("config", golden.CONFIGS)
def test_fmu_flight_is_the_golden_one(config):
    """Through the six FMUs' binaries and the fmpy master, on the default profile: the timeline one
    compiled call over the master's C stages (what a campaign flies)."""
    assert golden.golden_flight(config, "paper", "fmu") == FIXTURE["flights"]["paper"][config]


@pytest.mark.parametrize("config", golden.CONFIGS)
def test_fmu_driver_flight_is_the_golden_one(config):
    """Through the FMUs on the timeline's driver (a progress callback keeps the flight out of the
    compiled call): the master's sides stepped from Python."""
    seconds = []
    assert golden.golden_flight(config, "paper", "fmu", seconds.append) == FIXTURE["flights"]["paper"][config]
    assert len(seconds) == 60


def test_the_digest_sees_one_bit():
    import numpy as np
    a = np.linspace(0.0, 1.0, 12).reshape(3, 4)
    b = a.copy()
    b[1, 2] = np.nextafter(b[1, 2], 2.0)
    assert golden.series_digest(a) != golden.series_digest(b) and golden.series_digest(a) == golden.series_digest(a.copy())
