"""Common base of the TedHR pythonfmu slaves: variable registration, error handling, FMU state.

A slave declares its parameters (read from the core's dataclasses, never re-typed), its
inputs and outputs; :meth:`TedhrSlave._build` turns the parameter values into core
objects (called once at instantiation with the defaults, so that every getter works at
any time, and again at exitInitializationMode with the values the importer set), and
:meth:`TedhrSlave._step_outputs` advances them in doStep and writes the outputs (for the TedHR slaves
one compiled call on the flat buffer, below). fmi2Reset of the FMUs' binary calls
:meth:`TedhrSlave._reset` on the same object instead of constructing a new one.

Errors. Every FMI entry point runs under :meth:`TedhrSlave._guard`: a bad value (an
out-of-range parameter, a non-finite input, an unknown scenario number, ...) is logged
with status ``fmi2Error`` and a message that names the variable, then raised as
:class:`FmuError`, so the FMI call fails instead of the slave running on. Inputs are
checked when they are set, parameters when the core objects are built. The FMUs' own
binary (:mod:`tedhr_fmu.fmus.native`) returns ``fmi2Error`` for it and the instance stays valid.

Fallback binary. pythonfmu 0.7.0's C wrapper (kept where ours cannot be compiled) turns
any Python exception into ``fmi2Fatal`` and, when it does, releases its references to the
slave instance, its class and its log queue although it keeps using them and releases them
again in fmi2FreeInstance/fmi2Reset: a double release that would free live objects and
crash the host. When running inside that wrapper
(it passes a ``logger`` keyword the builder does not) the slave therefore takes one extra
reference to each of the three before every exception it lets escape; the wrapper's extra
release consumes exactly that reference, so the instance stays usable (it can still be
terminated, reset or freed) and nothing is freed twice.

Value access. The Real inputs and outputs live in one flat float buffer (``self._in[name]`` and
``self._out[name]`` are views of it). ``get_real``/``set_real`` cache, per list of value
references, the positions in that buffer and move the whole list with one numpy fancy
index; a set takes that path only when every value is finite and within its input's
minimum (``_INPUT_MINIMA``), so every other call (a bad value, a parameter, an unknown
reference) runs pythonfmu's per-variable path with its checks, order and messages.
``tests/test_fmu_fast_paths.py`` holds the two paths to the same results. The FMUs' own binary
(:mod:`tedhr_fmu.fmus.native`) goes one step further: :meth:`TedhrSlave._native_table` gives it the
buffer's address and the same positions and minima, so fmi2GetReal/fmi2SetReal of Real
inputs and outputs never enter Python; the buffer is therefore one object for the slave's
lifetime (:meth:`_index_reals` reuses it, an FMU-state restore copies into it).

FMU state. ``fmi2GetFMUstate`` returns a data-only copy of everything that evolves (parameter
values, inputs, outputs, the time, the FMI phase, and each core object's evolving state: its
random generator, noise block, filter and integrator states, via the core's ``get_state``);
``fmi2SetFMUstate`` rebuilds the core objects from the parameters and sets those states, so a
continuation from a restored state is bit-identical. It serialises with :mod:`tedhr_fmu.fmus.fmu_state`
(a versioned struct header, a JSON tree and a float64 block), never with pickle: the bytes a host
passes to fmi2DeSerializeFMUstate are parsed as data and checked (size, version, GUID, model and
the tree's shape) before anything is restored; bad bytes give fmi2Error and a message.

Call sequence (FMI 2.0 co-simulation state machine): setupExperiment and enterInitializationMode
only once after instantiation (or fmi2Reset), exitInitializationMode only in initialisation mode,
doStep only after it and before fmi2Terminate, at the FMU's current time (a communication point
behind it, i.e. time going backwards, is refused unless a state was restored). Every call out of
order returns fmi2Error with a message naming the call and what to do. A step or initialisation
that would return a non-finite output fails (fmi2Error, naming the output) instead.
"""

from __future__ import annotations

import ctypes
import json
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pythonfmu import DefaultExperiment, Fmi2Slave
from pythonfmu.enums import Fmi2Status

import tedhr_fmu

from tedhr_fmu._checks import all_finite
from tedhr_fmu.params import TimingParams

from ._native import NativeStepMixin
from ._state import FmuStateMixin, _copy_tree
from ._variables import Variables
from .errors import FmuError
from .start_values import START_VALUES_FILE, START_VARIABLES, read_start_values

AUTHOR = "tedhr-fmu"
_INF = math.inf
LICENSE = "MIT"


