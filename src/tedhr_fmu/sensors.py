"""Feedback noise: additive zero-mean Gaussian noise with the paper's variances.

Table sim_params gives the variances of p, delta (Euler angles), v and omega; the measured
quaternion is the one of the noisy Euler angles (docs/design.md §5). Seeded, reproducible:
draws come from one PCG64 stream in the fixed order [p, delta, v, omega] per sample.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._jit import jit
from .normals import standard_normals
from .signals import MEASUREMENT, STATE
from .params import SensorParams
from .rotations import euler_to_quat_into, quat_to_euler_into

MEASUREMENT_OUTPUTS = ("p_m", "v_m", "euler_m", "q_m", "omega_m")
"""The names and order of :func:`measurement_vector` (3 + 3 + 3 + 4 + 3 = 16 values)."""


_NO_NOISE = np.zeros(12)
_MEASURED = tuple(MEASUREMENT.slices.values())


class Measurement(NamedTuple):
    """Measured state under the plant's names; what the controllers read. The fields are in the
    order of :data:`tedhr_fmu.signals.MEASUREMENT` (the sensors' vector)."""

    p: np.ndarray
    v: np.ndarray
    euler: np.ndarray
    q: np.ndarray
    omega: np.ndarray


@jit
def measurement_vector(p: np.ndarray, v: np.ndarray, q: np.ndarray, omega: np.ndarray, n: np.ndarray,
                       noisy: bool, out: np.ndarray) -> None:
    """The measurement of the true state into ``out`` (16,) as [p_m, v_m, euler_m, q_m, omega_m]:
    p + n_p, v + n_v, delta(q) + n_delta, q(delta_m), omega + n_omega with the noise
    n = [n_p, n_delta, n_v, n_omega] (12,) (Table sim_params). ``noisy = False`` (n = 0): q_m is
    q itself, not its round trip through the Euler angles."""
    quat_to_euler_into(q, out[6:9])
    for i in range(3):
        out[i] = p[i] + n[i]
        out[3 + i] = v[i] + n[6 + i]
        out[6 + i] = out[6 + i] + n[3 + i]
        out[13 + i] = omega[i] + n[9 + i]
    if noisy:
        euler_to_quat_into(out[6:9], out[9:13])
    else:
        for i in range(4):
            out[9 + i] = q[i]


@jit
def sensors_measure_into(p: np.ndarray, v: np.ndarray, q: np.ndarray, omega: np.ndarray, noise: np.ndarray,
                         k: np.ndarray, noisy: bool, out: np.ndarray) -> int:
    """One measurement (Table sim_params noise; :func:`measurement_vector`) into ``out`` (16,), in one
    compiled call: with ``noisy``, the noise is row ``k[0]`` of the pre-drawn block ``noise`` (n, 12)
    (unit normals times the standard deviations) and ``k[0]`` advances; returns 1, with nothing
    changed, when the block is used up (draw the next block, set k[0] = 0, call again), else 0."""
    if not noisy:
        measurement_vector(p, v, q, omega, _NO_NOISE, False, out)
        return 0
    i = k[0]
    if i >= noise.shape[0]:
        return 1
    measurement_vector(p, v, q, omega, noise[i], True, out)
    k[0] = i + 1
    return 0


SENSORS_NOT_FINITE = -1
_NS, _NM = STATE.size, MEASUREMENT.size
"""Return code of :func:`sensors_io_step`: measured and written, but a value is not finite."""


@jit
def sensors_io_step(io: np.ndarray, noise: np.ndarray, k: np.ndarray, noisy: bool) -> int:
    """The sensors FMU's doStep in one compiled call: :func:`sensors_measure_into` of the true state
    ``io[0:13]`` = [p, v, q, omega] into ``io[13:29]`` (signals.STATE then signals.MEASUREMENT). Returns 1
    with nothing changed when the noise block is used up (refill, call again), SENSORS_NOT_FINITE when a
    written value is not finite, else 0."""
    out = io[_NS:_NS + _NM]
    if sensors_measure_into(io[0:3], io[3:6], io[6:10], io[10:13], noise, k, noisy, out) != 0:
        return 1
    for i in range(_NM):
        if not math.isfinite(out[i]):
            return SENSORS_NOT_FINITE
    return 0


def measurement_of(m: np.ndarray) -> Measurement:
    """The fields of a measurement vector (:data:`tedhr_fmu.signals.MEASUREMENT`) as views."""
    return Measurement._make(map(m.__getitem__, _MEASURED))


def _vec(a) -> np.ndarray:
    return np.asarray(a, dtype=float)


def exact_measurement(p, v, q, omega) -> Measurement:
    """The noiseless measurement of a true state (new arrays: it never aliases its inputs)."""
    return measurement_of(exact_measurement_vector(p, v, q, omega))


def exact_measurement_vector(p, v, q, omega) -> np.ndarray:
    """:func:`exact_measurement` as one new vector (:data:`tedhr_fmu.signals.MEASUREMENT`)."""
    m = np.empty(MEASUREMENT.size)
    measurement_vector(_vec(p), _vec(v), _vec(q), _vec(omega), _NO_NOISE, False, m)
    return m


class Sensors:
    """Adds seeded noise to the true state; ``enabled=False`` passes it through."""

    _BLOCK = 512

    def __init__(self, params: SensorParams | None = None) -> None:
        self.params = params or SensorParams()
        self._std = self.params.std()
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.Generator(np.random.PCG64(self.params.seed))
        self.noise = np.empty((0, 12))
        self.k = np.zeros(1, dtype=np.int64)  # next row of ``noise`` (an array: the kernel advances it)

    def refill(self, rows: int | None = None) -> None:
        """The next block of noise samples (one PCG64 stream, rows [p, delta, v, omega]): ``rows`` of them
        (default a block of 512), each normal times its standard deviation, drawn in compiled code
        (:mod:`tedhr_fmu.normals`). The stream is one sequence however it is cut into blocks, so a whole
        flight's rows drawn at once are the rows its blocks would hold."""
        self.noise = standard_normals(self._rng, self._BLOCK if rows is None else rows, self._std)
        self.k[0] = 0

    def draw(self) -> np.ndarray:
        """The next noise sample [n_p, n_delta, n_v, n_omega] (12,) in SI units."""
        if self.k[0] >= len(self.noise):
            self.refill()
        n = self.noise[self.k[0]]
        self.k[0] += 1
        return n

    def measure(self, p, v, q, omega) -> Measurement:
        """One measurement (one noise draw when enabled), in new arrays."""
        m = np.empty(16)
        self.measure_into(_vec(p), _vec(v), _vec(q), _vec(omega), m)
        return measurement_of(m)

    def measure_into(self, p: np.ndarray, v: np.ndarray, q: np.ndarray, omega: np.ndarray, out: np.ndarray,
                     draw: bool = True) -> None:
        """:meth:`measure` written into ``out`` (16,) in :data:`MEASUREMENT_OUTPUTS` order (float arrays in);
        ``draw = False``: the noiseless measurement, no draw."""
        noisy = draw and self.params.enabled
        if sensors_measure_into(p, v, q, omega, self.noise, self.k, noisy, out):
            self.refill()
            sensors_measure_into(p, v, q, omega, self.noise, self.k, noisy, out)

    def get_state(self) -> tuple:
        return (self._rng.bit_generator.state, self.noise.copy(), int(self.k[0]))

    def set_state(self, s: tuple) -> None:
        self._rng.bit_generator.state = s[0]
        self.noise = s[1].copy()
        self.k[0] = s[2]
