"""Performance indexes of the paper (VALIDATION) as fixed by docs/design.md §8.

Per run, averaged over the 100 Hz samples:
    e_p = mean ||p - p_r||                               [m]   (true state)
    e_a = mean 2 arccos(|q . q_r|)                       [deg]
    u_n = mean ||u_applied||                             [Hz^2] (the paper's table says Hz)
    u_e = mean max(0, max_i sqrt(u_i,unbounded) - 83.5)  [Hz]
A run diverges when ||p - p_r|| > 5 m or a state is not finite; it is then reported as
diverged with the time, like the paper's "--", and kept out of campaign means.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ._jit import jit
from .rotations import quat_angle


@dataclass
class RunKpis:
    e_p: float
    e_a: float
    u_n: float
    u_e: float
    diverged: bool
    diverged_at: float | None
    samples: int

    def to_dict(self) -> dict:
        d = asdict(self)
        if not self.diverged:
            d.pop("diverged_at")
        return d


@jit
def input_excess(u_unbounded: np.ndarray, spin_max: float = 83.5) -> float:
    """u_e = max(0, max_i sqrt(u_i) - spin_max) [Hz]; negative u_i count as spin rate 0."""
    return max(0.0, math.sqrt(max(np.max(u_unbounded), 0.0)) - spin_max)


@jit
def _sample(p, p_r, q, q_r, u, u_app, spin_max):
    """(e_p, e_a [deg], |u_applied|, u_e) of one sample; e_p is NaN when anything is not finite."""
    out = np.zeros(4)
    e = 0.0
    for i in range(3):
        e += (p[i] - p_r[i]) ** 2
    ok = math.isfinite(e)
    for x in q:
        ok = ok and math.isfinite(x)
    n2 = 0.0
    for i in range(6):
        ok = ok and math.isfinite(u[i])
        n2 += u_app[i] * u_app[i]
    if not ok:
        out[0] = math.nan
        return out
    out[0] = math.sqrt(e)
    out[1] = math.degrees(quat_angle(q, q_r))
    out[2] = math.sqrt(n2)
    out[3] = input_excess(u, spin_max)
    return out


ACC_SUMS, ACC_N, ACC_DIVERGED = 0, 4, 5
ACC_SIZE = 6
"""Layout of the accumulator array of :func:`kpi_add_into`: the sums of e_p, e_a, |u_applied|, u_e,
the number of samples, the divergence time (NaN while the run has not diverged)."""


@jit
def kpi_add_into(acc: np.ndarray, t: float, p: np.ndarray, p_r: np.ndarray, q: np.ndarray, q_r: np.ndarray,
                 u: np.ndarray, u_app: np.ndarray, spin_max: float, diverge_distance: float) -> bool:
    """Add the sample at t to the running sums ``acc`` (ACC_* layout) in one compiled call; True once the
    run has diverged (tab:kpis and module docstring: ||p - p_r|| > diverge_distance or not finite;
    the sample is then not counted and acc[ACC_DIVERGED] = t)."""
    if not math.isnan(acc[ACC_DIVERGED]):
        return True
    v = _sample(p, p_r, q, q_r, u, u_app, spin_max)
    if not math.isfinite(v[0]) or v[0] > diverge_distance:
        acc[ACC_DIVERGED] = t
        return True
    for i in range(4):
        acc[ACC_SUMS + i] += v[i]
    acc[ACC_N] += 1.0
    return False


def new_accumulator() -> np.ndarray:
    """An empty accumulator for :func:`kpi_add_into`."""
    acc = np.zeros(ACC_SIZE)
    acc[ACC_DIVERGED] = math.nan
    return acc


class KpiAccumulator:
    """Running sums of the four indexes; ``add`` returns True once the run has diverged."""

    def __init__(self, spin_max: float = 83.5, diverge_distance: float = 5.0) -> None:
        self.spin_max = float(spin_max)
        self.diverge_distance = float(diverge_distance)
        self.reset()

    def reset(self) -> None:
        self.acc = new_accumulator()

    @property
    def n(self) -> int:
        return int(self.acc[ACC_N])

    @property
    def diverged_at(self) -> float | None:
        d = self.acc[ACC_DIVERGED]
        return None if math.isnan(d) else float(d)

    def add(self, t: float, p, p_r, q, q_r, u_unbounded, u_applied) -> bool:
        f = np.asarray
        return kpi_add_into(self.acc, float(t), f(p, dtype=float), f(p_r, dtype=float), f(q, dtype=float),
                            f(q_r, dtype=float), f(u_unbounded, dtype=float), f(u_applied, dtype=float),
                            self.spin_max, self.diverge_distance)

    def result(self) -> RunKpis:
        n = self.n
        nan = float("nan")
        vals = [float(x) / n for x in self.acc[ACC_SUMS:ACC_SUMS + 4]] if n else [nan] * 4
        return RunKpis(*vals, diverged=self.diverged_at is not None, diverged_at=self.diverged_at, samples=n)


def kpis_from_series(t, p, p_r, q, q_r, u_unbounded, u_applied, spin_max: float = 83.5,
                     diverge_distance: float = 5.0) -> RunKpis:
    """KPIs of a recorded run (arrays with one row per 100 Hz sample)."""
    acc = KpiAccumulator(spin_max, diverge_distance)
    for k in range(len(t)):
        if acc.add(t[k], p[k], p_r[k], q[k], q_r[k], u_unbounded[k], u_applied[k]):
            break
    return acc.result()