def _balance_wrapper_release(obj: "TedhrSlave") -> None:
    """One extra reference to what pythonfmu's C wrapper releases on an exception (see module doc)."""
    incref = ctypes.pythonapi.Py_IncRef
    incref.argtypes = [ctypes.py_object]
    incref.restype = None
    for o in (obj, type(obj), obj.log_queue):
        incref(o)


_TIME_TOL = 1e-9
"""Relative slack of the doStep time check (a master's own sum of steps may differ by rounding)."""
_GUIDS: dict[str, str] = {}


def _manifest_guid(resources: str | None) -> str:
    """The GUID the build wrote into the FMU's manifest (``""`` outside an FMU or for older builds)."""
    if not resources:
        return ""
    if resources not in _GUIDS:
        from .stamp import MANIFEST
        try:
            _GUIDS[resources] = str(json.loads((Path(resources) / MANIFEST).read_text()).get("guid", ""))
        except (OSError, ValueError, AttributeError):
            _GUIDS[resources] = ""
    return _GUIDS[resources]


class TedhrSlave(Variables, FmuStateMixin, NativeStepMixin, Fmi2Slave):
    """Base of the TedHR slaves (abstract: subclasses define the variables and the core calls)."""

    author = AUTHOR
    license = LICENSE
    version = tedhr_fmu.__version__
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=TimingParams().duration,
                                           step_size=TimingParams().dt)
    _TIME_TOL = _TIME_TOL  # also the C step's (fmus/_native.py)
    REQUIRES: tuple[str, ...] = ("numpy",)
    """Third-party packages this slave imports (measured: tests/test_fmus.py); numba is optional."""

    def __init__(self, **kwargs):
        self._init_native()  # the C step's cells and table (fmus/_native.py), before anything sets the time
        # our binary (fmus/native) passes the host's fmuGUID: it must be the GUID this build wrote
        host_guid = kwargs.pop("guid", None)
        # declared_only: the variables and nothing built (what the check of a built FMU compares, without
        # building the core objects: FC's would compute an LQR gain)
        declared_only = kwargs.pop("declared_only", False)
        super().__init__(**kwargs)
        # pythonfmu's C wrapper passes a 'logger' keyword; ours (fmus/native), the builder and plain
        # Python do not. Only pythonfmu's needs the reference balancing of _fail.
        self._in_wrapper = "logger" in kwargs
        self._guid = _manifest_guid(self.resources)
        if host_guid is not None and self._guid and host_guid != self._guid:
            raise FmuError(f"fmi2Instantiate with fmuGUID {host_guid!r}, but this FMU's modelDescription.xml "
                           f"has guid {self._guid!r}: the model description and the binary are of different "
                           "builds; use the FMU as built by `tedhr build-fmus`")
        self._initialized = False
        self._phase = "instantiated"  # -> "init" -> "step" -> "terminated" (FMI 2.0 co-simulation)
        self._warned: set[str] = set()
        self.time = 0.0
        self._params: dict[str, Any] = {}
        self._param_kind: dict[str, type] = {}
        self._in: dict[str, np.ndarray] = {}
        self._out: dict[str, np.ndarray] = {}
        self._core: dict[str, Any] = {}
        self._real_slots: list[tuple[int, str, str, int | None, str]] = []
        self._start_values = read_start_values(self.resources)
        self._start_vars: dict[str, Any] = dict(self._start_values.get(START_VARIABLES, {}).get(type(self).__name__, {}))
        self._start_used: set[str] = set()
        self._define()
        unknown = sorted(set(self._start_vars) - self._start_used)
        if unknown:  # a misspelt or stale entry would otherwise be ignored without a word
            raise FmuError(f"{type(self).__name__}: {START_VALUES_FILE} gives start values for "
                           f"{', '.join(unknown)}, which are no parameters or inputs of this model")
        if declared_only:
            return
        self._index_reals()
        # what _reset puts back: the start values of the parameters, inputs (and zero outputs)
        self._start_params = _copy_tree(self._params)
        self._start_buf = self._rbuf.copy()
        self._build()
        self._update_outputs()
        self._native_bind()

    def _reset(self) -> None:
        """fmi2Reset on this object, as the FMUs' binary (fmus/native) calls it: the state right after
        construction (parameters, inputs and outputs at their start values, time 0, phase
        'instantiated', no warnings given, the core objects built anew from the default parameters),
        keeping what does not change: the variables, their descriptions and the flat buffer with its
        value table. Containers are refilled in place: the value table holds references to them."""
        for k, v in self._start_params.items():
            if isinstance(v, list):
                self._params[k][:] = v
            else:
                self._params[k] = v
        self._rbuf[:] = self._start_buf
        self.time = 0.0
        self._initialized = False
        self._phase = "instantiated"
        self._warned = set()
        self._build()
        self._update_outputs()
        self._native_bind()

    # ---------------------------------------------------------------- declarations
    def _define(self) -> None:
        raise NotImplementedError

    def _build(self) -> None:
        """Core objects from ``self._params`` into ``self._core``; raise on a bad value."""
        raise NotImplementedError

    def _step(self, t: float, h: float) -> None:
        raise NotImplementedError

    def _update_outputs(self) -> None:
        """Fill ``self._out`` from the core objects and the inputs."""

    def _step_outputs(self, t: float, h: float) -> bool:
        """doStep's work once the call is accepted: advance from t by h, set ``self.time = t + h``, write the
        outputs at t + h; True when every output is finite. This default is :meth:`_step`, then
        :meth:`_update_outputs`; the TedHR slaves override it with one compiled call of the core on the
        flat buffer (fmus/slaves.py), which must leave the same values, time and errors."""
        self._step(t, h)
        self.time = t + h
        self._update_outputs()
        return all_finite(self._out_block)

    def _check_packed(self, inputs, outputs) -> None:
        """Assert that the flat buffer holds the :class:`~tedhr_fmu.signals.Layout` ``inputs``, then
        ``outputs``, back to back in the layouts' order: the compiled steps index it by those offsets."""
        base = self._rbuf.ctypes.data
        for layout, arrays, at in ((inputs, self._in, 0), (outputs, self._out, inputs.size)):
            for sig in layout:
                a = arrays[sig.name]
                assert a.size == sig.size and a.ctypes.data - base == 8 * (at + layout[sig.name].start), sig.name
        assert self._rbuf.shape == (inputs.size + outputs.size,)

    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None, debug=None):
        """Queue a log message. FMI 2.0 log messages are printf formats: '%' is escaped as '%%'."""
        super().log(str(msg).replace("%", "%%"), status, category)

    def warn_once(self, key: str, msg: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.log(msg, Fmi2Status.warning)

    # ---------------------------------------------------------------- error handling
    def _fail(self, exc: BaseException) -> FmuError:
        msg = f"{type(self).__name__} '{self.instance_name}': {exc}"
        self.log(msg, Fmi2Status.error)
        if self._in_wrapper:
            _balance_wrapper_release(self)
        return FmuError(msg)

    def _guard(self, fn: Callable, *args):
        try:
            return fn(*args)
        except Exception as e:  # noqa: BLE001 - every failure becomes a logged, named FMI error
            raise self._fail(e) from None

    # ---------------------------------------------------------------- FMI entry points
    def _expect(self, call: str, *phases: str) -> None:
        """Refuse an FMI call out of the FMI 2.0 co-simulation call sequence."""
        if self._phase not in phases:
            now = {"instantiated": "right after fmi2Instantiate/fmi2Reset", "init": "in initialisation mode",
                   "step": "in step mode (after fmi2ExitInitializationMode)",
                   "terminated": "after fmi2Terminate"}[self._phase]
            hint = {"terminated": "; call fmi2Reset to start again"}.get(self._phase, "")
            raise FmuError(f"{call} called {now}; the FMI 2.0 call sequence is fmi2SetupExperiment, "
                           f"fmi2EnterInitializationMode, fmi2ExitInitializationMode, fmi2DoStep..., "
                           f"fmi2Terminate{hint}")

    def _check_outputs(self, when: str) -> None:
        """No output that is not finite leaves the FMU with fmi2OK (e.g. a start velocity of 1e308)."""
        if not all_finite(self._out_block):  # jitted: a numpy reduction per step costs more
            for name, arr in self._out.items():
                bad = np.flatnonzero(~np.isfinite(arr))
                if bad.size:
                    vname = name if arr.size == 1 else f"{name}[{bad[0] + 1}]"
                    raise FmuError(f"output {vname} = {float(arr[bad[0]])!r} is not finite {when}: a parameter "
                                   "or input is outside the range this model can represent")

    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        def run():
            self._expect("fmi2SetupExperiment", "instantiated")
            if not math.isfinite(start_time):
                raise FmuError(f"start time {start_time!r} is not finite")
            self.time = float(start_time)
        self._guard(run)

    def enter_initialization_mode(self):
        def run():
            self._expect("fmi2EnterInitializationMode", "instantiated")
            self._phase = "init"
        self._guard(run)

    def exit_initialization_mode(self):
        def run():
            self._expect("fmi2ExitInitializationMode", "init")
            self._build()
            self._initialized = True
            self._update_outputs()
            self._check_outputs("after initialisation")
            self._phase = "step"
        try:
            self._guard(run)
        finally:
            self._native_bind()

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:  # what _guard does, without a closure per call
            t, h = float(current_time), float(step_size)
            if not (0.0 <= h < _INF and -_INF < t < _INF):  # finite t, finite h >= 0 (no NaN)
                raise FmuError(f"communication step size {step_size!r} at t = {current_time!r}; "
                               "allowed a finite step >= 0 [s]")
        except Exception as e:  # noqa: BLE001 - every failure becomes a logged, named FMI error
            raise self._fail(e) from None
        return self._advance(t, h)

    def _advance(self, t: float, h: float) -> bool:
        """doStep with a finite t and a finite h >= 0 (floats), checked by :meth:`do_step` or, before
        it calls this directly, by the FMUs' binary (fmus/native)."""
        try:
            if self._phase != "step":
                if self._phase == "terminated":
                    raise FmuError("fmi2DoStep after fmi2Terminate; call fmi2Reset to start again")
                raise FmuError("fmi2DoStep before fmi2ExitInitializationMode")
            if t < self.time and self.time - t > _TIME_TOL * max(1.0, abs(self.time)):  # rounding passes
                raise FmuError(f"fmi2DoStep at t = {t!r}, behind the FMU's time {self.time!r}: time cannot go "
                               "backwards (restore an earlier state with fmi2SetFMUstate first)")
            if not self._step_outputs(t, h):  # the message is made only when needed: this runs every step
                self._check_outputs(f"at t = {self.time!r}")
            return True
        except Exception as e:  # noqa: BLE001 - every failure becomes a logged, named FMI error
            raise self._fail(e) from None
        finally:  # a step in Python may have given the slave new arrays (a noise refill) or flags
            if self._native_used:
                self._native_bind()

    def terminate(self):
        # accepted in every phase: hosts commonly terminate whatever they free, and ending a run that
        # never started harms nothing (only what follows it is refused, until fmi2Reset)
        self._phase = "terminated"

    def get_real(self, vrs):
        """Fast path: one fancy index of the flat buffer for a list of Real inputs/outputs;
        otherwise the per-variable table; anything neither covers (an unknown or non-Real
        reference) takes pythonfmu's general path, which reports it as before."""
        try:
            key = tuple(vrs)
            plan = self._get_plans.get(key, False)
            if plan is False:
                plan = self._get_plan(key)
            if plan is not None:
                return self._rbuf[plan].tolist()
            get = self._real_get.__getitem__
            return [float(c[k]) for c, k in map(get, key)]
        except Exception:  # noqa: BLE001 - the general path below raises the named error
            return self._guard(super().get_real, vrs)

    def get_integer(self, vrs):
        return self._guard(super().get_integer, vrs)

    def get_boolean(self, vrs):
        return self._guard(super().get_boolean, vrs)

    def get_string(self, vrs):
        return self._guard(super().get_string, vrs)

    def set_real(self, vrs, values):
        """Fast path for a list of Real inputs whose values are all finite and within their
        minima: one fancy assignment into the flat buffer. Every other call (a bad value,
        parameters, other types) takes the general per-variable path: same order, same
        checks (:meth:`_set_input`) and messages as without the fast path."""
        try:
            key = tuple(vrs)
            plan = self._set_plans.get(key, False)
            if plan is False:
                plan = self._set_plan(key)
            if plan is not None and len(values) == len(key):
                total = sum(values)
                if total - total == 0.0 and all(values[k] >= lo for k, lo in plan[1]):
                    self._rbuf[plan[0]] = values  # every value finite: a non-finite one makes the sum non-finite
                    return None
        except Exception:  # noqa: BLE001 - e.g. a value that is not a number: the general path reports it
            pass
        return self._guard(super().set_real, vrs, values)

    def set_integer(self, vrs, values):
        return self._guard(super().set_integer, vrs, values)

    def set_boolean(self, vrs, values):
        return self._guard(super().set_boolean, vrs, values)

    def set_string(self, vrs, values):
        return self._guard(super().set_string, vrs, values)

    # ---------------------------------------------------------------- FMU state
