"""The one timeline of a flight, for every driver: in process, through the FMUs, over MAVLink.

Timing (docs/design.md §5): the controller runs at t_k = k / rate with zero-order hold on u
over [t_k, t_k+1). Its sample at t_k is the true plant state at exactly t_k - t_f (the initial
state while t_k - t_f < 0). The delay is exact for any t_f >= 0: the plant's intervals end at
every control instant t_k and at every sampling instant t_k - t_f. The wind is sampled at the
start of each plant interval with the state there and held over it. The rule is defined once, as
the flight's event table of :mod:`tedhr_fmu.schedule` (:func:`~tedhr_fmu.schedule.flight_steps`,
the bridge's :func:`~tedhr_fmu.schedule.endless`): :class:`Timeline` runs its rows, and so does
the whole flight in numba (:func:`tedhr_fmu.sides.fly_into`).

A driver is two sides, matching the co-simulation master's two stages:

- a :class:`PlantSide` integrates the world over one interval [t0, t1] with u held
  (``advance(t0, t1, u)``, wind sampled at t0) and returns its outputs (:data:`signals.PLANT_SIDE`);
- a :class:`ControlSide` turns the delayed sample of the state at t_k into a measurement, a
  reference and the input u (``step(t_k, sample)``).

:class:`Timeline` owns the schedule and the delay buffer; :func:`fly` adds recording, KPIs and the
divergence rule (docs/design.md §8). The in-process core (:mod:`tedhr_fmu.loop`), the FMU master,
the bridge's world and controller backends and the HIL client are implementations of the sides.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterator, Protocol

import numpy as np

from ._checks import all_finite
from .kpis import KpiAccumulator, RunKpis, kpi_add_into
from .params import KpiParams
from .schedule import CONTROL, END, SAMPLE, endless, flight_schedule, flight_steps
from .signals import PLANT_SIDE, REFERENCE, SERIES, SERIES_SOURCES, STATE

# slices of a plant side's outputs used in the loop
_X = slice(0, STATE.size)  # the state: the outputs start with it
_P, _Q = PLANT_SIDE["p"], PLANT_SIDE["q"]
_U_APPLIED = PLANT_SIDE["u_applied"]


class PlantSide(Protocol):
    """The world: plant and wind (and, in process, an external disturbance)."""

    def start(self) -> np.ndarray:
        """Outputs at t = 0 (:data:`~tedhr_fmu.signals.PLANT_SIDE`), the state at its start values."""

    def advance(self, t0: float, t1: float, u: np.ndarray) -> np.ndarray:
        """Integrate over [t0, t1] with ``u`` held and the wind sampled at t0 with the state at t0;
        the outputs at t1 (may be a buffer the next call rewrites)."""


class ControlSide(Protocol):
    """The flight software: sensors, reference and controller."""

    def start(self) -> None:
        """Ready for a new flight at t = 0."""

    def step(self, t: float, sample: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(u, measurement, reference)`` at the control instant t from the delayed true state
        ``sample`` (:data:`~tedhr_fmu.signals.STATE`); measurement and reference as
        :data:`~tedhr_fmu.signals.MEASUREMENT` and :data:`~tedhr_fmu.signals.REFERENCE` vectors
        (buffers valid until the next call).

        A side may also have ``sampled(k, t_k, sample)``: the timeline then announces each control
        step's sample as soon as it is known (at t_k - t_f, the initial state for the steps before
        the first sampling instant), every k in order and before ``step`` of the same k, so that a
        side can start on it early (a remote controller works while the plant is integrated up to
        t_k)."""


def event_stream(rate: float, delay: float, steps: int | None = None) -> Iterator[tuple[float, int, int]]:
    """``(time, kind, k)`` in time order: SAMPLE k at t_k - delay (when >= 0), CONTROL k at t_k,
    for k = 0 .. steps - 1, or without end when ``steps`` is None (the bridge): the SAMPLE and
    CONTROL rows of :func:`tedhr_fmu.schedule.flight_steps` / :func:`~tedhr_fmu.schedule.endless`."""
    if steps is not None:
        yield from flight_steps(float(rate), float(delay), int(steps)).events
        return
    for block in endless(rate, delay):
        yield from block.events


def event_schedule(rate: float, delay: float, duration: float) -> tuple[tuple[float, int, int], ...]:
    """:func:`event_stream` of a flight of ``duration`` (N = round(duration * rate) control steps)
    as an immutable tuple, cached with the flight's table (:func:`tedhr_fmu.schedule.flight_schedule`)."""
    return flight_schedule(rate, delay, duration).events


