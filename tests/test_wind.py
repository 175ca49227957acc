"""Wind: MIL-F-8785C shear and Dryden turbulence, 1 - cos gust, WindField (docs/design.md §4).

Independent truth: the MIL-F-8785C formulas written out here (log law, low-altitude
Dryden scales and spectra), and the statistics of long seeded series: sample standard
deviation and a Welch PSD estimate (scipy.signal.welch) against the analytic spectrum.
"""

import math

import numpy as np
import pytest
from scipy.signal import welch

from tedhr_fmu import wind
from tedhr_fmu.params import WindParams

FT = 0.3048
Z0_FT = 0.15
W20 = 10.0
V = 10.0


# ---------------------------------------------------------------- independent formulas
def mil_scales(h_m, w20, h_min_ft=10.0):
    """MIL-F-8785C low altitude (docs/design.md §4): L_u, L_w [m], sigma_u, sigma_w [m/s]."""
    h = max(h_m / FT, h_min_ft)
    L_w = h
    L_u = h / (0.177 + 0.000823 * h) ** 1.2
    sigma_w = 0.1 * w20
    sigma_u = sigma_w / (0.177 + 0.000823 * h) ** 0.4
    return L_u * FT, L_w * FT, sigma_u, sigma_w


def mil_psd(omega, sigma, L, V, comp):
    """One-sided MIL-F-8785C Dryden spectra [(m/s)^2/(rad/s)], omega [rad/s]:
    Phi_u = sigma^2 2L/(pi V) / (1 + (L w/V)^2),
    Phi_v,w = sigma^2 L/(pi V) (1 + 3 (L w/V)^2) / (1 + (L w/V)^2)^2."""
    Lw = L * omega / V
    if comp == "u":
        return sigma ** 2 * 2.0 * L / (math.pi * V) / (1.0 + Lw ** 2)
    return sigma ** 2 * L / (math.pi * V) * (1.0 + 3.0 * Lw ** 2) / (1.0 + Lw ** 2) ** 2


def make_series(seed, dt, n, h, V=V, w20=W20):
    turb = wind.DrydenTurbulence(seed)
    out = np.empty((n, 3))
    for k in range(n):
        out[k] = turb.step(dt, h, V, w20)
    return out


def settled(series, dt, h):
    """Drop the start-up transient (the filters start at rest): 20 time constants of u."""
    L_u = mil_scales(h, W20)[0]
    return series[int(20 * L_u / V / dt):]


N = 2 ** 19


@pytest.fixture(scope="module")
def s_h1_dt01():
    return make_series(1, 0.01, N, 1.0)


@pytest.fixture(scope="module")
def s_h1_dt02():
    return make_series(2, 0.02, N, 1.0)


@pytest.fixture(scope="module")
def s_h50_dt01():
    return make_series(3, 0.01, N, 50.0)


@pytest.fixture(scope="module")
def s_h50_dt05():
    return make_series(4, 0.05, N, 50.0)


# ---------------------------------------------------------------- shear
def test_shear_at_20ft_equals_w20():
    for w20 in (1.0, 7.5, 10.0):
        assert wind.shear_speed(20 * FT, w20) == pytest.approx(w20, rel=1e-12)


@pytest.mark.parametrize("h", [0.1, 0.3, 1.0, 2.0, 4.0, 6.0, 10.0, 50.0])
def test_shear_log_profile(h):
    h_ft = h / 0.3048
    expected = W20 * math.log(h_ft / 0.15) / math.log(20.0 / 0.15)
    assert wind.shear_speed(h, W20) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("h", [0.15 * FT, 0.04, 0.01, 0.0, -1.0])
def test_shear_zero_at_and_below_z0(h):
    assert wind.shear_speed(h, W20) == pytest.approx(0.0, abs=1e-12)


def test_shear_design_10ms_at_6m():
    """The paper's '10 m/s at 6 m' with W20 = 10 m/s: 6 m = 19.685 ft, just below 20 ft."""
    assert wind.shear_speed(6.0, 10.0) == pytest.approx(9.97, abs=0.05)
    assert wind.shear_speed(6.0, 10.0) < 10.0


