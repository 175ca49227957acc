"""The slaves' doSteps as C functions: what the FMUs' binary (fmus/native) calls without Python.

Each TedHR slave's doStep is one compiled kernel of the core on the slave's flat buffer
(fmus/slaves.py). Called from Python, that is still a C-to-Python call per doStep (the binary
calling the slave's ``_advance``, a few microseconds of interpreter each, about 42,000 per
60 s flight). Here each kernel gets a numba ``cfunc`` wrapper, a C function

    int step(double t, double h, const intptr_t *table, double *cells)

that the binary calls directly in fmi2DoStep, without the GIL:

- ``table`` holds, per array the kernel takes, (address, rows, columns) (columns 0 for a vector),
  in the order of the slave's :meth:`~tedhr_fmu.fmus._base.TedhrSlave._native_args`;
- ``cells`` is the slave's float64 cell block: [0] armed (1: the slave is in step mode and bound),
  [1] the slave's time (its ``time`` attribute reads and writes this cell), then the kernel's
  scalars in the order of ``_native_args``, then what a slave adds (the controllers' flags).

The C function returns :data:`DONE` (the step is made, every output finite: the binary sets
the time to t + h), :data:`FALLBACK` (nothing changed: the binary calls the slave's Python
``_advance``, which does the rare work, a noise refill, a hold, an error message) or a code >=
:data:`NOT_FINITE` (the kernel ran, and the slave's ``_native_rest(code, t, h)`` finishes the step in
Python: the error of a non-finite output); 0, what a ``cfunc`` returns when it raised, goes to the
Python step too. The kernels are the ones the Python path calls, so the values are
the same bit for bit (tests/test_fmu_native_steps.py).

Everything here is compiled on first use per slave class and cached by numba like the kernels.
Without numba (``TEDHR_JIT=0``) there are no C functions and the binary uses the Python path.
"""

from __future__ import annotations

from typing import Callable

from tedhr_fmu._jit import ENABLED

DONE, FALLBACK, NOT_FINITE, REST = 1, 2, 3, 4
"""Return codes: made; nothing changed (Python path); kernel ran, an output is not finite;
kernel ran, the slave finishes (a controller whose u is not finite). Not 0: a numba ``cfunc`` that
raises (an error numba checks, e.g. a division by zero) prints it and returns 0, which the binary
must not take for a step made: 0 goes to the Python step, which raises the error as an FMI error."""
ARMED, TIME, TIME_TOL = 0, 1, 2
"""The three cells every slave has (the third: the relative slack of the time check); its kernel's
scalars follow (:data:`FIRST_SCALAR`)."""
FIRST_SCALAR = 3

_BUILT: dict[str, int] = {}
_KEEP: dict[str, object] = {}


def address(name: str) -> int | None:
    """The C function of slave ``name`` (one of :data:`NAMES`), compiled (or loaded from numba's cache)
    on first use; None without numba."""
    if not ENABLED:
        return None
    if name not in _BUILT:
        from numba import cfunc, types
        sig = types.int32(types.float64, types.float64, types.CPointer(types.intp), types.CPointer(types.float64))
        fn = cfunc(sig, cache=True, nopython=True)(_python_steps()[name])
        _KEEP[name] = fn  # the compiled code lives as long as its wrapper object
        _BUILT[name] = int(fn.address)
    return _BUILT[name]


def _python_steps() -> dict[str, Callable]:
    """The bodies of the C functions (module-level functions, so that numba can cache them)."""
    return {"plant": _plant, "wind": _wind, "reference": _reference, "sensors": _sensors, "fc": _fc, "hc": _hc}


NAMES = ("plant", "wind", "reference", "sensors", "fc", "hc")

