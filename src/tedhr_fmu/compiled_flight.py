"""A whole in-process flight as one compiled call (:func:`tedhr_fmu.sides.fly_into`).

The issue of speed (a campaign is thousands of flights): the timeline's driver
(:func:`tedhr_fmu.timeline.fly`) pays a few microseconds of Python per step around the compiled
sides; here the same timeline, the flight's event table (:func:`tedhr_fmu.schedule.flight_schedule`,
built once and cached), runs inside numba. :func:`fly_compiled` takes the in-process sides
(:class:`~tedhr_fmu.loop.CorePlant`, :class:`~tedhr_fmu.loop.CoreControl` with a core FC, HC or
HC+) and returns the same :class:`~tedhr_fmu.timeline.FlightResult` as the driver, bit for bit
(``tests/test_compiled_flight.py``): the sides' own arrays go to the same kernels in the same order,
and the pseudo-random normals are drawn in advance from the same PCG64 streams by the objects'
own ``refill``, the whole flight's rows in one draw per stream (a stream is one sequence however it
is cut into blocks, so these are the rows the driver's blocks hold; a flight that stops early simply
leaves rows unused). Callbacks (``disturbance``, ``progress``) would need Python inside
the flight: such flights go through the driver.
"""

from __future__ import annotations

import numpy as np

from .atmosphere import H_MAX, H_MIN
from .kpis import KpiAccumulator
from .params import KpiParams
from .signals import MEASUREMENT, PLANT_SIDE, REFERENCE, SERIES, STATE
from .sides import CORE_FC, CORE_HC, EXTERNAL, SIDE_FAILED, fly_into, fly_scratch
from .schedule import flight_schedule
from .timeline import FlightResult
from .wind import WIND_ALTITUDE, WP_TURB


def fly_compiled(plant, control, rate: float, delay: float, duration: float, spin_max: float,
                 divergence: KpiParams | float, record: bool = True) -> FlightResult:
    """:func:`tedhr_fmu.timeline.fly` of a :class:`~tedhr_fmu.loop.CorePlant` and a
    :class:`~tedhr_fmu.loop.CoreControl` of a core controller, in one compiled call."""
    if control.kind is None:
        raise TypeError(f"a compiled flight flies the core controllers (make_controller: fc, hc, hcplus), "
                        f"not {type(control.controller).__name__}; use loop.simulate(..., compiled=False)")
    if plant.disturbance is not None:
        raise TypeError("a compiled flight has no disturbance callback; use loop.simulate(..., compiled=False)")
    sch = flight_schedule(rate, delay, duration)  # the flight's event table, cached
    n = sch.steps
    p, wf = plant.plant, plant.wind
    p.reset()
    wf.reset()
    control.start()
    tb, sens = wf.turbulence, control.sensors
    if wf.packed[WP_TURB]:  # one normal row per wind sample: at most one per interval (one per row but
        # the END's) plus the first and last
        tb.refill(len(sch) + 1)
    noisy = bool(sens.params.enabled)
    if noisy:  # one row per control step
        sens.refill(n)
    hc = control.kind == "hc"
    kpis = KpiAccumulator(spin_max, divergence)
    rec = np.full((n, SERIES.size), np.nan) if record else np.empty((0, SERIES.size))
    plant_args = (p.x.copy(), p.consts, p.max_step, wf.state, tb.turb, tb.noise, wf.packed)
    sens_ref = (sens.noise, sens.k, noisy, *control.ref_args)
    last, code = fly_into(sch.arrays(), n, CORE_HC if hc else CORE_FC, np.empty(PLANT_SIDE.size),
                          np.empty(STATE.size), np.empty(MEASUREMENT.size), np.empty(REFERENCE.size), np.zeros(6),
                          plant_args, sens_ref, control.ctrl_args if hc else _NO_HC,
                          control.ctrl_args if not hc else _NO_FC, _NO_EXT, kpis.spin_max, kpis.rule, kpis.acc,
                          bool(record), rec, fly_scratch(n))
    if code == WIND_ALTITUDE:
        raise ValueError(f"the vehicle left the 1976 Standard Atmosphere's altitude range [{H_MIN:g}, {H_MAX:g}] m "
                         f"(geopotential, altitude_home + z) after {(last + 1) / rate:g} s; "
                         f"check altitude_home and the initial state")
    if code != 0:  # not reached: the schedule is sorted and the blocks hold every row the flight can use
        raise RuntimeError(f"compiled flight stopped with code {code} after control step {last}")
    return FlightResult.of_table(kpis.result(), rec[: last + 1] if record else None)


# the arguments of the sides a flight does not use, of the types of those it does (one compilation)
_NO_HC = (np.zeros(9), np.zeros(7), np.zeros(49))
_NO_FC = (np.zeros((6, 12)), np.zeros(47))
_NO_EXT = (0, 0, 0, 0)


def fly_external(advance: tuple[int, int], step: tuple[int, int], y: np.ndarray, sample: np.ndarray,
                 meas: np.ndarray, ref: np.ndarray, u: np.ndarray, rate: float, delay: float, duration: float,
                 spin_max: float, divergence: KpiParams | float, record: bool = True) -> FlightResult | None:
    """:func:`tedhr_fmu.timeline.fly` over two sides implemented in C, in one compiled call: ``advance``
    = (address of ``int f(void *plant, double t0, double t1)``, plant), ``step`` = (address of
    ``int f(void *control, double t)``, control), exchanging through the float64 vectors they read and
    write: ``y`` the plant side's outputs (signals.PLANT_SIDE, at t = 0 on entry), ``sample`` the
    delayed state the control side reads, ``meas``, ``ref`` and ``u`` what it writes (u, the input the
    plant side applies, is the same vector for both). Returns the result, or None when a side's C
    function failed: ask the side what failed."""
    for name, a, size in (("y", y, PLANT_SIDE.size), ("sample", sample, STATE.size),
                          ("meas", meas, MEASUREMENT.size), ("ref", ref, REFERENCE.size), ("u", u, 6)):
        if a.dtype != np.float64 or a.shape != (size,) or not a.flags.c_contiguous:
            raise ValueError(f"{name}: a contiguous float64 vector of {size} values, not {a.dtype} {a.shape}")
    sch = flight_schedule(rate, delay, duration)
    n = sch.steps
    kpis = KpiAccumulator(spin_max, divergence)
    rec = np.full((n, SERIES.size), np.nan) if record else np.empty((0, SERIES.size))
    last, code = fly_into(sch.arrays(), n, EXTERNAL, y, sample, meas, ref, u, _NO_PLANT, _NO_SENS_REF,
                          _NO_HC, _NO_FC, (int(advance[0]), int(advance[1]), int(step[0]), int(step[1])),
                          kpis.spin_max, kpis.rule, kpis.acc, bool(record), rec, fly_scratch(n))
    if code == SIDE_FAILED:
        return None
    if code != 0:
        raise RuntimeError(f"compiled flight stopped with code {code} after control step {last}")
    return FlightResult.of_table(kpis.result(), rec[: last + 1] if record else None)


_NO_PLANT = (np.zeros(STATE.size), np.zeros(1), 0.0, np.zeros(1), np.zeros(1), np.zeros((1, 1)), np.zeros(1))
_NO_SENS_REF = (np.zeros((1, 1)), np.zeros(1, dtype=np.int64), False, np.zeros(1), np.zeros((1, 1)), np.zeros(1),
                np.zeros((1, 1)), np.zeros((1, 1)))


__all__ = ["fly_compiled", "fly_external"]
