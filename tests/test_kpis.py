"""Performance indexes (docs/design.md §8) on small hand-computed examples."""

import math

import numpy as np
import pytest

from tedhr_fmu import kpis

Q0 = np.array([1.0, 0.0, 0.0, 0.0])
Q_YAW90 = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
U_HOVER = np.full(6, 1600.0)


def series(n, p=None, p_r=None, q=None, q_r=None, u=None, ua=None):
    t = np.arange(n) * 0.01
    rows = lambda x, w: np.tile(np.asarray(x, float), (n, 1)) if x is not None else np.zeros((n, w))
    return (t, rows(p, 3), rows(p_r, 3), rows(q if q is not None else Q0, 4),
            rows(q_r if q_r is not None else Q0, 4), rows(u if u is not None else U_HOVER, 6),
            rows(ua if ua is not None else U_HOVER, 6))


def test_position_error_mean():
    t, p, p_r, q, q_r, u, ua = series(4)
    p[0] = [0.3, 0.4, 0.0]        # 0.5
    p[1] = [0.0, 0.0, -1.0]       # 1.0
    p_r[2] = [1.0, 2.0, 2.0]      # 3.0 (p = 0)
    r = kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua)
    assert r.e_p == pytest.approx((0.5 + 1.0 + 3.0 + 0.0) / 4)
    assert not r.diverged and r.diverged_at is None and r.samples == 4


def test_attitude_error_90deg_yaw():
    r = kpis.kpis_from_series(*series(10, q=Q_YAW90))
    assert r.e_a == pytest.approx(90.0, abs=1e-9)
    r = kpis.kpis_from_series(*series(10, q=-Q_YAW90))        # sign-invariant
    assert r.e_a == pytest.approx(90.0, abs=1e-9)
    q180 = np.array([0.0, 1.0, 0.0, 0.0])
    r = kpis.kpis_from_series(*series(3, q=q180))
    assert r.e_a == pytest.approx(180.0, abs=1e-6)
    r = kpis.kpis_from_series(*series(3))
    assert r.e_a == pytest.approx(0.0, abs=1e-6)


def test_input_norm_uses_applied_input():
    ua = np.array([3.0, 4.0, 0, 0, 0, 0]) * 100
    r = kpis.kpis_from_series(*series(5, u=np.full(6, 1e5), ua=ua))
    assert r.u_n == pytest.approx(500.0)


def test_input_excess():
    assert kpis.input_excess(np.full(6, 90.0 ** 2)) == pytest.approx(6.5)
    assert kpis.input_excess(np.array([0, 0, 0, 0, 0, 90.0 ** 2])) == pytest.approx(6.5)
    assert kpis.input_excess(np.full(6, 83.5 ** 2)) == pytest.approx(0.0, abs=1e-12)
    assert kpis.input_excess(np.full(6, 1000.0)) == 0.0
    assert kpis.input_excess(np.full(6, -50.0)) == 0.0
    # mean over samples: half the samples at 90 Hz, half within bounds
    t, p, p_r, q, q_r, u, ua = series(4)
    u[:2] = 90.0 ** 2
    r = kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua)
    assert r.u_e == pytest.approx(6.5 / 2)


def test_divergence_beyond_5m_reports_time_and_excludes_samples():
    n = 100
    t, p, p_r, q, q_r, u, ua = series(n)
    p[:, 0] = np.linspace(0.0, 9.9, n)  # crosses 5 m at index 51 (5.0 at exactly 5 m is not > 5)
    idx = int(np.argmax(p[:, 0] > 5.0))
    r = kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua)
    assert r.diverged
    assert r.diverged_at == pytest.approx(t[idx])
    assert r.samples == idx
    assert r.e_p == pytest.approx(p[:idx, 0].mean())
    assert "diverged_at" in r.to_dict()


def test_exactly_5m_does_not_diverge():
    r = kpis.kpis_from_series(*series(3, p=[3.0, 4.0, 0.0]))
    assert not r.diverged and r.e_p == pytest.approx(5.0)
    assert "diverged_at" not in r.to_dict()


@pytest.mark.parametrize("field", ["p", "q", "u"])
def test_non_finite_state_diverges(field):
    t, p, p_r, q, q_r, u, ua = series(10)
    arr = {"p": p, "q": q, "u": u}[field]
    arr[6, 0] = math.nan
    r = kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua)
    assert r.diverged and r.diverged_at == pytest.approx(0.06)
    assert r.samples == 6


def test_diverged_at_first_sample_gives_nan_means():
    r = kpis.kpis_from_series(*series(5, p=[10.0, 0, 0]))
    assert r.diverged and r.diverged_at == 0.0 and r.samples == 0
    assert math.isnan(r.e_p)


def test_accumulator_latches_divergence():
    acc = kpis.KpiAccumulator(divergence=1.0)
    assert not acc.add(0.0, [0, 0, 0], [0, 0, 0], Q0, Q0, U_HOVER, U_HOVER)
    assert acc.add(0.01, [2, 0, 0], [0, 0, 0], Q0, Q0, U_HOVER, U_HOVER)
    assert acc.add(0.02, [0, 0, 0], [0, 0, 0], Q0, Q0, U_HOVER, U_HOVER)   # stays diverged
    r = acc.result()
    assert r.diverged_at == pytest.approx(0.01) and r.samples == 1
