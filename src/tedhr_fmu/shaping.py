"""Reference shaping: smooth, bounded references from step-like set-points.

Operators and ground stations command set-points that jump (a position, a velocity, a yaw,
an attitude). The controllers need references with continuous derivatives: the HC uses
``p_r`` up to its third derivative and the attitude reference with its body rate and
rate derivative. This module turns a stream of set-points into such references; it knows
nothing of MAVLink (the bridge converts frames and calls it).

Method (the same 7th-order polynomial as :class:`~tedhr_fmu.references.CircleWithTakeoff`):
when a new set-point arrives at time t0, every axis i gets the 7th-order polynomial on
[t0, t0 + T] that starts at the current reference state (x, x', x'', x''') and ends on the
set-point's target motion at t0 + T with zero jerk; after t0 + T the reference follows the
target motion ``s(t) = x1 + v1 (t - t1) + a1 (t - t1)^2 / 2``. So x, x', x'' and x''' are
continuous at every switch (C^3). Each axis gets its own duration T (an axis with little to do is
not stretched over a long join, which would let its initial jerk build up large excursions); it starts from the rest-to-rest estimates of the 7th-order "smoothstep"
s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7, whose peaks are
max s' = 35/16, max s'' = 7.513, max s''' = 52.5 (per unit distance and unit time),

    T = max(t_min, 2.1875 D / v_max, sqrt(7.513 D / a_max), (52.5 D / j_max)^(1/3), 1.875 dV / a_max),

and is lengthened (x1.3 at a time, at most 12 times) until the polynomial, sampled at 33
points, respects the per-axis bounds on |x'| and |x''| (each widened by 2 %, and to what the
start or end state itself carries); after the 12th lengthening it is used as it is. A set-point gives, per axis, a position, a velocity,
an acceleration or any combination (NaN = not given):

- position given: target motion p + v tau + a tau^2 / 2 from the set-point's time
  (v, a default 0), i.e. a moving target when a velocity feed-forward is given;
- only velocity (and maybe acceleration): x' ends at v1, the end position is free and taken
  as x0 + T (v0 + v1)/2 + T^2 (a0 - a1)/12 (trapezoid rule with end correction);
- only acceleration: x'' ends at a1, x' at v0 + T (a0 + a1)/2, the position as above;
- nothing: the axis keeps its previous target.

Angles are shaped the same way (ZYX Euler angles with rate bounds); :func:`nearest_angle`
unwraps a commanded angle to the representation closest to the current one so that a
yaw set-point never makes the vehicle turn the long way round.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import ParameterError
from .references import RefSample, poly7_coefficients, reference_sample

_FACT = [math.factorial(n) for n in range(8)]
_DER = np.array([[_FACT[n] / _FACT[n - k] if n >= k else 0.0 for n in range(8)] for k in range(4)])
_EXP = np.array([[max(n - k, 0) for n in range(8)] for k in range(4)], dtype=float)
_TAUS = np.linspace(0.0, 1.0, 33)
SMOOTHSTEP_PEAKS = (35.0 / 16.0, 7.5132, 52.5)
"""max |s'|, |s''|, |s'''| of the 7th-order rest-to-rest smoothstep on [0, 1]."""


def poly7_eval(c: np.ndarray, tau) -> np.ndarray:
    """(x, x', x'', x''') of the polynomial ``c`` (8, n) at tau: (4, n), or (m, 4, n) for m taus."""
    tau = np.asarray(tau, dtype=float)
    basis = _DER * np.power.outer(tau, _EXP) if tau.ndim else _DER * tau ** _EXP
    return basis @ c


def nearest_angle(target: float, current: float) -> float:
    """``target`` + 2 pi k closest to ``current`` [rad]."""
    return current + math.remainder(target - current, 2.0 * math.pi)


@dataclass(frozen=True)
class ShapingLimits:
    """Per-axis bounds of the shaped reference (broadcast to the number of axes)."""

    v_max: tuple[float, ...] = (2.0, 2.0, 1.0)     # |x'| [unit/s]
    a_max: tuple[float, ...] = (2.0, 2.0, 2.0)     # |x''| [unit/s^2]
    j_max: tuple[float, ...] = (10.0, 10.0, 10.0)  # |x'''| used for the first estimate [unit/s^3]
    t_min: float = 0.5                             # shortest join [s]

    def __post_init__(self) -> None:
        for name in ("v_max", "a_max", "j_max"):
            arr = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                raise ParameterError(f"{name} = {arr.tolist()}; allowed finite values > 0")
            object.__setattr__(self, name, tuple(float(x) for x in arr))
        if not (math.isfinite(self.t_min) and self.t_min > 0):
            raise ParameterError(f"t_min = {self.t_min!r}; allowed a finite value > 0 [s]")


class SmoothTarget:
    """An n-axis C^3 reference that joins set-points with 7th-order polynomials.

    ``set_target(t, x=None, v=None, a=None)`` at non-decreasing times; ``__call__(t)`` gives
    (x, x', x'', x''') as four (n,) arrays. NaN components (or None) mean "not given".
    """

    def __init__(self, x0, limits: ShapingLimits | None = None) -> None:
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        self.n = x0.size
        self.limits = limits or ShapingLimits()
        self.reset(0.0, x0)

    def _lim(self, name: str) -> np.ndarray:
        return np.broadcast_to(np.asarray(getattr(self.limits, name), dtype=float), (self.n,))

    def reset(self, t: float, x0) -> None:
        """Rest at ``x0`` from time t (no join)."""
        x0 = np.asarray(x0, dtype=float).reshape(self.n)
        if not np.all(np.isfinite(x0)):
            raise ValueError(f"SmoothTarget.reset: non-finite state {x0.tolist()}")
        self._t0 = float(t)
        self._T = np.zeros(self.n)           # join duration per axis
        self._coef = np.zeros((8, self.n))
        self._coef[0] = x0
        self._end = np.zeros((3, self.n))  # x1, v1, a1 of the target motion at t0 + T
        self._end[0] = x0
        self._spec = np.full((3, self.n), np.nan)  # last given (x, v, a) per axis
        self._spec[0] = x0
        self._t_spec = np.full(self.n, float(t))  # time each axis' target was given

    def set_limits(self, limits: ShapingLimits) -> None:
        self.limits = limits

    @property
    def t_end(self) -> float:
        """End of the current join (the slowest axis) [s]."""
        return self._t0 + float(np.max(self._T))

    def settled(self, t: float) -> bool:
        return t >= self.t_end

    def target(self) -> np.ndarray:
        """The target motion (x1, v1, a1) (3, n) at the end of the join."""
        return self._end.copy()

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        tau = t - self._t0
        tc = np.clip(tau, 0.0, self._T)
        basis = _DER[:, :, None] * tc[None, None, :] ** _EXP[:, :, None]  # (4, 8, n)
        s = np.einsum("kni,ni->ki", basis, self._coef)
        d = tau - self._T
        after = d > 0.0
        if np.any(after):
            x1, v1, a1 = self._end
            dd = np.where(after, d, 0.0)
            s[0] = np.where(after, x1 + v1 * dd + 0.5 * a1 * dd * dd, s[0])
            s[1] = np.where(after, v1 + a1 * dd, s[1])
            s[2] = np.where(after, a1, s[2])
            s[3] = np.where(after, 0.0, s[3])
        return s[0], s[1], s[2], s[3]

    def _end_state(self, start: np.ndarray, spec: np.ndarray, t_spec: np.ndarray, t0: float,
                   T: np.ndarray) -> np.ndarray:
        x0, v0, a0 = start[0], start[1], start[2]
        px, pv, pa = spec
        a1 = np.where(np.isfinite(pa), pa, 0.0)
        v1 = np.where(np.isfinite(pv), pv, np.where(np.isfinite(pa) & ~np.isfinite(px), v0 + 0.5 * T * (a0 + a1), 0.0))
        tau = t0 + T - t_spec
        x_free = x0 + 0.5 * T * (v0 + v1) + T * T * (a0 - a1) / 12.0
        x1 = np.where(np.isfinite(px), px + v1 * tau + 0.5 * a1 * tau * tau, x_free)
        end = np.zeros((4, self.n))
        end[0], end[1], end[2] = x1, v1, a1
        return end

    def _coefficients(self, start: np.ndarray, end: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Per-axis :func:`poly7_coefficients` with per-axis durations, in one batched solve."""
        c = np.zeros((8, self.n))
        c[:4] = start / np.array(_FACT[:4], dtype=float)[:, None]
        Tp = T[:, None, None] ** _EXP[None, :, :]                 # (n, 4, 8)
        full = _DER[None, :, :] * Tp                               # d^k/dtau^k of tau^m at T
        A = full[:, :, 4:]                                         # (n, 4, 4)
        b = end.T - np.einsum("ikm,mi->ik", full[:, :, :4], c[:4])  # (n, 4)
        c[4:] = np.linalg.solve(A, b[:, :, None])[:, :, 0].T
        return c

    def _join(self, t: float, start: np.ndarray, spec: np.ndarray, t_spec: np.ndarray) -> float:
        T = self._duration(start, spec, t_spec, float(t))
        end = self._end_state(start, spec, t_spec, float(t), T)
        self._coef = self._coefficients(start, end, T)
        self._t0, self._T, self._t_spec = float(t), T, t_spec
        self._end = end[:3].copy()
        return float(np.max(T))

    def set_target(self, t: float, x=None, v=None, a=None) -> float:
        """Join the target motion given at time t; returns the join duration (slowest axis) [s]."""
        spec = self._spec.copy()
        given = np.zeros(self.n, dtype=bool)
        rows = []
        for val in (x, v, a):
            arr = np.full(self.n, np.nan) if val is None else np.asarray(val, dtype=float).reshape(self.n)
            if np.any(np.isinf(arr)):
                raise ValueError(f"SmoothTarget.set_target: infinite component in {arr.tolist()}")
            rows.append(arr)
            given |= np.isfinite(arr)
        for i in range(self.n):
            if given[i]:
                spec[:, i] = [rows[0][i], rows[1][i], rows[2][i]]
        start = np.array(self(t))
        t_spec = self._t_spec.copy()
        t_spec[given] = float(t)
        self._spec = spec
        return self._join(t, start, spec, t_spec)

    def hold(self, t: float) -> float:
        """Come to rest as soon as the bounds allow; the resting point becomes the target."""
        start = np.array(self(t))
        spec = np.full((3, self.n), np.nan)
        spec[1] = 0.0  # velocity 0, position free: stop where the braking polynomial ends
        T = self._join(t, start, spec, np.full(self.n, float(t)))
        self._spec = np.full((3, self.n), np.nan)
        self._spec[0] = self._end[0]
        return T

    def _duration(self, start: np.ndarray, spec: np.ndarray, t_spec: np.ndarray, t0: float) -> np.ndarray:
        """Per-axis join durations: the bound estimates, lengthened until the sampled profile fits; an axis
        that still does not fit after 12 lengthenings gets the duration of a search over shorter and longer
        ones (:meth:`_search`) instead."""
        vmax, amax, jmax = self._lim("v_max"), self._lim("a_max"), self._lim("j_max")
        s1, s2, s3 = SMOOTHSTEP_PEAKS
        e0 = self._end_state(start, spec, t_spec, t0, np.zeros(self.n))
        D = np.abs(e0[0] - start[0])
        dV = np.abs(e0[1] - start[1])
        T = np.maximum.reduce([np.full(self.n, self.limits.t_min), s1 * D / vmax, np.sqrt(s2 * D / amax),
                               np.cbrt(s3 * D / jmax), 1.875 * dV / amax])
        ok = np.zeros(self.n, dtype=bool)
        for _ in range(12):
            end = self._end_state(start, spec, t_spec, t0, T)
            # moving targets: re-estimate T from the distance at the end time
            T = np.maximum(T, s1 * np.abs(end[0] - start[0]) / vmax)
            ok = self._excess(start, spec, t_spec, t0, T) <= 1.0
            if np.all(ok):
                return T
            T = np.where(ok, T, T * 1.3)
        return np.where(ok, T, self._search(start, spec, t_spec, t0, T))

    def _excess(self, start: np.ndarray, spec: np.ndarray, t_spec: np.ndarray, t0: float,
                T: np.ndarray) -> np.ndarray:
        """Per axis, how far the sampled join of durations T exceeds its bounds: max(|x'| / v_lim,
        |x''| / a_lim) over 33 samples (<= 1: it fits), the limits widened to what the start or end state
        themselves carry (and 2 %)."""
        end = self._end_state(start, spec, t_spec, t0, T)
        c = self._coefficients(start, end, T)
        tau = _TAUS[None, :] * T[:, None]                              # (n, 33)
        basis = _DER[None, None, 1:3, :] * tau[:, :, None, None] ** _EXP[None, None, 1:3, :]  # (n, 33, 2, 8)
        prof = np.einsum("iskm,mi->iks", basis, c)                     # (n, 2, 33): x', x''
        vlim = np.maximum(self._lim("v_max"), np.maximum(np.abs(start[1]), np.abs(end[1]))) * 1.02
        alim = np.maximum(self._lim("a_max"), np.maximum(np.abs(start[2]), np.abs(end[2]))) * 1.02
        return np.maximum(np.max(np.abs(prof[:, 0]), axis=1) / vlim, np.max(np.abs(prof[:, 1]), axis=1) / alim)

    def _search(self, start: np.ndarray, spec: np.ndarray, t_spec: np.ndarray, t0: float,
                T_long: np.ndarray) -> np.ndarray:
        """Per axis, the shortest of 64 durations from t_min to ``T_long`` (geometric) whose join fits, else
        the one that exceeds its bounds least. Why: from a start that is still accelerating (a goto during
        a climb), a longer polynomial join is not a gentler one -- the start's velocity and acceleration
        carried over a long join run away (a goto 0.5 s into a take-off was planned as a 74 s join that
        climbed to 1161 m) -- so lengthening alone can make it worse."""
        grid = np.geomspace(self.limits.t_min, np.maximum(T_long, self.limits.t_min * 1.0001), 64)  # (64, n)
        excess = np.array([self._excess(start, spec, t_spec, t0, Tk) for Tk in grid])  # (64, n)
        fits = excess <= 1.0
        first = np.argmax(fits, axis=0)
        best = np.where(fits.any(axis=0), first, np.argmin(excess, axis=0))
        return grid[best, np.arange(self.n)]