class Timeline:
    """The schedule of one flight over a plant side and a control side.

    :meth:`start` brings the plant to the first control instant; each :meth:`control` runs the
    control step k on the delayed sample and returns u; :meth:`advance` then integrates the plant
    to the next control instant (through the sampling instants in between), or to the end of the
    flight after the last one. ``steps=None``: no end (the bridge)."""

    def __init__(self, plant: PlantSide, control: ControlSide, rate: float, delay: float,
                 steps: int | None = None) -> None:
        self.plant_side, self.control_side = plant, control
        self.rate = float(rate)
        self.delay = float(delay)
        self.steps = steps

    def start(self) -> np.ndarray:
        """Start both sides and run the events before the first control instant; the outputs."""
        self._rows = iter(flight_steps(self.rate, self.delay, self.steps).rows) if self.steps is not None else \
            itertools.chain.from_iterable(block.rows for block in endless(self.rate, self.delay))
        self.y = self.plant_side.start()
        self.x_init = self.y[_X].copy()
        self.control_side.start()
        self._announce = getattr(self.control_side, "sampled", None)
        self._announced = 0   # the next control step to announce
        self._buffer: dict[int, np.ndarray] = {}
        self.t = 0.0          # the plant's time
        self.u = np.zeros(6)
        self._next = self._run_events()
        return self.y

    def _run_events(self) -> int | None:
        """Run the schedule's rows up to the next CONTROL (:mod:`tedhr_fmu.schedule`: the plant
        integrated over each row's interval with u held, the state kept at a SAMPLE); its k, or
        None at the END."""
        for kind, k, t, advance, t1, sampled in self._rows:
            if advance:  # from the plant's time: the row's t0, unless an advance failed (the bridge goes on)
                self.y = self.plant_side.advance(self.t, t1, self.u)
                self.t = t1
            if kind == SAMPLE:
                self._buffer[k] = self.y[_X].copy()
                if self._announce is not None:
                    self._announce_to(k)
            elif kind == CONTROL:
                self._t_next, self._sampled_next = t, sampled
                return k
            else:
                return None
        return None

    def _announce_to(self, k: int) -> None:
        """``sampled`` for every control step up to k not announced yet, in order (a step without a
        sampling instant, before the first, samples the initial state)."""
        while self._announced <= k:
            j = self._announced
            self._announce(j, j / self.rate, self._buffer.get(j, self.x_init))
            self._announced = j + 1

    @property
    def done(self) -> bool:
        return self._next is None

    def control(self) -> tuple[int, float, np.ndarray, np.ndarray, np.ndarray]:
        """The next control step: ``(k, t_k, u, measurement, reference)``; the plant stays at t_k
        (``self.y``) until :meth:`advance`."""
        k, t_k = self._next, self._t_next
        if self._announce is not None:
            self._announce_to(k)
        # the initial state for a step without a sampling instant (and for a step run again after a
        # failure, in the bridge)
        sample = self._buffer.pop(k, self.x_init) if self._sampled_next else self.x_init
        u, meas, ref = self.control_side.step(t_k, sample)
        self.u = u
        return k, t_k, u, meas, ref

    def advance(self) -> np.ndarray:
        """Hold u to the next control instant (or the end); the plant's outputs there."""
        self._next = self._run_events()
        return self.y