def test_shear_monotonic_in_height():
    hs = np.linspace(0.05, 100.0, 500)
    s = np.array([wind.shear_speed(h, W20) for h in hs])
    assert np.all(np.diff(s) > 0)


# ---------------------------------------------------------------- gust
def test_gust_one_minus_cos():
    A = np.array([2.0, 2.0, 1.0])
    Tw = 25.0
    np.testing.assert_allclose(wind.gust(Tw - 5.0, A), 0.0, atol=0)
    np.testing.assert_allclose(wind.gust(Tw - 1e-9, A), 0.0, atol=0)
    np.testing.assert_allclose(wind.gust(Tw, A), 0.0, atol=1e-15)
    np.testing.assert_allclose(wind.gust(Tw + 0.5, A), A / 2 * (1 - math.cos(math.pi / 4)), rtol=1e-12)
    np.testing.assert_allclose(wind.gust(Tw + 1.0, A), A / 2, rtol=1e-12)
    np.testing.assert_allclose(wind.gust(Tw + 2.0, A), A, rtol=1e-12)
    np.testing.assert_allclose(wind.gust(Tw + 2.0 - 1e-9, A), A, rtol=1e-9)
    np.testing.assert_allclose(wind.gust(Tw + 20.0, A), A, rtol=1e-12)


def test_gust_custom_start_and_length():
    A = np.array([1.0, -1.0, 3.0])
    np.testing.assert_allclose(wind.gust(12.0, A, start=10.0, length=4.0), A / 2, rtol=1e-12)
    np.testing.assert_allclose(wind.gust(9.99, A, start=10.0, length=4.0), 0.0)
    np.testing.assert_allclose(wind.gust(14.0, A, start=10.0, length=4.0), A)


# ---------------------------------------------------------------- Dryden scales and PSD formula
@pytest.mark.parametrize("h", [0.0, 1.0, 3.048, 10.0, 50.0, 200.0])
def test_dryden_scales_match_mil_f_8785c(h):
    got = wind.dryden_scales(h, W20)
    np.testing.assert_allclose(got, mil_scales(h, W20), rtol=1e-12)


def test_dryden_scales_floor_is_10ft():
    assert wind.dryden_scales(1.0, W20) == pytest.approx(wind.dryden_scales(10 * FT, W20), rel=1e-12)
    L_u, L_w, s_u, s_w = wind.dryden_scales(1.0, W20)
    assert L_w == pytest.approx(10 * FT)
    assert s_w == pytest.approx(1.0)  # sigma_w = 0.1 W20


def test_dryden_psd_function_matches_mil_formula():
    om = np.logspace(-3, 2, 50)
    for comp, (s, L) in (("u", (1.3, 23.0)), ("v", (1.3, 23.0)), ("w", (1.0, 3.048))):
        np.testing.assert_allclose(wind.dryden_psd(om, s, L, V, comp), mil_psd(om, s, L, V, comp), rtol=1e-12)


def test_mil_psd_integrates_to_sigma_squared():
    """Sanity of the test's own formula: int_0^inf Phi d omega = sigma^2 (one-sided, rad/s)."""
    from scipy.integrate import quad
    for comp in "uvw":
        val, _ = quad(lambda w: mil_psd(w, 1.7, 20.0, V, comp), 0, np.inf, limit=500)
        assert val == pytest.approx(1.7 ** 2, rel=1e-6)


# ---------------------------------------------------------------- Dryden statistics
def _check_std(series, h, tol=0.05):
    L_u, L_w, s_u, s_w = mil_scales(h, W20)
    std = series.std(axis=0)
    np.testing.assert_allclose(std, [s_u, s_u, s_w], rtol=tol)
    return std