ref_sample = reference_sample  # the core relations of tedhr_fmu.references


class ShapedReference:
    """Position and attitude references from set-points, as a core :class:`Reference`.

    ``position`` shapes p (world, m) and ``attitude`` the ZYX Euler angles (rad);
    :meth:`sample` returns a :class:`~tedhr_fmu.references.RefSample` (:func:`ref_sample`).
    """

    def __init__(self, p0=(0.0, 0.0, 0.0), euler0=(0.0, 0.0, 0.0),
                 position_limits: ShapingLimits | None = None,
                 attitude_limits: ShapingLimits | None = None) -> None:
        self.position = SmoothTarget(p0, position_limits or ShapingLimits())
        self.attitude = SmoothTarget(euler0, attitude_limits or ShapingLimits(
            v_max=(math.radians(45.0),) * 3, a_max=(math.radians(90.0),) * 3,
            j_max=(math.radians(500.0),) * 3))

    def reset(self, t: float, p0, euler0) -> None:
        self.position.reset(t, p0)
        self.attitude.reset(t, euler0)

    def sample(self, t: float) -> RefSample:
        p, v, a, j = self.position(t)
        e, ed, edd, _ = self.attitude(t)
        return ref_sample(p, v, a, j, e, ed, edd)

    def settled(self, t: float) -> bool:
        return self.position.settled(t) and self.attitude.settled(t)


__all__ = ["ShapingLimits", "SmoothTarget", "ShapedReference", "ref_sample", "poly7_coefficients", "poly7_eval",
           "nearest_angle", "SMOOTHSTEP_PEAKS"]
