"""The six TedHR FMU slaves (docs/design.md §9). Thin adapters: core objects do all the work.

Each doStep is one compiled call of the core on the slave's flat buffer of Real inputs and outputs
(``_rbuf``: the inputs, then the outputs, in the :mod:`tedhr_fmu.signals` layouts, asserted by
``_check_packed``): ``dynamics.plant_io_step``, ``wind.wind_io_step``, ``references.reference_io_step``,
``sensors.sensors_io_step``, ``controllers.hc.hc_io_step`` / ``fc.fc_io_step``, on the arrays the core
objects keep (their state, noise blocks, constants): the same kernels as the objects' methods, so the
same values bit for bit, with no argument conversion or allocation per step. Python is left only for
what is rare: refilling a used-up noise block, raising an error, the controllers' hold.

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
from tedhr_fmu.params import FCGains, HCGains, SensorParams, TimingParams, VehicleParams, WindParams
from tedhr_fmu.references import REF_WORK, SCHEDULES, CircleWithTakeoff, RefSample, make_reference, reference_io_step
from tedhr_fmu.sensors import MEASUREMENT_OUTPUTS, sensors_io_step
from tedhr_fmu.wind import WIND_NEED_NOISE, WIND_OK, wind_io_step
from tedhr_fmu.signals import CONTROLLER_INPUTS, INPUT, MEASUREMENT, PLANT_OUTPUTS, REFERENCE, STATE, WIND, Layout

from pythonfmu.enums import Fmi2Status

from ._base import TedhrSlave
from .entry_points import entry_point
from .errors import FmuError
from .start_values import field_defaults

Q_IDENTITY = (1.0, 0.0, 0.0, 0.0)
SCENARIOS = ("steps", "ramps", "level")
"""TedhrReference ``scenario`` numbers: 0 steps (scenarios A, B), 1 ramps (C), 2 level."""
assert set(SCENARIOS) == set(SCHEDULES)

_TIMING = field_defaults(TimingParams)
_X0_PARTS = {"p_start": (0.0, 0.0, 0.0), "v_start": (0.0, 0.0, 0.0), "q_start": Q_IDENTITY,
             "omega_start": (0.0, 0.0, 0.0)}
"""The core's default start (dynamics.initial_state()): parked at the origin, level, at rest."""
_WIND_IN = Layout(*STATE.signals[:2])
"""The wind FMU's inputs: the vehicle's position and velocity."""
RATE_TOL = 1e-6
"""How far a controller's communication step may be from 1/rate (relative) before it says so, once."""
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

    REQUIRES = ("numpy",)
    NATIVE, NATIVE_LAYOUT = "plant", "vvsvvv"

    def _native_args(self) -> tuple:
        p = self._plant
        return p.x, self._rbuf, p.max_step, p.consts, self._no_force, self._work

    def _native_extra(self) -> tuple[float, ...]:
        return (float(MAX_SUBSTEPS),)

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
        from tedhr_fmu.dynamics import RK4_WORK, Plant, initial_state, plant_io_step
        try:
            x0 = initial_state(*(self.param(n) for n in ("p_start", "v_start", "q_start", "omega_start")))
        except ValueError as e:
            raise FmuError(f"parameters p_start, v_start, q_start, omega_start: {e}") from None
        from tedhr_fmu.params import ParameterError
        try:  # the core's bound on max_step (1e-9 would hang, 1e-300 silently become one step)
            max_step = self.params_of(TimingParams).max_step  # the plant holds max_step of TimingParams
        except ParameterError as e:
            raise FmuError(f"parameter {e}") from None
        self._core["plant"] = self._plant = Plant(self.params_of(VehicleParams), max_step, x0)
        self._work, self._no_force = np.empty(RK4_WORK), np.zeros(3)
        p = self._plant
        self._io_step = entry_point(plant_io_step, p.x, self._rbuf, 0.01, p.max_step, p.consts, self._no_force, self._work)

    def _indexed(self) -> None:
        self._check_packed(INPUT + WIND, PLANT_OUTPUTS)  # the layout dynamics.plant_io_step reads

    def _step_outputs(self, t: float, h: float) -> bool:
        plant = self._plant
        n = h / plant.max_step
        if n > MAX_SUBSTEPS:
            raise FmuError(f"communication step {h!r} s would take {math.ceil(n)} RK4 steps of max_step = "
                           f"{plant.max_step} s; at most {MAX_SUBSTEPS} per fmi2DoStep: use shorter "
                           "communication steps")
        # u and wind finite, rho >= 0: every input value was checked when it was set (_set_input);
        # the state advances in place, then the outputs at t + h: one compiled call
        finite = self._io_step(plant.x, self._rbuf, h, plant.max_step, plant.consts, self._no_force, self._work)
        self.time = t + h
        return finite

    def _update_outputs(self) -> None:
        i = self._in
        self._plant.outputs(i["u"], i["wind"], float(i["rho"][0]), self._out_block)

    def _core_state(self) -> dict:
        return {"plant": self._plant.x.copy()}  # the integrator state; the rest is parameters

    def _set_core_state(self, states: dict) -> None:
        self._plant.x = np.array(states["plant"], dtype=float)

    _INPUT_MINIMA = {"rho": (0.0, "allowed a density >= 0 [kg/m3]")}


