"""Feedback noise: seeded, Table sim_params variances (docs/design.md §5), q_m of euler_m."""

import math

import numpy as np
from scipy.spatial.transform import Rotation

from tedhr_fmu.params import SensorParams
from tedhr_fmu.sensors import Sensors, exact_measurement

D2R2 = (math.pi / 180.0) ** 2
VAR_P = np.array([4.099e-7, 2.838e-7, 2.105e-8])
VAR_EULER = np.array([0.0012, 0.0011, 0.0011]) * D2R2
VAR_V = np.array([2.050e-6, 1.419e-6, 1.050e-7])
VAR_OMEGA = np.array([0.0024, 0.0022, 0.0022]) * D2R2

EULER_TRUE = np.array([0.2, -0.3, 1.1])
P_TRUE = np.array([1.0, -2.0, 3.0])
V_TRUE = np.array([0.5, 0.1, -0.2])
W_TRUE = np.array([0.3, -0.1, 0.05])


def q_of(euler):
    x, y, z, w = Rotation.from_euler("ZYX", np.asarray(euler)[::-1]).as_quat()
    return np.array([w, x, y, z])


Q_TRUE = q_of(EULER_TRUE)


def measure_many(seed, n):
    s = Sensors(SensorParams(seed=seed))
    return [s.measure(P_TRUE, V_TRUE, Q_TRUE, W_TRUE) for _ in range(n)]


def test_seed_reproducible_and_distinct():
    a, b, c = measure_many(3, 600), measure_many(3, 600), measure_many(4, 600)
    for ma, mb, mc in zip(a, b, c):
        for x, y in zip(ma, mb):
            np.testing.assert_array_equal(x, y)
    pa = np.array([m.p for m in a])
    pc = np.array([m.p for m in c])
    assert not np.array_equal(pa, pc)


def test_reset_and_state_round_trip():
    s = Sensors(SensorParams(seed=9))
    first = [s.measure(P_TRUE, V_TRUE, Q_TRUE, W_TRUE).p for _ in range(700)]
    s.reset()
    again = [s.measure(P_TRUE, V_TRUE, Q_TRUE, W_TRUE).p for _ in range(700)]
    np.testing.assert_array_equal(first, again)
    st = s.get_state()
    t1 = [s.measure(P_TRUE, V_TRUE, Q_TRUE, W_TRUE).omega for _ in range(700)]
    s.set_state(st)
    t2 = [s.measure(P_TRUE, V_TRUE, Q_TRUE, W_TRUE).omega for _ in range(700)]
    np.testing.assert_array_equal(t1, t2)


def test_empirical_variances_match_table():
    """20000 samples: sample variance within 5 % of the Table sim_params variances (deg -> rad)."""
    ms = measure_many(0, 20000)
    dp = np.array([m.p for m in ms]) - P_TRUE
    de = np.array([m.euler for m in ms]) - EULER_TRUE
    dv = np.array([m.v for m in ms]) - V_TRUE
    dw = np.array([m.omega for m in ms]) - W_TRUE
    for d, var in ((dp, VAR_P), (de, VAR_EULER), (dv, VAR_V), (dw, VAR_OMEGA)):
        np.testing.assert_allclose(d.var(axis=0), var, rtol=0.05)
        assert np.all(np.abs(d.mean(axis=0)) < 5 * np.sqrt(var / len(ms)))
    # the components are independent
    c = np.corrcoef(np.hstack([dp, de, dv, dw]).T)
    assert np.abs(c - np.eye(12)).max() < 0.05


def test_std_vector_units():
    np.testing.assert_allclose(SensorParams().std(), np.sqrt(np.concatenate([VAR_P, VAR_EULER, VAR_V, VAR_OMEGA])),
                               rtol=1e-14)


def test_measured_quaternion_is_that_of_noisy_euler():
    for m in measure_many(1, 200):
        q = q_of(m.euler)
        assert min(np.abs(m.q - q).max(), np.abs(m.q + q).max()) < 1e-12
        assert abs(np.linalg.norm(m.q) - 1.0) < 1e-14


def test_disabled_passes_through():
    s = Sensors(SensorParams(enabled=False))
    for _ in range(5):
        m = s.measure(P_TRUE, V_TRUE, Q_TRUE, W_TRUE)
        np.testing.assert_array_equal(m.p, P_TRUE)
        np.testing.assert_array_equal(m.v, V_TRUE)
        np.testing.assert_array_equal(m.q, Q_TRUE)
        np.testing.assert_array_equal(m.omega, W_TRUE)
        np.testing.assert_allclose(m.euler, EULER_TRUE, atol=1e-12)
    e = exact_measurement(P_TRUE, V_TRUE, Q_TRUE, W_TRUE)
    np.testing.assert_allclose(e.euler, EULER_TRUE, atol=1e-12)


def test_zero_variance_is_noiseless():
    s = Sensors(SensorParams(var_p=(0, 0, 0), var_euler_deg=(0, 0, 0), var_v=(0, 0, 0), var_omega_deg=(0, 0, 0)))
    m = s.measure(P_TRUE, V_TRUE, Q_TRUE, W_TRUE)
    np.testing.assert_array_equal(m.p, P_TRUE)
    np.testing.assert_allclose(m.euler, EULER_TRUE, atol=1e-12)
