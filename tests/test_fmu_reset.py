"""What a campaign worker's flight through the FMUs does again at every fmi2Reset, and what it must not.

The FMUs are the real ones (built by ``ensure_fmus`` when stale), loaded by the fmpy master in this
process, so the slaves run in this interpreter and what they call can be counted here."""

from __future__ import annotations

import inspect

import pytest

from tedhr_fmu.orchestrator.host.system import FmuSystem
from tedhr_fmu.orchestrator.host.builds import ensure_fmus
from tedhr_fmu.orchestrator.run import apply_overrides
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.controllers import fc


@pytest.fixture(scope="module")
def fc_system():
    ensure_fmus(None)
    system = FmuSystem("fc")
    yield system
    system.close()


def test_reset_reads_no_source_and_hits_the_lqr_cache(fc_system, monkeypatch):
    """Issue 15: every fmi2Reset re-read the parameter classes' source (inspect.getsource, ~43 of
    the ~50 ms of a flight's set-up) for the parameters' descriptions; they are read once per class.
    FC's LQR gain is computed once per vehicle and weights, not per reset."""
    sc = apply_overrides(load_scenario("B"), seed=3, duration=1.0)
    first = fc_system.fly(sc, record=False)  # instantiation (or a reset) with whatever was cached before
    calls = []
    real = inspect.getsource

    def counted(obj):
        calls.append(obj)
        return real(obj)

    monkeypatch.setattr(inspect, "getsource", counted)
    lqr = fc._lqr_gain.cache_info()
    again = [fc_system.fly(sc, record=False) for _ in range(2)]  # two resets of all five FMUs
    assert calls == []
    after = fc._lqr_gain.cache_info()
    assert after.misses == lqr.misses and after.hits >= lqr.hits + 2  # TedhrFC rebuilt FC twice, from the cache
    # and a reset instance flies as the first time, bit for bit
    assert all(r.kpis.to_dict() == first.kpis.to_dict() for r in again)
    assert first.kpis.samples == 100


def _state_bytes(f) -> bytes:
    s = f.fmu.getFMUState()
    try:
        return bytes(f.fmu.serializeFMUState(s))
    finally:
        f.fmu.freeFMUState(s)


def test_reset_reuses_the_slave_and_leaves_a_fresh_instance(monkeypatch):
    """fmi2Reset of our binary calls TedhrSlave._reset on the same object (before: a new slave was
    constructed, registering every variable again, ~1-2 ms per FMU and flight); the instance it leaves
    is a new one's: the serialised FMU state equals that of a fresh instantiation, bit for bit, after a
    flight with other parameters and inputs."""
    import pythonfmu
    from tedhr_fmu.orchestrator.host.fmu import Fmu
    path = ensure_fmus(None) / "TedhrWind.fmu"
    fresh = Fmu(path, "fresh")
    used = Fmu(path, "used")
    try:
        before = _state_bytes(fresh)
        assert _state_bytes(used) == before
        used.start({"w20": 12.0, "seed": 7, "gust_amplitude": (1.0, 2.0, 0.5)})
        used.fmu.setReal([used.vars["p[3]"].valueReference], [3.0])
        for k in range(50):
            used.fmu.doStep(k * 0.01, 0.01)
        assert _state_bytes(used) != before
        registered = []
        real = pythonfmu.Fmi2Slave.register_variable
        monkeypatch.setattr(pythonfmu.Fmi2Slave, "register_variable",
                            lambda self, *a, **kw: (registered.append(a), real(self, *a, **kw))[1])
        used.fmu.reset()
        assert registered == []  # the same slave object: nothing declared again
        assert _state_bytes(used) == before
        assert used.fmu.getReal([used.vars["gust_amplitude[2]"].valueReference]) == [0.0]
    finally:
        fresh.close()
        used.close()


def test_a_restored_state_gives_back_vector_parameters():
    """Before: fmi2SetFMUstate put a vector parameter's values into a new list, while fmi2GetReal of
    its components kept reading the old one (the value table's reference), so p_start[3] read 5.0
    after restoring a state taken with 0.0."""
    from tedhr_fmu.orchestrator.host.fmu import Fmu
    f = Fmu(ensure_fmus(None) / "TedhrPlant.fmu", "restore")
    try:
        vr = f.vars["p_start[3]"].valueReference
        f.fmu.setupExperiment(startTime=0.0)
        f.fmu.enterInitializationMode()
        s = f.fmu.getFMUState()
        f.fmu.setReal([vr], [5.0])
        assert f.fmu.getReal([vr]) == [5.0]
        f.fmu.setFMUState(s)
        f.fmu.freeFMUState(s)
        assert f.fmu.getReal([vr]) == [0.0]
        f.fmu.exitInitializationMode()
        assert f.fmu.getReal([f.vars["p[3]"].valueReference]) == [0.0]
    finally:
        f.close()


def test_reset_validates_each_set_of_parameters_once(fc_system, monkeypatch):
    """The slaves' params objects (VehicleParams, FCGains, WindParams, SensorParams) are validated once per
    set of values: resets with the same values construct none; another value is validated (a bad one is
    refused each time, and a -0.0 is not taken for the 0.0 of a kept object)."""
    from tedhr_fmu import params
    from tedhr_fmu.fmus import _variables
    sc = apply_overrides(load_scenario("B"), seed=3, duration=0.05)
    fc_system.fly(sc, record=False)
    made = []
    real = params._check_fields
    monkeypatch.setattr(params, "_check_fields", lambda obj: (made.append(type(obj).__name__), real(obj))[1])
    fc_system.fly(sc, record=False)
    fc_system.fly(sc, record=False)
    assert made == []

    class Held(_variables.Variables):  # the parameter values a slave holds, nothing else
        def __init__(self, values):
            self._params = values

    def wind(**values):
        return Held(values).params_of(params.WindParams)
    first = wind(direction_deg=0.0, seed=7)
    assert wind(direction_deg=0.0, seed=7) is first
    negative = wind(direction_deg=-0.0, seed=7)
    assert negative is not first and str(negative.direction_deg) == "-0.0"
    for _ in range(2):
        with pytest.raises(params.ParameterError):
            wind(direction_deg=0.0, seed=7, h_min_ft=0.01)  # below z0_ft: refused every time