def test_dryden_std_at_floored_altitude(s_h1_dt01):
    """h = 1 m (floored to 10 ft), V = 10 m/s, W20 = 10 m/s, dt = 0.01 s, 2^19 samples:
    std of u, v, w within 5 % of sigma_u, sigma_u, sigma_w (MIL-F-8785C)."""
    _check_std(settled(s_h1_dt01, 0.01, 1.0), 1.0)


def test_dryden_std_at_50m(s_h50_dt05):
    """h = 50 m, V = 10 m/s: L_u/V = 20 s, so a 2^19 x 0.01 s record has a ~4 % standard
    error on sigma_u; the record is sampled at dt = 0.05 s (26 000 s, ~2 % standard error;
    the discretisation is exact, see the dt-independence test). Tolerance 5 %."""
    _check_std(settled(s_h50_dt05, 0.05, 50.0), 50.0)


def test_dryden_std_independent_of_dt(s_h1_dt01, s_h1_dt02):
    """Exact discretisation: a series at dt = 0.02 s has the same std (within 5 %) as at 0.01 s."""
    a = settled(s_h1_dt01, 0.01, 1.0).std(axis=0)
    b = _check_std(settled(s_h1_dt02, 0.02, 1.0), 1.0)
    np.testing.assert_allclose(b, a, rtol=0.05)


def test_dryden_std_independent_of_dt_at_50m(s_h50_dt01, s_h50_dt05):
    a = settled(s_h50_dt01, 0.01, 50.0).std(axis=0)
    b = settled(s_h50_dt05, 0.05, 50.0).std(axis=0)
    np.testing.assert_allclose(b, a, rtol=0.07)  # 0.01 s record is short for u, v (~4 % each)


def _band_ratios(series, dt, h):
    L_u, L_w, s_u, s_w = mil_scales(h, W20)
    f, P = welch(series, fs=1.0 / dt, nperseg=2 ** 14, axis=0)  # one-sided, per Hz
    edges = np.logspace(np.log10(0.05), np.log10(5.0), 5)
    ratios = np.empty((3, len(edges) - 1))
    for j, (comp, s, L) in enumerate((("u", s_u, L_u), ("v", s_u, L_u), ("w", s_w, L_w))):
        S = 2.0 * math.pi * mil_psd(2.0 * math.pi * f, s, L, V, comp)  # per rad/s -> per Hz
        for b, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
            sel = (f >= lo) & (f < hi)
            assert sel.sum() >= 4
            ratios[j, b] = P[sel, j].mean() / S[sel].mean()
    return ratios


@pytest.mark.parametrize("case", ["h1", "h50"])
def test_dryden_psd_follows_mil_spectrum(case, request):
    """Welch PSD (one-sided, per Hz, nperseg 2^14 at dt = 0.01 s) against the analytic
    one-sided MIL-F-8785C spectrum converted to per Hz as 2 pi Phi(2 pi f).
    Band: 0.05 Hz to 5 Hz in 4 log-spaced bands (a factor sqrt(10) each); each band-averaged
    ratio within 15 % of 1 (the lowest band has ~3.5 % statistical scatter)."""
    series = request.getfixturevalue({"h1": "s_h1_dt01", "h50": "s_h50_dt01"}[case])
    h = {"h1": 1.0, "h50": 50.0}[case]
    ratios = _band_ratios(settled(series, 0.01, h), 0.01, h)
    np.testing.assert_allclose(ratios, 1.0, atol=0.15)


def test_dryden_psd_shape_distinguishes_u_from_w(s_h1_dt01):
    """The test can fail: swapping the u and w spectra gives ratios far from 1."""
    ratios = _band_ratios(settled(s_h1_dt01, 0.01, 1.0)[:, ::-1], 0.01, 1.0)
    assert np.abs(ratios - 1.0).max() > 0.5


def _blockdiag(*blocks):
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i:i + k, i:i + k] = b
        i += k
    return out


