"""Performance indexes of the paper (VALIDATION) and the divergence rule, as fixed by docs/design.md §8.

Per run, averaged over the 100 Hz samples:
    e_p = mean ||p - p_r||                               [m]   (true state)
    e_a = mean 2 arccos(|q . q_r|)                       [deg]
    u_n = mean ||u_applied||                             [Hz^2] (the paper's table says Hz)
    u_e = mean max(0, max_i sqrt(u_i,unbounded) - 83.5)  [Hz]
A run diverges (:class:`~tedhr_fmu.params.KpiParams`) at the first sample where a state or the input
is not finite ("nonfinite"), ||p - p_r|| > diverge_distance ("position"), the vehicle is back on the
ground after take-off ("ground": z <= ground_height < z_r, once z > ground_height), or the attitude
error has stayed above diverge_attitude_deg for diverge_attitude_time ("attitude"). It is then
reported as diverged with the time and the cause, like the paper's "--", and kept out of campaign means.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ._jit import jit
from .params import KpiParams
from .rotations import quat_angle
from .schedule import EPS


@dataclass
class RunKpis:
    e_p: float
    e_a: float
    u_n: float
    u_e: float
    diverged: bool
    diverged_at: float | None
    samples: int
    diverged_cause: str | None = None  # one of CAUSES when diverged

    def to_dict(self) -> dict:
        d = asdict(self)
        if not self.diverged:
            d.pop("diverged_at")
            d.pop("diverged_cause")
        return d


CAUSES = ("position", "attitude", "ground", "nonfinite")
"""Causes of a divergence; code i + 1 in the accumulator (0: none)."""
POSITION, ATTITUDE, GROUND, NONFINITE = 1, 2, 3, 4

RULE_DISTANCE, RULE_ATTITUDE, RULE_ATTITUDE_TIME, RULE_GROUND = 0, 1, 2, 3
RULE_SIZE = 4
"""Layout of the rule array of :func:`kpi_add_into` (:func:`divergence_rule`)."""


def divergence_rule(kpi: KpiParams | float | None = None) -> np.ndarray:
    """The divergence rule of ``kpi`` as the float array :func:`kpi_add_into` takes (RULE_* layout):
    diverge_distance [m], diverge_attitude_deg [deg], diverge_attitude_time [s], ground_height [m].
    A number is a diverge_distance with the other fields at their defaults; None: the defaults."""
    if not isinstance(kpi, KpiParams):  # a number is taken as it is (as before the other rules: unchecked)
        d = KpiParams()
        return np.array([d.diverge_distance if kpi is None else float(kpi), d.diverge_attitude_deg,
                         d.diverge_attitude_time, d.ground_height])
    return np.array([kpi.diverge_distance, kpi.diverge_attitude_deg, kpi.diverge_attitude_time, kpi.ground_height])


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


ACC_SUMS, ACC_N, ACC_DIVERGED, ACC_CAUSE, ACC_ATT_SINCE, ACC_AIRBORNE = 0, 4, 5, 6, 7, 8
ACC_SIZE = 9
"""Layout of the accumulator array of :func:`kpi_add_into`: the sums of e_p, e_a, |u_applied|, u_e,
the number of samples, the divergence time (NaN while the run has not diverged), its cause (0, or
POSITION .. NONFINITE), the first sample of the current run of samples beyond the attitude bound (NaN:
none), 1 once the vehicle has been above the ground height (0 before)."""


@jit
def _cause(acc: np.ndarray, t: float, v: np.ndarray, p: np.ndarray, p_r: np.ndarray, rule: np.ndarray) -> int:
    """The divergence rule at the sample t (``v``: :func:`_sample`); 0, or the cause. At one sample
    the causes are tried in the order nonfinite, position, ground, attitude."""
    if not math.isfinite(v[0]):
        return NONFINITE
    if v[0] > rule[RULE_DISTANCE]:
        return POSITION
    h = rule[RULE_GROUND]
    if p[2] > h:
        acc[ACC_AIRBORNE] = 1.0
    elif acc[ACC_AIRBORNE] != 0.0 and p_r[2] > h:
        return GROUND
    if v[1] > rule[RULE_ATTITUDE]:
        if math.isnan(acc[ACC_ATT_SINCE]):
            acc[ACC_ATT_SINCE] = t
        if t - acc[ACC_ATT_SINCE] >= rule[RULE_ATTITUDE_TIME] - EPS:
            return ATTITUDE
    else:
        acc[ACC_ATT_SINCE] = math.nan
    return 0


@jit
def kpi_add_into(acc: np.ndarray, t: float, p: np.ndarray, p_r: np.ndarray, q: np.ndarray, q_r: np.ndarray,
                 u: np.ndarray, u_app: np.ndarray, spin_max: float, rule: np.ndarray) -> bool:
    """Add the sample at t to the running sums ``acc`` (ACC_* layout) in one compiled call; True once the
    run has diverged by ``rule`` (:func:`divergence_rule`; module docstring); the sample is then not
    counted, acc[ACC_DIVERGED] = t and acc[ACC_CAUSE] the cause."""
    if not math.isnan(acc[ACC_DIVERGED]):
        return True
    v = _sample(p, p_r, q, q_r, u, u_app, spin_max)
    cause = _cause(acc, t, v, p, p_r, rule)
    if cause != 0:
        acc[ACC_DIVERGED] = t
        acc[ACC_CAUSE] = cause
        return True
    for i in range(4):
        acc[ACC_SUMS + i] += v[i]
    acc[ACC_N] += 1.0
    return False


def new_accumulator() -> np.ndarray:
    """An empty accumulator for :func:`kpi_add_into`."""
    acc = np.zeros(ACC_SIZE)
    acc[ACC_DIVERGED] = math.nan
    acc[ACC_ATT_SINCE] = math.nan
    return acc


class KpiAccumulator:
    """Running sums of the four indexes; ``add`` returns True once the run has diverged.
    ``divergence``: the rule's :class:`~tedhr_fmu.params.KpiParams`, or a diverge_distance
    (:func:`divergence_rule`)."""

    def __init__(self, spin_max: float = 83.5, divergence: KpiParams | float | None = None) -> None:
        self.spin_max = float(spin_max)
        self.rule = divergence_rule(divergence)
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

    @property
    def diverged_cause(self) -> str | None:
        c = int(self.acc[ACC_CAUSE])
        return CAUSES[c - 1] if c else None

    def add(self, t: float, p, p_r, q, q_r, u_unbounded, u_applied) -> bool:
        f = np.asarray
        return kpi_add_into(self.acc, float(t), f(p, dtype=float), f(p_r, dtype=float), f(q, dtype=float),
                            f(q_r, dtype=float), f(u_unbounded, dtype=float), f(u_applied, dtype=float),
                            self.spin_max, self.rule)

    def result(self) -> RunKpis:
        n = self.n
        nan = float("nan")
        vals = [float(x) / n for x in self.acc[ACC_SUMS:ACC_SUMS + 4]] if n else [nan] * 4
        return RunKpis(*vals, diverged=self.diverged_at is not None, diverged_at=self.diverged_at, samples=n,
                       diverged_cause=self.diverged_cause)


def kpis_from_series(t, p, p_r, q, q_r, u_unbounded, u_applied, spin_max: float = 83.5,
                     divergence: KpiParams | float | None = None) -> RunKpis:
    """KPIs of a recorded run (arrays with one row per 100 Hz sample)."""
    acc = KpiAccumulator(spin_max, divergence)
    for k in range(len(t)):
        if acc.add(t[k], p[k], p_r[k], q[k], q_r[k], u_unbounded[k], u_applied[k]):
            break
    return acc.result()
