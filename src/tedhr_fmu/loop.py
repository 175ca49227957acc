"""The closed loop in one process, without FMI: the truth the FMU co-simulation must match.

Timing (docs/design.md §5): the controller runs at t_k = k / rate with zero-order hold
on u over [t_k, t_k+1). Its sample at t_k is the true plant state at exactly t_k - t_f
(the initial state while t_k - t_f < 0), plus the sensor noise. The delay is exact for
any t_f >= 0: the plant interval is split at the instants t_k - t_f
(:func:`event_schedule`). The wind is sampled at the start of every plant sub-interval
with the current position and velocity and held over it. KPIs use the true state at t_k.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from ._checks import all_finite
from .controllers.base import Controller
from .dynamics import Plant
from .kpis import KpiAccumulator, RunKpis
from .params import KpiParams, SensorParams, TimingParams, VehicleParams, WindParams
from .references import Reference
from .sensors import Sensors
from .wind import WindField

SAMPLE, CONTROL = 0, 1
_EPS = 1e-12


@lru_cache(maxsize=32)
def event_schedule(rate: float, delay: float, duration: float) -> tuple[tuple[float, int, int], ...]:
    """Sorted ``(time, kind, k)``: SAMPLE k at t_k - delay (when >= 0), CONTROL k at t_k.

    At equal times the sample comes first, so ``delay = 0`` samples the state the control
    acts on. Control steps k = 0 .. N-1 with N = round(duration * rate). Cached (an immutable
    tuple): a campaign's flights share a few timelines, and building one costs ~15 ms.
    """
    n = int(round(duration * rate))
    events = [(k / rate, CONTROL, k) for k in range(n)]
    events += [(k / rate - delay, SAMPLE, k) for k in range(n) if k / rate - delay >= -_EPS]
    events.sort(key=lambda e: (round(e[0], 12), e[1]))
    return tuple((max(t, 0.0), kind, k) for t, kind, k in events)


SERIES_COLUMNS = {
    "t": ("s", 1), "p": ("m", 3), "v": ("m/s", 3), "q": ("1", 4), "euler": ("rad", 3),
    "omega": ("rad/s", 3), "p_r": ("m", 3), "euler_r": ("rad", 3), "q_r": ("1", 4),
    "u": ("Hz2", 6), "u_applied": ("Hz2", 6), "wind": ("m/s", 3), "rho": ("kg/m3", 1),
    "f_aero": ("N", 3),
    "p_m": ("m", 3), "v_m": ("m/s", 3), "euler_m": ("rad", 3), "omega_m": ("rad/s", 3),
}
"""Recorded columns: true state, reference, inputs, wind, and the measurement the controller saw."""


@dataclass
class FlightResult:
    kpis: RunKpis
    series: dict[str, np.ndarray] = field(default_factory=dict)

    def column_names(self) -> list[str]:
        """Flat column names with units, e.g. ``p[1] [m]``."""
        names = []
        for key, (unit, n) in SERIES_COLUMNS.items():
            names += [f"{key} [{unit}]"] if n == 1 else [f"{key}[{i + 1}] [{unit}]" for i in range(n)]
        return names

    def table(self) -> np.ndarray:
        """The series as one 2-D array, columns as :meth:`column_names`."""
        n = len(self.series["t"])
        return np.hstack([self.series[k].reshape(n, -1) for k in SERIES_COLUMNS])


def simulate(controller: Controller, reference: Reference, vehicle: VehicleParams | None = None,
             wind: WindParams | None = None, sensors: SensorParams | None = None,
             timing: TimingParams | None = None, kpi: KpiParams | None = None,
             x0: np.ndarray | None = None, record: bool = True,
             disturbance: Callable[[float], np.ndarray] | None = None,
             progress: Callable[[float], None] | None = None) -> FlightResult:
    """Fly one run; stops early when the run diverges (docs/design.md §8).

    ``disturbance(t)`` is an optional external world force [N], held over each plant interval;
    ``progress(fraction)`` is called once per simulated second.
    """
    vehicle = vehicle or VehicleParams()
    timing = timing or TimingParams()
    kpi = kpi or KpiParams()
    plant = Plant(vehicle, timing.max_step, x0)
    wind_field = WindField(wind or WindParams())
    sens = Sensors(sensors or SensorParams())
    controller.reset()
    acc = KpiAccumulator(vehicle.spin_max, kpi.diverge_distance)
    events = event_schedule(timing.rate, timing.delay, timing.duration)
    n = int(round(timing.duration * timing.rate))
    rec = {k: np.full((n, w), np.nan) for k, (_, w) in SERIES_COLUMNS.items()} if record else None
    x_init = plant.x.copy()
    buffer: dict[int, np.ndarray] = {}
    u = np.zeros(6)
    t_cur = 0.0
    w_cur, rho_cur = wind_field.sample(0.0, plant.p, plant.v)
    last = -1
    for te, kind, k in events:
        if te > t_cur + _EPS:
            w_cur, rho_cur = wind_field.sample(t_cur, plant.p, plant.v)
            f_ext = None if disturbance is None else disturbance(t_cur)
            plant.advance(te - t_cur, u, w_cur, rho_cur, f_ext)
            t_cur = te
        if kind == SAMPLE:
            buffer[k] = plant.x.copy()
            continue
        xs = buffer.pop(k, x_init)
        meas = sens.measure(xs[0:3], xs[3:6], xs[6:10], xs[10:13])
        t_k = k / timing.rate
        ref = reference.sample(t_k)
        u = np.asarray(controller.step(t_k, meas, ref), dtype=float)
        finite = all_finite(u)
        u_app = plant.applied_input(u) if finite else u
        last = k
        if progress is not None and k % int(timing.rate) == 0:
            progress(k / n)
        if rec is not None:
            row = {"t": t_k, "p": plant.p, "v": plant.v, "q": plant.q, "euler": plant.euler,
                   "omega": plant.omega, "p_r": ref.p, "euler_r": ref.euler, "q_r": ref.q, "u": u,
                   "u_applied": u_app, "wind": w_cur, "rho": rho_cur,
                   "f_aero": plant.aero_force(w_cur, rho_cur),
                   "p_m": meas.p, "v_m": meas.v, "euler_m": meas.euler, "omega_m": meas.omega}
            for key, val in row.items():
                rec[key][k] = val
        if acc.add(t_k, plant.p, ref.p, plant.q, ref.q, u, u_app) or not finite:
            break
    else:
        end = n / timing.rate
        if end > t_cur + _EPS:
            w_cur, rho_cur = wind_field.sample(t_cur, plant.p, plant.v)
            plant.advance(end - t_cur, u, w_cur, rho_cur, None if disturbance is None else disturbance(t_cur))
    series = ({k: v[: last + 1, 0] if v.shape[1] == 1 else v[: last + 1] for k, v in rec.items()}
              if rec is not None else {})
    return FlightResult(acc.result(), series)


__all__ = ["simulate", "event_schedule", "FlightResult", "SERIES_COLUMNS"]
