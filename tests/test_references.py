"""References: analytic derivatives vs central finite differences, C^3 take-off, schedules
of docs/design.md §6 (values in deg), quaternion vs scipy."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tedhr_fmu import references as refs

D2R = math.pi / 180.0
H = 1e-5


@pytest.fixture(scope="module")
def steps():
    return refs.make_reference("steps")


@pytest.fixture(scope="module")
def ramps():
    return refs.make_reference("ramps")


def fd(fun, t, h=H):
    return (np.asarray(fun(t + h)) - np.asarray(fun(t - h))) / (2 * h)


# grids avoiding t = 0, 5 (take-off joint) and the attitude switching times
POS_GRID = np.concatenate([np.linspace(0.1, 4.9, 25), np.linspace(5.1, 59.9, 40)])


def test_position_derivatives_by_finite_differences():
    pos = refs.CircleWithTakeoff()
    for t in POS_GRID:
        p, v, a, j = pos(t)
        np.testing.assert_allclose(v, fd(lambda s: pos(s)[0], t), atol=1e-7)
        np.testing.assert_allclose(a, fd(lambda s: pos(s)[1], t), atol=1e-7)
        np.testing.assert_allclose(j, fd(lambda s: pos(s)[2], t), atol=1e-7)


def test_sample_fields_consistent(steps):
    for t in (1.0, 7.5, 33.3):
        s = steps.sample(t)
        p, v, a, j = refs.CircleWithTakeoff()(t)
        for x, y in ((s.p, p), (s.v, v), (s.a, a), (s.j, j)):
            np.testing.assert_allclose(x, y, atol=1e-15)


def test_circle_values():
    pos = refs.CircleWithTakeoff()
    np.testing.assert_allclose(pos(7.5)[0], [2 * math.sin(math.pi / 2), 2 * math.cos(math.pi / 2), 1.0], atol=1e-12)
    np.testing.assert_allclose(pos(5.0)[0], [0.0, 2.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(pos(10.0)[0], [0.0, -2.0, 1.0], atol=1e-12)
    for t in np.linspace(5, 60, 23):
        p = pos(t)[0]
        w = 2 * math.pi / 10
        np.testing.assert_allclose(p, [2 * math.sin(w * (t - 5)), 2 * math.cos(w * (t - 5)), 1.0], atol=1e-12)
        assert math.hypot(p[0], p[1]) == pytest.approx(2.0)


def test_takeoff_joins_circle_c3():
    pos = refs.CircleWithTakeoff()
    eps = 1e-7
    left, right, at = pos(5.0 - eps), pos(5.0 + eps), pos(5.0)
    for k in range(4):  # p, v, a, j
        np.testing.assert_allclose(left[k], at[k], atol=1e-5)
        np.testing.assert_allclose(right[k], at[k], atol=1e-5)
    # the polynomial itself (just below t = 5) extrapolates onto the circle state
    w = 2 * math.pi / 10
    np.testing.assert_allclose(left[1], [2 * w, 0, 0], atol=1e-5)
    np.testing.assert_allclose(left[2], [0, -2 * w * w, 0], atol=1e-5)
    np.testing.assert_allclose(left[3], [-2 * w ** 3, 0, 0], atol=1e-5)


def test_takeoff_starts_at_rest_at_origin():
    pos = refs.CircleWithTakeoff()
    for k in range(4):
        np.testing.assert_array_equal(pos(0.0)[k], 0.0)
    eps = 1e-4
    small = pos(eps)
    # C^3 at rest: p ~ t^4, v ~ t^3, a ~ t^2, j ~ t
    assert np.abs(small[0]).max() < 1e-12
    assert np.abs(small[1]).max() < 1e-9
    assert np.abs(small[2]).max() < 1e-5
    assert np.abs(small[3]).max() < 1e-2
    assert np.abs(small[3]).max() > 0  # and it does start moving


def test_hover_reference_radius_zero():
    pos = refs.CircleWithTakeoff(radius=0.0, height=1.5)
    np.testing.assert_allclose(pos(20.0)[0], [0, 0, 1.5])
    np.testing.assert_allclose(pos(20.0)[1], 0.0)


STEPS_DEG = [(0, 10, [0, 0, 0]), (10, 20, [-7, 0, 90]), (20, 30, [-7, 3.5, 135]),
             (30, 40, [0, 3.5, 180]), (40, 50, [0, 7, 225]), (50, 60, [7, 7, 270])]


def test_steps_schedule_values(steps):
    for t0, t1, ang in STEPS_DEG:
        for t in (t0 + 0.001, 0.5 * (t0 + t1), t1 - 0.001):
            s = steps.sample(t)
            np.testing.assert_allclose(s.euler, np.array(ang) * D2R, atol=1e-12)
            np.testing.assert_array_equal(s.euler_dot, 0.0)
            np.testing.assert_array_equal(s.euler_ddot, 0.0)
            np.testing.assert_allclose(s.omega, 0.0, atol=1e-15)


def test_ramps_schedule_values(ramps):
    phi = -5.71 * D2R
    for t in (0.0, 5.0, 9.99):
        np.testing.assert_allclose(ramps.sample(t).euler, 0.0, atol=1e-15)
    for t in (10.0, 12.5, 17.0, 24.999):
        s = ramps.sample(t)
        np.testing.assert_allclose(s.euler, [phi, 0.0, 9.0 * (t - 10.0) * D2R], atol=1e-12)
        np.testing.assert_allclose(s.euler_dot, [0, 0, 9.0 * D2R], atol=1e-15)
    for t in (25.0, 30.0, 39.999):
        s = ramps.sample(t)
        np.testing.assert_allclose(s.euler, [phi, 0.0, (135.0 + 18.0 * (t - 25.0)) * D2R], atol=1e-12)
        np.testing.assert_allclose(s.euler_dot, [0, 0, 18.0 * D2R], atol=1e-15)
    for t in (40.0, 50.0, 59.99):
        s = ramps.sample(t)
        np.testing.assert_allclose(s.euler, [phi, 0.0, (135.0 + 270.0 + 36.0 * (t - 40.0)) * D2R], atol=1e-12)
        np.testing.assert_allclose(s.euler_dot, [0, 0, 36.0 * D2R], atol=1e-15)
    # continuity of the angle at the rate switches
    for tb in (25.0, 40.0):
        np.testing.assert_allclose(ramps.sample(tb - 1e-9).euler, ramps.sample(tb).euler, atol=1e-8)
    # at 10 s phi steps by design, psi starts ramping continuously from 0
    assert ramps.sample(10.0 - 1e-9).euler[2] == pytest.approx(ramps.sample(10.0).euler[2], abs=1e-8)


@pytest.mark.parametrize("name", ["steps", "ramps"])
def test_euler_derivative_by_finite_differences(name, request):
    ref = request.getfixturevalue(name)
    switches = {"steps": (10, 20, 30, 40, 50), "ramps": (10, 25, 40)}[name]
    grid = [t for t in np.linspace(0.3, 59.7, 120) if min(abs(t - s) for s in switches) > 0.01]
    for t in grid:
        s = ref.sample(t)
        np.testing.assert_allclose(s.euler_dot, fd(lambda x: ref.sample(x).euler, t), atol=1e-8)
        np.testing.assert_allclose(s.euler_ddot, fd(lambda x: ref.sample(x).euler_dot, t), atol=1e-8)
        np.testing.assert_allclose(s.omega_dot, fd(lambda x: ref.sample(x).omega, t), atol=1e-7)


def _vee(S):
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2.0


def test_body_rate_and_its_derivative_on_a_general_schedule():
    """All three angles moving: omega_r from R^T R_dot (scipy rotations), omega_r_dot by FD."""
    sched = refs.EulerSchedule((0.0,), ((0.1, 0.2, 0.3),), ((0.3, -0.2, 0.5),))
    ref = refs.Reference(refs.CircleWithTakeoff(), sched)

    def R(t):
        e = ref.sample(t).euler
        return Rotation.from_euler("ZYX", e[::-1]).as_matrix()

    for t in (0.5, 1.7, 3.0, 4.4):
        s = ref.sample(t)
        omega_fd = _vee(R(t).T @ (R(t + H) - R(t - H)) / (2 * H))
        np.testing.assert_allclose(s.omega, omega_fd, atol=1e-8)
        np.testing.assert_allclose(s.omega_dot, fd(lambda x: ref.sample(x).omega, t), atol=1e-8)
        assert np.linalg.norm(s.omega_dot) > 1e-3  # non-trivial


@pytest.mark.parametrize("name", ["steps", "ramps"])
def test_quaternion_reference_matches_scipy(name, request):
    ref = request.getfixturevalue(name)
    for t in np.linspace(0, 60, 61):
        s = ref.sample(t)
        x, y, z, w = Rotation.from_euler("ZYX", s.euler[::-1]).as_quat()
        q = np.array([w, x, y, z])
        assert min(np.abs(s.q - q).max(), np.abs(s.q + q).max()) < 1e-12


def test_invalid_references_raise():
    with pytest.raises(ValueError, match="schedule"):
        refs.make_reference("zigzag")
    with pytest.raises(ValueError, match="radius"):
        refs.CircleWithTakeoff(radius=-1.0)
    with pytest.raises(ValueError, match="increase"):
        refs.EulerSchedule((1.0, 1.0), ((0, 0, 0), (0, 0, 0)), ((0, 0, 0), (0, 0, 0)))
