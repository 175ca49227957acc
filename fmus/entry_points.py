"""The compiled entry point of a kernel for a slave's arguments, without numba's per-call dispatch."""

from __future__ import annotations

import numpy as np


def entry_point(kernel, *args):
    """``kernel`` without numba's per-call dispatch: its compiled entry point for the types of ``args``
    (loaded from numba's cache like any call). A dispatcher call resolves the type of every argument
    first, some 40 % of the call for these kernels; a slave's arguments keep their types (float64
    C-contiguous arrays, floats, a bool) for its lifetime, so the slave resolves them once. Without
    numba (TEDHR_JIT=0) the kernel is a plain function and returned as it is."""
    compile_ = getattr(kernel, "compile", None)
    if compile_ is None:
        return kernel
    # what numba's types of the arguments depend on, read cheaply: a slave rebuilds its kernels at every
    # fmi2Reset with arguments of the same kinds, and resolving numba's types costs 0.1-0.2 ms a kernel
    key = (kernel, tuple((a.dtype.str, a.ndim, a.flags.c_contiguous, a.flags.f_contiguous, a.flags.writeable)
                         if isinstance(a, np.ndarray) else type(a) for a in args))
    entry = _ENTRIES.get(key)
    if entry is None:
        from numba import typeof
        entry = _ENTRIES[key] = compile_(tuple(typeof(a) for a in args))
    return entry


_ENTRIES: dict[tuple, object] = {}
"""The compiled entry points of :func:`entry_point`, by kernel and the kinds of its arguments."""


__all__ = ["entry_point"]
