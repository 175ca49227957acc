"""Is a reference feasible for a vehicle? The wrench it needs against the wrenches the rotors can give.

Needed wrench. Along the flat reference (p_r, q_r) the vehicle must produce, in the body frame
of q_r, the force and moment of eq:diff_input (eq:dyn_trasl and eq:dyn_rot solved for the
control wrench)::

    w_r = [ m R(q_r)^T (p_r'' + g e3) ;  J omega_r' + omega_r x J omega_r ]

Available wrenches. ``{G u : u_min <= u <= u_max}`` with ``G = [F; M]`` (eq:control_force_moment)
and the box of squared spin rates, ``u_min = spin_min^2``, ``u_max = spin_max^2``.

Margin. Let ``w_h = [0, 0, m g, 0, 0, 0]`` be the level hover wrench and ``u_h = G^-1 w_h`` its
input (strictly inside the box for any vehicle that can hover). The margin of a needed wrench w
is the largest scale of its deviation from hover that the rotors can still give::

    lambda*(w) = max { lambda >= 0 : w_h + lambda (w - w_h) = G u,  u_min <= u <= u_max }

so ``lambda* >= 1`` exactly when w is feasible, ``lambda* = 1.12`` means the reference could be
12 % more aggressive about hover, and ``lambda* = 0.96`` that it asks 4 % more than the rotors
have. It is infinite for the hover wrench itself (JSON: ``null``). This is a linear programme
(:func:`margins_lp` solves it with :func:`scipy.optimize.linprog`), but for six rotors G is square
and invertible (full actuation, the remark after eq:control_force_moment), so every lambda has
exactly one u, ``u = u_h + lambda d`` with ``d = G^-1 (w - w_h)``, and the optimum is the ratio
test of :func:`margins`::

    lambda* = min_i { (u_max - u_h,i) / d_i  if d_i > 0 ;  (u_min - u_h,i) / d_i  if d_i < 0 }

The minimising i is the binding rotor, at its upper bound (d_i > 0) or its lower bound
(u_i >= u_min: with the default spin_min = 0, a rotor that would have to stop). It costs one
6x6 product per sample: 6,000 samples of a 60 s scenario take milliseconds.

These are the reference's wrenches, where an attitude step asks no torque; along a flight (the
flown, commanded and step-filtered wrenches, and where u_e comes from) see
:mod:`tedhr_fmu.feasibility_dynamic`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geometry import allocation, hover_input
from .params import VehicleParams
from .references import Reference
from .rotations import quat_to_rotm

LOWER, UPPER = "lower", "upper"


@dataclass(frozen=True)
class Margins:
    """Per sample: the margin lambda*, the binding rotor (1..6, 0 where there is none: the hover
    wrench itself) and its bound ('lower', 'upper' or '')."""

    margin: np.ndarray
    rotor: np.ndarray
    bound: np.ndarray


def needed_wrench(vehicle: VehicleParams, samples: np.ndarray) -> np.ndarray:
    """(n, 6) body wrenches [force; moment] of eq:diff_input for reference vectors (n, 31) in
    :class:`~tedhr_fmu.references.RefSample` field order (``Reference.sample_vector``)."""
    S = np.atleast_2d(np.asarray(samples, dtype=float))
    a, q, om, om_dot = S[:, 6:9], S[:, 21:25], S[:, 25:28], S[:, 28:31]
    R = np.array([quat_to_rotm(qi) for qi in q])                      # (n, 3, 3) body -> world
    acc = a + np.array([0.0, 0.0, vehicle.gravity])
    force = vehicle.mass * np.einsum("nji,nj->ni", R, acc)             # m R^T (p'' + g e3)
    J = vehicle.J
    moment = om_dot @ J.T + np.cross(om, om @ J.T)                    # J omega' + omega x J omega
    return np.hstack([force, moment])


def hover_wrench(vehicle: VehicleParams) -> np.ndarray:
    """w_h = [0, 0, m g, 0, 0, 0]."""
    return np.array([0.0, 0.0, vehicle.mass * vehicle.gravity, 0.0, 0.0, 0.0])


def _hover_inside(vehicle: VehicleParams) -> np.ndarray:
    u_h = hover_input(vehicle)
    if not (np.all(u_h > vehicle.u_min) and np.all(u_h < vehicle.u_max)):
        raise ValueError(f"the vehicle cannot hover inside its spin-rate bounds [{vehicle.spin_min:g}, "
                         f"{vehicle.spin_max:g}] Hz (hover needs {np.sqrt(np.clip(u_h, 0, None)).round(2).tolist()} "
                         "Hz): the margin about hover is undefined")
    return u_h


def margins(vehicle: VehicleParams, wrench: np.ndarray) -> Margins:
    """lambda* of each needed wrench (n, 6) by the ratio test (module doc), vectorised."""
    u_h = _hover_inside(vehicle)
    W = np.atleast_2d(np.asarray(wrench, dtype=float))
    D = (W - hover_wrench(vehicle)) @ allocation(vehicle).G_inv.T      # d = G^-1 (w - w_h), (n, 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(D > 0, (vehicle.u_max - u_h) / D, np.where(D < 0, (vehicle.u_min - u_h) / D, np.inf))
    i = np.argmin(lam, axis=1)
    best = lam[np.arange(len(lam)), i]
    none = ~np.isfinite(best)
    rotor = np.where(none, 0, i + 1)
    bound = np.where(none, "", np.where(D[np.arange(len(D)), i] > 0, UPPER, LOWER))
    return Margins(best, rotor, bound)


def margins_lp(vehicle: VehicleParams, wrench: np.ndarray) -> Margins:
    """The same lambda* from the linear programme itself (scipy.optimize.linprog, HiGHS), one
    solve per sample: max lambda s.t. G u - lambda (w - w_h) = w_h, u in the box, lambda >= 0.
    About a millisecond per sample; :func:`margins` is its closed form."""
    from scipy.optimize import linprog
    _hover_inside(vehicle)
    G = allocation(vehicle).G
    w_h = hover_wrench(vehicle)
    c = np.zeros(7)
    c[6] = -1.0
    bounds = [(vehicle.u_min, vehicle.u_max)] * 6 + [(0.0, None)]
    A = np.hstack([G, np.zeros((6, 1))])
    W = np.atleast_2d(np.asarray(wrench, dtype=float))
    lam = np.empty(len(W))
    rotor = np.zeros(len(W), dtype=int)
    bound = np.full(len(W), "", dtype=object)
    for k, w in enumerate(W):
        A[:, 6] = -(w - w_h)
        res = linprog(c, A_eq=A, b_eq=w_h, bounds=bounds, method="highs")
        if res.status == 3:  # unbounded: w is the hover wrench
            lam[k] = np.inf
            continue
        if res.status != 0:
            raise RuntimeError(f"linprog failed on sample {k}: {res.message}")
        lam[k] = res.x[6]
        u = res.x[:6]
        gap = np.minimum(u - vehicle.u_min, vehicle.u_max - u)
        i = int(np.argmin(gap))
        rotor[k] = i + 1
        bound[k] = LOWER if u[i] - vehicle.u_min < vehicle.u_max - u[i] else UPPER
    return Margins(lam, rotor, bound.astype(str))


def capacity(vehicle: VehicleParams, directions: np.ndarray) -> np.ndarray:
    """Largest s with w_h + s e feasible, for unit wrench directions e (n, 6): e.g. the lateral
    force [cos a, sin a, 0, 0, 0, 0] the vehicle can add at hover with zero moment [N]."""
    E = np.atleast_2d(np.asarray(directions, dtype=float))
    E = E / np.linalg.norm(E, axis=1, keepdims=True)
    return margins(vehicle, hover_wrench(vehicle) + E).margin


def hover_capacities(vehicle: VehicleParams, step_deg: float = 0.5) -> dict[str, float]:
    """At level hover with zero moment: the lateral force the rotors can add over body azimuths
    (every ``step_deg``), its minimum and maximum and where; the yaw torque either way."""
    az = np.arange(0.0, 360.0, step_deg)
    a = np.radians(az)
    E = np.zeros((len(az), 6))
    E[:, 0], E[:, 1] = np.cos(a), np.sin(a)
    lat = capacity(vehicle, E)
    yaw = capacity(vehicle, np.array([[0, 0, 0, 0, 0, 1.0], [0, 0, 0, 0, 0, -1.0]]))
    return {"lateral_force_min_N": float(lat.min()), "lateral_force_min_azimuth_deg": float(az[lat.argmin()]),
            "lateral_force_max_N": float(lat.max()), "lateral_force_max_azimuth_deg": float(az[lat.argmax()]),
            "yaw_torque_positive_N_m": float(yaw[0]), "yaw_torque_negative_N_m": float(yaw[1])}


@dataclass(frozen=True)
class Segment:
    """One piece of the attitude schedule and the worst sample in it."""

    index: int                  # 1-based
    t_start: float              # [s]
    t_end: float                # [s]
    euler_deg: tuple[float, ...]       # attitude at t_start [deg]
    euler_rate_deg_s: tuple[float, ...]  # its rate [deg/s] (zero for steps)
    margin_min: float
    t_min: float                # [s], where margin_min is reached (nan when the segment has no samples)
    rotor: int                  # binding rotor there (0: none)
    bound: str                  # 'lower', 'upper' or ''
    lateral_force_N: float      # the needed body force's x-y part there [N] ...
    lateral_azimuth_deg: float  # ... and its direction from x_B about z_B [deg, 0-360)

    @property
    def label(self) -> str:
        e = ", ".join(f"{x:g}" for x in self.euler_deg)
        rate = "" if not any(self.euler_rate_deg_s) else \
            " + [" + ", ".join(f"{x:g}" for x in self.euler_rate_deg_s) + "] deg/s"
        return f"segment {self.index} ({self.t_start:g}-{self.t_end:g} s, [{e}] deg{rate})"


@dataclass(frozen=True)
class FeasibilityReport:
    """Margins of every sample of a reference for a vehicle, and per attitude segment the worst."""

    t: np.ndarray
    wrench: np.ndarray
    margins: Margins
    segments: tuple[Segment, ...]
    vehicle: VehicleParams
    method: str = "exact"
    capacities: dict[str, float] = field(default_factory=dict)

    @property
    def margin_min(self) -> float:
        return float(self.margins.margin.min())

    @property
    def feasible(self) -> bool:
        return self.margin_min >= 1.0

    def infeasible_segments(self) -> list[Segment]:
        return [s for s in self.segments if s.margin_min < 1.0]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary; every margin sits under a key containing 'margin' (inf, nan -> None)."""
        k = int(np.argmin(self.margins.margin))
        return {"method": self.method, "samples": len(self.t), "feasible": self.feasible,
                "margin_min": _finite(self.margin_min), "t_min": float(self.t[k]),
                "rotor": int(self.margins.rotor[k]), "bound": str(self.margins.bound[k]),
                "segments": [{"segment": s.index, "t_start": s.t_start, "t_end": s.t_end,
                              "euler_deg": list(s.euler_deg), "euler_rate_deg_s": list(s.euler_rate_deg_s),
                              "margin_min": _finite(s.margin_min), "t_min": _finite(s.t_min), "rotor": s.rotor,
                              "bound": s.bound, "lateral_force_N": _finite(s.lateral_force_N),
                              "lateral_azimuth_deg": _finite(s.lateral_azimuth_deg)} for s in self.segments],
                "hover_capacity": self.capacities}


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def sample_reference(reference: Reference, duration: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """The control instants t_k = k / rate, k < round(duration rate) (the loop's), and the reference there."""
    n = int(round(duration * rate))
    t = np.array([k / rate for k in range(n)])
    return t, np.array([reference.sample_vector(tk) for tk in t])


def segment_minima(t: np.ndarray, W: np.ndarray, m: Margins, attitude, duration: float) -> tuple[Segment, ...]:
    """Per piece of the attitude schedule (``Reference.attitude``: times, angles, rates) that starts before
    ``duration`` (the first always), the worst of the samples at instants ``t`` (margins ``m`` of the
    needed wrenches ``W``)."""
    starts = list(attitude.times)
    segs = []
    for i, t0 in enumerate(starts):
        if i and t0 >= duration:
            break
        t1 = starts[i + 1] if i + 1 < len(starts) else duration
        lo = 0.0 if i == 0 else t0  # the first segment is held before its start time
        sel = np.flatnonzero((t >= lo) & (t < t1))
        if len(sel):
            j = sel[np.argmin(m.margin[sel])]
            worst = (float(m.margin[j]), float(t[j]), int(m.rotor[j]), str(m.bound[j]),
                     float(math.hypot(W[j, 0], W[j, 1])), float(math.degrees(math.atan2(W[j, 1], W[j, 0])) % 360.0))
        else:
            worst = (math.inf, math.nan, 0, "", math.nan, math.nan)
        segs.append(Segment(i + 1, float(t0), float(t1), tuple(math.degrees(x) for x in attitude.angles[i]),
                            tuple(math.degrees(x) for x in attitude.rates[i]), *worst))
    return tuple(segs)


def segment_index(t: np.ndarray, starts) -> np.ndarray:
    """The 1-based attitude segment of each instant, from the segments' start times (the schedule's
    ``times``); the first segment also before its start."""
    return np.maximum(np.searchsorted(np.asarray(starts, dtype=float), t, side="right"), 1)


def margin_function(method: str):
    """:func:`margins` ('exact') or :func:`margins_lp` ('lp')."""
    if method not in ("exact", "lp"):
        raise ValueError(f"method {method!r}; choose 'exact' (closed form) or 'lp' (linprog)")
    return margins if method == "exact" else margins_lp


def analyse(reference: Reference, vehicle: VehicleParams, duration: float = 60.0, rate: float = 100.0,
            method: str = "exact") -> FeasibilityReport:
    """Margins of the reference at every control instant of a flight, and per attitude segment."""
    margin_of = margin_function(method)
    t, S = sample_reference(reference, duration, rate)
    W = needed_wrench(vehicle, S)
    m = margin_of(vehicle, W)
    return FeasibilityReport(t, W, m, segment_minima(t, W, m, reference.attitude, duration), vehicle, method,
                             hover_capacities(vehicle))


__all__ = ["Margins", "needed_wrench", "hover_wrench", "margins", "margins_lp", "capacity", "hover_capacities",
           "Segment", "FeasibilityReport", "sample_reference", "segment_minima", "segment_index",
           "margin_function", "analyse", "LOWER", "UPPER"]
