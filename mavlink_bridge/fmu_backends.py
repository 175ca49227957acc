"""The FMU backend: the plant, wind and sensors FMUs as the world, the controller FMU as flight software.

Same interface as the in-process backend (:mod:`.backends`), driven through fmpy with the
orchestrator's FMU wrapper (:class:`tedhr_fmu.orchestrator.host.fmu.Fmu`). Timing as in the orchestrator,
by the same rule (:mod:`tedhr_fmu.schedule`): the wind FMU is stepped to the start of each world step
with the current p, v, then the plant over the step with u, wind and rho held (the master's plant
stages); the sensors FMU from its previous measurement to the control instant
(:func:`~tedhr_fmu.schedule.sensors_exchange`), the controller FMU over the control period from the
instant (:func:`~tedhr_fmu.schedule.controller_exchange`). Changing the wind or the controller restarts that
FMU (fmi2Reset, new parameters, start time = now): an FMU's parameters are fixed once
initialised, and the HC re-initialises its states from the current inputs (no force jump).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tedhr_fmu.orchestrator.host.fmu import Fmu
from tedhr_fmu.orchestrator.host.sides import FmuPlantSide
from tedhr_fmu.orchestrator.host.builds import ensure_fmus
from tedhr_fmu.controllers import NAMES
from tedhr_fmu.dynamics import pack_constants, saturate
from tedhr_fmu.params import FCGains, HCGains, SensorParams, VehicleParams, WindParams
from tedhr_fmu.references import RefSample
from tedhr_fmu.schedule import controller_exchange, sensors_exchange
from tedhr_fmu.sensors import Measurement, measurement_of
from tedhr_fmu.signals import CONTROLLER_INPUTS, INPUT, MEASUREMENT, STATE, WIND


class FmuWorld(FmuPlantSide):
    """The plant and wind FMUs as the master's plant side (the same stages), and the sensors FMU."""

    def __init__(self, vehicle: VehicleParams | None = None, wind: WindParams | None = None,
                 sensors: SensorParams | None = None, max_step: float = 0.005, fmu_dir: Path | None = None) -> None:
        from tedhr_fmu.fmus import ssp as sspmod
        d = ensure_fmus(fmu_dir)
        self.vehicle = vehicle or VehicleParams()
        self.wind_params = wind or WindParams()
        self.sensor_params = sensors or SensorParams(enabled=False)
        self.max_step = max_step
        self._consts = pack_constants(self.vehicle)
        self.plant = Fmu(d / "TedhrPlant.fmu", "bridge-plant")
        self.wind = Fmu(d / "TedhrWind.fmu", "bridge-wind")
        self.sens = Fmu(d / "TedhrSensors.fmu", "bridge-sensors")
        super().__init__(self.plant, self.wind, sspmod.Wiring.of(sspmod.system_structure("hc", d)), None)
        self._get_wind = self.wind.getter(WIND.scalars())
        self._x_sens = self.sens.exchanger(STATE.scalars(), MEASUREMENT.scalars())
        self.start()

    @property
    def x(self) -> np.ndarray:
        return self.y[:STATE.size]

    def start(self) -> np.ndarray:
        self.plant.start({**self.vehicle.to_dict(), "max_step": self.max_step}, 0.0)
        self.wind.start(self.wind_params.to_dict(), 0.0)
        self.sens.start(self.sensor_params.to_dict(), 0.0)
        self.t_meas: float | None = None  # the sensors' last measurement instant (none yet: at their start, 0)
        return super().start()

    def measure(self, t: float, sample: np.ndarray) -> Measurement:
        """The sensors FMU's measurement of ``sample`` at the control instant t: stepped from its last
        instant to t (a step run again at the same t: a step of 0)."""
        started = self.t_meas is not None
        t_s, h_s = sensors_exchange(started, self.t_meas if started else 0.0, t)
        m = self._x_sens(t_s, h_s, sample)
        self.t_meas = t
        return measurement_of(m)

    def set_wind(self, wind: WindParams) -> None:
        """Restart the wind FMU with new parameters at the time it has reached; on failure it is
        started again with the previous ones (never left uninitialised) and the error is raised."""
        try:
            self.wind.start(wind.to_dict(), self.t_wind)
        except Exception:
            self.wind.start(self.wind_params.to_dict(), self.t_wind)
            raise
        self.wind_params = wind
        self.links[1].aout[:] = self._get_wind()  # the interval stage reads the wind from its link

    def applied(self, u: np.ndarray) -> np.ndarray:
        return saturate(np.asarray(u, float), self._consts)

    def close(self) -> None:
        for f in (self.plant, self.wind, self.sens):
            f.close()


class FmuController:
    def __init__(self, name: str = "hc", vehicle: VehicleParams | None = None, fc_gains: FCGains | None = None,
                 hc_gains: HCGains | None = None, rate: float = 100.0, fmu_dir: Path | None = None) -> None:
        d = ensure_fmus(fmu_dir)
        self.vehicle = vehicle or VehicleParams()
        self.rate = float(rate)
        self._fmus = {"fc": Fmu(d / "TedhrFC.fmu", "bridge-fc"), "hc": Fmu(d / "TedhrHC.fmu", "bridge-hc")}
        self._io = {k: f.exchanger(CONTROLLER_INPUTS.scalars(), INPUT.scalars()) for k, f in self._fmus.items()}
        self.name = ""
        self.configure(name, fc_gains or FCGains(), hc_gains or HCGains())

    def configure(self, name: str, fc_gains: FCGains, hc_gains: HCGains) -> None:
        """Switch controller/gains (the FMU restarts at the current time). On failure the FMU is
        started again with the previous configuration -- never left uninitialised -- and the
        error is raised."""
        if name not in NAMES:
            raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}")
        previous = (self.name, getattr(self, "gains", None))
        self.name = name
        self.gains = fc_gains if name == "fc" else hc_gains.replace(rate_feedforward=(name == "hcplus"))
        self._t = getattr(self, "_t", 0.0)
        try:
            self._start(self._t)
        except Exception:
            if previous[1] is None:  # the first configuration: nothing to go back to
                raise
            self.name, self.gains = previous
            self._start(self._t)
            raise

    def _start(self, t: float) -> None:
        self._kind = "fc" if self.name == "fc" else "hc"
        self._fmus[self._kind].start({**self.vehicle.to_dict(), **self.gains.to_dict(), "rate": self.rate}, t)

    def reset(self) -> None:
        self._t = 0.0
        self._start(0.0)

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray:
        return self.step_vectors(t, np.concatenate(meas), np.concatenate(ref))

    def step_vectors(self, t: float, m: np.ndarray, r: np.ndarray) -> np.ndarray:
        """:meth:`step` of the measurement and reference as their vectors (signals.MEASUREMENT and
        REFERENCE: the controller FMU's inputs in their order), set without joining them."""
        t_c, h_c = controller_exchange(t, 1.0 / self.rate)
        u = self._io[self._kind](t_c, h_c, m, r)
        self._t = t_c + h_c
        return u

    def close(self) -> None:
        for f in self._fmus.values():
            f.close()
