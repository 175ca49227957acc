"""The whole flight as one compiled call (tedhr_fmu.compiled_flight): the golden flights of
tests/fixtures/golden_flights.json to their stated tolerances (scripts/record_golden.py: why not bit
for bit across machines) on both profiles, and bit for bit the timeline driver's result
(``loop.simulate(..., compiled=False)``) in the same process."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from tedhr_fmu.loop import simulate_compiled
from tedhr_fmu.controllers import make_controller
from tedhr_fmu.loop import simulate
from tedhr_fmu.params import KpiParams, TimingParams, WindParams
from tedhr_fmu.references import make_reference

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("record_golden", ROOT / "scripts" / "record_golden.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)
FIXTURE = json.loads(golden.FIXTURE.read_text())


def _flights(config: str, profile: str):
    """The golden configuration flown by simulate_compiled and by the timeline's driver."""
    c = golden.parse_config(config)
    sc = golden.apply_overrides(golden.load_scenario(c.scenario, golden.load_profile(profile)), seed=golden.SEED)
    kw = dict(vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors, timing=sc.timing, kpi=sc.kpi,
              x0=sc.initial.state())

    def ctrl():
        return make_controller(c.controller, sc.vehicle, sc.gains(c.controller), sc.timing.rate)
    return (simulate_compiled(ctrl(), sc.reference.build(), **kw),
            simulate(ctrl(), sc.reference.build(), compiled=False, **kw))


@pytest.mark.parametrize("profile", golden.PROFILES)
@pytest.mark.parametrize("config", golden.CONFIGS)
def test_compiled_flight_is_the_golden_one(config, profile):
    a, b = _flights(config, profile)
    assert golden.differences(golden.summary(a), FIXTURE["flights"][profile][config]) == []
    assert a.kpis == b.kpis and np.array_equal(a.table().view(np.uint64), b.table().view(np.uint64))


def test_diverging_flight_stops_where_the_loop_stops():
    """Wind, gust and a tight divergence bound (1 cm): the same divergence time, samples and series."""
    kw = dict(wind=WindParams(w20=10.0, gust_amplitude=(2.0, 2.0, 1.0), gust_start=8.0, seed=4),
              timing=TimingParams(duration=20.0, delay=0.013), kpi=KpiParams(diverge_distance=0.01))
    a = simulate_compiled(make_controller("fc"), make_reference("steps"), **kw)
    b = simulate(make_controller("fc"), make_reference("steps"), compiled=False, **kw)
    assert b.kpis.diverged and b.kpis.samples > 100 and a.kpis == b.kpis
    assert np.array_equal(a.table().view(np.uint64), b.table().view(np.uint64))


def test_simulate_flies_compiled_where_it_can():
    """No callbacks and a core controller: one compiled call; a callback: the driver (same result)."""
    import tedhr_fmu.compiled_flight as cf
    calls = []
    real = cf.fly_compiled

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    cf.fly_compiled = spy
    try:
        kw = dict(timing=TimingParams(duration=2.0))
        a = simulate(make_controller("hc"), make_reference("steps"), **kw)
        assert calls == [1]
        seconds = []
        b = simulate(make_controller("hc"), make_reference("steps"), progress=seconds.append, **kw)
        assert calls == [1] and len(seconds) == 2 and a.kpis == b.kpis
    finally:
        cf.fly_compiled = real
    with pytest.raises(ValueError, match="compiled=False"):
        simulate(make_controller("hc"), make_reference("steps"), progress=print, compiled=True, **kw)


def test_other_controllers_are_refused_with_the_way_out():
    class Fixed:
        rate = 100.0

        def reset(self):
            pass

        def step(self, t, meas, ref):
            return np.full(6, 1000.0)

    with pytest.raises(TypeError, match="use loop.simulate"):
        simulate_compiled(Fixed(), make_reference("level"))


def test_kpis_only_flight_from_a_given_state():
    """record=False and an initial state: the loop's KPIs, no series."""
    from tedhr_fmu.dynamics import initial_state
    kw = dict(wind=WindParams(w20=10.0, seed=2), timing=TimingParams(duration=5.0, delay=0.02),
              x0=initial_state(p=(0.2, -0.1, 0.5)), record=False)
    a = simulate_compiled(make_controller("hcplus"), make_reference("ramps"), **kw)
    b = simulate(make_controller("hcplus"), make_reference("ramps"), compiled=False, **kw)
    assert a.kpis == b.kpis and a.kpis.samples == 500 and a.series == {} == b.series
