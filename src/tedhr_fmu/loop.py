"""The closed loop in one process, without FMI: the core's plant side and control side on the
one timeline (:mod:`tedhr_fmu.timeline`, docs/design.md §5).

:class:`CorePlant` is the world: the rigid body (eq:dyn) with rotor saturation and the wind field,
sampled at the start of each plant interval with the state there and held over it.
:class:`CoreControl` is the flight software: the sensors' noise on the delayed state, the
reference at t_k, and the controller. :func:`simulate` flies them.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .controllers.base import Controller
from .dynamics import Plant
from .params import KpiParams, SensorParams, TimingParams, VehicleParams, WindParams
from .references import Reference, _split
from .sensors import Sensors, _as_measurement
from .signals import MEASUREMENT, PLANT_OUTPUTS, PLANT_SIDE, SERIES, STATE
from .timeline import CONTROL, SAMPLE, FlightResult, event_schedule, fly
from .wind import WindField

_N_OUT = PLANT_OUTPUTS.size
_W, _RHO = PLANT_SIDE["wind"], PLANT_SIDE["rho"].start
_P, _V, _Q, _OMEGA = (STATE[n] for n in ("p", "v", "q", "omega"))


class CorePlant:
    """The plant side in process: :class:`~tedhr_fmu.dynamics.Plant` and
    :class:`~tedhr_fmu.wind.WindField`; ``disturbance(t)``, an optional external world force [N],
    is sampled at the start of each interval and held like the wind."""

    def __init__(self, vehicle: VehicleParams, wind: WindParams, max_step: float,
                 x0: np.ndarray | None = None,
                 disturbance: Callable[[float], np.ndarray] | None = None) -> None:
        self.plant = Plant(vehicle, max_step, x0)
        self.wind = WindField(wind)
        self.disturbance = disturbance
        self.y = np.empty(PLANT_SIDE.size)
        self._u0 = np.zeros(6)

    def _outputs(self, u: np.ndarray, w: np.ndarray, rho: float) -> np.ndarray:
        y = self.y
        self.plant.outputs(u, w, rho, y[:_N_OUT])
        y[_W] = w
        y[_RHO] = rho
        return y

    def start(self) -> np.ndarray:
        self.plant.reset()
        self.wind.reset()
        w, rho = self.wind.sample(0.0, self.plant.p, self.plant.v)
        return self._outputs(self._u0, w, rho)

    def advance(self, t0: float, t1: float, u: np.ndarray) -> np.ndarray:
        plant = self.plant
        w, rho = self.wind.sample(t0, plant.p, plant.v)
        f_ext = None if self.disturbance is None else self.disturbance(t0)
        plant.advance(t1 - t0, u, w, rho, f_ext)
        return self._outputs(u, w, rho)


class CoreControl:
    """The control side in process: sensors, reference, controller (the core interface)."""

    def __init__(self, controller: Controller, reference: Reference, sensors: SensorParams) -> None:
        self.controller = controller
        self.reference = reference
        self.sensors = Sensors(sensors)
        self.m = np.empty(MEASUREMENT.size)
        self._meas = _as_measurement(self.m)  # views: rewritten in place every step

    def start(self) -> None:
        self.sensors.reset()
        self.controller.reset()

    def step(self, t: float, sample: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.sensors.measure_into(sample[_P], sample[_V], sample[_Q], sample[_OMEGA], self.m)
        r = self.reference.sample_vector(t)
        u = np.asarray(self.controller.step(t, self._meas, _split(r)), dtype=float)
        return u, self.m, r


def simulate(controller: Controller, reference: Reference, vehicle: VehicleParams | None = None,
             wind: WindParams | None = None, sensors: SensorParams | None = None,
             timing: TimingParams | None = None, kpi: KpiParams | None = None,
             x0: np.ndarray | None = None, record: bool = True,
             disturbance: Callable[[float], np.ndarray] | None = None,
             progress: Callable[[float], None] | None = None) -> FlightResult:
    """Fly one run in process; stops early when the run diverges (docs/design.md §8).

    ``disturbance(t)`` is an optional external world force [N], held over each plant interval;
    ``progress(fraction)`` is called once per simulated second.
    """
    vehicle = vehicle or VehicleParams()
    timing = timing or TimingParams()
    kpi = kpi or KpiParams()
    plant = CorePlant(vehicle, wind or WindParams(), timing.max_step, x0, disturbance)
    control = CoreControl(controller, reference, sensors or SensorParams())
    return fly(plant, control, timing.rate, timing.delay, timing.duration, vehicle.spin_max,
               kpi.diverge_distance, record, progress)


SERIES_COLUMNS = {s.name: (s.unit, s.size) for s in SERIES}
"""Recorded columns (name -> (unit, size)), from :data:`tedhr_fmu.signals.SERIES`."""

__all__ = ["simulate", "CorePlant", "CoreControl", "event_schedule", "FlightResult", "SERIES_COLUMNS",
           "SAMPLE", "CONTROL"]
