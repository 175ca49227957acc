"""A whole in-process flight as one compiled call (:func:`tedhr_fmu.sides.fly_into`).

The issue of speed (a campaign is thousands of flights): the timeline's driver
(:func:`tedhr_fmu.timeline.fly`) pays a few microseconds of Python per step around the compiled
sides; here the same timeline runs inside numba. :func:`fly_compiled` takes the in-process sides
(:class:`~tedhr_fmu.loop.CorePlant`, :class:`~tedhr_fmu.loop.CoreControl` with a core FC, HC or
HC+) and returns the same :class:`~tedhr_fmu.timeline.FlightResult` as the driver, bit for bit
(``tests/test_compiled_flight.py``): the sides' own arrays go to the same kernels in the same order,
and the pseudo-random normals are drawn in advance from the same PCG64 streams by the objects'
own ``refill`` (the stream is consumed in blocks in the same order; a flight that stops early
simply leaves rows unused). Callbacks (``disturbance``, ``progress``) would need Python inside
the flight: such flights go through the driver.
"""

from __future__ import annotations

import numpy as np

from .atmosphere import H_MAX, H_MIN
from .kpis import KpiAccumulator, new_accumulator
from .signals import SERIES
from .sides import fly_into
from .timeline import FlightResult, event_schedule
from .wind import TS_K, WIND_ALTITUDE, WP_TURB


def _blocks(refill, get, rows: int) -> np.ndarray:
    """Blocks drawn by ``refill`` (read by ``get``) until they hold ``rows`` rows, concatenated."""
    parts = []
    while sum(len(p) for p in parts) < rows:
        refill()
        parts.append(get())
    return np.concatenate(parts) if parts else get()


def _events(rate: float, delay: float, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ev = event_schedule(rate, delay, duration)
    return (np.array([e[0] for e in ev], dtype=float), np.array([e[1] for e in ev], dtype=np.int64),
            np.array([e[2] for e in ev], dtype=np.int64))


def fly_compiled(plant, control, rate: float, delay: float, duration: float, spin_max: float,
                 diverge_distance: float, record: bool = True) -> FlightResult:
    """:func:`tedhr_fmu.timeline.fly` of a :class:`~tedhr_fmu.loop.CorePlant` and a
    :class:`~tedhr_fmu.loop.CoreControl` of a core controller, in one compiled call."""
    if control.kind is None:
        raise TypeError(f"a compiled flight flies the core controllers (make_controller: fc, hc, hcplus), "
                        f"not {type(control.controller).__name__}; use loop.simulate(..., compiled=False)")
    if plant.disturbance is not None:
        raise TypeError("a compiled flight has no disturbance callback; use loop.simulate(..., compiled=False)")
    ev, kind, ks = _events(rate, delay, duration)
    n = int(round(duration * rate))
    p, wf = plant.plant, plant.wind
    p.reset()
    wf.reset()
    control.start()
    tb, sens = wf.turbulence, control.sensors
    if wf.packed[WP_TURB]:  # one normal row per wind sample: at most one per event plus the first and last
        tb.noise = _blocks(tb.refill, lambda: tb.noise, len(ev) + 2)
        tb.turb[TS_K] = 0.0
    noisy = bool(sens.params.enabled)
    if noisy:  # one row per control step
        sens.noise = _blocks(sens.refill, lambda: sens.noise, n)
        sens.k[0] = 0
    hc = control.kind == "hc"
    hc_args = control.ctrl_args if hc else (np.zeros(9), np.zeros(7), np.zeros(49))
    fc_args = control.ctrl_args if not hc else (np.zeros((6, 12)), np.zeros(47))
    acc = new_accumulator()
    rec = np.full((n, SERIES.size), np.nan) if record else np.empty((0, SERIES.size))
    last, code = fly_into(ev, kind, ks, n, float(rate), p.x.copy(), p.consts, p.max_step,
                          wf.state, tb.turb, tb.noise, wf.packed, sens.noise, sens.k, noisy,
                          *control.ref_args, hc, *hc_args, *fc_args, float(spin_max),
                          float(diverge_distance), acc, bool(record), rec)
    if code == WIND_ALTITUDE:
        raise ValueError(f"the vehicle left the 1976 Standard Atmosphere's altitude range [{H_MIN:g}, {H_MAX:g}] m "
                         f"(geopotential, altitude_home + z) after {(last + 1) / rate:g} s; "
                         f"check altitude_home and the initial state")
    if code != 0:  # not reached: the schedule is sorted and the blocks hold every row the flight can use
        raise RuntimeError(f"compiled flight stopped with code {code} after control step {last}")
    result = KpiAccumulator(spin_max, diverge_distance)
    result.acc = acc
    return FlightResult.of_table(result.result(), rec[: last + 1] if record else None)


def simulate_compiled(controller, reference, vehicle=None, wind=None, sensors=None, timing=None, kpi=None,
                      x0=None, record: bool = True) -> FlightResult:
    """``loop.simulate(..., compiled=True)``: a core FC, HC or HC+ controller in one compiled call."""
    from .controllers.fc import FlatnessController
    from .controllers.hc import HierarchicalController
    from .loop import simulate
    if not isinstance(controller, (FlatnessController, HierarchicalController)):
        raise TypeError(f"simulate_compiled flies the core controllers (make_controller: fc, hc, hcplus), "
                        f"not {type(controller).__name__}; use loop.simulate for other controllers")
    return simulate(controller, reference, vehicle, wind, sensors, timing, kpi, x0, record, compiled=True)


__all__ = ["fly_compiled", "simulate_compiled"]
