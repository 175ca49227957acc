"""The process's FMU systems, kept between flights and freed at exit: :func:`fly_fmus`.

A system (its FMU instances) flies one flight at a time. A worker of a user's Dask cluster may run
several tasks at once in threads (``dask worker`` starts as many as the machine has cores), so the
systems are kept as a pool per kind of flight: a flight takes an idle one, or builds a new one when all
are flying, and gives it back when it is done. One shared system per kind flew two flights at once on
the same instances (a campaign on such a worker failed with "fmi2DoStep before
fmi2ExitInitializationMode"; an unlucky interleaving need not fail at all). A single-threaded worker
keeps one system per kind, the one its warm start built."""

from __future__ import annotations

import atexit
import multiprocessing.util
import threading
from pathlib import Path
from typing import Callable

from tedhr_fmu.scenarios import Scenario
from tedhr_fmu.timeline import FlightResult

from .system import FmuSystem


_IDLE: dict[tuple, list[FmuSystem]] = {}  # per kind of flight, the systems not flying now
_ALL: list[FmuSystem] = []                # every system built, to free at exit
_LOCK = threading.Lock()


def fly_fmus(controller: str, sc: Scenario, fmu_dir: Path | None = None,
             progress: Callable[[float], None] | None = None, record: bool = True,
             ssp: Path | None = None, hil: str | None = None) -> FlightResult:
    """One flight through the FMUs (wired as the SSP says), on an idle system of its kind (the instances
    are reset for each flight), or a new one when every such system is flying in another thread.
    ``hil``: a pymavlink URL of a ``tedhr bridge --mode hil`` that replaces the controller FMU."""
    key = (controller, str(fmu_dir), str(ssp), hil, sc.reference.attitude if hil else None)
    with _LOCK:
        idle = _IDLE.setdefault(key, [])
        system = idle.pop() if idle else None
    if system is None:
        external = None
        if hil is not None:
            from .hil_client import HilController
            external = HilController(hil, controller, sc.reference.attitude, rate=sc.timing.rate,
                                     vehicle=sc.vehicle, timeout=5.0)
        system = FmuSystem(controller, fmu_dir, ssp, external)
        with _LOCK:
            _ALL.append(system)
    try:
        return system.fly(sc, progress, record)
    finally:  # after a failed flight too: the next one resets its instances
        with _LOCK:
            _IDLE.setdefault(key, []).append(system)


def close_all() -> None:
    """Free every FMU system (registered at exit: free the instances before the interpreter
    finalises, which pythonfmu 0.7.0's wrapper does not survive reliably)."""
    with _LOCK:
        systems = list(_ALL)
        _ALL.clear()
        _IDLE.clear()
    for system in systems:
        try:
            system.close()
            if system.external is not None and hasattr(system.external, "close"):
                system.external.close()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


atexit.register(close_all)
# Dask's workers are multiprocessing children, which end with os._exit: atexit never runs there,
# multiprocessing's exit finalizers do (without this each worker left its FMUs' folders behind)
multiprocessing.util.Finalize(None, close_all, exitpriority=0)
