"""A whole in-process flight as one compiled call (:func:`tedhr_fmu.sides.fly_into`).

:func:`simulate_compiled` takes what ``loop.simulate`` takes (without the per-interval
``disturbance`` and the ``progress`` callbacks, which would need Python inside the flight) and
returns the same :class:`~tedhr_fmu.loop.FlightResult`, bit for bit: the same core objects are
built, their arrays handed to the compiled timeline, and the pseudo-random normals drawn in
advance from the same PCG64 streams by the objects' own ``refill`` (the stream is consumed in
blocks in the same order; a flight that stops early simply leaves rows unused).
"""

from __future__ import annotations

import math

import numpy as np

from .controllers.fc import FlatnessController
from .controllers.hc import HierarchicalController
from .dynamics import Plant
from .atmosphere import H_MAX, H_MIN
from .kpis import KpiAccumulator, new_accumulator
from .loop import SERIES_COLUMNS, FlightResult, event_schedule
from .params import KpiParams, SensorParams, TimingParams, VehicleParams, WindParams
from .references import Reference
from .sensors import Sensors
from .sides import fly_into
from .wind import TS_K, WIND_ALTITUDE, WP_TURB, WindField

_WIDTH = sum(w for _, w in SERIES_COLUMNS.values())


def _blocks(refill, get, rows: int) -> np.ndarray:
    """Blocks drawn by ``refill`` (read by ``get``) until they hold ``rows`` rows, concatenated."""
    parts = []
    while sum(len(p) for p in parts) < rows:
        refill()
        parts.append(get())
    return np.concatenate(parts) if parts else get()


def simulate_compiled(controller, reference: Reference, vehicle: VehicleParams | None = None,
                      wind: WindParams | None = None, sensors: SensorParams | None = None,
                      timing: TimingParams | None = None, kpi: KpiParams | None = None,
                      x0: np.ndarray | None = None, record: bool = True) -> FlightResult:
    """``loop.simulate`` for a core FC, HC or HC+ controller (``make_controller``), in one compiled call."""
    if not isinstance(controller, (FlatnessController, HierarchicalController)):
        raise TypeError(f"simulate_compiled flies the core controllers (make_controller: fc, hc, hcplus), "
                        f"not {type(controller).__name__}; use loop.simulate for other controllers")
    vehicle = vehicle or VehicleParams()
    timing = timing or TimingParams()
    kpi = kpi or KpiParams()
    plant = Plant(vehicle, timing.max_step, x0)
    wf = WindField(wind or WindParams())
    sens = Sensors(sensors or SensorParams())
    controller.reset()
    events = event_schedule(timing.rate, timing.delay, timing.duration)
    n = int(round(timing.duration * timing.rate))
    ev = np.array([e[0] for e in events], dtype=float)
    kind = np.array([e[1] for e in events], dtype=np.int64)
    ks = np.array([e[2] for e in events], dtype=np.int64)
    tb = wf.turbulence
    if wf.packed[WP_TURB]:  # one normal row per wind sample: at most one per event plus the first and last
        tb.noise = _blocks(tb.refill, lambda: tb.noise, len(events) + 2)
        tb.turb[TS_K] = 0.0
    noisy = bool(sens.params.enabled)
    if noisy:  # one row per control step
        sens.noise = _blocks(sens.refill, lambda: sens.noise, n)
        sens.k[0] = 0
    hc = isinstance(controller, HierarchicalController)
    hc_args = controller.kernel_args() if hc else (np.zeros(9), np.zeros(7), np.zeros(49))
    fc_args = controller.kernel_args() if not hc else (np.zeros((6, 12)), np.zeros(47))
    acc = new_accumulator()
    rec = np.full((n, _WIDTH), np.nan) if record else np.empty((0, _WIDTH))
    last, code = fly_into(ev, kind, ks, n, float(timing.rate), plant.x.copy(), plant.consts, plant.max_step,
                          wf.state, tb.turb, tb.noise, wf.packed, sens.noise, sens.k, noisy,
                          *reference.kernel_args(), hc, *hc_args, *fc_args, float(vehicle.spin_max),
                          float(kpi.diverge_distance), acc, bool(record), rec)
    if code == WIND_ALTITUDE:
        raise ValueError(f"the vehicle left the 1976 Standard Atmosphere's altitude range [{H_MIN:g}, {H_MAX:g}] m "
                         f"(geopotential, altitude_home + z) after {(last + 1) / timing.rate:g} s; "
                         f"check altitude_home and the initial state")
    if code != 0:  # not reached: the schedule is sorted and the blocks hold every row the flight can use
        raise RuntimeError(f"compiled flight stopped with code {code} after control step {last}")
    result = KpiAccumulator(vehicle.spin_max, kpi.diverge_distance)
    result.acc = acc
    kpis = result.result()
    series = {}
    if record:
        col = 0
        for key, (_, w) in SERIES_COLUMNS.items():
            block = rec[: last + 1, col:col + w]
            series[key] = block[:, 0].copy() if w == 1 else block.copy()
            col += w
    return FlightResult(kpis, series)


__all__ = ["simulate_compiled"]
