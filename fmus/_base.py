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
import dataclasses
import functools
import inspect
import json
import math
import re
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Initial, Fmi2Status
from pythonfmu.variables import Boolean, Integer, String
from pythonfmu.variables import Real as _PythonfmuReal

import tedhr_fmu

from tedhr_fmu._checks import all_finite
from tedhr_fmu.params import TimingParams

from . import fmu_state
from .units import indexed

AUTHOR = "tedhr-fmu"
_INF = math.inf
LICENSE = "MIT"


class Real(_PythonfmuReal):
    """pythonfmu's Real, whose ``start`` in modelDescription.xml is the shortest text that reads back as
    the same double (``repr``): pythonfmu writes 16 significant digits, which is not always enough
    (0.17453292519943295, 10 deg, became 0.1745329251994329, one ulp off), so a host that sets the
    start values it reads would fly another vehicle than the FMU's own."""

    def to_xml(self):
        parent = super().to_xml()
        if self.start is not None:
            parent.find("Real").set("start", repr(float(self.start)))
        return parent


class FmuError(Exception):
    """A bad parameter value, input value or call sequence; the message names the variable."""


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


_FIELD_COMMENT = re.compile(r"^\s+(\w+)\s*:[^=#]+=[^#]*#\s*(.+?)\s*$")


def field_descriptions(cls: type) -> dict[str, str]:
    """Descriptions of a params dataclass's fields, from the comments after them in the core source.

    Read once per class and process (``inspect.getsource`` parses the whole module: about 8 ms per
    class, paid by every fmi2Instantiate and fmi2Reset before); a copy, so a caller may change it."""
    return dict(_field_descriptions(cls))


@functools.lru_cache(maxsize=None)
def _field_descriptions(cls: type) -> dict[str, str]:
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


START_VALUES_FILE = "tedhr_start_values.json"
"""In the resources of an FMU built with start values other than the core's defaults (``tedhr build-fmus
--profile``, the FMUs ``tedhr export-ssp`` packs): ``{class name: {field: value}}``, a profile's values
by params dataclass, which replace the core's defaults as the parameters' start values, and
:data:`START_VARIABLES` ``{slave class name: {variable name: value}}``, start values by FMU variable
name (a vector's scalars as ``name[i]``), which win over both: the SSP's parameter bindings."""
START_VARIABLES = "variables"
"""The key of the per-variable start values in :data:`START_VALUES_FILE` (no params class has this name)."""


