"""The process's FMU systems, kept between flights and freed at exit: :func:`fly_fmus`."""

from __future__ import annotations

import atexit
import multiprocessing.util
from pathlib import Path
from typing import Callable

from tedhr_fmu.scenarios import Scenario
from tedhr_fmu.timeline import FlightResult

from .system import FmuSystem


_SYSTEMS: dict[tuple, FmuSystem] = {}


def fly_fmus(controller: str, sc: Scenario, fmu_dir: Path | None = None,
             progress: Callable[[float], None] | None = None, record: bool = True,
             ssp: Path | None = None, hil: str | None = None) -> FlightResult:
    """One flight through the FMUs (wired as the SSP says); the instances are kept and reset for the
    next flight. ``hil``: a pymavlink URL of a ``tedhr bridge --mode hil`` that replaces the controller FMU."""
    key = (controller, str(fmu_dir), str(ssp), hil, sc.reference.attitude if hil else None)
    system = _SYSTEMS.get(key)
    if system is None:
        external = None
        if hil is not None:
            from .hil_client import HilController
            external = HilController(hil, controller, sc.reference.attitude, rate=sc.timing.rate,
                                     vehicle=sc.vehicle, timeout=5.0)
        system = _SYSTEMS[key] = FmuSystem(controller, fmu_dir, ssp, external)
    return system.fly(sc, progress, record)


def close_all() -> None:
    """Free every cached FMU system (registered at exit: free the instances before the interpreter
    finalises, which pythonfmu 0.7.0's wrapper does not survive reliably)."""
    while _SYSTEMS:
        _, system = _SYSTEMS.popitem()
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
