"""The FMU backend: the plant, wind and sensors FMUs as the world, the controller FMU as flight software.

Same interface as the in-process backend (:mod:`.backends`), driven through fmpy with the
orchestrator's FMU wrapper (:class:`tedhr_fmu.orchestrator.master.Fmu`). Timing as in the orchestrator:
the wind FMU is stepped to the start of each world step with the current p, v, then the plant
over the step with u, wind and rho held. Changing the wind or the controller restarts that
FMU (fmi2Reset, new parameters, start time = now): an FMU's parameters are fixed once
initialised, and the HC re-initialises its states from the current inputs (no force jump).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tedhr_fmu.orchestrator.master import REF_OUTPUTS, REF_SIZES, Fmu, ensure_fmus, indexed, names
from tedhr_fmu.controllers import NAMES
from tedhr_fmu.dynamics import pack_constants, saturate
from tedhr_fmu.params import FCGains, HCGains, SensorParams, VehicleParams, WindParams
from tedhr_fmu.references import RefSample
from tedhr_fmu.sensors import Measurement

_STATE = indexed("p", 3) + indexed("v", 3) + indexed("q", 4) + indexed("omega", 3)
_REF = list(zip(REF_OUTPUTS, REF_SIZES))


class FmuWorld:
    def __init__(self, vehicle: VehicleParams | None = None, wind: WindParams | None = None,
                 sensors: SensorParams | None = None, max_step: float = 0.005, fmu_dir: Path | None = None) -> None:
        d = ensure_fmus(fmu_dir)
        self.vehicle = vehicle or VehicleParams()
        self.wind_params = wind or WindParams()
        self.sensor_params = sensors or SensorParams(enabled=False)
        self.max_step = max_step
        self._consts = pack_constants(self.vehicle)
        self.plant = Fmu(d / "TedhrPlant.fmu", "bridge-plant")
        self.wind = Fmu(d / "TedhrWind.fmu", "bridge-wind")
        self.sens = Fmu(d / "TedhrSensors.fmu", "bridge-sensors")
        wind_out = indexed("wind", 3) + ["rho"]
        self._get_x = self.plant.getter(_STATE)
        self._x_plant = self.plant.exchanger(indexed("u", 6) + wind_out, _STATE)
        self._get_wind = self.wind.getter(wind_out)
        self._x_wind = self.wind.exchanger(indexed("p", 3) + indexed("v", 3), wind_out)
        self._x_sens = self.sens.exchanger(_STATE, names([("p_m", 3), ("v_m", 3), ("q_m", 4), ("euler_m", 3),
                                                          ("omega_m", 3)]))
        self.reset()

    def reset(self) -> None:
        self.plant.start({**self.vehicle.to_dict(), "max_step": self.max_step}, 0.0)
        self.wind.start(self.wind_params.to_dict(), 0.0)
        self.sens.start(self.sensor_params.to_dict(), 0.0)
        self.x = self._get_x()
        self.t = self.t_wind = self.t_sens = 0.0
        self.wind_rho = self._get_wind()

    def advance(self, t: float, dt: float, u: np.ndarray) -> None:
        if dt <= 0.0:
            return
        if t > self.t_wind:
            self.wind_rho = self._x_wind(self.t_wind, t - self.t_wind, self.x[0:6])
            self.t_wind = t
        self.x = self._x_plant(t, dt, np.asarray(u, float), self.wind_rho)
        self.t = t + dt

    def measure(self) -> Measurement:
        h = max(self.t - self.t_sens, 0.0)
        m = self._x_sens(self.t_sens, h, self.x)
        self.t_sens += h
        return Measurement(m[0:3], m[3:6], m[6:10], m[10:13], m[13:16])

    def set_wind(self, wind: WindParams) -> None:
        """Restart the wind FMU with new parameters; on failure it is started again with the
        previous ones (never left uninitialised) and the error is raised."""
        try:
            self.wind.start(wind.to_dict(), self.t_wind)
        except Exception:
            self.wind.start(self.wind_params.to_dict(), self.t_wind)
            raise
        self.wind_params = wind
        self.wind_rho = self._get_wind()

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
        ins = names([("p", 3), ("v", 3), ("q", 4), ("euler", 3), ("omega", 3)] + _REF)
        self._io = {k: f.exchanger(ins, indexed("u", 6)) for k, f in self._fmus.items()}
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
        u = self._io[self._kind](t, 1.0 / self.rate, np.concatenate([meas.p, meas.v, meas.q, meas.euler, meas.omega,
                                                                      *ref]))
        self._t = t + 1.0 / self.rate
        return u

    def close(self) -> None:
        for f in self._fmus.values():
            f.close()