def read_start_values(resources: str | None) -> dict[str, dict[str, Any]]:
    """The profile values an FMU was built with, from its own resources folder (the importer passes it to
    each instance; not from ``__file__``: all pythonfmu FMUs of a process share one ``fmus`` module). The
    builder instantiates the slave with the staging folder as ``resources``, where the file is too."""
    if resources is None:
        return {}
    path = Path(resources) / START_VALUES_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def start_values(cls: type, given: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The start values of a params dataclass's fields: the core's defaults, or the profile's ``given``."""
    mine = {k: tuple(v) if isinstance(v, list) else v for k, v in given.get(cls.__name__, {}).items()}
    return {**field_defaults(cls), **mine}


def _start_value(model: str, vname: str, kind: type, value: Any) -> Any:
    """A per-variable start value of :data:`START_VARIABLES` as the variable's type (no silent conversion:
    1.5 is no Integer, "true" no Boolean)."""
    ok = (isinstance(value, bool) if kind is bool else
          isinstance(value, int) and not isinstance(value, bool) if kind is int else
          isinstance(value, (int, float)) and not isinstance(value, bool) if kind is float else
          isinstance(value, str))
    if not ok:
        what = {bool: "a Boolean", int: "an Integer", float: "a Real", str: "a String"}[kind]
        raise FmuError(f"{model}: start value {vname} = {value!r} in {START_VALUES_FILE} is not {what}")
    return kind(value)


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
    REQUIRES: tuple[str, ...] = ("numpy",)
    """Third-party packages this slave imports (measured: tests/test_fmus.py); numba is optional."""

    def __init__(self, **kwargs):
        # our binary (fmus/native) passes the host's fmuGUID: it must be the GUID this build wrote
        host_guid = kwargs.pop("guid", None)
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
        self._index_reals()
        # what _reset puts back: the start values of the parameters, inputs (and zero outputs)
        self._start_params = _copy_tree(self._params)
        self._start_buf = self._rbuf.copy()
        self._build()
        self._update_outputs()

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

    def _start_of(self, vname: str, kind: type, value: Any) -> Any:
        """The start value of the variable ``vname``: its :data:`START_VARIABLES` entry, else ``value``."""
        if vname not in self._start_vars:
            return value
        self._start_used.add(vname)
        return _start_value(type(self).__name__, vname, kind, self._start_vars[vname])

    def add_parameter(self, name: str, value: Any, description: str) -> None:
        """A parameter (fixed); a tuple value becomes Real ``name[1..n]``. Its start value is ``value``
        unless the FMU's :data:`START_VALUES_FILE` gives one for the variable (:data:`START_VARIABLES`)."""
        kw = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                  initial=Fmi2Initial.exact, description=description)
        if isinstance(value, tuple):
            self._params[name] = [self._start_of(vname, float, float(x))
                                  for vname, x in zip(indexed(name, len(value)), value)]
            self._param_kind[name] = tuple
            for i, vname in enumerate(indexed(name, len(value))):
                self._real_slots.append((len(self.vars), "param", name, i, vname))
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
        self._params[name] = self._start_of(name, kind, kind(value))
        self._param_kind[name] = kind
        if cls is Real:
            self._real_slots.append((len(self.vars), "param", name, None, name))
        self.register_variable(cls(name, getter=lambda n=name: self._params[n],
                                   setter=lambda v, n=name: self._set_param(n, v), **kw))

    def add_parameters_from(self, cls: type, skip: tuple[str, ...] = (), only: tuple[str, ...] | None = None,
                            defaults: dict[str, Any] | None = None) -> None:
        """Every field of a core params dataclass as a parameter, its start value the core's default (or the
        profile's value the FMU was built with, :func:`start_values`)."""
        docs = field_descriptions(cls)
        vals = start_values(cls, self._start_values) if defaults is None else defaults
        for name, value in vals.items():
            if name in skip or (only is not None and name not in only):
                continue
            if isinstance(value, float) or isinstance(value, tuple):
                value = tuple(float(x) for x in value) if isinstance(value, tuple) else float(value)
            self.add_parameter(name, value, f"{cls.__name__}.{name}: {docs.get(name, name)}")

    def add_input(self, name: str, n: int, description: str, start: tuple[float, ...] | None = None) -> None:
        start = tuple(start) if start is not None else (0.0,) * n
        names = [name] if n == 1 else indexed(name, n)
        self._in[name] = np.array(start, dtype=float)
        for i, vname in enumerate(names):  # a start value of the file is checked as a set value is
            if vname in self._start_vars:
                self._set_input(name, i, vname, self._start_of(vname, float, None))
        for i, vname in enumerate(names):
            self._real_slots.append((len(self.vars), "input", name, i, vname))
            self.register_variable(Real(
                vname, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                description=description if n == 1 else f"{description}, component {i + 1}",
                getter=lambda n_=name, i=i: self._in[n_][i],
                setter=lambda v, n_=name, i=i, vn=vname: self._set_input(n_, i, vn, v)))

    def add_output(self, name: str, n: int, description: str) -> None:
        self._out[name] = np.zeros(n)
        names = [name] if n == 1 else indexed(name, n)
        for i, vname in enumerate(names):
            self._real_slots.append((len(self.vars), "output", name, i, vname))
            self.register_variable(Real(
                vname, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.exact,
                description=description if n == 1 else f"{description}, component {i + 1}",
                getter=lambda n_=name, i=i: self._out[n_][i]))

    # ---------------------------------------------------------------- value access
    _INPUT_MINIMA: dict[str, tuple[float, str]] = {}
    """Lower bounds of inputs beyond finiteness, ``{input: (minimum, what is allowed)}``."""
    _PLAN_CACHE = 256
    """At most this many distinct value-reference lists get a cached fast-path plan."""

    def _index_reals(self) -> None:
        """Pack the Real inputs and outputs into one flat buffer and index it for the fast paths.

        Every ``self._in[name]`` / ``self._out[name]`` becomes a view of ``self._rbuf`` (values
        kept), so :meth:`get_real` / :meth:`set_real` move a whole list of values with one
        numpy fancy index. ``_real_get[vr] = (container, key)`` reads exactly what the
        variable's getter reads (``float(container[key])``), parameters included. Called after
        ``_define`` and whenever the containers are replaced (fmi2SetFMUstate restores copies).
        """
        arrays = [(self._in, n) for n in self._in] + [(self._out, n) for n in self._out]
        size = sum(len(d[n]) for d, n in arrays)
        # one buffer per slave object: fmus/native reads and writes it by address (_native_table)
        buf = getattr(self, "_rbuf", None)
        if buf is None:
            buf = np.empty(size)
        elif buf.shape != (size,):
            raise FmuError(f"the Real inputs and outputs changed size ({buf.shape[0]} -> {size})")
        offset: dict[tuple[int, str], int] = {}
        pos = 0
        for d, n in arrays:
            k = len(d[n])
            buf[pos:pos + k] = d[n]
            d[n] = buf[pos:pos + k]
            offset[(id(d), n)] = pos
            pos += k
        self._rbuf = buf
        n_in = sum(len(a) for a in self._in.values())
        self._out_block = buf[n_in:]  # the outputs, in the order they were added (after the inputs)
        self._real_get: dict[int, tuple[Any, Any]] = {}
        self._real_pos: dict[int, int] = {}    # vr -> position in _rbuf (Real inputs and outputs)
        self._real_in: dict[int, tuple[int, float | None]] = {}  # vr -> (position, minimum) of Real inputs
        for vr, kind, name, i, vname in self._real_slots:
            if kind == "param":
                self._real_get[vr] = (self._params, name) if i is None else (self._params[name], i)
                continue
            d = self._in if kind == "input" else self._out
            j = offset[(id(d), name)] + i
            self._real_get[vr] = (buf, j)
            self._real_pos[vr] = j
            if kind == "input":
                lo = self._INPUT_MINIMA.get(name)
                self._real_in[vr] = (j, None if lo is None else lo[0])
        # a subclass with its own _set_input checks gets the general path for every input
        self._fast_set = type(self)._set_input is TedhrSlave._set_input
        self._get_plans: dict[tuple, Any] = {}
        self._set_plans: dict[tuple, Any] = {}
        self._indexed()

    def _indexed(self) -> None:
        """Called whenever the inputs and outputs became new views of the buffer: a subclass keeps
        its own views of them here."""

    def _native_table(self) -> tuple[int, int, list[tuple[int, int, float, bool]]]:
        """For the FMUs' own binary (:mod:`tedhr_fmu.fmus.native`): the address and length of the flat
        buffer and, per Real input/output, ``(vr, position, minimum, is_input)``, so that
        fmi2GetReal/fmi2SetReal of those run in C. The C set path takes a list only when every
        value is finite and within its minimum; all else comes here, as with the Python fast path."""
        rows = []
        for vr, j in self._real_pos.items():
            slot = self._real_in.get(vr) if self._fast_set else None
            lo = -math.inf if slot is None or slot[1] is None else float(slot[1])
            rows.append((int(vr), int(j), lo, slot is not None))
        return int(self._rbuf.ctypes.data), int(self._rbuf.shape[0]), rows

    def _get_plan(self, key: tuple):
        """Positions in _rbuf of the references ``key``, or None when one is not a Real input/output."""
        try:
            plan = np.fromiter(map(self._real_pos.__getitem__, key), dtype=np.intp, count=len(key))
        except Exception:  # noqa: BLE001 - parameters, non-Real or unknown references
            plan = None
        if len(self._get_plans) < self._PLAN_CACHE:
            self._get_plans[key] = plan
        return plan

    def _set_plan(self, key: tuple):
        """(positions, [(k, minimum)]) of the Real inputs ``key``, or None for the general path."""
        plan = None
        try:
            slots = [self._real_in[vr] for vr in key]
            if self._fast_set and len(set(key)) == len(key):  # duplicates: the last value must win
                plan = (np.array([j for j, _ in slots], dtype=np.intp),
                        [(k, lo) for k, (_, lo) in enumerate(slots) if lo is not None])
        except Exception:  # noqa: BLE001 - parameters, non-Real or unknown references
            pass
        if len(self._set_plans) < self._PLAN_CACHE:
            self._set_plans[key] = plan
        return plan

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
        lo = self._INPUT_MINIMA.get(name)
        if lo is not None and value < lo[0]:
            raise FmuError(f"input {vname} = {value!r}; {lo[1]}")
        self._in[name][index] = value  # only a value that passed: the core may rely on every input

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
        self._guard(run)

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
    def _core_state(self) -> dict[str, Any]:
        """The evolving part of each core object (the rest follows from the parameters)."""
        return {k: (obj.get_state() if hasattr(obj, "get_state") else None) for k, obj in self._core.items()}

    def _set_core_state(self, states: dict[str, Any]) -> None:
        for k, obj in self._core.items():
            if hasattr(obj, "set_state"):
                obj.set_state(states[k])

    def _state_tree(self) -> dict[str, Any]:
        """Everything that evolves, as data (arrays copied): see :mod:`tedhr_fmu.fmus.fmu_state`."""
        return {"params": {k: (list(v) if isinstance(v, list) else v) for k, v in self._params.items()},
                "inputs": {k: v.copy() for k, v in self._in.items()},
                "outputs": {k: v.copy() for k, v in self._out.items()},
                "time": float(self.time), "phase": self._phase, "initialized": bool(self._initialized),
                "warned": sorted(self._warned), "core": _copy_tree(self._core_state())}

    def _restore(self, tree: dict[str, Any], rollback: bool = True) -> None:
        """Apply a state tree of this FMU's structure: parameters, a rebuild of the core objects, their
        states, then inputs, outputs and time; on any failure the previous state is put back."""
        if tree.get("phase") not in ("instantiated", "init", "step", "terminated"):
            raise FmuError(f"FMU state with an unknown phase {tree.get('phase')!r}")
        before = self._state_tree() if rollback else None
        try:
            for k, v in tree["params"].items():
                kind = self._param_kind[k]
                if kind is tuple:  # in place: the value table (_real_get) holds the list
                    self._params[k][:] = [float(x) for x in v]
                else:
                    self._params[k] = kind(v)
            self.time = float(tree["time"])
            for k, v in tree["inputs"].items():
                self._in[k][:] = v
            self._build()
            self._set_core_state(_copy_tree(tree["core"]))
            for k, v in tree["outputs"].items():
                self._out[k][:] = v
            self._phase, self._initialized = tree["phase"], bool(tree["initialized"])
            self._warned = set(tree["warned"])
        except Exception:
            if before is not None:
                self._restore(before, rollback=False)
            raise

    def _get_fmu_state(self):
        return self._guard(lambda: {"tedhr_fmu_state": type(self).__name__, "guid": self._guid,
                                    "data": self._state_tree()})

    def _check_state(self, state) -> dict[str, Any]:
        """The tree of ``state`` once it is known to be a state of this FMU (model, GUID, structure)."""
        if not isinstance(state, dict) or "data" not in state:
            err = state.get("error") if isinstance(state, dict) else None
            raise FmuError(f"not a {type(self).__name__} FMU state" + (f": {err}" if err else ""))
        if state.get("tedhr_fmu_state") != type(self).__name__:
            raise FmuError(f"a state of model {state.get('tedhr_fmu_state')!r}, not of {type(self).__name__}")
        if state.get("guid") != self._guid:
            raise FmuError(f"a state of the FMU with GUID {state.get('guid')!r}; this FMU is {self._guid!r} "
                           "(another build)")
        fmu_state.conform(self._state_tree(), state["data"], free_length=("state.warned",))
        return state["data"]

    def _set_fmu_state(self, state):
        self._guard(lambda: self._restore(self._check_state(state)))

    def _serialize_state(self, state) -> bytes:
        """fmi2SerializeFMUstate (our binary): the :mod:`tedhr_fmu.fmus.fmu_state` bytes of a state."""
        return self._guard(lambda: fmu_state.encode(state["data"], state["guid"],
                                                    state["tedhr_fmu_state"]))

    def _deserialize_state(self, data: bytes):
        """fmi2DeSerializeFMUstate (our binary): ``data`` parsed as data (never executed) and checked
        against this FMU (size, version, GUID, model, structure); raises, so that the call returns
        fmi2Error with the reason, on bytes that are not a state of this FMU."""
        def run():
            tree, guid, model = fmu_state.decode(data, self._guid, type(self).__name__)
            state = {"tedhr_fmu_state": model, "guid": guid, "data": tree}
            self._check_state(state)
            return state
        return self._guard(run)

    # pythonfmu's own binary (the fallback) calls these two on the class: the checks then happen
    # in fmi2SetFMUstate (_check_state) instead of fmi2DeSerializeFMUstate
    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        try:
            return fmu_state.encode(state["data"], state["guid"], state["tedhr_fmu_state"])
        except Exception as e:  # noqa: BLE001 - must not raise inside the wrapper (see module doc)
            return fmu_state.encode({"error": f"FMU state not serialisable: {e!r}"}, "", "")

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        try:
            tree, guid, model = fmu_state.decode(data, None, None)
            return {"tedhr_fmu_state": model, "guid": guid, "data": tree}
        except Exception as e:  # noqa: BLE001 - reported by _set_fmu_state
            return {"error": f"FMU state bytes not readable: {e}"}


def _copy_tree(x: Any) -> Any:
    """A copy of a state tree: arrays copied, tuples as lists (as the state format carries them),
    a bit generator's state dict copied."""
    if isinstance(x, np.ndarray):
        return x.copy()
    if isinstance(x, dict):
        return {k: _copy_tree(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_copy_tree(v) for v in x]
    return x
