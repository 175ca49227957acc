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
from .signals import REFERENCE
from .rotations import euler_rate_matrix_dot_into, euler_rate_matrix_into, euler_to_quat_into
from .small_linalg import matvec_into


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
def _circle_into(t: float, r: float, h: float, period: float, t0: float, out: np.ndarray) -> None:
    """Rows p, v, a, j (row-major into ``out`` (12,)) of [r sin(w (t - t0)), r cos(w (t - t0)), h], w = 2 pi / period."""
    w = 2.0 * math.pi / period
    s, c = math.sin(w * (t - t0)), math.cos(w * (t - t0))
    for i in range(12):
        out[i] = 0.0
    out[0], out[1], out[2] = r * s, r * c, h
    out[3], out[4] = r * w * c, -r * w * s
    out[6], out[7] = -r * w * w * s, -r * w * w * c
    out[9], out[10] = -r * w ** 3 * c, r * w ** 3 * s


@jit
def _circle(t: float, r: float, h: float, period: float, t0: float) -> np.ndarray:
    """Rows p, v, a, j of [r sin(w (t - t0)), r cos(w (t - t0)), h], w = 2 pi / period."""
    out = np.empty(12)
    _circle_into(t, r, h, period, t0, out)
    return out.reshape(4, 3)


@jit
def _position_into(t: float, r: float, h: float, period: float, t0: float, coef: np.ndarray,
                   out: np.ndarray) -> None:
    """Rows p, v, a, j (row-major, (12,)): rest before 0, the take-off polynomial sum_n coef[n] t^n on (0, t0)
    (eqn:trj:p's C^3 join), then the circle."""
    if t >= t0:
        _circle_into(t, r, h, period, t0, out)
        return
    for i in range(12):
        out[i] = 0.0
    if t <= 0.0:
        return
    for k in range(4):
        for n in range(k, 8):
            f = 1.0
            for m in range(n - k + 1, n + 1):
                f *= m  # n! / (n - k)!
            tp = f * t ** (n - k)
            for i in range(3):
                out[3 * k + i] += tp * coef[n, i]


@jit
def _position(t: float, r: float, h: float, period: float, t0: float, coef: np.ndarray) -> np.ndarray:
    """Rows p, v, a, j of :func:`_position_into` as a (4, 3) array."""
    out = np.empty(12)
    _position_into(t, r, h, period, t0, coef, out)
    return out.reshape(4, 3)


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
def _euler_into(t: float, times: np.ndarray, angles: np.ndarray, rates: np.ndarray, out: np.ndarray) -> None:
    """Rows delta, delta', delta'' (row-major, (9,)) of the piecewise-linear schedule (first segment held
    before it)."""
    for c in range(9):
        out[c] = 0.0
    i = -1
    for k in range(len(times)):
        if times[k] <= t:
            i = k
    if i < 0:
        for c in range(3):
            out[c] = angles[0, c]
        return
    for c in range(3):
        out[c] = angles[i, c] + rates[i, c] * (t - times[i])
        out[3 + c] = rates[i, c]


