"""What a campaign's (or sweep's) Dask worker runs: its flights, and its warm start.

Kept apart from :mod:`.campaign` so that a worker imports what a flight needs and nothing of the
campaign's tooling (the store, the tables, the plots); see benchmarks/bench_workers.py for what a
worker costs.

FC's LQR gain is computed by python-control, which imports matplotlib (some 77 MB and 0.3 s per
process). A worker gets the gains of its FC configurations from the client instead
(:func:`tedhr_fmu.controllers.fc.remember_gain`, the client's ``lqr_gain`` values bit for bit), so
it never imports python-control.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from tedhr_fmu.params import VehicleParams

from .options import apply_overrides
from .run import fly

FcGain = tuple[tuple[tuple, np.ndarray], ...]
"""((:func:`~tedhr_fmu.controllers.fc.gain_key`, K_f), ...): FC gains as the client computed them."""


def fc_gain(controller: str, scenario, model: VehicleParams | None = None) -> FcGain | None:
    """The gains a worker flying ``controller`` on ``scenario`` needs handed (FC only; computed here):
    the flights' and the defaults' (the FC FMU builds its controller for its start values when it is
    instantiated, the defaults unless the FMUs were built with a profile)."""
    if controller != "fc":
        return None
    from tedhr_fmu.controllers.fc import gain_key, lqr_gain
    from tedhr_fmu.params import FCGains
    pairs = [(model or scenario.vehicle, scenario.gains("fc")), (VehicleParams(), FCGains())]
    return tuple((gain_key(v, g), lqr_gain(v, g)) for v, g in pairs)


def _remember(gain: FcGain | None) -> None:
    if gain is not None:
        from tedhr_fmu.controllers.fc import remember_gain
        for key, K in gain:
            remember_gain(key, K)


def fly_one(controller: str, scenario, seed: int, backend: str, fmu_dir: str | None,
            model: VehicleParams | None = None) -> tuple[dict, float]:
    """One seeded flight, its KPIs and its wall time."""
    t0 = time.perf_counter()
    result = fly(controller, scenario.with_seed(seed), backend, None, Path(fmu_dir) if fmu_dir else None,
                 model=model, record=False)  # a campaign keeps the KPIs, not the series
    return result.kpis.to_dict(), time.perf_counter() - t0


def _scalar(x):
    """A numpy scalar in a flight's KPIs as the Python number of the same value (for JSON)."""
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"a flight's KPIs hold a {type(x).__name__}, which cannot be sent to the client")


def fly_chunk(name: str, controller: str, scenario, flights: list[tuple[int, int]], backend: str,
              fmu_dir: str | None, model: VehicleParams | None = None, topic: str | None = None,
              gain: FcGain | None = None) -> list[tuple]:
    """Task run on a worker: the seeded flights ``[(index, seed), ...]`` of one configuration, one after
    the other, as ``[(index, seed, kpis, wall), ...]``. With ``topic``, each flight is also sent to the
    client as a Dask event as soon as it is flown (:func:`_execute` commits it then: a kill of the
    campaign loses only the flights in progress, not the rest of their chunks). ``gain``: FC's, from
    :func:`fc_gain` on the client."""
    _remember(gain)
    worker = None
    if topic is not None:
        from distributed import get_worker
        worker = get_worker()
    out = []
    for i, s in flights:
        kpis, wall = fly_one(controller, scenario, s, backend, fmu_dir, model)
        out.append((i, s, kpis, wall))
        if worker is not None:  # as JSON text: msgpack-safe, and repr floats round-trip exactly
            worker.log_event(topic, json.dumps([name, i, s, kpis, wall], default=_scalar))
    return out




def warm_up(backend: str, flights: list[tuple[str, object, FcGain | None]], fmu_dir: str | None = None) -> float:
    """Load what the flights of ``flights`` ((controller, scenario, gain) each) run: the compiled kernels
    from numba's cache and, for the FMU backend, the worker's FMU systems, by flying each for two control
    steps; a fresh worker's first real flight then costs what a later one does. Returns the seconds."""
    t0 = time.perf_counter()
    for controller, scenario, gain in flights:
        _remember(gain)
        short = apply_overrides(scenario, duration=2.0 / scenario.timing.rate)
        fly(controller, short, backend, None, Path(fmu_dir) if fmu_dir else None, record=False)
    return time.perf_counter() - t0


__all__ = ["fly_one", "fly_chunk", "fc_gain", "warm_up"]
