"""The closed loop in one process, without FMI: the core's plant side and control side on the
one timeline (:mod:`tedhr_fmu.timeline`, docs/design.md §5).

:class:`CorePlant` is the world: the rigid body (eq:dyn) with rotor saturation and the wind field,
sampled at the start of each plant interval with the state there and held over it; one compiled
call per interval (:func:`tedhr_fmu.sides.plant_side_into`). :class:`CoreControl` is the flight
software: the sensors' noise on the delayed state, the reference at t_k and the controller; one
compiled call per control instant for the core controllers (:func:`tedhr_fmu.sides.control_side_hc_into`,
``control_side_fc_into``), the controller's ``step`` for any other. :func:`simulate` flies them,
on the timeline's driver, or as one compiled call (:mod:`tedhr_fmu.compiled_flight`) where the
flight needs no Python inside it; both give the same results bit for bit.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .controllers.base import Controller
from .controllers.fc import FlatnessController
from .controllers.hc import HierarchicalController
from .dynamics import RK4_WORK, Plant
from .params import KpiParams, SensorParams, TimingParams, VehicleParams, WindParams
from .references import REF_WORK, Reference, ref_sample_of
from .sensors import Sensors, measurement_of
from .sides import (NEED_SENSOR_NOISE, NEED_WIND_NOISE, control_side_fc_into, control_side_hc_into,
                    measure_and_reference_into, plant_side_into)
from .signals import MEASUREMENT, PLANT_OUTPUTS, PLANT_SIDE, REFERENCE, SERIES, X_OMEGA, X_P, X_Q, X_V
from .timeline import CONTROL, SAMPLE, FlightResult, StepsAhead, event_schedule, fly
from .wind import WindField

_N_OUT = PLANT_OUTPUTS.size
_WIND = slice(PLANT_SIDE["wind"].start, PLANT_SIDE["rho"].stop)  # [wind, rho]: what plant_side_into writes
_NO_FORCE = np.zeros(3)
_REF_SLICES = tuple(REFERENCE.slices.values())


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
        self._out, self._wind_rho = self.y[:_N_OUT], self.y[_WIND]
        self._work = np.empty(RK4_WORK)

    def start(self) -> np.ndarray:
        self.plant.reset()
        self.wind.reset()
        w, rho = self.wind.sample(0.0, self.plant.p, self.plant.v)
        self.plant.outputs(np.zeros(6), w, rho, self._out)
        self._wind_rho[:3] = w
        self._wind_rho[3] = rho
        return self.y

    def advance(self, t0: float, t1: float, u: np.ndarray) -> np.ndarray:
        f_ext = _NO_FORCE if self.disturbance is None else _force(self.disturbance(t0))
        plant, wf = self.plant, self.wind
        for _ in range(2):  # a used-up block of turbulence normals: the next one, and again
            tb = wf.turbulence
            code = plant_side_into(t0, t1, u, plant.x, plant.consts, plant.max_step, f_ext, wf.state, tb.turb,
                                   tb.noise, wf.packed, self._work, self._wind_rho, self._out)
            if code != NEED_WIND_NOISE:
                break
            tb.refill()
        wf.check(code, t0, plant.x[X_P])
        return self.y


def _force(f) -> np.ndarray:
    f = np.asarray(f, dtype=float)
    if f.shape != (3,) or not np.all(np.isfinite(f)):
        raise ValueError(f"disturbance must give 3 finite components [N], got {f.tolist()}")
    return f


class CoreControl:
    """The control side in process: sensors, reference, controller (the core interface)."""

    def __init__(self, controller: Controller, reference: Reference, sensors: SensorParams) -> None:
        self.controller = controller
        self.reference = reference
        self.sensors = Sensors(sensors)
        # the compiled step takes a core controller and a core reference; anything with their
        # interfaces (a HIL client, a test's constant reference) is stepped through its methods
        self.core_reference = isinstance(reference, Reference)
        self.kind = (None if not self.core_reference else
                     "hc" if isinstance(controller, HierarchicalController) else
                     "fc" if isinstance(controller, FlatnessController) else None)
        self.m = np.empty(MEASUREMENT.size)
        self.r = np.empty(REFERENCE.size)
        self.u = np.empty(6)
        self._f_delta = np.empty(3)
        self._work = np.empty(REF_WORK)
        self._meas = measurement_of(self.m)  # views, rewritten in place
        self._ref = ref_sample_of(self.r)
        # a controller that can be handed a step's inputs ahead (``submit(t, meas, ref)``, later
        # ``collect(t) -> u``, e.g. a HIL client) gets them as soon as the timeline knows the sample
        # (at t_k - t_f): it works while the plant is integrated up to t_k
        self.pipelined = self.kind is None and self.core_reference and StepsAhead.accepts(controller)
        if self.pipelined:
            self.sampled = self._sampled
        self._ahead = StepsAhead(controller)

    def start(self) -> None:
        self.sensors.reset()
        self.controller.reset()
        self._ahead.clear()
        # the arrays the compiled step takes (a reset may give the controller new ones)
        if self.core_reference:
            self.ref_args = self.reference.kernel_args()
        if self.kind is not None:
            self.ctrl_args = self.controller.kernel_args()

    def _measure_and_reference(self, t: float, sample: np.ndarray) -> None:
        """The measurement and a core reference into ``m`` and ``r``, in one compiled call."""
        s = self.sensors
        for _ in range(2):  # a used-up block of sensor noise (nothing changed): the next one, and again
            if measure_and_reference_into(t, sample, s.noise, s.k, s.params.enabled, *self.ref_args,
                                          self.m, self.r, self._work) != NEED_SENSOR_NOISE:
                break
            s.refill()

    def _sampled(self, k: int, t: float, sample: np.ndarray) -> None:
        """The timeline's announcement of step k's sample (every k in order, before its ``step``):
        the step's measurement and reference, handed to the controller now and kept for ``step``.
        The sensors draw their noise in the order of k, as when measured at t_k: the same results."""
        self._measure_and_reference(t, sample)
        self._ahead.submit(t, (self._meas, self._ref), self.m, self.r)

    def step(self, t: float, sample: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.pipelined:
            return self._ahead.collect(t)
        if self.kind is None:  # a controller stepped through its method (a HIL client, a test's)
            if self.core_reference:  # measurement and reference in one compiled call, as views
                self._measure_and_reference(t, sample)
                ref = self._ref
            else:
                self.sensors.measure_into(sample[X_P], sample[X_V], sample[X_Q], sample[X_OMEGA], self.m)
                ref = self.reference.sample(t)
                for sl, value in zip(_REF_SLICES, ref):
                    self.r[sl] = value
            return np.asarray(self.controller.step(t, self._meas, ref), dtype=float), self.m, self.r
        s = self.sensors
        for _ in range(2):  # a used-up block of sensor noise: the next one, and again
            if self.kind == "hc":
                code = control_side_hc_into(t, sample, s.noise, s.k, s.params.enabled, *self.ref_args,
                                            *self.ctrl_args, self.m, self.r, self.u, self._f_delta, self._work)
            else:
                code = control_side_fc_into(t, sample, s.noise, s.k, s.params.enabled, *self.ref_args,
                                            *self.ctrl_args, self.m, self.r, self.u, self._work)
            if code != NEED_SENSOR_NOISE:
                break
            s.refill()
        return self.u, self.m, self.r


def simulate(controller: Controller, reference: Reference, vehicle: VehicleParams | None = None,
             wind: WindParams | None = None, sensors: SensorParams | None = None,
             timing: TimingParams | None = None, kpi: KpiParams | None = None,
             x0: np.ndarray | None = None, record: bool = True,
             disturbance: Callable[[float], np.ndarray] | None = None,
             progress: Callable[[float], None] | None = None, compiled: bool | None = None) -> FlightResult:
    """Fly one run in process; stops early when the run diverges (docs/design.md §8).

    ``disturbance(t)`` is an optional external world force [N], held over each plant interval;
    ``progress(fraction)`` is called once per simulated second. ``compiled``: the whole flight as
    one compiled call (the default where it can: a core controller, no callbacks), or on the
    timeline's driver (False); the results are the same bit for bit.
    """
    vehicle = vehicle or VehicleParams()
    timing = timing or TimingParams()
    kpi = kpi or KpiParams()
    plant = CorePlant(vehicle, wind or WindParams(), timing.max_step, x0, disturbance)
    control = CoreControl(controller, reference, sensors or SensorParams())
    can = control.kind is not None and disturbance is None and progress is None
    if compiled and not can:
        raise ValueError("a compiled flight flies the core controllers (make_controller: fc, hc, hcplus) without "
                         "disturbance or progress callbacks; use compiled=False for this one")
    if can if compiled is None else compiled:
        from .compiled_flight import fly_compiled
        return fly_compiled(plant, control, timing.rate, timing.delay, timing.duration, vehicle.spin_max,
                            kpi, record)
    return fly(plant, control, timing.rate, timing.delay, timing.duration, vehicle.spin_max, kpi, record,
               progress)


def simulate_compiled(controller, reference, vehicle=None, wind=None, sensors=None, timing=None, kpi=None,
                      x0=None, record: bool = True) -> FlightResult:
    """``loop.simulate(..., compiled=True)``: a core FC, HC or HC+ controller in one compiled call."""
    from .controllers.fc import FlatnessController
    from .controllers.hc import HierarchicalController
    if not isinstance(controller, (FlatnessController, HierarchicalController)):
        raise TypeError(f"simulate_compiled flies the core controllers (make_controller: fc, hc, hcplus), "
                        f"not {type(controller).__name__}; use loop.simulate for other controllers")
    return simulate(controller, reference, vehicle, wind, sensors, timing, kpi, x0, record, compiled=True)


SERIES_COLUMNS = {s.name: (s.unit, s.size) for s in SERIES}
"""Recorded columns (name -> (unit, size)), from :data:`tedhr_fmu.signals.SERIES`."""

__all__ = ["simulate", "simulate_compiled", "CorePlant", "CoreControl", "event_schedule", "FlightResult", "SERIES_COLUMNS",
           "SAMPLE", "CONTROL"]
