"""The six TedHR FMU slaves (docs/design.md §9). Thin adapters: core objects do all the work.

Timing conventions (co-simulation, doStep(t, h) with any h >= 0):

- TedhrPlant: advances the core :class:`~tedhr_fmu.dynamics.Plant` from t to t + h with
  u, wind and rho held at the values set before the call; outputs are the state at t + h.
- TedhrWind: after doStep(t, h) the outputs are the wind and density at time t + h for the
  vehicle at the input position/velocity (the Dryden filters advance over [t, t + h]); at
  initialisation, the values at the start time. A Gauss-Seidel master that steps the plant
  first feeds the plant, over [t + h, t + 2h), the wind sampled at the start of that
  interval with the current state, as :mod:`tedhr_fmu.loop` does.
- TedhrReference: outputs are the core reference sampled at the communication time
  (the start time after initialisation, t + h after doStep(t, h)).
- TedhrSensors: doStep(t, h) measures the true state set as input (the state at t) with one
  noise draw; the outputs hold that measurement. At initialisation the outputs are the
  noiseless measurement of the start inputs (no draw).
- TedhrFC / TedhrHC: doStep(t, h) calls the core controller's ``step(t, meas, ref)`` once
  with the inputs at t; u is held until the next doStep. The controller's internal states
  advance by 1/rate per call, so the communication step should be 1/rate (a warning is
  logged once otherwise). Step the controller before the plant to reproduce the loop.
"""

from __future__ import annotations

import math

import numpy as np

# Only what every slave uses is imported here (numpy and numpy-only core modules): each slave
# imports the rest of the core where it builds its objects, so an FMU needs only the packages it
# uses (REQUIRES, measured in tests/test_fmus.py): TedhrReference does not import scipy or control.
from tedhr_fmu._checks import all_finite
from tedhr_fmu._jit import jit
from tedhr_fmu.params import FCGains, HCGains, SensorParams, TimingParams, VehicleParams, WindParams
from tedhr_fmu.references import SCHEDULES, CircleWithTakeoff, RefSample, make_reference
from tedhr_fmu.sensors import MEASUREMENT_OUTPUTS, Measurement
from tedhr_fmu.signals import CONTROLLER_INPUTS, INPUT, MEASUREMENT, PLANT_OUTPUTS, REFERENCE, STATE, WIND, Layout

from pythonfmu.enums import Fmi2Status

from ._base import FmuError, TedhrSlave, field_defaults

Q_IDENTITY = (1.0, 0.0, 0.0, 0.0)
SCENARIOS = ("steps", "ramps", "level")
"""TedhrReference ``scenario`` numbers: 0 steps (scenarios A, B), 1 ramps (C), 2 level."""
assert set(SCENARIOS) == set(SCHEDULES)

_TIMING = field_defaults(TimingParams)
_X0_PARTS = {"p_start": (0.0, 0.0, 0.0), "v_start": (0.0, 0.0, 0.0), "q_start": Q_IDENTITY,
             "omega_start": (0.0, 0.0, 0.0)}
"""The core's default start (dynamics.initial_state()): parked at the origin, level, at rest."""
MAX_SUBSTEPS = 200_000
"""Most RK4 steps one TedhrPlant doStep may take (1000 s at the default max_step of 5 ms): a
longer communication step is refused rather than left to run for minutes."""

def _declare(add, layout: Layout, **starts: tuple[float, ...]) -> None:
    """Declare the signals of ``layout`` in its order (:mod:`tedhr_fmu.signals`) with ``add``, a
    slave's add_input or add_output; ``starts``: start values of inputs by name."""
    for s in layout:
        if s.name in starts:
            add(s.name, s.size, s.description, start=starts[s.name])
        else:
            add(s.name, s.size, s.description)


