"""The variables of a TedHR slave: parameters from the core's dataclasses, inputs and outputs in one flat
Real buffer, the value-reference plans of the fast get/set paths and the FMUs' binary's table
(:class:`Variables`, a part of :class:`~tedhr_fmu.fmus._base.TedhrSlave`; see its module doc)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Variability
from pythonfmu.enums import Fmi2Initial
from pythonfmu.variables import Boolean, Integer, String
from pythonfmu.variables import Real as _PythonfmuReal

from .errors import FmuError
from .start_values import _start_value, field_descriptions, start_values
from .units import indexed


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


class Variables:
    """Registration of parameters, inputs and outputs, and their access (mixed into TedhrSlave)."""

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
        self._fast_set = type(self)._set_input is Variables._set_input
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

    def params_of(self, cls: type):
        """The core params dataclass ``cls`` of the parameters of the same names (:meth:`params_for`),
        validated once per set of values: a slave builds its objects at every fmi2Reset and
        initialisation, mostly with the same values (the classes are frozen, their fields numbers,
        strings and tuples, so one instance serves every slave)."""
        values = self.params_for(cls)
        # the key tells apart what == does not: 0.0 and -0.0, 1 and 1.0 and True
        key = (cls, tuple((k, type(v).__name__, repr(v)) for k, v in sorted(values.items())))
        made = _VALIDATED.get(key)
        if made is None:
            made = cls(**values)  # a bad value raises ParameterError, and nothing is kept
            if len(_VALIDATED) >= 256:
                _VALIDATED.clear()
            _VALIDATED[key] = made
        return made



_VALIDATED: dict[tuple, Any] = {}
"""The params objects of :meth:`params_of`, by class and values (at most 256)."""