@pytest.mark.parametrize("V, h, dt", [
    (1.0, 1.0, 0.01),    # hover airspeed floor: 2 a dt < 1e-3 for u, v (series branch of the covariance)
    (10.0, 1.0, 0.01),   # closed-form branch
    (10.0, 50.0, 0.2),
    (3.0, 5.0, 1e-4),
    (1.0, 1.0, 1e-7),    # a very short interval (2 a dt ~ 1e-8 for u, v)
])
def test_dryden_step_is_exact_discretisation(V, h, dt):
    """One step of dryden_step against the exact discretisation computed here with scipy:
    transition expm(A dt) and noise covariance by Van Loan's method, for the realisation in
    dryden_step's docstring (x2' = -a x2 + n, x1' = -a x1 + x2, n of intensity pi; u: unit-variance
    first-order state); and the output map gives |C (j w - A)^-1 B|^2 = the MIL-F-8785C Phi."""
    from scipy.linalg import expm
    L_u, L_w, s_u, s_w = mil_scales(h, W20)

    def step(state, xi, dt_):
        st = np.array(state, dtype=float)
        out = wind.dryden_step(st, L_u, L_w, s_u, s_w, V, dt_, np.array(xi, dtype=float))
        return st, out

    eye = np.eye(5)
    Phi = np.column_stack([step(eye[i], np.zeros(5), dt)[0] for i in range(5)])
    Lmat = np.column_stack([step(np.zeros(5), eye[j], dt)[0] for j in range(5)])
    a_u, a_v, a_w = V / L_u, V / L_u, V / L_w

    def second_order(a):
        A = np.array([[-a, 1.0], [0.0, -a]])
        B = np.array([[0.0], [1.0]])
        vl = expm(np.block([[-A, math.pi * B @ B.T], [np.zeros((2, 2)), A.T]]) * dt)
        Ad = vl[2:, 2:].T
        Qd = Ad @ vl[:2, 2:]
        return A, B, Ad, Qd

    A_v, B_v, Ad_v, Q_v = second_order(a_v)
    A_w, B_w, Ad_w, Q_w = second_order(a_w)
    e_u = math.exp(-a_u * dt)
    np.testing.assert_allclose(Phi, _blockdiag(np.array([[e_u]]), Ad_v, Ad_w), rtol=1e-12, atol=1e-15)
    Q = Lmat @ Lmat.T
    Q_ref = _blockdiag(np.array([[1.0 - e_u ** 2]]), Q_v, Q_w)
    for sl in (slice(0, 1), slice(1, 3), slice(3, 5)):
        blk, ref = Q[sl, sl], Q_ref[sl, sl]
        np.testing.assert_allclose(blk, ref, rtol=1e-6, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(Q[0, 1:], 0.0, atol=1e-300)   # independent axes
    np.testing.assert_allclose(Q[1:3, 3:5], 0.0, atol=1e-300)

    # output map (dt = 0 leaves the state unchanged): y = C x
    C = np.column_stack([step(eye[i], np.zeros(5), 0.0)[1] for i in range(5)])  # (3, 5)
    np.testing.assert_allclose(C[0], [s_u, 0, 0, 0, 0], rtol=1e-14)
    om = np.logspace(-3, 2, 40)
    for row, cols, A, B, s, L, comp in ((1, slice(1, 3), A_v, B_v, s_u, L_u, "v"),
                                        (2, slice(3, 5), A_w, B_w, s_w, L_w, "w")):
        c = C[row, cols]
        assert np.all(C[row, :cols.start] == 0) and np.all(C[row, cols.stop:] == 0)
        G = np.array([c @ np.linalg.solve(1j * w * np.eye(2) - A, B[:, 0]) for w in om])
        np.testing.assert_allclose(np.abs(G) ** 2, mil_psd(om, s, L, V, comp), rtol=1e-9)


def test_dryden_seed_reproducible():
    a = make_series(7, 0.01, 3000, 1.0)
    b = make_series(7, 0.01, 3000, 1.0)
    c = make_series(8, 0.01, 3000, 1.0)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1
    assert np.all(np.isfinite(a))


def test_dryden_reset_and_state_round_trip():
    turb = wind.DrydenTurbulence(11)
    first = np.array([turb.step(0.01, 2.0, V, W20) for _ in range(1500)])
    turb.reset()
    again = np.array([turb.step(0.01, 2.0, V, W20) for _ in range(1500)])
    np.testing.assert_array_equal(first, again)
    s = turb.get_state()
    tail1 = np.array([turb.step(0.01, 2.0, V, W20) for _ in range(1500)])
    turb.set_state(s)
    tail2 = np.array([turb.step(0.01, 2.0, V, W20) for _ in range(1500)])
    np.testing.assert_array_equal(tail1, tail2)


def test_dryden_zero_w20_gives_zero():
    a = make_series(1, 0.01, 200, 1.0, w20=0.0)
    np.testing.assert_array_equal(a, 0.0)


# ---------------------------------------------------------------- WindField
def test_windfield_calm():
    wf = wind.WindField(WindParams(w20=0.0, gust_amplitude=(0.0, 0.0, 0.0)))
    for t in (0.0, 10.0, 26.0, 40.0):
        w, rho = wf.sample(t, np.array([0.0, 0.0, 0.0]), np.zeros(3))
        np.testing.assert_array_equal(w, 0.0)
        assert rho == pytest.approx(1.225, rel=1e-4)


def test_windfield_shear_only():
    wf = wind.WindField(WindParams(w20=10.0, turbulence=False))
    w, rho = wf.sample(0.0, np.array([3.0, -2.0, 6.096]), np.zeros(3))
    np.testing.assert_allclose(w, [10.0, 0.0, 0.0], atol=1e-9)
    assert rho == pytest.approx(1.2250, rel=1e-3)
    w, _ = wf.sample(1.0, np.array([0.0, 0.0, 1.0]), np.zeros(3))
    np.testing.assert_allclose(w, [10.0 * math.log(1.0 / FT / 0.15) / math.log(20 / 0.15), 0, 0], rtol=1e-12)


def test_windfield_direction():
    wf = wind.WindField(WindParams(w20=10.0, turbulence=False, direction_deg=90.0))
    w, _ = wf.sample(0.0, np.array([0.0, 0.0, 6.096]), np.zeros(3))
    np.testing.assert_allclose(w, [0.0, 10.0, 0.0], atol=1e-9)


def test_windfield_gust_adds_to_shear():
    wp = WindParams(w20=10.0, turbulence=False, gust_amplitude=(2.0, 2.0, 1.0))
    wf = wind.WindField(wp)
    w, _ = wf.sample(27.5, np.array([0.0, 0.0, 6.096]), np.zeros(3))
    np.testing.assert_allclose(w, [12.0, 2.0, 1.0], atol=1e-9)
    w, _ = wf.sample(26.0, np.array([0.0, 0.0, 6.096]), np.zeros(3))
    np.testing.assert_allclose(w, [11.0, 1.0, 0.5], atol=1e-9)


def test_windfield_density_follows_altitude():
    wf = wind.WindField(WindParams(altitude_home=1000.0))
    _, rho = wf.sample(0.0, np.array([0.0, 0.0, 0.0]), np.zeros(3))
    assert rho == pytest.approx(1.1117, rel=1e-3)


def test_windfield_turbulence_reproducible_and_not_backwards():
    wp = WindParams(w20=10.0, seed=5)
    wf1, wf2 = wind.WindField(wp), wind.WindField(wp)
    p = np.array([0.0, 0.0, 1.0])
    a = [wf1.sample(0.01 * k, p, np.zeros(3))[0] for k in range(300)]
    b = [wf2.sample(0.01 * k, p, np.zeros(3))[0] for k in range(300)]
    np.testing.assert_array_equal(a, b)
    mean = wind.shear_speed(1.0, 10.0)
    assert np.std(np.array(a)[:, 0] - mean) > 0.01  # turbulence is on
    with pytest.raises(ValueError):
        wf1.sample(1.0, p, np.zeros(3))