if ENABLED:
    import numpy as np
    from llvmlite import ir
    from numba import carray, njit, types
    from numba.extending import intrinsic

    from tedhr_fmu.controllers.base import IO_HOLD, IO_OK
    from tedhr_fmu.controllers.fc import fc_io_step
    from tedhr_fmu.controllers.hc import hc_io_step
    from tedhr_fmu.dynamics import plant_io_step
    from tedhr_fmu.references import reference_io_step
    from tedhr_fmu.sensors import sensors_io_step
    from tedhr_fmu.wind import WIND_NOT_FINITE, WIND_OK, wind_io_step

    @intrinsic
    def _voidptr(typingctx, addr):
        """An address (intp) as a void pointer, for ``carray``."""
        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], ir.IntType(8).as_pointer())
        return types.voidptr(types.intp), codegen

    @njit(inline="always")
    def _vec(p, i):
        return carray(_voidptr(p[3 * i]), (p[3 * i + 1],), np.float64)

    @njit(inline="always")
    def _mat(p, i):
        return carray(_voidptr(p[3 * i]), (p[3 * i + 1], p[3 * i + 2]), np.float64)

    @njit(inline="always")
    def _ivec(p, i):
        return carray(_voidptr(p[3 * i]), (p[3 * i + 1],), np.int64)

    # Each body: the slave's _step_outputs (fmus/slaves.py) with the arrays from the table and the
    # scalars from the cells, in the order of its _native_args; every case the Python path handles
    # other than by the kernel alone returns FALLBACK before anything changes.
    def _plant(t, h, p, c):  # cells: max_step, then the most RK4 steps per doStep (slaves.MAX_SUBSTEPS)
        max_step = c[FIRST_SCALAR]
        if h / max_step > c[FIRST_SCALAR + 1]:  # the Python path refuses it, with the message
            return FALLBACK
        if plant_io_step(_vec(p, 0), _vec(p, 1), h, max_step, _vec(p, 2), _vec(p, 3), _vec(p, 4)):
            return DONE
        return NOT_FINITE

    def _wind(t, h, p, c):
        code = wind_io_step(_vec(p, 0), _vec(p, 1), _mat(p, 2), _vec(p, 3), t + h, _vec(p, 4), _vec(p, 5))
        if code == WIND_OK:
            return DONE
        if code == WIND_NOT_FINITE:
            return NOT_FINITE
        return FALLBACK  # the noise block used up (nothing changed) or an error the Python path names

    def _reference(t, h, p, c):
        if reference_io_step(t + h, _vec(p, 0), _mat(p, 1), _vec(p, 2), _mat(p, 3), _mat(p, 4), _vec(p, 5),
                             _vec(p, 6)):
            return DONE
        return NOT_FINITE

    def _sensors(t, h, p, c):
        code = sensors_io_step(_vec(p, 0), _mat(p, 1), _ivec(p, 2), c[FIRST_SCALAR] != 0.0)
        if code == 0:
            return DONE
        if code == 1:  # the noise block used up, nothing changed
            return FALLBACK
        return NOT_FINITE

    # controllers: cells [armed, time, tol, fast, rate, rate_tol, warned]: fast = 1 when the last step left
    # u valid and no hold; the step h is 1/rate within rate_tol (relative), or the warning of another step
    # was given (warned = 1): what the Python step checks before it warns; otherwise the Python path
    @njit(inline="always")
    def _controller_ready(h, c):
        if c[FIRST_SCALAR + 1] != 1.0:
            return False
        return h <= 0.0 or abs(h * c[FIRST_SCALAR + 2] - 1.0) <= c[FIRST_SCALAR + 3] or c[FIRST_SCALAR + 4] == 1.0

    @njit(inline="always")
    def _controller_code(code):
        if code == IO_OK:
            return DONE
        if code == IO_HOLD:  # nothing stepped: the Python path holds and says so
            return FALLBACK
        return REST

    def _fc(t, h, p, c):
        if not _controller_ready(h, c):
            return FALLBACK
        return _controller_code(fc_io_step(_vec(p, 0), _mat(p, 1), _vec(p, 2), _vec(p, 3), c[FIRST_SCALAR]))

    def _hc(t, h, p, c):
        if not _controller_ready(h, c):
            return FALLBACK
        return _controller_code(hc_io_step(_vec(p, 0), _vec(p, 1), _vec(p, 2), _vec(p, 3), _vec(p, 4), _vec(p, 5),
                                           c[FIRST_SCALAR]))
else:  # pragma: no cover - without numba the binary uses the Python path
    _plant = _wind = _reference = _sensors = _fc = _hc = None


__all__ = ["address", "NAMES", "DONE", "FALLBACK", "NOT_FINITE", "REST", "ARMED", "TIME", "FIRST_SCALAR"]
