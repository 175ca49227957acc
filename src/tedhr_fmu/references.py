"""Reference trajectories of the scenarios (docs/design.md §6), with analytic derivatives.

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

from ._jit import jit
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


@jit
def _circle(t: float, r: float, h: float, period: float, t0: float) -> np.ndarray:
    """Rows p, v, a, j of [r sin(w (t - t0)), r cos(w (t - t0)), h], w = 2 pi / period."""
    w = 2.0 * math.pi / period
    s, c = math.sin(w * (t - t0)), math.cos(w * (t - t0))
    out = np.zeros((4, 3))
    out[0, 0], out[0, 1], out[0, 2] = r * s, r * c, h
    out[1, 0], out[1, 1] = r * w * c, -r * w * s
    out[2, 0], out[2, 1] = -r * w * w * s, -r * w * w * c
    out[3, 0], out[3, 1] = -r * w ** 3 * c, r * w ** 3 * s
    return out


@jit
def _position(t: float, r: float, h: float, period: float, t0: float, coef: np.ndarray) -> np.ndarray:
    """Rows p, v, a, j: rest before 0, the take-off polynomial sum_n coef[n] t^n on (0, t0), then the circle."""
    if t >= t0:
        return _circle(t, r, h, period, t0)
    out = np.zeros((4, 3))
    if t <= 0.0:
        return out
    for k in range(4):
        for n in range(k, 8):
            f = 1.0
            for m in range(n - k + 1, n + 1):
                f *= m  # n! / (n - k)!
            tp = f * t ** (n - k)
            for i in range(3):
                out[k, i] += tp * coef[n, i]
    return out


@dataclass(frozen=True)
class CircleWithTakeoff:
    """Take-off (C^3 polynomial) then circle; docs/design.md defaults."""

    radius: float = 2.0
    height: float = 1.0
    period: float = 10.0
    t_takeoff: float = 5.0

    def __post_init__(self) -> None:
        for name, lo in (("radius", 0.0), ("height", 0.0), ("period", 1e-9), ("t_takeoff", 1e-9)):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= lo):
                raise ValueError(f"{name} = {v!r}; allowed a finite value >= {lo:g}")
        # 7th-order polynomial per axis from rest at 0 to the circle's p, v, a, j at t_takeoff
        end = _circle(self.t_takeoff, self.radius, self.height, self.period, self.t_takeoff)
        object.__setattr__(self, "_coef", poly7_coefficients(np.zeros((4, 3)), end, self.t_takeoff))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a, j) at t."""
        out = _position(float(t), self.radius, self.height, self.period, self.t_takeoff, self._coef)
        return out[0], out[1], out[2], out[3]


@jit
def _euler(t: float, times: np.ndarray, angles: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """Rows delta, delta', delta'' of the piecewise-linear schedule (first segment held before it)."""
    out = np.zeros((3, 3))
    i = -1
    for k in range(len(times)):
        if times[k] <= t:
            i = k
    if i < 0:
        out[0] = angles[0]
        return out
    for c in range(3):
        out[0, c] = angles[i, c] + rates[i, c] * (t - times[i])
        out[1, c] = rates[i, c]
    return out


@jit
def _compose(pos: np.ndarray, att: np.ndarray) -> np.ndarray:
    """[p, v, a, j, delta, delta', delta'', q, omega, omega'] (31,) from rows p..j and delta..delta'':
    q = q(delta), omega = W(delta) delta', omega' = W'(delta) delta' + W(delta) delta''."""
    e, ed, edd = att[0], att[1], att[2]
    W = euler_rate_matrix(e)
    out = np.empty(31)
    out[0:12] = pos.reshape(12)
    out[12:21] = att.reshape(9)
    out[21:25] = euler_to_quat(e)
    out[25:28] = W @ ed
    out[28:31] = euler_rate_matrix_dot(e, ed) @ ed + W @ edd
    return out


@jit
def _sample(t, r, h, period, t0, coef, times, angles, rates) -> np.ndarray:
    return _compose(_position(t, r, h, period, t0, coef), _euler(t, times, angles, rates))


def _split(o: np.ndarray) -> RefSample:
    return RefSample(o[0:3], o[3:6], o[6:9], o[9:12], o[12:15], o[15:18], o[18:21], o[21:25], o[25:28], o[28:31])


def reference_sample(p, v, a, j, euler, euler_dot, euler_ddot) -> RefSample:
    """A RefSample from position derivatives and ZYX Euler angles with two derivatives
    (q_r and the body-rate reference follow as in :class:`Reference`)."""
    pos = np.array([p, v, a, j], dtype=float)
    att = np.array([euler, euler_dot, euler_ddot], dtype=float)
    return _split(_compose(pos, att))


def poly7_coefficients(start: np.ndarray, end: np.ndarray, T: float) -> np.ndarray:
    """Coefficients c (8, n) of x(tau) = sum_k c_k tau^k with x and its first three derivatives = ``start`` (4, n)
    at tau = 0 and ``end`` (4, n) at tau = T: the C^3 join of the take-off and of set-points."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    A = np.zeros((8, 8))
    for k in range(4):
        for n in range(k, 8):
            c = math.factorial(n) / math.factorial(n - k)
            A[k, n] = c if n == k else 0.0
            A[4 + k, n] = c * T ** (n - k)
    return np.linalg.solve(A, np.vstack([start, end]))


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
        n = len(self.times)
        object.__setattr__(self, "_arrays", (np.array(self.times, float), arr[:n].copy(), arr[n:].copy()))

    @classmethod
    def steps_deg(cls, times: Sequence[float], angles_deg: Sequence[Sequence[float]]) -> "EulerSchedule":
        return cls(tuple(float(t) for t in times),
                   tuple(tuple(math.radians(a) for a in ang) for ang in angles_deg),
                   tuple((0.0, 0.0, 0.0) for _ in times))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(delta, delta', delta'') at t."""
        out = _euler(float(t), *self._arrays)
        return out[0], out[1], out[2]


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
        return _split(self.sample_vector(t))

    def sample_vector(self, t: float) -> np.ndarray:
        """The sample as one (31,) vector in :class:`RefSample` field order
        [p, v, a, j, euler, euler_dot, euler_ddot, q, omega, omega_dot]."""
        pos, att = self.position, self.attitude
        return _sample(float(t), pos.radius, pos.height, pos.period, pos.t_takeoff, pos._coef, *att._arrays)


SCHEDULES = {"steps": steps_schedule, "ramps": ramps_schedule, "level": level_schedule}


def make_reference(attitude: str = "steps", radius: float = 2.0, height: float = 1.0,
                   period: float = 10.0, t_takeoff: float = 5.0) -> Reference:
    """The reference of a scenario: ``attitude`` is 'steps' (A, B), 'ramps' (C) or 'level' (hover)."""
    if attitude not in SCHEDULES:
        raise ValueError(f"unknown attitude schedule {attitude!r}; choose one of {sorted(SCHEDULES)}")
    return Reference(CircleWithTakeoff(radius, height, period, t_takeoff), SCHEDULES[attitude]())