class TedhrWind(TedhrSlave):
    """MIL-F-8785C shear, Dryden turbulence, 1 - cos gust and the 1976 density."""

    description = ("TedHR wind environment: MIL-F-8785C log-law shear, seeded Dryden turbulence, 1-cos gust "
                   "(world ENU) and the U.S. Standard Atmosphere 1976 density at the vehicle position. "
                   "Outputs after doStep(t, h) are the values at t + h for the input position/velocity.")

    REQUIRES = ("numpy",)
    NATIVE, NATIVE_LAYOUT = "wind", "vvmvvv"

    def _native_args(self) -> tuple:
        w = self._wind
        return w.state, w.turbulence.turb, w.turbulence.noise, w.packed, self._rbuf, self._scratch

    def _define(self) -> None:
        self.add_parameters_from(WindParams)
        _declare(self.add_input, _WIND_IN)  # p, v
        _declare(self.add_output, WIND)  # in the order _sample writes

    def _build(self) -> None:
        from tedhr_fmu.wind import WindField
        self._core["wind"] = self._wind = WindField(self.params_of(WindParams))
        self._scratch = np.empty(WIND.size)
        w = self._wind
        self._io_step = entry_point(wind_io_step, w.state, w.turbulence.turb, w.turbulence.noise, w.packed, 0.0,
                               self._rbuf, self._scratch)
        self._sample(self.time)

    def _indexed(self) -> None:
        self._check_packed(_WIND_IN, WIND)  # the layout wind.wind_io_step reads and writes

    def _sample(self, t: float) -> bool:
        """The outputs at t (one compiled call); True when they are finite."""
        w = self._wind
        tb = w.turbulence
        code = self._io_step(w.state, tb.turb, tb.noise, w.packed, t, self._rbuf, self._scratch)
        if code == WIND_NEED_NOISE:  # the block of normals is used up: the next one, as WindField.sample draws it
            tb.refill()
            code = self._io_step(w.state, tb.turb, tb.noise, w.packed, t, self._rbuf, self._scratch)
        if code > WIND_OK:
            w.check(code, t, self._in["p"])  # raises the core's error (backwards in time, altitude)
        return code == WIND_OK

    def _step_outputs(self, t: float, h: float) -> bool:
        finite = self._sample(t + h)
        self.time = t + h
        return finite


class TedhrReference(TedhrSlave):
    """Take-off + circle position reference and the scenario's attitude schedule, all derivatives."""

    description = ("TedHR scenario reference: C3 take-off then circle (position and its derivatives up to "
                   "jerk) and the attitude schedule (scenario 0 steps: A/B, 1 ramps: C, 2 level), with the "
                   "Euler-angle derivatives, q_r and the body-rate reference, at the communication time.")

    REQUIRES = ("numpy",)
    NATIVE, NATIVE_LAYOUT = "reference", "vmvmmvv"

    def _native_args(self) -> tuple:
        return (*self._kernel_args, self._out_block, self._work)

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
        self._kernel_args, self._work = self._core["ref"].kernel_args(), np.empty(REF_WORK)
        self._io_step = entry_point(reference_io_step, 0.0, *self._kernel_args, self._out_block, self._work)

    def _indexed(self) -> None:
        self._check_packed(Layout(), REFERENCE)

    def _update_outputs(self) -> bool:
        """The sample at self.time, in RefSample's field order, in one compiled call; True when finite."""
        return self._io_step(self.time, *self._kernel_args, self._out_block, self._work)

    def _step_outputs(self, t: float, h: float) -> bool:
        self.time = t + h  # stateless: the outputs are the sample at t + h
        return self._update_outputs()


