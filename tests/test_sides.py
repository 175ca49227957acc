"""The compiled sides of the timeline (tedhr_fmu.sides) and the flat compiled entry points of the core:
a flight on the timeline's driver through the sides reproduces the whole flight in one compiled call
bit for bit (two drivers of the one event table, tedhr_fmu.schedule; tests/test_timing_rule.py proves
each against it); the entry points' return codes leave their state untouched when they ask for a refill."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from tedhr_fmu.atmosphere import density
from tedhr_fmu.kpis import KpiAccumulator, divergence_rule, kpi_add_into, new_accumulator
from tedhr_fmu.params import KpiParams, SensorParams, WindParams
from tedhr_fmu.references import REF_SIZE, REF_WORK, make_reference, reference_sample_into
from tedhr_fmu.sensors import Sensors, sensors_measure_into
from tedhr_fmu.wind import WIND_ALTITUDE, WIND_BACKWARDS, WIND_NEED_NOISE, WIND_OK, WindField, wind_sample_into

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_steps", ROOT / "benchmarks" / "bench_steps.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.uint64)


@pytest.mark.parametrize("config", ["hc-B", "fc-B", "hcplus-C"])
def test_flight_through_the_sides_is_the_loop_flight(config):
    """Wind with turbulence and gust, noise, delay: every sample and the KPIs the same bits, the driver
    (bench.fly_sides) against the compiled flight (loop.simulate's default)."""
    kpis, table = bench.fly_sides(config)
    ref = bench._flight(config)()
    assert kpis == ref.kpis
    assert table.shape == ref.table().shape and np.array_equal(_bits(table), _bits(ref.table()))


def test_wind_kernel_asks_for_noise_without_changing_anything():
    wf = WindField(WindParams(w20=10.0, seed=3))
    tb = wf.turbulence
    out = np.empty(4)
    p, v = np.array([0.0, 0.0, 2.0]), np.zeros(3)
    before = (wf.state.copy(), tb.turb.copy())
    assert wind_sample_into(wf.state, tb.turb, tb.noise, wf.packed, 0.0, p, v, out) == WIND_NEED_NOISE
    assert np.array_equal(wf.state, before[0]) and np.array_equal(tb.turb, before[1])
    tb.refill()
    assert wind_sample_into(wf.state, tb.turb, tb.noise, wf.packed, 0.0, p, v, out) == WIND_OK
    # the same sample as the public method of a twin field
    w, rho = WindField(WindParams(w20=10.0, seed=3)).sample(0.0, p, v)
    assert np.array_equal(out[:3], w) and out[3] == rho
    assert wind_sample_into(wf.state, tb.turb, tb.noise, wf.packed, -0.5, p, v, out) == WIND_BACKWARDS
    with pytest.raises(ValueError, match="backwards"):
        wf.sample(-0.5, p, v)


def test_wind_out_of_atmosphere_names_the_altitude():
    wf = WindField(WindParams())
    code = wind_sample_into(wf.state, wf.turbulence.turb, wf.turbulence.noise, wf.packed, 0.0,
                            np.array([0.0, 0.0, 9.0e4]), np.zeros(3), np.empty(4))
    assert code == WIND_ALTITUDE
    with pytest.raises(ValueError, match="outside the 1976 Standard Atmosphere"):
        wf.sample(0.0, np.array([0.0, 0.0, 9.0e4]), np.zeros(3))
    # the compiled density is the closed-form troposphere (T = 288.15 - 0.0065 H, p = p0 (T/T0)^5.2559)
    H = 6356766.0 * 1000.0 / (6356766.0 + 1000.0)
    T = 288.15 - 0.0065 * H
    assert density(1000.0) == pytest.approx(101325.0 * (T / 288.15) ** 5.25588 / (287.053 * T), rel=1e-5)


def test_sensor_kernel_refill_consumes_the_same_stream():
    """The kernel on the block, refilled when it asks, gives the public method's noisy measurements."""
    a, b = Sensors(SensorParams(seed=9)), Sensors(SensorParams(seed=9))
    out = np.empty(16)
    x = np.array([0.1, 0.2, 1.0, 0.3, 0.0, -0.1, 0.9, 0.1, 0.3, np.sqrt(1 - 0.91), 0.01, 0.02, 0.03])
    for _ in range(2 * Sensors._BLOCK + 3):
        k = a.k.copy()
        if sensors_measure_into(x[0:3], x[3:6], x[6:10], x[10:13], a.noise, a.k, True, out):
            assert np.array_equal(a.k, k)  # nothing consumed
            a.refill()
            assert sensors_measure_into(x[0:3], x[3:6], x[6:10], x[10:13], a.noise, a.k, True, out) == 0
        m = b.measure(x[0:3], x[3:6], x[6:10], x[10:13])
        assert np.array_equal(out, np.concatenate([m.p, m.v, m.euler, m.q, m.omega]))


def test_kpi_kernel_sums_the_paper_indexes_until_divergence():
    """Against numpy: e_p = mean |p - p_r|, e_a = mean 2 acos |q . q_r| [deg], u_n = mean |u_sat|,
    u_e = mean max(0, sqrt(max u) - 83.5), over the samples before ||p - p_r|| > 3 m."""
    rng = np.random.default_rng(2)
    acc = new_accumulator()
    # the position rule alone: random attitudes and heights would trip the attitude and ground rules
    rule = divergence_rule(KpiParams(diverge_distance=3.0, diverge_attitude_deg=180.0, ground_height=-1000.0))
    rows = []
    for k in range(400):
        p = rng.standard_normal(3)
        pr = p + (0.3 if k < 300 else 3.0) * rng.standard_normal(3)  # diverges after a while
        q, qr = (a / np.linalg.norm(a) for a in rng.standard_normal((2, 4)))
        u, ua = rng.standard_normal(6) * 1e4, rng.standard_normal(6)
        if kpi_add_into(acc, 0.01 * k, p, pr, q, qr, u, ua, 83.5, rule):
            break
        rows.append((np.linalg.norm(p - pr), np.degrees(2 * np.arccos(min(1.0, abs(q @ qr)))), np.linalg.norm(ua),
                     max(0.0, np.sqrt(max(u.max(), 0.0)) - 83.5)))
    assert acc[4] == len(rows) >= 300 and acc[5] == pytest.approx(0.01 * len(rows))
    assert kpi_add_into(acc, 9.0, p, p, q, q, u, ua, 83.5, rule)  # stays diverged
    assert acc[0:4] / acc[4] == pytest.approx(np.mean(rows, axis=0), rel=1e-12)
    r = KpiAccumulator()
    r.acc = acc
    assert r.result().diverged_at == acc[5] and r.result().samples == len(rows)


def test_reference_kernel_is_the_sample():
    ref = make_reference("ramps")
    out, work = np.empty(REF_SIZE), np.empty(REF_WORK)
    for t in (-1.0, 0.0, 2.5, 5.0, 17.3, 41.0):
        reference_sample_into(t, *ref.kernel_args(), out, work)
        assert np.array_equal(_bits(out), _bits(np.concatenate(ref.sample(t))))
