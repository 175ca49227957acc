"""Reference trajectories of the scenarios (DESIGN.md section 6), with analytic derivatives.

Position: a C^3 take-off, a 7th-order polynomial per axis from rest at the origin to the
circle state (position, velocity, acceleration, jerk) at ``t_takeoff``, then the circle
``[r sin(2 pi (t - t0)/T), r cos(2 pi (t - t0)/T), h]`` (r = 0 is a hover at height h).
Attitude: piecewise-linear ZYX Euler angles (steps: zero rate; ramps: constant rate), so
delta_r'' = 0 inside every segment. Body rate reference omega_r = W(delta_r) delta_r' and
omega_r' = W'(delta_r) delta_r' + W(delta_r) delta_r''.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from .rotations import euler_rate_matrix, euler_rate_matrix_dot, euler_to_quat


class RefSample(NamedTuple):
    """Reference at one instant, under the reference FMU's names (SI, rad)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    euler: np.ndarray
    euler_dot: np.ndarray
    euler_ddot: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    omega_dot: np.ndarray


@dataclass(frozen=True)
class CircleWithTakeoff:
    """Take-off (C^3 polynomial) then circle; DESIGN.md defaults."""

    radius: float = 2.0
    height: float = 1.0
    period: float = 10.0
    t_takeoff: float = 5.0

    def __post_init__(self) -> None:
        for name, lo in (("radius", 0.0), ("height", 0.0), ("period", 1e-9), ("t_takeoff", 1e-9)):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= lo):
                raise ValueError(f"{name} = {v!r}; allowed a finite value >= {lo:g}")
        # 7th-order polynomial coefficients (3 axes x 8) matching rest at 0 and the circle at T.
        T = self.t_takeoff
        end = np.array(self._circle(T))  # (4, 3): p, v, a, j
        A = np.zeros((8, 8))
        b = np.zeros((8, 3))
        for k in range(4):  # derivative order k at 0 and at T
            for n in range(k, 8):
                c = math.factorial(n) / math.factorial(n - k)
                A[k, n] = c * (0.0 ** (n - k) if n > k else 1.0)
                A[4 + k, n] = c * T ** (n - k)
            b[4 + k] = end[k]
        object.__setattr__(self, "_coef", np.linalg.solve(A, b))  # (8, 3)

    def _circle(self, t: float):
        r, w = self.radius, 2.0 * math.pi / self.period
        s, c = math.sin(w * (t - self.t_takeoff)), math.cos(w * (t - self.t_takeoff))
        p = np.array([r * s, r * c, self.height])
        v = np.array([r * w * c, -r * w * s, 0.0])
        a = np.array([-r * w * w * s, -r * w * w * c, 0.0])
        j = np.array([-r * w ** 3 * c, r * w ** 3 * s, 0.0])
        return p, v, a, j

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a, j) at t."""
        if t >= self.t_takeoff:
            return self._circle(t)
        if t <= 0.0:
            z = np.zeros(3)
            return z, z.copy(), z.copy(), z.copy()
        out = []
        for k in range(4):
            powers = np.array([math.factorial(n) / math.factorial(n - k) * t ** (n - k) if n >= k else 0.0
                               for n in range(8)])
            out.append(powers @ self._coef)
        return out[0], out[1], out[2], out[3]


@dataclass(frozen=True)
class EulerSchedule:
    """Piecewise-linear Euler angles: from ``times[i]`` on, ``angles[i] + rates[i] (t - times[i])``.

    Angles in rad, rates in rad/s; before ``times[0]`` the first segment is held constant.
    """

    times: tuple[float, ...]
    angles: tuple[tuple[float, float, float], ...]
    rates: tuple[tuple[float, float, float], ...]

    def __post_init__(self) -> None:
        if not (len(self.times) == len(self.angles) == len(self.rates) >= 1):
            raise ValueError("EulerSchedule needs equally many times, angles and rates (at least one)")
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError(f"EulerSchedule times must increase strictly, got {list(self.times)}")
        arr = np.array(self.angles + self.rates, dtype=float)
        if arr.shape != (2 * len(self.times), 3) or not np.all(np.isfinite(arr)):
            raise ValueError("EulerSchedule angles and rates must be finite triples [phi, theta, psi]")

    @classmethod
    def steps_deg(cls, times: Sequence[float], angles_deg: Sequence[Sequence[float]]) -> "EulerSchedule":
        return cls(tuple(float(t) for t in times),
                   tuple(tuple(math.radians(a) for a in ang) for ang in angles_deg),
                   tuple((0.0, 0.0, 0.0) for _ in times))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(delta, delta', delta'') at t."""
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        if i < 0:
            return np.array(self.angles[0]), np.zeros(3), np.zeros(3)
        rate = np.array(self.rates[i])
        return np.array(self.angles[i]) + rate * (t - self.times[i]), rate, np.zeros(3)


def steps_schedule() -> EulerSchedule:
    """Scenario A/B attitude steps (deg): 0-10 [0,0,0]; 10-20 [-7,0,90]; 20-30 [-7,3.5,135];
    30-40 [0,3.5,180]; 40-50 [0,7,225]; 50- [7,7,270]."""
    return EulerSchedule.steps_deg(
        [0, 10, 20, 30, 40, 50],
        [[0, 0, 0], [-7, 0, 90], [-7, 3.5, 135], [0, 3.5, 180], [0, 7, 225], [7, 7, 270]])


def ramps_schedule() -> EulerSchedule:
    """Scenario C: phi = -5.71 deg, theta = 0 from 10 s; psi ramps continuously at 9 deg/s
    (10-25 s), 18 deg/s (25-40 s), 36 deg/s (40 s on)."""
    phi = math.radians(-5.71)
    psi25 = math.radians(9.0 * 15.0)
    psi40 = psi25 + math.radians(18.0 * 15.0)
    r = math.radians
    return EulerSchedule((0.0, 10.0, 25.0, 40.0),
                         ((0.0, 0.0, 0.0), (phi, 0.0, 0.0), (phi, 0.0, psi25), (phi, 0.0, psi40)),
                         ((0.0, 0.0, 0.0), (0.0, 0.0, r(9.0)), (0.0, 0.0, r(18.0)), (0.0, 0.0, r(36.0))))


def level_schedule() -> EulerSchedule:
    return EulerSchedule((0.0,), ((0.0, 0.0, 0.0),), ((0.0, 0.0, 0.0),))


@dataclass(frozen=True)
class Reference:
    """Position and attitude reference; ``sample(t)`` gives every derivative the controllers use."""

    position: CircleWithTakeoff
    attitude: EulerSchedule

    def sample(self, t: float) -> RefSample:
        p, v, a, j = self.position(t)
        e, ed, edd = self.attitude(t)
        W = euler_rate_matrix(e)
        omega = W @ ed
        omega_dot = euler_rate_matrix_dot(e, ed) @ ed + W @ edd
        return RefSample(p, v, a, j, e, ed, edd, euler_to_quat(e), omega, omega_dot)


SCHEDULES = {"steps": steps_schedule, "ramps": ramps_schedule, "level": level_schedule}


def make_reference(attitude: str = "steps", radius: float = 2.0, height: float = 1.0,
                   period: float = 10.0, t_takeoff: float = 5.0) -> Reference:
    """The reference of a scenario: ``attitude`` is 'steps' (A, B), 'ramps' (C) or 'level' (hover)."""
    if attitude not in SCHEDULES:
        raise ValueError(f"unknown attitude schedule {attitude!r}; choose one of {sorted(SCHEDULES)}")
    return Reference(CircleWithTakeoff(radius, height, period, t_takeoff), SCHEDULES[attitude]())
