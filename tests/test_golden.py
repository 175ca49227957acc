"""Golden flights: six seeded configurations on both built-in profiles, recorded by
``scripts/record_golden.py`` (tests/fixtures/golden_flights.json).

Two kinds of truth, each where it holds:

- **Across machines, to stated tolerances.** The fixture was recorded on one CPU with one set of
  library versions; another CPU (or numba compiling for another one, ``NUMBA_CPU_NAME=generic``) or
  newer numpy/scipy give other last bits. Each flight is compared with the fixture to
  ``KPI_RTOL`` relative on every KPI and ``SERIES_RTOL`` of each column's scale on a sample of the
  series (one row a second); the reasons and the sizes measured are in scripts/record_golden.py.
- **In one process, bit for bit.** The compiled flight, the timeline's driver and the flight through
  the six FMUs run the same compiled code on the same machine: their whole series tables must be
  equal to the last bit (they pin refactors of the timeline).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("record_golden", ROOT / "scripts" / "record_golden.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)

FIXTURE = json.loads(golden.FIXTURE.read_text())


@functools.lru_cache(maxsize=None)
def compiled(config: str, profile: str):
    """In process, the whole flight one compiled call (what a campaign with --backend core flies)."""
    return golden.golden_flight(config, profile, "core")


def assert_same_bits(a, b) -> None:
    assert a.column_names() == b.column_names() and a.kpis == b.kpis
    ta, tb = a.table(), b.table()
    assert ta.shape == tb.shape and np.array_equal(ta.view(np.uint64), tb.view(np.uint64))


@pytest.mark.parametrize("profile", golden.PROFILES)
@pytest.mark.parametrize("config", golden.CONFIGS)
def test_in_process_flight_is_the_golden_one(config, profile):
    problems = golden.differences(golden.summary(compiled(config, profile)), FIXTURE["flights"][profile][config])
    assert problems == []


@pytest.mark.parametrize("profile", golden.PROFILES)
@pytest.mark.parametrize("config", golden.CONFIGS)
def test_driver_flight_is_the_compiled_one_bit_for_bit(config, profile):
    """In process on the timeline's driver (a progress callback keeps the flight out of the one compiled
    call): the compiled sides step by step from Python, the same bits as the one compiled call."""
    seconds = []
    assert_same_bits(golden.golden_flight(config, profile, "core", seconds.append), compiled(config, profile))
    assert len(seconds) == 60 and seconds[0] == 0.0


@pytest.mark.parametrize("config", golden.CONFIGS)
def test_fmu_flight_is_the_core_one_bit_for_bit(config):
    """Through the six FMUs' binaries and the fmpy master, on the default profile: the timeline one
    compiled call over the master's C stages (what a campaign flies), the in-process flight's bits."""
    assert_same_bits(golden.golden_flight(config, "paper", "fmu"), compiled(config, "paper"))


@pytest.mark.parametrize("config", golden.CONFIGS)
def test_fmu_driver_flight_is_the_core_one_bit_for_bit(config):
    """Through the FMUs on the timeline's driver (a progress callback keeps the flight out of the
    compiled call): the master's sides stepped from Python."""
    seconds = []
    assert_same_bits(golden.golden_flight(config, "paper", "fmu", seconds.append), compiled(config, "paper"))
    assert len(seconds) == 60


def test_the_tolerances_see_a_change():
    """The comparison can fail: a 1 us longer feedback delay (12.001 ms) on hc-A moves the flight
    beyond the tolerances, while it stays within them of itself."""
    from tedhr_fmu.orchestrator.run import fly
    base = compiled("hc-A", "paper")
    sc = golden.apply_overrides(golden.load_scenario("A", golden.load_profile("paper")), seed=golden.SEED)
    moved = fly("hc", dataclasses.replace(sc, timing=sc.timing.replace(delay=0.012001)), "core")
    want = FIXTURE["flights"]["paper"]["hc-A"]
    assert golden.differences(golden.summary(base), want) == []
    problems = golden.differences(golden.summary(moved), want)
    assert problems and any("KPI" in p or "row" in p for p in problems), problems


def test_an_euler_angle_is_compared_as_an_angle():
    """A yaw of exactly pi in the fixture (fc-ideal holds the reference's 180 deg) may come out as -pi on
    another machine, the same attitude: that passes; a yaw 1e-3 rad away fails, on either side of pi."""
    want = FIXTURE["flights"]["paper"]["fc-ideal"]
    col = want["columns"].index("euler[3] [rad]")
    row = next(r for r, s in enumerate(want["samples"]) if abs(abs(s[col]) - np.pi) < 1e-12)

    def with_yaw(y):
        got = json.loads(json.dumps(want))
        got["samples"][row][col] = y
        return golden.differences(got, want)
    assert with_yaw(-want["samples"][row][col]) == []
    assert with_yaw(want["samples"][row][col] - 1e-3) and with_yaw(-want["samples"][row][col] + 1e-3)


def test_the_fixture_is_the_default_vehicle():
    """The fixture's 'paper' flights are of the default profile: the paper profile sets nothing."""
    assert golden.load_profile("paper").sections() == {"vehicle": {}, "fc": {}, "hc": {}}
    assert FIXTURE["kpi_rtol"] == golden.KPI_RTOL and FIXTURE["series_rtol"] == golden.SERIES_RTOL
