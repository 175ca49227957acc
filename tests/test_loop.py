"""The in-process closed loop: exact feedback delay, zero-order hold, divergence, records."""

from __future__ import annotations

import numpy as np
import pytest

from tedhr_fmu.dynamics import initial_state
from tedhr_fmu.loop import CONTROL, SAMPLE, event_schedule, simulate
from tedhr_fmu.params import KpiParams, SensorParams, TimingParams, VehicleParams
from tedhr_fmu.references import make_reference

G = 9.81
NO_DRAG = VehicleParams(area_lateral=0.0, area_upper=0.0)


class Recorder:
    """A controller that commands nothing and records what it is shown."""

    rate = 100.0

    def __init__(self):
        self.seen = []

    def reset(self):
        self.seen = []

    def step(self, t, meas, ref):
        self.seen.append((t, meas.p[2], meas.v[2]))
        return np.zeros(6)


@pytest.mark.parametrize("delay", [0.0, 0.007, 0.012, 0.025])
def test_delay_is_exact(delay):
    """Free fall from rest at 100 m (no drag): z(t) = 100 - g t^2 / 2 is known exactly.

    The controller's sample at t_k must be z(t_k - t_f) (RK4 integrates the quadratic
    exactly), and the initial state while t_k < t_f, for delays that are not multiples
    of the 10 ms period.
    """
    rec = Recorder()
    simulate(rec, make_reference("level"), vehicle=NO_DRAG, sensors=SensorParams(enabled=False),
             timing=TimingParams(delay=delay, duration=1.0), x0=initial_state(p=(0, 0, 100.0)),
             kpi=KpiParams(diverge_distance=1e6))
    assert len(rec.seen) == 100
    for t, z, vz in rec.seen:
        ts = max(t - delay, 0.0)
        assert z == pytest.approx(100.0 - 0.5 * G * ts ** 2, abs=1e-9), (t, delay)
        assert vz == pytest.approx(-G * ts, abs=1e-9), (t, delay)


def test_event_schedule_orders_samples_before_controls():
    ev = event_schedule(100.0, 0.012, 0.1)
    times = [e[0] for e in ev]
    assert times == sorted(times)
    assert sum(1 for e in ev if e[1] == CONTROL) == 10
    # samples exist only for t_k >= t_f: k = 2..9 at t_k - 0.012
    samples = [(round(t, 12), k) for t, kind, k in ev if kind == SAMPLE]
    assert samples == [(round(k / 100 - 0.012, 12), k) for k in range(2, 10)]
    ev0 = event_schedule(100.0, 0.0, 0.05)
    assert [(k, kind) for _, kind, k in ev0][:2] == [(0, SAMPLE), (0, CONTROL)]


def test_zero_order_hold_between_samples():
    """A constant-u controller: the applied input in the record is held for the whole period."""
    rec = Recorder()
    r = simulate(rec, make_reference("level"), sensors=SensorParams(enabled=False),
                 timing=TimingParams(duration=0.5))
    assert r.series["u"].shape == (50, 6)
    assert np.all(r.series["u_applied"] == 0.0)
    assert r.series["t"][1] - r.series["t"][0] == pytest.approx(0.01)


def test_divergence_stops_the_run_and_reports_time():
    """With no thrust the vehicle stays parked while the reference climbs to a circle at 6 m:
    the run stops once ||p - p_r|| > 5 m, during the 5 s take-off, and reports that time."""
    rec = Recorder()
    ref = make_reference("steps", radius=2.0, height=6.0)
    r = simulate(rec, ref, sensors=SensorParams(enabled=False), timing=TimingParams(duration=20.0))
    assert r.kpis.diverged
    assert 3.0 < r.kpis.diverged_at < 6.0
    assert len(r.series["t"]) == round(r.kpis.diverged_at * 100) + 1
    assert "diverged_at" in r.kpis.to_dict()


def test_table_columns_have_units():
    rec = Recorder()
    r = simulate(rec, make_reference("level"), timing=TimingParams(duration=0.1))
    names = r.column_names()
    assert names[0] == "t [s]" and "p[1] [m]" in names and "u[6] [Hz2]" in names
    assert r.table().shape == (10, len(names))


class Wrapped:
    """A core controller behind a plain object: the loop steps it through its method, as it steps a
    HIL client, with the measurement and the reference of the compiled control side."""

    def __init__(self, inner):
        self.inner, self.rate = inner, inner.rate
        self.refs = []

    def reset(self):
        self.inner.reset()
        self.refs = []

    def step(self, t, meas, ref):
        self.refs.append(np.array(ref.q))  # a copy: the fields are views, rewritten at the next step
        return self.inner.step(t, meas, ref)


@pytest.mark.parametrize("name", ["hc", "fc"])
def test_a_controller_stepped_through_its_method_flies_the_compiled_flight(name):
    """Noise (more draws than one block of sensor noise), delay, a 20 s steps reference: a core
    controller behind a plain object flies bit for bit the flight of the one compiled call, and the
    reference it is shown at t_k is the reference at t_k."""
    from tedhr_fmu.controllers import make_controller
    from tedhr_fmu.params import TimingParams
    kw = dict(sensors=SensorParams(seed=3), timing=TimingParams(duration=20.0, delay=0.012))
    wrapped = Wrapped(make_controller(name))
    a = simulate(wrapped, make_reference("steps"), **kw)
    b = simulate(make_controller(name), make_reference("steps"), **kw)
    assert a.kpis == b.kpis and np.array_equal(a.table().view(np.uint64), b.table().view(np.uint64))
    ref = make_reference("steps")
    assert len(wrapped.refs) == 2000
    assert np.array_equal(wrapped.refs[1234], ref.sample(12.34).q)
