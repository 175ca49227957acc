"""The timing rule of a flight, defined once: the event table every driver runs.

docs/design.md §5.1 states the rule; this module is its one definition, as a table of plain arrays
(:class:`Schedule`), one row per event, in the order the events happen:

- **the events**: SAMPLE k at t_k - t_f (when >= 0; times in [-1e-12, 0) are 0), CONTROL k at
  t_k = k / rate, for k = 0 .. N-1, and, for a flight, one END row at N / rate. At equal times (to
  12 decimals) the sample comes first, so a zero delay samples the state the control acts on;
- **the interval before each event** (``advance``, ``t0``, ``t1``): the plant is integrated from
  where it is (``t0``) to the event's time when that is more than 1e-12 s later, else not
  (``t1 = t0``); the intervals tile [0, N / rate] and end at every control and sampling instant,
  with the delay exact (never rounded to the step);
- **the holds over it**: ``u_k``, the control step whose u the plant holds (zero-order hold; -1
  before the first: never over a real interval); ``plant_stage``/``plant_th``, the communication
  points of the wind and plant FMUs (:func:`plant_exchange`: the wind stepped from its own time to
  t0, sampled there with the plant's p, v and held; the first interval keeps the wind's start
  outputs);
- **the work of each event**: SAMPLE k keeps the plant's state (the delayed sample of step k);
  CONTROL k runs the control side at t_k on it, or on the initial state when step k has no
  sampling instant (``sampled`` False: t_k - t_f < 0), and holds its u from here;
  ``control_stage``/``control_th`` are the communication points of the sensors, reference and
  controller FMUs (:func:`control_exchange`: sensors and reference from the previous instant to t_k,
  the reference's start outputs at the first instant, the controller (t_k, 1 / rate)); END: nothing
  more (the interval before it takes the plant to N / rate).

Every driver derives its steps from this table: the timeline's Python driver
(:class:`tedhr_fmu.timeline.Timeline`) iterates :attr:`Schedule.rows`, the whole flight in numba
(:func:`tedhr_fmu.sides.fly_into`) takes :meth:`Schedule.arrays`, the FMU master's stages in Python
(orchestrator/host/program.py) call :func:`plant_exchange` and :func:`control_exchange`, whose C
form (``tedhr_plant_advance``, ``tedhr_control_step`` of orchestrator/host/fmi2_program.c) is proven
against the table's columns by tests/test_timing_rule.py, and the bridge's FMU world takes its
sensors' and controller's communication points from :func:`sensors_exchange` and
:func:`controller_exchange`. :func:`flight_schedule` is cached
per (rate, delay, steps): a campaign's flights share a few tables. The bridge's timeline has no
end: :func:`endless` gives its table block after block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Iterator

import numpy as np

from ._jit import jit

SAMPLE, CONTROL, END = 0, 1, 2
"""Event kinds (the ``kind`` column)."""
FIRST, NEXT = 0, 1
"""Stages of a plant interval or a control instant: the first of a flight, or any other."""
NONE = -1
"""``plant_stage`` of a row without an interval, ``control_stage`` of a row without a control step."""
EPS = 1e-12
"""Times closer than this [s] are one instant (no interval between them)."""
BLOCK = 1000
"""Control steps per block of the endless schedule."""


@jit
def plant_exchange(t_wind: float, t0: float, t1: float) -> tuple[int, float, float, float, float, float]:
    """The plant interval [t0, t1] through the wind and plant FMUs, the wind FMU at ``t_wind``:
    ``(stage, t_w, h_w, t_p, h_p, t_wind')``. NEXT: the wind from its time to t0 (its doStep
    (t_wind, t0 - t_wind) with the plant's p, v at t0: the wind sampled at t0), then the plant
    (t0, t1 - t0) with u and the wind held; FIRST (the wind already at t0: the first interval): no
    wind step, its start outputs held (t_w, h_w = 0, 0 unused). ``t_wind'``: the wind's time after."""
    if t0 > t_wind + EPS:
        return NEXT, t_wind, t0 - t_wind, t0, t1 - t0, t0
    return FIRST, 0.0, 0.0, t0, t1 - t0, t_wind


@jit
def sensors_exchange(started: bool, t_prev: float, t: float) -> tuple[float, float]:
    """The sensors FMU at the instant t: ``(t_s, h_s)``, from its previous instant ``t_prev`` (0, its
    start time, before the first: ``started`` False) to t; one measurement of the delayed sample."""
    t_s = t_prev if started else 0.0
    return t_s, t - t_s


@jit
def reference_exchange(started: bool, t_prev: float, t: float) -> tuple[int, float, float]:
    """The reference FMU at the instant t: ``(stage, t_r, h_r)``, NEXT: from the previous instant to t
    (its outputs at t); FIRST (the first instant): no step, its start outputs (t_r, h_r = 0, 0 unused)."""
    if started:
        return NEXT, t_prev, t - t_prev
    return FIRST, 0.0, 0.0


@jit
def controller_exchange(t: float, dt: float) -> tuple[float, float]:
    """The controller FMU at the instant t: ``(t, dt)``, u for [t, t + dt)."""
    return t, dt


@jit
def control_exchange(started: bool, t_prev: float, t: float, dt: float) -> tuple[int, float, float, float, float,
                                                                                  float, float]:
    """The control instant t through the sensors, reference and controller FMUs, the previous
    instant ``t_prev`` (``started`` False: t is the first): ``(stage, t_s, h_s, t_r, h_r, t_c, h_c)``
    of :func:`sensors_exchange`, :func:`reference_exchange` (whose stage it is: FIRST keeps the
    reference's start outputs) and :func:`controller_exchange`."""
    t_s, h_s = sensors_exchange(started, t_prev, t)
    stage, t_r, h_r = reference_exchange(started, t_prev, t)
    t_c, h_c = controller_exchange(t, dt)
    return stage, t_s, h_s, t_r, h_r, t_c, h_c


@dataclass(frozen=True, eq=False)
class Schedule:
    """The event table of a flight (``steps`` control steps and an END row) or of one block of the
    endless schedule (``steps`` None). Columns, one entry per row (read-only arrays):

    ``kind`` SAMPLE / CONTROL / END; ``k`` the control step (END: N); ``t`` the event's time;
    ``advance``, ``t0``, ``t1`` the plant interval run before the event's work (``t1 = t0`` when none);
    ``u_k`` the step whose u is held over it (-1: none yet); ``sampled`` (CONTROL) whether step k
    has a sampling instant (else the initial state); ``plant_stage`` FIRST / NEXT / NONE and
    ``plant_th`` (rows, 4) = wind (t, h), plant (t, h); ``control_stage`` and ``control_th``
    (rows, 6) = sensors, reference, controller (t, h) (NaN where no interval / no control)."""

    rate: float
    delay: float
    steps: int | None
    kind: np.ndarray
    k: np.ndarray
    t: np.ndarray
    advance: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    u_k: np.ndarray
    sampled: np.ndarray
    plant_stage: np.ndarray
    plant_th: np.ndarray
    control_stage: np.ndarray
    control_th: np.ndarray

    def __len__(self) -> int:
        return len(self.kind)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``(kind, k, t, advance, t0, t1, sampled)``: what the compiled flight reads."""
        return self.kind, self.k, self.t, self.advance, self.t0, self.t1, self.sampled

    @cached_property
    def rows(self) -> tuple[tuple[int, int, float, bool, float, bool], ...]:
        """``(kind, k, t, advance, t1, sampled)`` per row as Python values: what the Python driver reads."""
        return tuple(zip(self.kind.tolist(), self.k.tolist(), self.t.tolist(), self.advance.tolist(),
                         self.t1.tolist(), self.sampled.tolist()))

    @cached_property
    def events(self) -> tuple[tuple[float, int, int], ...]:
        """``(time, kind, k)`` of the SAMPLE and CONTROL rows (the END row left out)."""
        return tuple((t, kind, k) for kind, k, t, *_ in self.rows if kind != END)


def flight_schedule(rate: float, delay: float, duration: float) -> Schedule:
    """The table of a flight of ``duration``: N = round(duration * rate) control steps and the END row."""
    return flight_steps(float(rate), float(delay), int(round(duration * rate)))


@lru_cache(maxsize=32)
def flight_steps(rate: float, delay: float, steps: int) -> Schedule:
    """The table of a flight of ``steps`` control steps (cached)."""
    _check(rate, delay)
    kind, k, t, sampled = _merge(rate, delay, 0, steps, steps)
    kind, k, t, sampled = (np.append(kind, END), np.append(k, steps), np.append(t, steps / rate),
                           np.append(sampled, False))
    return _table(rate, delay, steps, kind, k, t, sampled, _START)[0]


def endless(rate: float, delay: float, block: int | None = None) -> Iterator[Schedule]:
    """The schedule without end (the bridge's), in blocks of ``block`` (default :data:`BLOCK`) control
    steps: block b holds the events after CONTROL b * block - 1 up to CONTROL (b + 1) * block - 1, its
    columns continuing the previous block's (the rows of a long enough flight's table up to CONTROL
    (b + 1) * block - 1, with the samples of the steps after the flight's end)."""
    rate, delay = float(rate), float(delay)
    _check(rate, delay)
    block = BLOCK if block is None else int(block)
    state, k_lo = _START, 0
    while True:
        kind, k, t, sampled = _merge(rate, delay, k_lo, k_lo + block, None)
        table, state = _table(rate, delay, None, kind, k, t, sampled, state)
        yield table
        k_lo += block


def _check(rate: float, delay: float) -> None:
    if not (rate > 0.0 and math.isfinite(rate)) or not (delay >= 0.0 and math.isfinite(delay)):
        raise ValueError(f"a schedule needs a rate > 0 and a delay >= 0, finite; got rate {rate}, delay {delay}")


def _merge(rate: float, delay: float, k_lo: int, k_hi: int, k_end: int | None):
    """``(kind, k, t, sampled)`` of the events after CONTROL k_lo - 1 up to CONTROL k_hi - 1, in
    order: the controls k_lo .. k_hi - 1 and the samples (of steps below ``k_end``; None: any)
    between them. Sample k (time k / rate - delay, kept when >= -1e-12) comes before control j when
    round(t_s, 12) <= round(t_j, 12): the times as computed, compared to 12 decimals."""
    lead = delay * rate
    s_lo = max(0, k_lo + int(math.floor(lead)) - 2)  # the candidate samples of these controls
    s_hi = k_hi + int(math.ceil(lead)) + 2
    if k_end is not None:
        s_hi = min(s_hi, k_end)
    ks = np.arange(s_lo, max(s_lo, s_hi), dtype=np.int64)
    ts = ks / rate - delay
    keep = ts >= -EPS
    ks, ts = ks[keep], ts[keep]
    # j: the first control each sample precedes; a control earlier in exact time but equal to the
    # sample to 12 decimals comes after it (rare: a delay that is a multiple of the step)
    j_a = max(0, s_lo - int(math.ceil(lead)) - 3)
    tc = np.arange(j_a, max(s_hi, j_a) + 1, dtype=np.int64) / rate
    j = np.searchsorted(tc, ts, side="left")
    for i in np.flatnonzero((j > 0) & (ts - tc[np.maximum(j - 1, 0)] <= 1e-11)).tolist():
        if round(float(ts[i]), 12) == round(float(tc[j[i] - 1]), 12):
            j[i] -= 1
    j = j + j_a
    inside = (j >= k_lo) & (j < k_hi)
    ks, ts, j = ks[inside], ts[inside], j[inside]
    kc = np.arange(k_lo, k_hi, dtype=np.int64)
    n_c, n_s = len(kc), len(ks)
    pos_s = np.arange(n_s) + (j - k_lo)
    pos_c = np.arange(n_c) + np.searchsorted(j, kc, side="right")
    kind = np.empty(n_c + n_s, dtype=np.int64)
    k = np.empty(n_c + n_s, dtype=np.int64)
    t = np.empty(n_c + n_s)
    sampled = np.zeros(n_c + n_s, dtype=np.bool_)
    kind[pos_s], kind[pos_c] = SAMPLE, CONTROL
    k[pos_s], k[pos_c] = ks, kc
    t[pos_s] = np.where(ts < 0.0, 0.0, ts)
    t[pos_c] = kc / rate
    sampled[pos_s] = True
    sampled[pos_c] = kc / rate - delay >= -EPS  # sample k, when it exists, comes before control k
    return kind, k, t, sampled


_START = (0.0, -1, 0.0, False, 0.0)
"""The state of the fold at t = 0: plant time, step held, wind time, started, previous instant."""


def _table(rate: float, delay: float, steps: int | None, kind, k, t, sampled, state) -> tuple[Schedule, tuple]:
    n = len(kind)
    advance = np.zeros(n, dtype=np.bool_)
    t0, t1 = np.empty(n), np.empty(n)
    u_k = np.empty(n, dtype=np.int64)
    plant_stage, control_stage = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    plant_th, control_th = np.full((n, 4), np.nan), np.full((n, 6), np.nan)
    out = _fold(kind, t, k, *state, 1.0 / rate, advance, t0, t1, u_k, plant_stage, plant_th, control_stage,
                control_th)
    cols = (kind, k, t, advance, t0, t1, u_k, sampled, plant_stage, plant_th, control_stage, control_th)
    for a in cols:
        a.setflags(write=False)
    return Schedule(rate, delay, steps, *cols), (float(out[0]), int(out[1]), float(out[2]), bool(out[3]),
                                                float(out[4]))


@jit
def _fold(kind, t, k, t_cur, u_last, t_wind, started, t_prev, dt, advance, t0, t1, u_k, plant_stage, plant_th,
          control_stage, control_th):
    """The columns that follow from the order of the events: the intervals, the holds, the stages."""
    for e in range(len(kind)):
        te = t[e]
        t0[e] = t_cur
        u_k[e] = u_last
        plant_stage[e] = NONE
        control_stage[e] = NONE
        if te > t_cur + EPS:
            advance[e] = True
            stage, tw, hw, tp, hp, t_wind = plant_exchange(t_wind, t_cur, te)
            plant_stage[e] = stage
            plant_th[e, 0], plant_th[e, 1], plant_th[e, 2], plant_th[e, 3] = tw, hw, tp, hp
            t_cur = te
        t1[e] = t_cur
        if kind[e] == CONTROL:
            stage, ts, hs, tr, hr, tc, hc = control_exchange(started, t_prev, te, dt)
            control_stage[e] = stage
            control_th[e, 0], control_th[e, 1], control_th[e, 2] = ts, hs, tr
            control_th[e, 3], control_th[e, 4], control_th[e, 5] = hr, tc, hc
            started, t_prev = True, te
            u_last = k[e]
    return t_cur, u_last, t_wind, started, t_prev


__all__ = ["Schedule", "flight_schedule", "flight_steps", "endless", "plant_exchange", "control_exchange",
           "sensors_exchange", "reference_exchange", "controller_exchange", "SAMPLE", "CONTROL", "END", "FIRST", "NEXT", "NONE", "EPS"]
