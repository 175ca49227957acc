"""Cheap input checks for the per-step paths (a numpy reduction costs more than the physics)."""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit


@jit
def all_finite(a: np.ndarray) -> bool:
    for x in a.flat:
        if not math.isfinite(x):
            return False
    return True
