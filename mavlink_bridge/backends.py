"""The backend seam: what the bridge runs as the simulated world and as the flight software.

The bridge talks only to these two small interfaces; the in-process implementations
below wrap the core (:mod:`tedhr_fmu`). An FMU implementation (the plant and wind FMUs of
``fmus/`` driven through fmpy, and the controller FMU) replaces them by providing the
same methods and registering a factory in :data:`BACKENDS` -- nothing else in the bridge
changes.

``WorldBackend`` (sitl mode only)
    the core timeline's plant side (:class:`tedhr_fmu.timeline.PlantSide`): ``start()`` and
    ``advance(t0, t1, u)`` integrate the world over [t0, t1] with u [Hz^2] held (the plant
    saturates), the wind sampled at t0, and return the outputs (:data:`tedhr_fmu.signals.PLANT_SIDE`);
    besides, ``x`` the true state [p, v, q, omega] (ENU/FLU); ``measure(t, sample)`` the
    vehicle's sensors on a true state, as the controller sees it; ``set_wind(WindParams)``;
    ``applied(u)`` the saturated input.

``ControllerBackend`` (both modes)
    ``reset()``; ``step(t, meas, ref) -> u`` (the core controller interface);
    ``configure(name, fc_gains, hc_gains)`` switches controller and/or gains, keeping the
    controller's internal state when the structure allows (HC <-> HC+ and gain changes).
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from tedhr_fmu.controllers import NAMES, make_controller
from tedhr_fmu.loop import CorePlant
from tedhr_fmu.params import FCGains, HCGains, SensorParams, VehicleParams, WindParams
from tedhr_fmu.references import RefSample
from tedhr_fmu.sensors import Measurement, Sensors
from tedhr_fmu.signals import X_OMEGA, X_P, X_Q, X_V
from tedhr_fmu.timeline import PlantSide
from tedhr_fmu.wind import WindField


class WorldBackend(PlantSide, Protocol):
    x: np.ndarray

    def measure(self, t: float, sample: np.ndarray) -> Measurement: ...

    def set_wind(self, wind: WindParams) -> None: ...

    def applied(self, u: np.ndarray) -> np.ndarray: ...


class ControllerBackend(Protocol):
    name: str
    rate: float

    def reset(self) -> None: ...

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray: ...

    def configure(self, name: str, fc_gains: FCGains, hc_gains: HCGains) -> None: ...


class InProcessWorld(CorePlant):
    """The core's plant side (Plant + WindField, wind sampled at the start of each interval) with
    the vehicle's sensors (optional noise)."""

    def __init__(self, vehicle: VehicleParams | None = None, wind: WindParams | None = None,
                 sensors: SensorParams | None = None, max_step: float = 0.005) -> None:
        self.vehicle = vehicle or VehicleParams()
        super().__init__(self.vehicle, wind or WindParams(), max_step)
        self.sensors = Sensors(sensors or SensorParams(enabled=False))

    @property
    def x(self) -> np.ndarray:
        return self.plant.x

    def start(self) -> np.ndarray:
        self.sensors.reset()
        return super().start()

    def measure(self, t: float, sample: np.ndarray) -> Measurement:
        return self.sensors.measure(sample[X_P], sample[X_V], sample[X_Q], sample[X_OMEGA])

    def set_wind(self, wind: WindParams) -> None:
        # a new field: shear/gust follow the new settings at once, turbulence restarts from rest
        # at the current time (its filters are sampled forward from there)
        t = self.wind.get_state()[1]
        self.wind = WindField(wind)
        self.wind.set_state((self.wind.turbulence.get_state(), t, np.zeros(3)))

    def applied(self, u: np.ndarray) -> np.ndarray:
        return self.plant.applied_input(u)


class InProcessController:
    """A core controller (``make_controller``) behind the backend interface."""

    def __init__(self, name: str = "hc", vehicle: VehicleParams | None = None,
                 fc_gains: FCGains | None = None, hc_gains: HCGains | None = None, rate: float = 100.0) -> None:
        self.vehicle = vehicle or VehicleParams()
        self.rate = float(rate)
        self.name = ""
        self.impl = None
        self.configure(name, fc_gains or FCGains(), hc_gains or HCGains())

    def configure(self, name: str, fc_gains: FCGains, hc_gains: HCGains) -> None:
        if name not in NAMES:
            raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}")
        gains = fc_gains if name == "fc" else hc_gains
        new = make_controller(name, self.vehicle, gains, self.rate)
        old = self.impl
        if old is not None and (name != "fc") == (self.name != "fc"):
            new.set_state(old.get_state())  # HC <-> HC+ and gain changes keep f_c, q_d
        self.impl, self.name = new, name

    @property
    def gains(self):
        return self.impl.gains

    def reset(self) -> None:
        self.impl.reset()

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray:
        return np.asarray(self.impl.step(t, meas, ref), dtype=float)


BACKENDS: dict[str, tuple[Callable[..., WorldBackend], Callable[..., ControllerBackend]]] = {
    "inprocess": (InProcessWorld, InProcessController),
}
"""Backend kind -> (world factory, controller factory). An FMU backend registers here."""


def make_backends(kind: str = "inprocess", **kw) -> tuple[WorldBackend, ControllerBackend]:
    if kind == "fmu" and kind not in BACKENDS:
        from .fmu_backends import FmuController, FmuWorld  # fmpy and the built FMUs, only when asked
        BACKENDS["fmu"] = (FmuWorld, FmuController)
    if kind not in BACKENDS:
        raise ValueError(f"unknown backend {kind!r}; available: {sorted(BACKENDS) + ['fmu']}")
    world_f, ctrl_f = BACKENDS[kind]
    world = world_f(vehicle=kw.get("vehicle"), wind=kw.get("wind"), sensors=kw.get("sensors"))
    ctrl = ctrl_f(kw.get("controller", "hc"), kw.get("vehicle"), kw.get("fc_gains"), kw.get("hc_gains"),
                  kw.get("rate", 100.0))
    return world, ctrl


__all__ = ["WorldBackend", "ControllerBackend", "InProcessWorld", "InProcessController", "BACKENDS",
           "make_backends"]