class TedhrPlant(TedhrSlave):
    """Rigid-body TedHR with rotor saturation, aerodynamic force and ground contact."""

    description = ("TedHR star-shaped tilted hexarotor plant (eq:dyn): inputs squared spin rates u [Hz2], "
                   "wind [m/s] and air density; outputs the state, Euler angles, aerodynamic force and "
                   "the saturated input. World ENU, body FLU, q = [eta, eps1, eps2, eps3].")

    REQUIRES = ("numpy", "scipy")

    def _define(self) -> None:
        from tedhr_fmu.atmosphere import density
        self.add_parameters_from(VehicleParams)
        self.add_parameter("max_step", float(_TIMING["max_step"]),
                           "TimingParams.max_step: largest RK4 step of the plant [s]")
        for name, n, desc in (("p_start", 3, "initial position, world ENU [m]"),
                              ("v_start", 3, "initial velocity, world ENU [m/s]"),
                              ("q_start", 4, "initial attitude quaternion (normalised)"),
                              ("omega_start", 3, "initial body angular velocity [rad/s]")):
            self.add_parameter(name, tuple(float(x) for x in _X0_PARTS[name]), desc)
        _declare(self.add_input, INPUT + WIND, rho=(density(0.0),))
        _declare(self.add_output, PLANT_OUTPUTS)
        from tedhr_fmu import dynamics
        assert PLANT_OUTPUTS.names == dynamics.PLANT_OUTPUTS  # the order dynamics.plant_outputs writes

    def _build(self) -> None:
        from tedhr_fmu.dynamics import Plant, initial_state
        try:
            x0 = initial_state(*(self.param(n) for n in ("p_start", "v_start", "q_start", "omega_start")))
        except ValueError as e:
            raise FmuError(f"parameters p_start, v_start, q_start, omega_start: {e}") from None
        from tedhr_fmu.params import ParameterError
        try:  # the core's bound on max_step (1e-9 would hang, 1e-300 silently become one step)
            max_step = TimingParams(max_step=self.param("max_step")).max_step
        except ParameterError as e:
            raise FmuError(f"parameter {e}") from None
        self._core["plant"] = Plant(VehicleParams(**self.params_for(VehicleParams)), max_step, x0)

    def _step(self, t: float, h: float) -> None:
        plant = self._core["plant"]
        n = h / plant.max_step
        if n > MAX_SUBSTEPS:
            raise FmuError(f"communication step {h!r} s would take {math.ceil(n)} RK4 steps of max_step = "
                           f"{plant.max_step} s; at most {MAX_SUBSTEPS} per fmi2DoStep: use shorter "
                           "communication steps")
        # u and wind finite, rho >= 0: every input value was checked when it was set (_set_input)
        plant.advance_checked(h, self._in["u"], self._in["wind"], float(self._in["rho"][0]))

    def _update_outputs(self) -> None:
        i = self._in
        self._core["plant"].outputs(i["u"], i["wind"], float(i["rho"][0]), self._out_block)

    def _core_state(self) -> dict:
        return {"plant": self._core["plant"].x.copy()}  # the integrator state; the rest is parameters

    def _set_core_state(self, states: dict) -> None:
        self._core["plant"].x = np.array(states["plant"], dtype=float)

    _INPUT_MINIMA = {"rho": (0.0, "allowed a density >= 0 [kg/m3]")}


class TedhrWind(TedhrSlave):
    """MIL-F-8785C shear, Dryden turbulence, 1 - cos gust and the 1976 density."""

    description = ("TedHR wind environment: MIL-F-8785C log-law shear, seeded Dryden turbulence, 1-cos gust "
                   "(world ENU) and the U.S. Standard Atmosphere 1976 density at the vehicle position. "
                   "Outputs after doStep(t, h) are the values at t + h for the input position/velocity.")

    REQUIRES = ("numpy",)

    def _define(self) -> None:
        self.add_parameters_from(WindParams)
        _declare(self.add_input, Layout(*STATE.signals[:2]))  # p, v
        _declare(self.add_output, WIND)  # in the order _sample writes

    def _build(self) -> None:
        from tedhr_fmu.wind import WindField
        self._core["wind"] = WindField(WindParams(**self.params_for(WindParams)))
        self._sample(self.time)

    def _sample(self, t: float) -> None:
        w, rho = self._core["wind"].sample(t, self._in["p"], self._in["v"])
        out = self._out_block  # [wind, rho]
        out[0:3] = w
        out[3] = rho

    def _step(self, t: float, h: float) -> None:
        self._sample(t + h)


