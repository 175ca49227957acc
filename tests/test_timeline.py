"""The one timeline (tedhr_fmu.timeline) on sides that record what they are asked: the plant's
intervals tile time and end at every control and sampling instant, u is held over its period,
the sample at t_k is the state at t_k - t_f, and a run stops where the rules say."""

from __future__ import annotations

import numpy as np
import pytest

from tedhr_fmu.signals import MEASUREMENT, PLANT_SIDE, REFERENCE, SERIES
from tedhr_fmu.timeline import CONTROL, SAMPLE, Timeline, event_schedule, event_stream, fly

RATE = 100.0
DELAYS = [0.0, 0.007, 0.01, 0.012, 0.025]


class ClockPlant:
    """A plant side whose 'position' is the time it has reached and whose 'velocity' is the u it
    was last given; it records every interval."""

    def __init__(self):
        self.y = np.zeros(PLANT_SIDE.size)
        self.intervals = []

    def start(self):
        self.y[:] = 0.0
        self.y[PLANT_SIDE["q"]] = (1.0, 0.0, 0.0, 0.0)
        self.intervals = []
        return self.y

    def advance(self, t0, t1, u):
        self.intervals.append((t0, t1, np.array(u, dtype=float)))
        self.y[0] = t1
        self.y[3] = u[0]
        self.y[PLANT_SIDE["u_applied"]] = np.clip(u, 0.0, 10.0)
        return self.y


class CountingControl:
    """A control side commanding u = [k, ...] at step k; it records the samples it is handed."""

    def __init__(self, bad_at=None):
        self.bad_at = bad_at
        self.m = np.zeros(MEASUREMENT.size)
        self.r = np.zeros(REFERENCE.size)
        self.r[REFERENCE["q_r"]] = (1.0, 0.0, 0.0, 0.0)

    def start(self):
        self.seen = []

    def step(self, t, sample):
        k = len(self.seen)
        self.seen.append((t, sample.copy()))
        u = np.full(6, float(k))
        if k == self.bad_at:
            u[2] = np.nan
        return u, self.m, self.r


@pytest.mark.parametrize("delay", DELAYS)
def test_the_unbounded_stream_is_the_flight_schedule(delay):
    """The bridge's endless schedule, cut to a flight's steps, is that flight's schedule."""
    n = 250
    finite = event_schedule(RATE, delay, n / RATE)
    endless = event_stream(RATE, delay)
    cut = []
    for e in endless:
        if e[2] < n:
            cut.append(e)
        if e[1] == CONTROL and e[2] == n - 1:
            break
    assert tuple(cut) == finite
    assert sum(1 for e in finite if e[1] == CONTROL) == n
    assert [k for _, kind, k in finite if kind == SAMPLE] == [k for k in range(n) if k / RATE - delay >= -1e-12]


@pytest.mark.parametrize("delay", DELAYS)
def test_intervals_tile_time_and_end_at_every_instant(delay):
    plant, control = ClockPlant(), CountingControl()
    n = 40
    fly(plant, control, RATE, delay, n / RATE, 83.5, 1e9, record=False)
    iv = plant.intervals
    assert iv[0][0] == 0.0 and iv[-1][1] == pytest.approx(n / RATE, abs=1e-12)
    assert all(a[1] == b[0] for a, b in zip(iv, iv[1:]))                  # contiguous
    assert all(t1 > t0 for t0, t1, _ in iv)                                # no empty interval
    ends = [t1 for _, t1, _ in iv]
    for k in range(n):
        for instant in (k / RATE, k / RATE - delay):
            if instant > 1e-12:
                assert min(abs(e - instant) for e in ends) < 1e-12, (k, instant)
    # u of control k is held over every interval inside [t_k, t_k+1)
    for t0, t1, u in iv:
        k = int(np.floor(t0 * RATE + 1e-9))
        assert np.all(u == k), (t0, t1, u)


@pytest.mark.parametrize("delay", DELAYS)
def test_the_sample_at_t_k_is_the_state_at_t_k_minus_the_delay(delay):
    plant, control = ClockPlant(), CountingControl()
    fly(plant, control, RATE, delay, 0.5, 83.5, 1e9, record=False)
    assert len(control.seen) == 50
    for t, sample in control.seen:
        assert sample[0] == pytest.approx(max(t - delay, 0.0), abs=1e-12)
        # the state sampled carries the input held when it was sampled: that of the step before
        k_held = int(np.floor(max(t - delay, 0.0) * RATE - 1e-9)) if t - delay > 1e-12 else 0
        assert sample[3] == k_held, (t, sample[3])


def test_records_and_kpis_use_the_state_at_t_k_and_the_applied_input():
    plant, control = ClockPlant(), CountingControl()
    r = fly(plant, control, RATE, 0.012, 0.2, 83.5, 1e9)
    t = r.series["t"]
    assert np.array_equal(t, np.arange(20) / RATE)
    assert np.allclose(r.series["p"][:, 0], t, atol=1e-12)                 # the plant at t_k
    assert np.array_equal(r.series["u"][:, 0], np.arange(20.0))
    assert np.array_equal(r.series["u_applied"][:, 0], np.clip(np.arange(20.0), 0, 10))
    assert r.table().shape == (20, SERIES.size) and len(r.column_names()) == SERIES.size


