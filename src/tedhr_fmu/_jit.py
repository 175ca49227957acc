"""Optional JIT compilation of the per-step kernels.

The kernels are written in scalar-loop style so that the same source runs under
numba (the 60 s flight integrates 19x faster than in plain Python, benchmarks/bench_core.py) and, when numba is missing or
``TEDHR_JIT=0`` is set, as plain Python. Measured choice: see benchmarks/bench_core.py.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable, TypeVar

F = TypeVar("F", bound=Callable)

ENABLED = os.environ.get("TEDHR_JIT", "1") not in ("0", "false", "no")
try:  # numba is a declared dependency; the fallback keeps a broken install usable
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only without numba
    _numba = None
    ENABLED = False


def kernel_sources(here: Path | None = None) -> list[Path]:
    """The source files of every cached kernel: this package's modules and, in a checkout, the folders
    mapped into it that hold kernels: the FMUs' (``fmus/``, where the C steps of the slaves are compiled)
    and the FMI host layer's (``orchestrator/host/``, the HIL client's per-step conversions)."""
    here = here or Path(__file__).resolve().parent
    files = sorted(here.rglob("*.py"))
    checkout = here.parents[1]
    if (checkout / "src" / here.name).is_dir():
        for folder in (checkout / "fmus", checkout / "orchestrator" / "host"):
            if folder.is_dir():
                files += sorted(folder.glob("*.py"))
    return files


def drop_stale_caches(here: Path | None = None) -> bool:
    """Delete numba's cached kernels next to the sources when any source changed since they were written.

    numba checks a cached function against its own file only, but a compiled function carries the
    functions it calls: a flight compiled in sides.py holds the controller of controllers/hc.py, and
    an edited hc.py would go on flying the old controller from sides.py's cache (a stale kernel with
    nothing to say so). The stamp is a hash of the contents of :func:`kernel_sources`, kept in
    ``__pycache__/tedhr_kernels.stamp``; where it differs every ``.nbi``/``.nbc`` beside those sources
    is removed and numba compiles again. Folders that cannot be written (a read-only install, which
    nobody edits) are left alone, and so are caches that ``NUMBA_CACHE_DIR`` puts elsewhere. Returns
    whether caches were dropped."""
    here = here or Path(__file__).resolve().parent
    files = kernel_sources(here)
    h = hashlib.blake2b(digest_size=16)
    for f in files:
        try:
            h.update(f"{f.parent.name}/{f.name}".encode())  # a moved or renamed kernel changes it too
            h.update(f.read_bytes())
        except OSError:
            return False
    stamp_file = here / "__pycache__" / "tedhr_kernels.stamp"
    digest = h.hexdigest()
    try:
        if stamp_file.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        for folder in sorted({f.parent / "__pycache__" for f in files}):
            for cached in list(folder.glob("*.nbi")) + list(folder.glob("*.nbc")):
                cached.unlink(missing_ok=True)
        stamp_file.parent.mkdir(exist_ok=True)
        tmp = stamp_file.with_name(f"{stamp_file.name}.{os.getpid()}.tmp")
        tmp.write_text(digest)
        os.replace(tmp, stamp_file)  # whole or not at all: another process may be reading it
    except OSError:
        return False
    return True


if ENABLED:
    drop_stale_caches()


def jit(fn: F) -> F:
    """Compile ``fn`` with numba (nopython, cached) when enabled, else return it unchanged."""
    if not ENABLED:
        return fn
    return _numba.njit(cache=True, nogil=True)(fn)  # type: ignore[return-value]


# C functions called by address from compiled code: the sides of a timeline implemented outside
# the core (the FMU master's stages, orchestrator/host/fmi2_program.c) are C functions ``int f(void *side,
# double t0, double t1)`` and ``int f(void *side, double t)``. The address is an argument, not a
# constant, so the compiled caller stays cacheable across processes.
def _ctypes_call(fn: int, ctx: int, *ts: float) -> int:
    import ctypes
    proto = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, *(ctypes.c_double for _ in ts))
    return int(proto(fn)(ctx, *ts))


if ENABLED:
    from llvmlite import ir as _ir
    from numba import types as _types
    from numba.extending import intrinsic as _intrinsic

    def _c_caller(n_doubles: int):
        def typer(typingctx, fn, ctx, *ts):
            sig = _types.int32(_types.intp, _types.intp, *(_types.float64 for _ in range(n_doubles)))

            def codegen(context, builder, signature, args):
                voidp = _ir.IntType(8).as_pointer()
                fnty = _ir.FunctionType(_ir.IntType(32), [voidp] + [_ir.DoubleType()] * n_doubles)
                f = builder.inttoptr(args[0], fnty.as_pointer())
                return builder.call(f, [builder.inttoptr(args[1], voidp), *args[2:]])
            return sig, codegen
        return typer

    @_intrinsic
    def call_c2(typingctx, fn, ctx, t0, t1):
        """``((int (*)(void *, double, double)) fn)(ctx, t0, t1)``."""
        return _c_caller(2)(typingctx, fn, ctx, t0, t1)

    @_intrinsic
    def call_c1(typingctx, fn, ctx, t):
        """``((int (*)(void *, double)) fn)(ctx, t)``."""
        return _c_caller(1)(typingctx, fn, ctx, t)

    @_intrinsic
    def bare(typingctx, a):
        """A view of array ``a`` that numba does not reference-count (no meminfo, as ``numba.carray``'s).

        Every view, slice and array argument of a compiled call otherwise costs an atomic increment and
        decrement of the array's count; in the kernels of a flight those are most of the time (a plant
        step: 1.6 us on counted arrays, 0.56 us on bare ones; benchmarks/bench_kernels.py). Valid only
        while ``a`` is kept alive by someone else (the caller of the compiled function it is made in):
        never return or store it."""
        if not isinstance(a, _types.Array):
            return None

        def codegen(context, builder, signature, args):
            from numba.np.arrayobj import make_array, populate_array
            src = make_array(a)(context, builder, value=args[0])
            dst = make_array(a)(context, builder)
            populate_array(dst, data=src.data, shape=src.shape, strides=src.strides, itemsize=src.itemsize,
                           meminfo=None)
            return dst._getvalue()
        return a(a), codegen
else:
    def call_c2(fn: int, ctx: int, t0: float, t1: float) -> int:
        """``((int (*)(void *, double, double)) fn)(ctx, t0, t1)``."""
        return _ctypes_call(fn, ctx, t0, t1)

    def call_c1(fn: int, ctx: int, t: float) -> int:
        """``((int (*)(void *, double)) fn)(ctx, t)``."""
        return _ctypes_call(fn, ctx, t)

    def bare(a):
        """Without numba there are no reference counts to skip: ``a`` itself."""
        return a