class TedhrSensors(TedhrSlave):
    """Additive seeded Gaussian noise on the true state (paper, Table sim_params)."""

    description = ("TedHR feedback sensors: adds seeded zero-mean Gaussian noise (paper's variances) to the "
                   "true position, Euler angles, velocity and body rate; q_m is the quaternion of euler_m. "
                   "One draw per doStep; enabled = false passes the state through.")

    REQUIRES = ("numpy",)
    NATIVE, NATIVE_LAYOUT = "sensors", "vmis"

    def _native_args(self) -> tuple:
        return self._rbuf, self._sensors.noise, self._sensors.k, self._noisy

    def _define(self) -> None:
        self.add_parameters_from(SensorParams)
        _declare(self.add_input, STATE, q=Q_IDENTITY)
        _declare(self.add_output, MEASUREMENT)
        assert MEASUREMENT.names == MEASUREMENT_OUTPUTS  # the order measure_into writes

    def _build(self) -> None:
        from tedhr_fmu.sensors import Sensors
        self._core["sensors"] = self._sensors = Sensors(self.params_of(SensorParams))
        self._noisy = bool(self._sensors.params.enabled)
        self._io_step = entry_point(sensors_io_step, self._rbuf, self._sensors.noise, self._sensors.k, self._noisy)
        i = self._in
        self._sensors.measure_into(i["p"], i["v"], i["q"], i["omega"], self._out_block, draw=False)

    def _indexed(self) -> None:
        self._check_packed(STATE, MEASUREMENT)  # the layout sensors.sensors_io_step reads and writes

    def _step_outputs(self, t: float, h: float) -> bool:
        sens = self._sensors  # the measurement of the inputs, in the core's order, in one compiled call
        code = self._io_step(self._rbuf, sens.noise, sens.k, self._noisy)
        if code == 1:  # the noise block is used up: the next one, as Sensors.measure_into draws it
            sens.refill()
            code = self._io_step(self._rbuf, sens.noise, sens.k, self._noisy)
        self.time = t + h
        return code == 0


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
        vehicle = self.params_of(VehicleParams)
        gains = self.params_of(self.GAINS)
        self._core["ctrl"] = self._ctrl = make_controller(self._controller_name(), vehicle, gains, self.param("rate"))
        self._out["u"][:] = 0.0
        self._u_valid = self._holding = False
        self._h_checked = math.nan  # the communication step last checked against 1/rate (none yet)
        self._u_new = np.empty(INPUT.size)  # the controller's u, copied to the output when finite
        from tedhr_fmu.controllers.base import IO_HOLD, IO_OK
        self._io_ok, self._io_hold = IO_OK, IO_HOLD  # the return codes of the compiled step
        self._kernel()

    def _kernel(self) -> None:
        """``self._io_step(io, *self._args)``: the controller's compiled doStep on the flat buffer
        (controllers.hc.hc_io_step / fc.fc_io_step) with its kernel arrays, which set_state replaces."""
        raise NotImplementedError

    def _indexed(self) -> None:
        self._check_packed(CONTROLLER_INPUTS, INPUT)  # the layout of the controllers' *_io_step

    QUAT_TOL = 1e-3
    """A quaternion input whose norm is further than this from 1 is not an attitude (e.g. the zeros an
    SSP master such as fmpy's simulate_ssp feeds before the first exchange)."""

    def _step_outputs(self, t: float, h: float) -> bool:
        if h != self._h_checked:  # a master keeps one step: checked when it changes, not every doStep
            self._h_checked = h
            rate = self._ctrl.rate
            if h > 0 and abs(h * rate - 1.0) > RATE_TOL:
                self.warn_once("rate", f"communication step {h} s differs from 1/rate = {1.0 / rate} s: the "
                                       "controller's internal states advance by 1/rate per doStep")
        code = self._io_step(self._rbuf, *self._args)  # quaternion check, controller step, u: one compiled call
        if code == self._io_ok:
            self._holding = False
            self._u_valid = True  # u held in the output until the next doStep
        elif code == self._io_hold:
            if not self._holding:  # u is set and the message logged once per episode of bad inputs
                self._hold(t)
        else:  # IO_NOT_FINITE: the controller stepped, u left as it was
            raise self._u_not_finite(t)
        self.time = t + h
        return True  # u is finite: only a finite u is written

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

    def _native_args(self) -> tuple:
        return (self._rbuf, *self._args)

    def _native_extra(self) -> tuple[float, ...]:
        # the C step runs only while u is valid and no hold is on, and while the step is 1/rate within
        # RATE_TOL (a master's steps differ from it by rounding) or the warning of another step was given
        return (1.0 if self._u_valid and not self._holding else 0.0, float(self._ctrl.rate), RATE_TOL,
                1.0 if "rate" in self._warned else 0.0)

    def _u_not_finite(self, t: float) -> FmuError:
        """The error of a step whose u is not finite (the controller stepped, u left as it was)."""
        self._holding = False
        return FmuError(f"output u = {self._u_new.tolist()} is not finite at t = {t}")

    def _native_rest(self, code: int, t: float, h: float) -> bool:
        """REST: the controller's C step gave a u that is not finite: the Python step's error."""
        try:
            raise self._fail(self._u_not_finite(t))
        finally:
            self._native_bind()

    def _core_state(self) -> dict:
        return {"ctrl": self._ctrl.get_state(), "u_valid": self._u_valid, "holding": self._holding}

    def _set_core_state(self, states: dict) -> None:
        self._ctrl.set_state(states["ctrl"])
        self._kernel()  # set_state gives HC new state arrays
        self._u_valid, self._holding = bool(states["u_valid"]), bool(states["holding"])


