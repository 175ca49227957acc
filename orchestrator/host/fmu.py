"""One FMU instance through fmpy, with preallocated ctypes buffers and its stages."""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .builds import FmuMissing, read_description
from .program import Link, Stage, exchange, get, kernel
from .unzip import unzip_dir


def indexed(name: str, n: int) -> list[str]:
    return [name] if n == 1 else [f"{name}[{i + 1}]" for i in range(n)]


class Fmu:
    """One FMU instance through fmpy, with preallocated ctypes buffers for fast get/set."""

    def __init__(self, path: Path, instance: str) -> None:
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave
        self.path = path
        self.unzip = extract(str(path), unzipdir=unzip_dir())
        try:
            self.md = read_description((Path(self.unzip) / "modelDescription.xml").read_bytes())
        except (OSError, SyntaxError) as exc:  # ElementTree's ParseError is a SyntaxError
            import shutil
            shutil.rmtree(self.unzip, ignore_errors=True)
            raise FmuMissing(f"{path.name}: no readable modelDescription.xml ({exc}); rebuild the FMUs with "
                             "`tedhr build-fmus`") from None
        self.vars = {v.name: v for v in self.md.variables}
        self.messages: list[str] = []

        def logger(component, instance_name, status, category, message):
            if status >= 2:  # warnings and ok-level chatter are not kept
                self.messages.append(message.decode(errors="replace") if isinstance(message, bytes) else str(message))

        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        self._callbacks = fmi2CallbackFunctions()  # kept alive as long as the instance
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        import os
        cwd = os.getcwd()
        try:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip, modelIdentifier=self.md.model,
                                 instanceName=instance)
        except Exception as exc:  # noqa: BLE001 - e.g. OSError: a binary that is not a loadable library
            import shutil
            os.chdir(cwd)  # fmpy changed into the binaries folder and does not change back when loading fails
            shutil.rmtree(self.unzip, ignore_errors=True)
            raise FmuMissing(f"{path.name}: its binary cannot be loaded ({exc}); rebuild the FMUs with "
                             "`tedhr build-fmus`") from None
        import pythonfmu  # noqa: F401 - the installed one first: the FMU's bundled copy has no binaries
        path_before = set(sys.path)
        try:
            self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks)
        except Exception as exc:  # fmpy raises a bare Exception; say which FMU and what it logged
            log = "; ".join(self.messages) or "no log message"
            raise FmuMissing(f"{path.name} failed to instantiate ({exc}): {log}; "
                             f"rebuild the FMUs with `tedhr build-fmus`") from None
        finally:
            # pythonfmu puts the FMU's resources folder (a copy of tedhr_fmu and fmus) on sys.path.
            # Its modules are imported by now; left there, the folder would shadow the installed
            # packages in processes spawned later (Dask workers inherit sys.path).
            sys.path[:] = [p for p in sys.path if p in path_before]
        self._fresh = True
        self.closed = False

    def vr(self, names: list[str]) -> "ctypes.Array":
        from fmpy.fmi2 import fmi2ValueReference
        try:
            refs = [self.vars[n].valueReference for n in names]
        except KeyError as e:
            raise FmuMissing(f"{self.path.name} has no variable {e.args[0]!r}: rebuild the FMUs") from None
        return (fmi2ValueReference * len(refs))(*refs)

    def link(self, inputs: list[str], outputs: list[str]) -> Link:
        return Link(self, inputs, outputs)

    def stage(self, ops: list, slots: int | None = None) -> Stage:
        """A :class:`~tedhr_fmu.orchestrator.host.program.Stage` run by the C kernel cached next to this FMU when it
        compiles, else in Python."""
        return Stage(ops, kernel(self.path.parent)[0], slots)

    def getter(self, names: list[str]) -> Callable[[], np.ndarray]:
        """``get()``: fmi2GetReal(names) as a new array."""
        ln = self.link([], names)
        stage, out = self.stage([get(ln)]), ln.aout

        def get_() -> np.ndarray:
            stage()
            return out.copy()
        return get_

    def exchanger(self, inputs: list[str], outputs: list[str]) -> Callable[..., np.ndarray]:
        """``exchange(t, h, a=None, b=None)``: one co-simulation step of this FMU in one Python call:
        the inputs set to ``a`` then ``b`` (no concatenation; None: as last time), fmi2DoStep(t, h),
        the outputs returned as a new array."""
        ln = self.link(inputs, outputs)
        stage, ain, aout = self.stage([exchange(ln, 0)]), ln.ain, ln.aout

        def exchange_(t: float, h: float, a: np.ndarray | None = None, b: np.ndarray | None = None) -> np.ndarray:
            if a is not None:
                if b is None:
                    ain[:] = a
                else:
                    k = len(a)
                    ain[:k] = a
                    ain[k:] = b
            stage(t, h)
            return aout.copy()
        return exchange_

    def function(self, name: str):
        """A bare ctypes function of the FMU, called without fmpy's per-call Python wrapper (its
        logging hook and status check: done by the callers here) and without argtypes, which halves
        the cost of a call: the callers pass exactly typed ctypes objects (c_void_p component,
        c_size_t counts, c_double times, arrays of fmi2ValueReference and fmi2Real)."""
        f = self.fmu.dll[name]  # a new function object: fmpy's configured one stays as it is
        f.argtypes = None
        f.restype = ctypes.c_int
        return f

    def start(self, params: dict, start_time: float = 0.0) -> None:
        """fmi2Reset (except the first time), set parameters, initialise at ``start_time``."""
        if self.closed:
            raise RuntimeError(f"{self.path.name} ({self.fmu.instanceName}) is closed: instantiate it again")
        if not self._fresh:
            self.fmu.reset()
        self._fresh = False
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        # one fmi2Set<Type> call per type for all the values (in the given order), not one per value
        batches: dict[str, tuple[list[int], list]] = {}
        for name, value in params.items():
            for vname, x in self._scalars(name, value):
                refs, values = batches.setdefault(self._var(vname).type, ([], []))
                refs.append(self.vars[vname].valueReference)
                values.append(x)
        for kind, (refs, values) in batches.items():
            self._set(kind, refs, values)
        self.fmu.exitInitializationMode()

    def _var(self, name: str):
        v = self.vars.get(name)
        if v is None:
            raise FmuMissing(f"{self.path.name} has no parameter {name!r}: rebuild the FMUs")
        return v

    @staticmethod
    def _scalars(name: str, value) -> list[tuple[str, Any]]:
        """``[(scalar name, value)]`` of a parameter value: a tuple/list becomes name[1], name[2], ..."""
        if isinstance(value, (tuple, list)):
            return [(f"{name}[{i + 1}]", x) for i, x in enumerate(value)]
        return [(name, value)]

    def _set(self, kind: str, refs: list[int], values: list) -> None:
        if kind == "Real":
            self.fmu.setReal(refs, [float(x) for x in values])
        elif kind == "Integer":
            self.fmu.setInteger(refs, [int(x) for x in values])
        elif kind == "Boolean":
            self.fmu.setBoolean(refs, [bool(x) for x in values])
        elif kind == "String":
            self.fmu.setString(refs, [str(x) for x in values])

    def close(self) -> None:
        """Terminate and free the instance, then delete the folder the FMU was extracted to (as
        fmpy's simulate_fmu does; the slave's code is imported by then)."""
        import shutil
        if self.closed:
            return
        self.closed = True  # stages and calls on a freed instance would reach freed memory
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            shutil.rmtree(self.unzip, ignore_errors=True)
