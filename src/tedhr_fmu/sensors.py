"""Feedback noise: additive zero-mean Gaussian noise with the paper's variances.

Table sim_params gives the variances of p, delta (Euler angles), v and omega; the measured
quaternion is the one of the noisy Euler angles (DESIGN.md section 4). Seeded, reproducible:
draws come from one PCG64 stream in the fixed order [p, delta, v, omega] per sample.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .params import SensorParams
from .rotations import euler_to_quat, quat_to_euler


class Measurement(NamedTuple):
    """Measured state under the plant's names; what the controllers read."""

    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    euler: np.ndarray
    omega: np.ndarray


def exact_measurement(p, v, q, omega) -> Measurement:
    """The noiseless measurement of a true state."""
    q = np.asarray(q, dtype=float)
    return Measurement(np.asarray(p, float), np.asarray(v, float), q, quat_to_euler(q), np.asarray(omega, float))


class Sensors:
    """Adds seeded noise to the true state; ``enabled=False`` passes it through."""

    _BLOCK = 512

    def __init__(self, params: SensorParams | None = None) -> None:
        self.params = params or SensorParams()
        self._std = self.params.std()
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.Generator(np.random.PCG64(self.params.seed))
        self._noise = np.empty((0, 12))
        self._k = 0

    def draw(self) -> np.ndarray:
        """The next noise sample [n_p, n_delta, n_v, n_omega] (12,) in SI units."""
        if self._k >= len(self._noise):
            self._noise = self._rng.standard_normal((self._BLOCK, 12)) * self._std
            self._k = 0
        n = self._noise[self._k]
        self._k += 1
        return n

    def measure(self, p, v, q, omega) -> Measurement:
        if not self.params.enabled:
            return exact_measurement(p, v, q, omega)
        n = self.draw()
        euler = quat_to_euler(np.asarray(q, dtype=float)) + n[3:6]
        return Measurement(np.asarray(p, float) + n[0:3], np.asarray(v, float) + n[6:9],
                           euler_to_quat(euler), euler, np.asarray(omega, float) + n[9:12])

    def get_state(self) -> tuple:
        return (self._rng.bit_generator.state, self._noise.copy(), self._k)

    def set_state(self, s: tuple) -> None:
        self._rng.bit_generator.state = s[0]
        self._noise = s[1].copy()
        self._k = s[2]
