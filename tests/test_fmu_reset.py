"""What a campaign worker's flight through the FMUs does again at every fmi2Reset, and what it must not.

The FMUs are the real ones (built by ``ensure_fmus`` when stale), loaded by the fmpy master in this
process, so the slaves run in this interpreter and what they call can be counted here."""

from __future__ import annotations

import inspect

import pytest

from tedhr_fmu.orchestrator.master import FmuSystem, ensure_fmus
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