class TedhrFC(_ControllerSlave):
    """Flatness-based controller FC (differential flatness + LQR)."""

    description = ("TedHR flatness-based controller FC: flatness feed-forward plus LQR feedback, inverted to "
                   "squared spin rates. Inputs: measured state (plant names) and reference (reference names).")
    GAINS = FCGains
    REQUIRES = ("numpy",)
    NATIVE, NATIVE_LAYOUT = "fc", "vmvvs"

    def _controller_name(self) -> str:
        return "fc"

    def _kernel(self) -> None:
        from tedhr_fmu.controllers.fc import fc_io_step
        K, consts = self._ctrl.kernel_args()
        self._args = (K, consts, self._u_new, self.QUAT_TOL)
        self._io_step = entry_point(fc_io_step, self._rbuf, *self._args)


class TedhrHC(_ControllerSlave):
    """Hierarchical controller HC; HC+ with ``rate_feedforward = true``."""

    description = ("TedHR hierarchical controller HC (rate_feedforward = false) or HC+ (true: reference body "
                   "rate feed-forward). Inputs: measured state (plant names) and reference (reference names).")
    GAINS = HCGains
    REQUIRES = ("numpy",)
    NATIVE, NATIVE_LAYOUT = "hc", "vvvvvvs"

    def _controller_name(self) -> str:
        return "hcplus" if self.param("rate_feedforward") else "hc"

    def _kernel(self) -> None:
        from tedhr_fmu.controllers.hc import hc_io_step
        state, gains, consts = self._ctrl.kernel_args()
        self._args = (state, gains, consts, self._ctrl.last_f_delta, self._u_new, self.QUAT_TOL)
        self._io_step = entry_point(hc_io_step, self._rbuf, *self._args)


SLAVES = (TedhrPlant, TedhrWind, TedhrReference, TedhrSensors, TedhrFC, TedhrHC)

__all__ = ["SLAVES", "SCENARIOS", "FmuError"] + [c.__name__ for c in SLAVES]