def test_a_non_finite_u_ends_the_run_before_the_plant_sees_it():
    plant, control = ClockPlant(), CountingControl(bad_at=7)
    r = fly(plant, control, RATE, 0.0, 1.0, 83.5, 1e9)
    assert len(r.series["t"]) == 8 and r.kpis.diverged
    assert all(np.all(np.isfinite(u)) for _, _, u in plant.intervals)
    assert plant.intervals[-1][1] == pytest.approx(0.07)


def test_divergence_ends_the_run_at_the_step_that_diverged():
    """The position error here is t itself (the reference stays at the origin): the run ends at
    the first t_k with t_k > 0.25 m."""
    plant, control = ClockPlant(), CountingControl()
    r = fly(plant, control, RATE, 0.0, 1.0, 83.5, 0.25)
    assert r.kpis.diverged
    assert r.series["t"][-1] == pytest.approx(0.26)


def test_stepping_by_hand_is_the_same_timeline():
    """What the bridge does (control, then advance, one step at a time, no end) gives the plant
    the same intervals as a flight of fixed length."""
    a, b = ClockPlant(), ClockPlant()
    fly(a, CountingControl(), RATE, 0.012, 0.3, 83.5, 1e9, record=False)
    tl = Timeline(b, CountingControl(), RATE, 0.012)
    tl.start()
    for _ in range(30):
        tl.control()
        tl.advance()
    # up to the last control instant of the flight; after it the endless timeline also stops at the
    # sampling instants of steps the flight does not have
    def upto(iv):
        return [(t0, t1) for t0, t1, _ in iv if t1 <= 0.28 + 1e-9]
    assert upto(a.intervals) == upto(b.intervals) and len(upto(a.intervals)) > 50


class AnnouncedControl(CountingControl):
    """A control side that is told each step's sample ahead (``sampled``) and records when."""

    def __init__(self, plant):
        super().__init__()
        self.plant = plant

    def start(self):
        super().start()
        self.announced = []

    def sampled(self, k, t, sample):
        # when: the plant's time then ('position' of the clock plant)
        self.announced.append((k, t, sample.copy(), self.plant.y[0]))

    def step(self, t, sample):
        k = len(self.seen)
        assert [a[0] for a in self.announced[:k + 1]] == list(range(k + 1))  # every step announced, in order
        return super().step(t, sample)


@pytest.mark.parametrize("delay", DELAYS + [0.05])
def test_each_sample_is_announced_in_order_as_soon_as_it_is_known(delay):
    """``sampled(k, t_k, sample)``: every k once, in order, before its step, with the sample the step
    gets; at the sampling instant t_k - t_f (the plant is there), or, for the steps before the first
    sampling instant (initial state), no later than the announcement of a later step or its own step."""
    plant = ClockPlant()
    control = AnnouncedControl(plant)
    n = 30
    r = fly(plant, control, RATE, delay, n / RATE, 1e9, 1e9)
    assert r.kpis.samples == n
    assert [a[0] for a in control.announced] == list(range(n))
    for (k, t, sample, when), (t_step, seen) in zip(control.announced, control.seen):
        assert t == t_step == k / RATE and np.array_equal(sample, seen)
        due = k / RATE - delay
        if due >= -1e-12:
            assert when == pytest.approx(max(due, 0.0), abs=1e-12)  # at its sampling instant
        else:
            assert np.array_equal(sample, control.seen[0][1])  # the initial state
            assert when <= k / RATE + 1e-12
    # announced ahead: with a delay of more than a period, step k's sample is out before step k - 1 runs
    if delay > 1 / RATE:
        lead = int(np.floor(delay * RATE + 1e-9))
        assert all(when <= (k - lead) / RATE + 1e-12 for k, _, _, when in control.announced
                   if k / RATE - delay >= -1e-12)


def test_a_recorded_table_is_handed_out_not_copied():
    """FlightResult.table() of a recorded flight is that table (read-only, no copy), the same values as the
    series stacked; once a series is replaced it is stacked anew from the series."""
    from tedhr_fmu.signals import SERIES
    from tedhr_fmu.timeline import FlightResult
    rec = np.arange(4.0 * SERIES.size).reshape(4, SERIES.size)
    r = FlightResult.of_table(None, rec)
    t = r.table()
    stacked = np.hstack([r.series[s.name].reshape(4, -1) for s in SERIES])
    assert np.shares_memory(t, rec) and not t.flags.writeable and np.array_equal(t, stacked)
    r.series["t"] = r.series["t"] + 100.0
    t2 = r.table()
    assert not np.shares_memory(t2, rec) and t2[0, 0] == 100.0 and np.array_equal(t2[:, 1:], stacked[:, 1:])