class TedhrReference(TedhrSlave):
    """Take-off + circle position reference and the scenario's attitude schedule, all derivatives."""

    description = ("TedHR scenario reference: C3 take-off then circle (position and its derivatives up to "
                   "jerk) and the attitude schedule (scenario 0 steps: A/B, 1 ramps: C, 2 level), with the "
                   "Euler-angle derivatives, q_r and the body-rate reference, at the communication time.")

    REQUIRES = ("numpy",)

    def _define(self) -> None:
        self.add_parameter("scenario", 0, "attitude schedule: 0 steps (scenarios A, B), 1 ramps (C), 2 level")
        self.add_parameters_from(CircleWithTakeoff)
        _declare(self.add_output, REFERENCE)
        assert [n.replace("_r", "", 1) for n in self._out] == list(RefSample._fields)  # _update_outputs relies on it

    def _build(self) -> None:
        k = self.param("scenario")
        if not 0 <= k < len(SCENARIOS):
            raise FmuError(f"parameter scenario = {k}; allowed 0 (steps), 1 (ramps) or 2 (level)")
        self._core["ref"] = make_reference(SCENARIOS[k], **self.params_for(CircleWithTakeoff))

    def _update_outputs(self) -> None:
        # the outputs were added in RefSample's field order, so the sample vector fills them in one go
        self._out_block[:] = self._core["ref"].sample_vector(self.time)

    def _step(self, t: float, h: float) -> None:
        pass  # stateless: outputs are sampled at self.time = t + h


class TedhrSensors(TedhrSlave):
    """Additive seeded Gaussian noise on the true state (paper, Table sim_params)."""

    description = ("TedHR feedback sensors: adds seeded zero-mean Gaussian noise (paper's variances) to the "
                   "true position, Euler angles, velocity and body rate; q_m is the quaternion of euler_m. "
                   "One draw per doStep; enabled = false passes the state through.")

    REQUIRES = ("numpy",)

    def _define(self) -> None:
        self.add_parameters_from(SensorParams)
        _declare(self.add_input, STATE, q=Q_IDENTITY)
        _declare(self.add_output, MEASUREMENT)
        assert MEASUREMENT.names == MEASUREMENT_OUTPUTS  # the order measure_into writes

    def _build(self) -> None:
        from tedhr_fmu.sensors import Sensors
        self._core["sensors"] = Sensors(SensorParams(**self.params_for(SensorParams)))
        i = self._in
        self._core["sensors"].measure_into(i["p"], i["v"], i["q"], i["omega"], self._out_block, draw=False)

    def _step(self, t: float, h: float) -> None:
        i = self._in  # the outputs are written here, in the core's order (asserted in _define)
        self._core["sensors"].measure_into(i["p"], i["v"], i["q"], i["omega"], self._out_block)


@jit
def _unit_quaternions(q: np.ndarray, q_r: np.ndarray, tol: float) -> bool:
    """Both of norm 1 within ``tol`` (one compiled call per control step: numpy's norm costs more)."""
    a = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    b = math.sqrt(q_r[0] * q_r[0] + q_r[1] * q_r[1] + q_r[2] * q_r[2] + q_r[3] * q_r[3])
    return abs(a - 1.0) <= tol and abs(b - 1.0) <= tol


