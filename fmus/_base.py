"""Common base of the TedHR pythonfmu slaves: variable registration, error handling, FMU state.

A slave declares its parameters (read from the core's dataclasses, never re-typed), its
inputs and outputs; :meth:`TedhrSlave._build` turns the parameter values into core
objects (called once at instantiation with the defaults, so that every getter works at
any time, and again at exitInitializationMode with the values the importer set), and
:meth:`TedhrSlave._step` advances them in doStep.

Errors. Every FMI entry point runs under :meth:`TedhrSlave._guard`: a bad value (an
out-of-range parameter, a non-finite input, an unknown scenario number, ...) is logged
with status ``fmi2Error`` and a message that names the variable, then raised as
:class:`FmuError`, so the FMI call fails instead of the slave running on. Inputs are
checked when they are set, parameters when the core objects are built.

pythonfmu 0.7.0's C wrapper turns any Python exception into ``fmi2Fatal`` and, when it
does, releases its references to the slave instance, its class and its log queue although
it keeps using them and releases them again in fmi2FreeInstance/fmi2Reset: a double
release that would free live objects and crash the host. When running inside that wrapper
(it passes a ``logger`` keyword the builder does not) the slave therefore takes one extra
reference to each of the three before every exception it lets escape; the wrapper's extra
release consumes exactly that reference, so the instance stays usable (it can still be
terminated, reset or freed) and nothing is freed twice.

FMU state. ``fmi2GetFMUstate`` returns a deep copy of everything that evolves (parameter
values, inputs, outputs, the core objects with their random generators and integrator
states, the time); ``fmi2SetFMUstate`` restores it, so a continuation from a restored
state is bit-identical. The state serialises with :mod:`pickle`.
"""

from __future__ import annotations

import copy
import ctypes
import dataclasses
import inspect
import math
import pickle
import re
from typing import Any, Callable

import numpy as np
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Initial, Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real, String

import tedhr_fmu

from tedhr_fmu.params import TimingParams

from .units import indexed

AUTHOR = "tedhr-fmu"
LICENSE = "MIT"


class FmuError(Exception):
    """A bad parameter value, input value or call sequence; the message names the variable."""


def _balance_wrapper_release(obj: "TedhrSlave") -> None:
    """One extra reference to what pythonfmu's C wrapper releases on an exception (see module doc)."""
    incref = ctypes.pythonapi.Py_IncRef
    incref.argtypes = [ctypes.py_object]
    incref.restype = None
    for o in (obj, type(obj), obj.log_queue):
        incref(o)


_FIELD_COMMENT = re.compile(r"^\s+(\w+)\s*:[^=#]+=[^#]*#\s*(.+?)\s*$")


