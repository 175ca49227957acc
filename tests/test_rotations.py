"""Rotations against scipy.spatial.transform.Rotation and finite differences.

Conventions (docs/design.md §2): q = [eta, eps] scalar first, Hamilton, R(q) body -> world;
delta = [phi, theta, psi] with R = Rz(psi) Ry(theta) Rx(phi), i.e. scipy's intrinsic 'ZYX'
with angles [psi, theta, phi]; scipy quaternions are scalar last.
"""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tedhr_fmu import rotations as rot

N_SAMPLES = 300


def to_scipy(q):
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def from_scipy(r):
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def same_quat(a, b, tol=1e-12):
    """Equal as rotations: q and -q."""
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="module")
def rand_quats(rng):
    q = rng.standard_normal((N_SAMPLES, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def rand_euler(rng):
    e = np.empty((N_SAMPLES, 3))
    e[:, 0] = rng.uniform(-math.pi, math.pi, N_SAMPLES)
    e[:, 1] = rng.uniform(-1.5, 1.5, N_SAMPLES)   # away from gimbal lock
    e[:, 2] = rng.uniform(-math.pi, math.pi, N_SAMPLES)
    return e


def test_quat_to_rotm_matches_scipy(rand_quats):
    for q in rand_quats:
        np.testing.assert_allclose(rot.quat_to_rotm(q), to_scipy(q).as_matrix(), atol=1e-13)


def test_quat_to_rotm_is_body_to_world():
    """90 deg yaw: the body x axis points to world y (ENU North)."""
    q = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    np.testing.assert_allclose(rot.quat_to_rotm(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


def test_euler_to_rotm_matches_scipy(rand_euler):
    for e in rand_euler:
        ref = Rotation.from_euler("ZYX", [e[2], e[1], e[0]]).as_matrix()
        np.testing.assert_allclose(rot.euler_to_rotm(e), ref, atol=1e-13)


def test_euler_to_rotm_is_rz_ry_rx(rand_euler):
    for e in rand_euler[:20]:
        np.testing.assert_allclose(rot.euler_to_rotm(e), rot.Rz(e[2]) @ rot.Ry(e[1]) @ rot.Rx(e[0]), atol=1e-14)


def test_elementary_rotations_match_scipy():
    for a in (-2.0, -0.3, 0.0, 0.7, 3.0):
        for axis, fn in (("x", rot.Rx), ("y", rot.Ry), ("z", rot.Rz)):
            np.testing.assert_allclose(fn(a), Rotation.from_euler(axis, a).as_matrix(), atol=1e-15)


def test_euler_to_quat_matches_scipy(rand_euler):
    for e in rand_euler:
        ref = from_scipy(Rotation.from_euler("ZYX", [e[2], e[1], e[0]]))
        q = rot.euler_to_quat(e)
        assert abs(np.linalg.norm(q) - 1.0) < 1e-14
        assert same_quat(q, ref), (e, q, ref)


def test_quat_to_euler_matches_scipy(rand_euler):
    for e in rand_euler:
        r = Rotation.from_euler("ZYX", [e[2], e[1], e[0]])
        got = rot.quat_to_euler(from_scipy(r))
        ref = r.as_euler("ZYX")[::-1]
        np.testing.assert_allclose(got, ref, atol=1e-11)
        np.testing.assert_allclose(got, e, atol=1e-11)  # principal range: round trip


def test_quat_to_euler_ranges(rand_quats):
    for q in rand_quats:
        e = rot.quat_to_euler(q)
        assert -math.pi <= e[0] <= math.pi and -math.pi / 2 <= e[1] <= math.pi / 2 and -math.pi <= e[2] <= math.pi
        np.testing.assert_allclose(rot.euler_to_rotm(e), to_scipy(q).as_matrix(), atol=1e-9)


def test_rotm_to_quat_matches_scipy(rand_quats):
    special = [Rotation.from_euler("x", math.pi), Rotation.from_euler("y", math.pi), Rotation.from_euler("z", math.pi),
               Rotation.from_rotvec([2.9, 0.1, 0.0]), Rotation.from_rotvec([0.0, 3.1, 0.2]),
               Rotation.from_rotvec([0.1, 0.0, 3.0]), Rotation.identity()]
    rs = [to_scipy(q) for q in rand_quats] + special
    for r in rs:
        q = rot.rotm_to_quat(r.as_matrix())
        assert q[0] >= 0.0
        assert abs(np.linalg.norm(q) - 1.0) < 1e-14
        assert same_quat(q, from_scipy(r), tol=1e-12), (r.as_rotvec(), q)


def test_quat_mul_matches_scipy_composition(rand_quats):
    for a, b in zip(rand_quats[:-1], rand_quats[1:]):
        ab = rot.quat_mul(a, b)
        ref = from_scipy(to_scipy(a) * to_scipy(b))
        assert same_quat(ab, ref), (a, b)
        np.testing.assert_allclose(rot.quat_to_rotm(ab), rot.quat_to_rotm(a) @ rot.quat_to_rotm(b), atol=1e-13)


def test_quat_mul_hamilton_units():
    one, i, j, k = np.eye(4)
    np.testing.assert_array_equal(rot.quat_mul(i, j), k)      # Hamilton: ij = k (JPL would give -k)
    np.testing.assert_array_equal(rot.quat_mul(j, k), i)
    np.testing.assert_array_equal(rot.quat_mul(k, i), j)
    np.testing.assert_array_equal(rot.quat_mul(j, i), -k)
    np.testing.assert_array_equal(rot.quat_mul(i, i), -one)


def test_quat_conj_inverse_and_normalize(rand_quats):
    for q in rand_quats[:50]:
        np.testing.assert_allclose(rot.quat_mul(q, rot.quat_conj(q)), [1, 0, 0, 0], atol=1e-15)
        np.testing.assert_allclose(rot.quat_normalize(3.7 * q), q, atol=1e-15)


def test_quat_exp_matches_scipy(rng):
    vecs = list(rng.standard_normal((50, 3))) + [np.array([1e-9, -2e-9, 3e-9]), np.zeros(3)]
    for v in vecs:
        assert same_quat(rot.quat_exp(v), from_scipy(Rotation.from_rotvec(v)), tol=1e-14)


def test_quat_angle_matches_scipy(rand_quats):
    for a, b in zip(rand_quats[:-1], rand_quats[1:]):
        ref = (to_scipy(a).inv() * to_scipy(b)).magnitude()
        assert rot.quat_angle(a, b) == pytest.approx(ref, abs=1e-7)
        assert rot.quat_angle(a, -b) == pytest.approx(ref, abs=1e-7)  # sign-invariant


def test_skew_and_cross(rng):
    for a, b in rng.standard_normal((20, 2, 3)):
        np.testing.assert_allclose(rot.cross(a, b), np.cross(a, b), atol=1e-15)
        np.testing.assert_allclose(rot.skew(a) @ b, np.cross(a, b), atol=1e-15)
        np.testing.assert_allclose(rot.skew(a), -rot.skew(a).T)


def _vee(S):
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2.0


def test_euler_rate_matrix_by_finite_differences(rng):
    """omega = W(delta) delta_dot, with [omega]_x = R^T R_dot along delta(t) = delta0 + t delta_dot."""
    h = 1e-6
    for _ in range(50):
        e0 = np.array([rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)])
        ed = rng.standard_normal(3)
        R = lambda t: Rotation.from_euler("ZYX", (e0 + t * ed)[::-1]).as_matrix()
        Rdot = (R(h) - R(-h)) / (2 * h)
        omega_fd = _vee(R(0.0).T @ Rdot)
        np.testing.assert_allclose(rot.euler_rate_matrix(e0) @ ed, omega_fd, atol=1e-8)


def test_euler_rate_matrix_dot_by_finite_differences(rng):
    h = 1e-6
    for _ in range(50):
        e0 = np.array([rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)])
        ed = rng.standard_normal(3)
        Wfd = (rot.euler_rate_matrix(e0 + h * ed) - rot.euler_rate_matrix(e0 - h * ed)) / (2 * h)
        np.testing.assert_allclose(rot.euler_rate_matrix_dot(e0, ed), Wfd, atol=1e-8)


def test_euler_rate_matrix_identity_at_level():
    np.testing.assert_array_equal(rot.euler_rate_matrix(np.array([0.0, 0.0, 1.234])), np.eye(3))


def test_wrap_angle_range_and_equivalence(rng):
    a = np.concatenate([rng.uniform(-50, 50, 1000), [-math.pi, math.pi, 3 * math.pi, -3 * math.pi,
                                                     0.0, 2 * math.pi, -math.pi - 1e-15, math.pi + 1e-12]])
    w = rot.wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-11)
    assert rot.wrap_angle(-math.pi) == math.pi
    assert rot.wrap_angle(math.pi) == math.pi
    assert rot.wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert rot.wrap_angle(0.5) == pytest.approx(0.5, abs=1e-15)
    assert rot.wrap_angle(-0.5 - 2 * math.pi) == pytest.approx(-0.5, abs=1e-14)