class _ControllerSlave(TedhrSlave):
    """Common part of TedhrFC and TedhrHC: measured state and reference in, u out."""

    GAINS: type = FCGains

    def _define(self) -> None:
        self.add_parameters_from(VehicleParams)
        self.add_parameters_from(self.GAINS)
        self.add_parameter("rate", float(_TIMING["rate"]),
                           "TimingParams.rate: controller rate [Hz]; the communication step should be 1/rate")
        _declare(self.add_input, CONTROLLER_INPUTS, q=Q_IDENTITY, q_r=Q_IDENTITY)
        _declare(self.add_output, INPUT)

    def _controller_name(self) -> str:
        raise NotImplementedError

    def _build(self) -> None:
        from tedhr_fmu.controllers import make_controller
        vehicle = VehicleParams(**self.params_for(VehicleParams))
        gains = self.GAINS(**self.params_for(self.GAINS))
        self._core["ctrl"] = make_controller(self._controller_name(), vehicle, gains, self.param("rate"))
        self._out["u"][:] = 0.0
        self._u_valid = self._holding = False
        self._h_checked = math.nan  # the communication step last checked against 1/rate (none yet)

    def _indexed(self) -> None:
        # views of the inputs, made once per buffer: the controllers read them and keep none
        i = self._in
        self._meas = Measurement(p=i["p"], v=i["v"], euler=i["euler"], q=i["q"], omega=i["omega"])
        self._ref = RefSample(i["p_r"], i["v_r"], i["a_r"], i["j_r"], i["euler_r"], i["euler_r_dot"],
                              i["euler_r_ddot"], i["q_r"], i["omega_r"], i["omega_r_dot"])
        self._u_out = self._out["u"]

    QUAT_TOL = 1e-3
    """A quaternion input whose norm is further than this from 1 is not an attitude (e.g. the zeros an
    SSP master such as fmpy's simulate_ssp feeds before the first exchange)."""

    def _step(self, t: float, h: float) -> None:
        ctrl = self._core["ctrl"]
        if h != self._h_checked:  # a master keeps one step: checked when it changes, not every doStep
            self._h_checked = h
            if h > 0 and abs(h * ctrl.rate - 1.0) > 1e-6:
                self.warn_once("rate", f"communication step {h} s differs from 1/rate = {1.0 / ctrl.rate} s: the "
                                       "controller's internal states advance by 1/rate per doStep")
        if not _unit_quaternions(self._meas.q, self._ref.q, self.QUAT_TOL):
            if not self._holding:  # u is set and the message logged once per episode of bad inputs
                self._hold(t)
            return
        self._holding = False
        u = ctrl.step(t, self._meas, self._ref)
        if type(u) is not np.ndarray or u.dtype != np.float64:  # the core's controllers return float64 arrays
            u = np.asarray(u, dtype=float)
        if not all_finite(u):
            raise FmuError(f"output u = {u.tolist()} is not finite at t = {t}")
        self._u_out[:] = u  # held until the next doStep
        self._u_valid = True

    def _hold(self, t: float) -> None:
        """Inputs that are no attitude: keep a safe u (the last valid one, else the hover input) and
        say so; the controller is not stepped (its states wait) until the inputs are attitudes again."""
        self._holding = True
        if self._u_valid:
            what = "the last valid u"  # still in the output buffer
        else:
            from tedhr_fmu.geometry import hover_input
            self._out["u"][:] = hover_input(self._core["ctrl"].vehicle)
            what = "the hover input"
        norms = {name: float(np.linalg.norm(self._in[name])) for name in ("q", "q_r")}
        names = ", ".join(f"{n}[1..4] (norm {v:.3g})" for n, v in norms.items() if not abs(v - 1.0) <= self.QUAT_TOL)
        self.log(f"{type(self).__name__} '{self.instance_name}': at t = {t}, input {names} is not a unit "
                 f"quaternion; u holds {what} until it is (check the connections: an SSP master may feed "
                 "0.0 before the first exchange)", Fmi2Status.warning)

    def _core_state(self) -> dict:
        return {"ctrl": self._core["ctrl"].get_state(), "u_valid": self._u_valid, "holding": self._holding}

    def _set_core_state(self, states: dict) -> None:
        self._core["ctrl"].set_state(states["ctrl"])
        self._u_valid, self._holding = bool(states["u_valid"]), bool(states["holding"])


class TedhrFC(_ControllerSlave):
    """Flatness-based controller FC (differential flatness + LQR)."""

    description = ("TedHR flatness-based controller FC: flatness feed-forward plus LQR feedback, inverted to "
                   "squared spin rates. Inputs: measured state (plant names) and reference (reference names).")
    GAINS = FCGains
    REQUIRES = ("numpy", "scipy", "control")

    def _controller_name(self) -> str:
        return "fc"


class TedhrHC(_ControllerSlave):
    """Hierarchical controller HC; HC+ with ``rate_feedforward = true``."""

    description = ("TedHR hierarchical controller HC (rate_feedforward = false) or HC+ (true: reference body "
                   "rate feed-forward). Inputs: measured state (plant names) and reference (reference names).")
    GAINS = HCGains
    REQUIRES = ("numpy", "scipy")

    def _controller_name(self) -> str:
        return "hcplus" if self.param("rate_feedforward") else "hc"


SLAVES = (TedhrPlant, TedhrWind, TedhrReference, TedhrSensors, TedhrFC, TedhrHC)

__all__ = ["SLAVES", "SCENARIOS", "FmuError"] + [c.__name__ for c in SLAVES]