def field_descriptions(cls: type) -> dict[str, str]:
    """Descriptions of a params dataclass's fields, from the comments after them in the core source."""
    out: dict[str, str] = {}
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return out
    for line in lines:
        m = _FIELD_COMMENT.match(line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def field_defaults(cls: type) -> dict[str, Any]:
    """The core's defaults of a params dataclass, by field name."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            out[f.name] = f.default_factory()  # type: ignore[misc]
    return out


class TedhrSlave(Fmi2Slave):
    """Base of the TedHR slaves (abstract: subclasses define the variables and the core calls)."""

    author = AUTHOR
    license = LICENSE
    version = tedhr_fmu.__version__
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=TimingParams().duration,
                                           step_size=TimingParams().dt)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu's C wrapper passes a 'logger' keyword; the builder and plain Python do not.
        self._in_wrapper = "logger" in kwargs
        self._initialized = False
        self._warned: set[str] = set()
        self.time = 0.0
        self._params: dict[str, Any] = {}
        self._param_kind: dict[str, type] = {}
        self._in: dict[str, np.ndarray] = {}
        self._out: dict[str, np.ndarray] = {}
        self._core: dict[str, Any] = {}
        self._define()
        self._build()
        self._update_outputs()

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

    def add_parameter(self, name: str, value: Any, description: str) -> None:
        """A parameter (fixed); a tuple value becomes Real ``name[1..n]``."""
        kw = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                  initial=Fmi2Initial.exact, description=description)
        if isinstance(value, tuple):
            self._params[name] = [float(x) for x in value]
            self._param_kind[name] = tuple
            for i, vname in enumerate(indexed(name, len(value))):
                self.register_variable(Real(
                    vname, getter=lambda n=name, i=i: self._params[n][i],
                    setter=lambda v, n=name, i=i: self._set_param(n, v, i), **kw))
            return
        kind: Callable
        if isinstance(value, bool):
            kind, cls = bool, Boolean
        elif isinstance(value, int):
            kind, cls = int, Integer
        elif isinstance(value, float):
            kind, cls = float, Real
        elif isinstance(value, str):
            kind, cls = str, String
        else:
            raise TypeError(f"parameter {name}: unsupported type {type(value).__name__}")
        self._params[name] = kind(value)
        self._param_kind[name] = kind
        self.register_variable(cls(name, getter=lambda n=name: self._params[n],
                                   setter=lambda v, n=name: self._set_param(n, v), **kw))

    def add_parameters_from(self, cls: type, skip: tuple[str, ...] = (), only: tuple[str, ...] | None = None,
                            defaults: dict[str, Any] | None = None) -> None:
        """Every field of a core params dataclass as a parameter, with the core's default."""
        docs = field_descriptions(cls)
        vals = field_defaults(cls) if defaults is None else defaults
        for name, value in vals.items():
            if name in skip or (only is not None and name not in only):
                continue
            if isinstance(value, float) or isinstance(value, tuple):
                value = tuple(float(x) for x in value) if isinstance(value, tuple) else float(value)
            self.add_parameter(name, value, f"{cls.__name__}.{name}: {docs.get(name, name)}")

    def add_input(self, name: str, n: int, description: str, start: tuple[float, ...] | None = None) -> None:
        start = tuple(start) if start is not None else (0.0,) * n
        self._in[name] = np.array(start, dtype=float)
        names = [name] if n == 1 else indexed(name, n)
        for i, vname in enumerate(names):
            self.register_variable(Real(
                vname, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                description=description if n == 1 else f"{description}, component {i + 1}",
                getter=lambda n_=name, i=i: self._in[n_][i],
                setter=lambda v, n_=name, i=i, vn=vname: self._set_input(n_, i, vn, v)))

    def add_output(self, name: str, n: int, description: str) -> None:
        self._out[name] = np.zeros(n)
        names = [name] if n == 1 else indexed(name, n)
        for i, vname in enumerate(names):
            self.register_variable(Real(
                vname, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.exact,
                description=description if n == 1 else f"{description}, component {i + 1}",
                getter=lambda n_=name, i=i: self._out[n_][i]))

    # ---------------------------------------------------------------- value access
    def _set_param(self, name: str, value: Any, index: int | None = None) -> None:
        if self._initialized:
            vname = name if index is None else f"{name}[{index + 1}]"
            raise FmuError(f"parameter {vname} is fixed: set it before fmi2ExitInitializationMode "
                           f"(or after fmi2Reset)")
        if index is None:
            self._params[name] = self._param_kind[name](value)
        else:
            self._params[name][index] = float(value)

    def _set_input(self, name: str, index: int, vname: str, value: float) -> None:
        value = float(value)
        if not math.isfinite(value):
            raise FmuError(f"input {vname} = {value!r} is not finite")
        self._in[name][index] = value

    def param(self, name: str) -> Any:
        """A parameter value as the core wants it (tuples for vectors)."""
        v = self._params[name]
        return tuple(v) if isinstance(v, list) else v

    def params_for(self, cls: type) -> dict[str, Any]:
        """Keyword arguments for a core params dataclass from the parameters of the same names."""
        return {f.name: self.param(f.name) for f in dataclasses.fields(cls) if f.name in self._params}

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
    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        def run():
            if not math.isfinite(start_time):
                raise FmuError(f"start time {start_time!r} is not finite")
            self.time = float(start_time)
        self._guard(run)

    def enter_initialization_mode(self):
        pass

    def exit_initialization_mode(self):
        def run():
            self._build()
            self._initialized = True
            self._update_outputs()
        self._guard(run)

    def do_step(self, current_time: float, step_size: float) -> bool:
        def run():
            if not self._initialized:
                raise FmuError("fmi2DoStep before fmi2ExitInitializationMode")
            if not (math.isfinite(step_size) and step_size >= 0.0 and math.isfinite(current_time)):
                raise FmuError(f"communication step size {step_size!r} at t = {current_time!r}; "
                               "allowed a finite step >= 0 [s]")
            self._step(float(current_time), float(step_size))
            self.time = float(current_time) + float(step_size)
            self._update_outputs()
            return True
        return self._guard(run)

    def terminate(self):
        pass

    def get_real(self, vrs):
        return self._guard(super().get_real, vrs)

    def get_integer(self, vrs):
        return self._guard(super().get_integer, vrs)

    def get_boolean(self, vrs):
        return self._guard(super().get_boolean, vrs)

    def get_string(self, vrs):
        return self._guard(super().get_string, vrs)

    def set_real(self, vrs, values):
        return self._guard(super().set_real, vrs, values)

    def set_integer(self, vrs, values):
        return self._guard(super().set_integer, vrs, values)

    def set_boolean(self, vrs, values):
        return self._guard(super().set_boolean, vrs, values)

    def set_string(self, vrs, values):
        return self._guard(super().set_string, vrs, values)

    # ---------------------------------------------------------------- FMU state
    _STATE = ("_params", "_in", "_out", "_core", "time", "_initialized", "_warned")

    def _get_fmu_state(self):
        return self._guard(lambda: {"tedhr_fmu_state": type(self).__name__,
                                    "data": copy.deepcopy({a: getattr(self, a) for a in self._STATE})})

    def _set_fmu_state(self, state):
        def run():
            if not isinstance(state, dict) or state.get("tedhr_fmu_state") != type(self).__name__:
                err = state.get("error") if isinstance(state, dict) else None
                raise FmuError(f"not a {type(self).__name__} FMU state" + (f": {err}" if err else ""))
            for a, v in copy.deepcopy(state["data"]).items():
                setattr(self, a, v)
        self._guard(run)

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        try:
            return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as e:  # noqa: BLE001 - must not raise inside the wrapper (see module doc)
            return pickle.dumps({"error": f"FMU state not serialisable: {e!r}"})

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        try:
            return pickle.loads(data)
        except Exception as e:  # noqa: BLE001 - reported by _set_fmu_state
            return {"error": f"FMU state bytes not readable: {e!r}"}