class StepsAhead:
    """A control side's steps handed ahead to a controller that takes them so (``submit(t, meas, ref)``
    at ``sampled``, ``collect(t) -> u`` at the step, in the same order: a HIL client), with the
    measurement and reference of each kept (copied) until its step."""

    def __init__(self, controller) -> None:
        self.controller = controller
        self._steps: deque[tuple[float, np.ndarray, np.ndarray]] = deque()

    @staticmethod
    def accepts(controller) -> bool:
        """True when ``controller`` can be handed its steps ahead."""
        return all(callable(getattr(controller, f, None)) for f in ("submit", "collect"))

    def clear(self) -> None:
        self._steps.clear()

    def submit(self, t: float, views: tuple, meas: np.ndarray, ref: np.ndarray) -> None:
        """The step at t to the controller (``views``: what it is given, the Measurement and RefSample
        of the vectors ``meas`` and ``ref``, which are kept for :meth:`collect`)."""
        self.controller.submit(t, *views)
        self._steps.append((t, meas.copy(), ref.copy()))

    def collect(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(u, measurement, reference)`` of the step at t, the oldest one submitted."""
        t_k, meas, ref = self._steps.popleft()
        if t_k != t:
            raise RuntimeError(f"control step at t = {t} s, but the inputs handed ahead are those of {t_k} s")
        return np.asarray(self.controller.collect(t), dtype=float), meas, ref


@dataclass
class FlightResult:
    kpis: RunKpis
    series: dict[str, np.ndarray] = field(default_factory=dict)
    # (the recorded table, the series as built from it) of of_table: table() need not copy it again
    _recorded: tuple | None = field(default=None, repr=False, compare=False)

    def column_names(self) -> list[str]:
        """Flat column names with units, e.g. ``p[1] [m]``."""
        return [f"{s.name} [{s.unit}]" if s.size == 1 else f"{s.name}[{i + 1}] [{s.unit}]"
                for s in SERIES for i in range(s.size)]

    def table(self) -> np.ndarray:
        """The series as one 2-D array, columns as :meth:`column_names`: the recorded table itself, read-only,
        while the series are its views (a 600 s flight's is 61 MB: 12 ms of copying saved), else a new one."""
        if self._recorded is not None and all(
                self.series.get(name) is view for name, view in self._recorded[1].items()):
            view = self._recorded[0].view()
            view.flags.writeable = False
            return view
        n = len(self.series["t"])
        return np.hstack([self.series[s.name].reshape(n, -1) for s in SERIES])

    @classmethod
    def of_table(cls, kpis: RunKpis, table: np.ndarray | None) -> "FlightResult":
        """A result from a recorded table (rows of :data:`~tedhr_fmu.signals.SERIES`; None: KPIs only),
        its series as views of the table's columns."""
        if table is None:
            return cls(kpis)
        cols = SERIES.slices
        series = {s.name: table[:, cols[s.name]] if s.size > 1 else table[:, cols[s.name].start] for s in SERIES}
        return cls(kpis, series, (table, dict(series)))


def _indices(slices: dict[str, slice], names: tuple[str, ...]) -> np.ndarray:
    return np.concatenate([np.arange(slices[n].start, slices[n].stop) for n in names])


def fly(plant: PlantSide, control: ControlSide, rate: float, delay: float, duration: float,
        spin_max: float, divergence: KpiParams | float, record: bool = True,
        progress: Callable[[float], None] | None = None) -> FlightResult:
    """Fly one run on the timeline; stop early when it diverges by the rule of ``divergence``
    (docs/design.md §8; a number: the diverge_distance, the other rules at their defaults) or u is not
    finite. KPIs use the true state at t_k and the input the plant applied over [t_k, t_k+1).
    ``progress(fraction)`` is called once per simulated second."""
    n = int(round(duration * rate))
    tl = Timeline(plant, control, rate, delay, n)
    acc = KpiAccumulator(spin_max, divergence)
    sums, rule = acc.acc, acc.rule
    rec = np.full((n, SERIES.size), np.nan) if record else None
    cols = SERIES.slices
    # (columns, indices in the source) for the plant side's outputs, the measurement, the reference
    (c_y, i_y), (c_m, i_m), (c_r, i_r) = ((_indices(cols, names), _indices(src.slices, names))
                                          for src, names in SERIES_SOURCES)
    c_t, c_u, c_uapp = cols["t"].start, cols["u"], cols["u_applied"]
    p_k, q_k = np.empty(3), np.empty(4)  # the state at t_k, kept for the KPIs across the interval
    p_r_at, q_r_at = REFERENCE["p_r"], REFERENCE["q_r"]
    per_second = int(rate)
    y = tl.start()
    last = -1
    while not tl.done:
        k, t_k, u, meas, ref = tl.control()
        last = k
        if progress is not None and k % per_second == 0:
            progress(k / n)
        if rec is not None:
            row = rec[k]
            row[c_t] = t_k
            row[c_y] = y[i_y]
            row[c_m] = meas[i_m]
            row[c_r] = ref[i_r]
            row[c_u] = u
        # what the KPIs need of t_k until the plant says which input it applied: the plant side's
        # buffer is rewritten by the next interval, the reference and u are not until t_k+1
        p_k[:] = y[_P]
        q_k[:] = y[_Q]
        if not all_finite(u):  # never handed to the plant; counted with u as applied
            kpi_add_into(sums, t_k, p_k, ref[p_r_at], q_k, ref[q_r_at], u, u, spin_max, rule)
            break
        y = tl.advance()
        u_app = y[_U_APPLIED]
        if rec is not None:
            rec[k, c_uapp] = u_app
        # the compiled accumulation on the sides' float64 vectors (KpiAccumulator.add converts each)
        if kpi_add_into(sums, t_k, p_k, ref[p_r_at], q_k, ref[q_r_at], u, u_app, spin_max, rule):
            break
    return FlightResult.of_table(acc.result(), None if rec is None else rec[: last + 1])


__all__ = ["PlantSide", "ControlSide", "Timeline", "StepsAhead", "event_stream", "event_schedule", "fly", "FlightResult",
           "SAMPLE", "CONTROL", "END"]
