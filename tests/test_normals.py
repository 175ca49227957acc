"""The compiled draws of the noise blocks (tedhr_fmu.normals) against numpy's own: the same numbers from
the same stream, and the stream left where numpy leaves it; so the sensors' and the turbulence's blocks
(and every flight) are the same with numba and without (TEDHR_JIT=0)."""

from __future__ import annotations

import numpy as np
import pytest

from tedhr_fmu.normals import standard_normals
from tedhr_fmu.params import SensorParams
from tedhr_fmu.sensors import Sensors
from tedhr_fmu.wind import DrydenTurbulence


@pytest.mark.parametrize("seed", [0, 1, 7, 2**40 + 3])
@pytest.mark.parametrize("rows,cols", [(1, 1), (512, 12), (1024, 5), (3001, 12)])
def test_the_draws_are_numpys_and_leave_the_stream_where_numpy_does(seed, rows, cols):
    ours, theirs = (np.random.Generator(np.random.PCG64(seed)) for _ in range(2))
    scale = np.linspace(0.5, 2.0, cols)
    got = standard_normals(ours, rows, scale)
    want = theirs.standard_normal((rows, cols)) * scale
    assert got.shape == (rows, cols) and got.dtype == np.float64
    assert np.array_equal(got, want)
    assert np.array_equal(ours.standard_normal(9), theirs.standard_normal(9))  # the state advanced alike


def test_a_flights_blocks_are_one_draw_of_its_rows():
    """Blocks drawn one after the other hold the rows of one draw of them all (what lets a compiled
    flight draw its whole flight's rows at once, and an FMU refill block by block, with the same flight)."""
    s1, s2 = Sensors(SensorParams(seed=5)), Sensors(SensorParams(seed=5))
    blocks = []
    for _ in range(3):
        s1.refill()
        blocks.append(s1.noise)
    s2.refill(3 * len(blocks[0]))
    assert np.array_equal(np.concatenate(blocks), s2.noise)
    t1, t2 = DrydenTurbulence(3), DrydenTurbulence(3)
    t1.refill()
    first = t1.noise
    t1.refill()
    t2.refill(2 * len(first))
    assert np.array_equal(np.concatenate([first, t1.noise]), t2.noise)
