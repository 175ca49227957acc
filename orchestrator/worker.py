"""What a campaign's (or sweep's) Dask worker runs: its flights, and its warm start.

Kept apart from :mod:`.campaign` so that a worker imports what a flight needs and nothing of the
campaign's tooling (the store, the tables, the plots); see benchmarks/bench_workers.py for what a
worker costs.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from tedhr_fmu.params import VehicleParams

from .options import apply_overrides
from .run import fly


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
              fmu_dir: str | None, model: VehicleParams | None = None, topic: str | None = None) -> list[tuple]:
    """Task run on a worker: the seeded flights ``[(index, seed), ...]`` of one configuration, one after
    the other, as ``[(index, seed, kpis, wall), ...]``. With ``topic``, each flight is also sent to the
    client as a Dask event as soon as it is flown (:func:`_execute` commits it then: a kill of the
    campaign loses only the flights in progress, not the rest of their chunks)."""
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




def numba_without_blas() -> bool:
    """Load numba's array functions without its BLAS, so that this process never imports scipy's linear
    algebra (13-15 MB of a campaign worker's memory; benchmarks/bench_workers.py). Returns whether it did.

    numba looks for BLAS once, when its array functions are first loaded (the first compiled call, or a
    kernel loaded from the cache), by importing ``scipy.linalg.cython_blas``, and that imports the whole of
    ``scipy.linalg``; no kernel of this project calls BLAS (tedhr_fmu.small_linalg). With the name held
    by None in ``sys.modules`` for that one import, the check finds no BLAS; the name is released at once,
    so scipy stays importable. What it costs: numba-compiled code in this process cannot call
    ``np.dot`` or ``np.linalg`` (a compile error names BLAS). Hence only in the workers of the embedded
    cluster, which run nothing but the campaign's flights, never in a worker of the user's own cluster;
    it does nothing where numba's array functions are already loaded or numba is off."""
    import sys
    from tedhr_fmu import _jit
    if not _jit.ENABLED or "numba.np.arraymath" in sys.modules:
        return False
    name = "scipy.linalg.cython_blas"
    if name in sys.modules:
        return False
    sys.modules[name] = None  # type: ignore[assignment]  # "import halted": an ImportError
    try:
        import numba.np.arraymath  # noqa: F401 - the import that makes numba's BLAS check
    finally:
        if sys.modules.get(name, 0) is None:
            del sys.modules[name]
    return True


def warm_up(backend: str, flights: list[tuple[str, object]], fmu_dir: str | None = None) -> float:
    """Load what the flights of ``flights`` ((controller, scenario) each) run: the compiled kernels
    from numba's cache and, for the FMU backend, the worker's FMU systems, by flying each for two control
    steps; a fresh worker's first real flight then costs what a later one does. Returns the seconds."""
    t0 = time.perf_counter()
    for controller, scenario in flights:
        short = apply_overrides(scenario, duration=2.0 / scenario.timing.rate)
        fly(controller, short, backend, None, Path(fmu_dir) if fmu_dir else None, record=False)
    return time.perf_counter() - t0


__all__ = ["fly_one", "fly_chunk", "numba_without_blas", "warm_up"]