@jit
def _euler(t: float, times: np.ndarray, angles: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """Rows delta, delta', delta'' of the piecewise-linear schedule (first segment held before it)."""
    out = np.empty(9)
    _euler_into(t, times, angles, rates, out)
    return out.reshape(3, 3)


REF_SIZE = 31
"""Size of a reference sample vector (RefSample field order)."""
REF_WORK = 24
"""Size of the scratch array of :func:`reference_sample_into` and :func:`compose_into`."""


@jit
def compose_into(out: np.ndarray, work: np.ndarray) -> None:
    """Complete the sample vector ``out`` (31,) whose rows p..j (out[0:12]) and delta..delta'' (out[12:21])
    are set: q_r = q(delta), omega_r = W(delta) delta', omega_r' = W'(delta) delta' + W(delta) delta''
    (the flatness relations of eq:diff_state). ``work``: REF_WORK floats. The products are
    :mod:`tedhr_fmu.small_linalg`'s loops (the same roundings on every machine)."""
    e, ed, edd = out[12:15], out[15:18], out[18:21]
    W = work[0:9].reshape((3, 3))
    Wd = work[9:18].reshape((3, 3))
    euler_rate_matrix_into(e, W)
    euler_rate_matrix_dot_into(e, ed, Wd)
    euler_to_quat_into(e, out[21:25])
    matvec_into(W, ed, out[25:28])
    a, b = work[18:21], work[21:24]
    matvec_into(Wd, ed, a)
    matvec_into(W, edd, b)
    for i in range(3):
        out[28 + i] = a[i] + b[i]


@jit
def _compose(pos: np.ndarray, att: np.ndarray) -> np.ndarray:
    """[p, v, a, j, delta, delta', delta'', q, omega, omega'] (31,) from rows p..j and delta..delta''."""
    out = np.empty(REF_SIZE)
    out[0:12] = pos.reshape(12)
    out[12:21] = att.reshape(9)
    compose_into(out, np.empty(REF_WORK))
    return out


@jit
def reference_sample_into(t: float, shape: np.ndarray, coef: np.ndarray, times: np.ndarray, angles: np.ndarray,
                          rates: np.ndarray, out: np.ndarray, work: np.ndarray) -> None:
    """The scenario reference at t into ``out`` (31,) in RefSample order, in one compiled call, without
    allocating: position take-off + circle (eqn:trj:p; shape = [radius, height, period, t_takeoff],
    coef: the take-off polynomial), Euler schedule (times, angles, rates) and :func:`compose_into`."""
    _position_into(t, shape[0], shape[1], shape[2], shape[3], coef, out[0:12])
    _euler_into(t, times, angles, rates, out[12:21])
    compose_into(out, work)


@jit
def reference_io_step(t: float, shape: np.ndarray, coef: np.ndarray, times: np.ndarray, angles: np.ndarray,
                      rates: np.ndarray, out: np.ndarray, work: np.ndarray) -> bool:
    """The reference FMU's outputs at t in one compiled call: :func:`reference_sample_into` into ``out``
    (31,); True when every value is finite."""
    reference_sample_into(t, shape, coef, times, angles, rates, out, work)
    for i in range(out.shape[0]):
        if not math.isfinite(out[i]):
            return False
    return True


def ref_sample_of(o: np.ndarray) -> RefSample:
    """The fields of a reference vector (:data:`tedhr_fmu.signals.REFERENCE`) as views."""
    return RefSample._make(map(o.__getitem__, _REF_SLICES))


_REF_SLICES = tuple(REFERENCE.slices.values())


def reference_sample(p, v, a, j, euler, euler_dot, euler_ddot) -> RefSample:
    """A RefSample from position derivatives and ZYX Euler angles with two derivatives
    (q_r and the body-rate reference follow as in :class:`Reference`)."""
    pos = np.array([p, v, a, j], dtype=float)
    att = np.array([euler, euler_dot, euler_ddot], dtype=float)
    return ref_sample_of(_compose(pos, att))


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

    def __post_init__(self) -> None:
        pos = self.position
        object.__setattr__(self, "shape", np.array([pos.radius, pos.height, pos.period, pos.t_takeoff], float))

    def sample(self, t: float) -> RefSample:
        return ref_sample_of(self.sample_vector(t))

    def sample_vector(self, t: float) -> np.ndarray:
        """The sample as one (31,) vector in :class:`RefSample` field order
        [p, v, a, j, euler, euler_dot, euler_ddot, q, omega, omega_dot]."""
        out = np.empty(REF_SIZE + REF_WORK)  # scratch per call: a Reference may be shared between threads
        reference_sample_into(float(t), self.shape, self.position._coef, *self.attitude._arrays, out[:REF_SIZE],
                              out[REF_SIZE:])
        return out[:REF_SIZE]

    def kernel_args(self) -> tuple:
        """(shape, coef, times, angles, rates): the arrays :func:`reference_sample_into` takes for this reference."""
        return (self.shape, self.position._coef, *self.attitude._arrays)


SCHEDULES = {"steps": steps_schedule, "ramps": ramps_schedule, "level": level_schedule}


def make_reference(attitude: str = "steps", radius: float = 2.0, height: float = 1.0,
                   period: float = 10.0, t_takeoff: float = 5.0) -> Reference:
    """The reference of a scenario: ``attitude`` is 'steps' (A, B), 'ramps' (C) or 'level' (hover)."""
    if attitude not in SCHEDULES:
        raise ValueError(f"unknown attitude schedule {attitude!r}; choose one of {sorted(SCHEDULES)}")
    return Reference(CircleWithTakeoff(radius, height, period, t_takeoff), SCHEDULES[attitude]())
