"""Optional JIT compilation of the per-step kernels.

The kernels are written in scalar-loop style so that the same source runs under
numba (the 60 s flight integrates 19x faster than in plain Python, benchmarks/bench_core.py) and, when numba is missing or
``TEDHR_JIT=0`` is set, as plain Python. Measured choice: see benchmarks/bench_core.py.
"""

from __future__ import annotations

import os
from typing import Callable, TypeVar

F = TypeVar("F", bound=Callable)

ENABLED = os.environ.get("TEDHR_JIT", "1") not in ("0", "false", "no")
try:  # numba is a declared dependency; the fallback keeps a broken install usable
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only without numba
    _numba = None
    ENABLED = False


def jit(fn: F) -> F:
    """Compile ``fn`` with numba (nopython, cached) when enabled, else return it unchanged."""
    if not ENABLED:
        return fn
    return _numba.njit(cache=True, nogil=True)(fn)  # type: ignore[return-value]
