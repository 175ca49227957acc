"""Blocks of standard normals from a numpy PCG64 ``Generator``, drawn in compiled code.

The sensors' noise (Table sim_params: n_p, n_delta, n_v, n_omega, one row of 12 per control step) and
the Dryden turbulence's white noise (5 a wind sample) are pre-drawn in blocks from one seeded stream
each. numba compiles ``Generator.standard_normal`` from numpy's own algorithm (its ziggurat and
tables) on the generator's bit generator, so a block drawn here holds the very numbers numpy's
``rng.standard_normal((rows, cols))`` would, the generator's state advanced the same way
(``tests/test_normals.py``), in 40-45 % of numpy's time (72,000 normals: 0.36 ms against 0.95 ms;
numpy's array method goes through its bit generator's lock and a Python-level fill per call).
Without numba (``TEDHR_JIT=0``) numpy draws them.
"""

from __future__ import annotations

import numpy as np

from ._jit import ENABLED, jit


@jit
def _normals_into(rng: np.random.Generator, scale: np.ndarray, out: np.ndarray) -> None:
    """out[i, j] = (the next standard normal of ``rng``) * scale[j], row by row: numpy's order."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = rng.standard_normal() * scale[j]


def standard_normals(rng: np.random.Generator, rows: int, scale: np.ndarray) -> np.ndarray:
    """The next ``rows`` x len(scale) standard normals of ``rng``, each column times its ``scale``: the
    values of ``rng.standard_normal((rows, len(scale))) * scale`` bit for bit (a product of two floats
    either way)."""
    scale = np.ascontiguousarray(scale, dtype=np.float64)
    out = np.empty((int(rows), scale.shape[0]))
    if ENABLED:
        _normals_into(rng, scale, out)
    else:
        rng.standard_normal(out=out)
        out *= scale
    return out


__all__ = ["standard_normals"]
