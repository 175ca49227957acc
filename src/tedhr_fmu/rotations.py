"""Rotations: unit quaternions (scalar first, Hamilton), ZYX Euler angles, matrices.

Conventions of docs/design.md §2: ``q = [eta, eps1, eps2, eps3]``, ``R(q)`` maps body
vectors to world, ``R = Rz(psi) Ry(theta) Rx(phi)`` for ``delta = [phi, theta, psi]``,
angular velocity in the body frame, ``omega = W(delta) delta_dot`` (paper, section
FLATNESS-BASED CONTROLLER). All functions take and return numpy arrays of floats and are
JIT-compiled so that the per-step kernels can call them.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit


@jit
def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a o b``."""
    out = np.empty(4)
    quat_mul_into(a, b, out)
    return out


@jit
def quat_mul_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """:func:`quat_mul` into ``out`` (4,), which may not alias a or b."""
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


@jit
def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate, the inverse of a unit quaternion: ``q^-1``."""
    out = np.empty(4)
    out[0] = q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = -q[3]
    return out


@jit
def quat_normalize(q: np.ndarray) -> np.ndarray:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q / n


@jit
def quat_to_rotm(q: np.ndarray) -> np.ndarray:
    """``R(q)`` (body to world) of a unit quaternion."""
    R = np.empty((3, 3))
    quat_to_rotm_into(q, R)
    return R


@jit
def quat_to_rotm_into(q: np.ndarray, R: np.ndarray) -> None:
    """:func:`quat_to_rotm` into ``R`` (3, 3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@jit
def rotm_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation matrix, with ``eta >= 0`` (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    q = np.empty(4)
    if tr > R[0, 0] and tr > R[1, 1] and tr > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + tr)
        q[0] = 0.25 * s
        q[1] = (R[2, 1] - R[1, 2]) / s
        q[2] = (R[0, 2] - R[2, 0]) / s
        q[3] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (R[0, 1] + R[1, 0]) / s
        q[3] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0] = (R[0, 2] - R[2, 0]) / s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0] = (R[1, 0] - R[0, 1]) / s
        q[1] = (R[0, 2] + R[2, 0]) / s
        q[2] = (R[1, 2] + R[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0.0:
        q = -q
    return quat_normalize(q)


@jit
def euler_to_quat_into(e: np.ndarray, q: np.ndarray) -> None:
    """:func:`euler_to_quat` into ``q`` (4,) (``e`` may not alias ``q``)."""
    cr, sr = math.cos(0.5 * e[0]), math.sin(0.5 * e[0])
    cp, sp = math.cos(0.5 * e[1]), math.sin(0.5 * e[1])
    cy, sy = math.cos(0.5 * e[2]), math.sin(0.5 * e[2])
    q[0] = cy * cp * cr + sy * sp * sr
    q[1] = cy * cp * sr - sy * sp * cr
    q[2] = cy * sp * cr + sy * cp * sr
    q[3] = sy * cp * cr - cy * sp * sr


@jit
def euler_to_quat(e: np.ndarray) -> np.ndarray:
    """Quaternion of ZYX Euler angles ``[phi, theta, psi]``: ``qz(psi) o qy(theta) o qx(phi)``."""
    q = np.empty(4)
    euler_to_quat_into(e, q)
    return q


@jit
def quat_to_euler_into(q: np.ndarray, e: np.ndarray) -> None:
    """:func:`quat_to_euler` into ``e`` (3,)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    e[0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    s = min(1.0, max(-1.0, s))
    e[1] = math.asin(s)
    e[2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@jit
def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles of a unit quaternion; ``phi, psi`` in (-pi, pi], ``theta`` in [-pi/2, pi/2]."""
    e = np.empty(3)
    quat_to_euler_into(q, e)
    return e


@jit
def euler_to_rotm(e: np.ndarray) -> np.ndarray:
    """``R(delta) = Rz(psi) Ry(theta) Rx(phi)``."""
    R = np.empty((3, 3))
    euler_to_rotm_into(e, R)
    return R


@jit
def euler_to_rotm_into(e: np.ndarray, R: np.ndarray) -> None:
    """:func:`euler_to_rotm` into ``R`` (3, 3)."""
    cf, sf = math.cos(e[0]), math.sin(e[0])
    ct, st = math.cos(e[1]), math.sin(e[1])
    cp, sp = math.cos(e[2]), math.sin(e[2])
    R[0, 0] = cp * ct
    R[0, 1] = cp * st * sf - sp * cf
    R[0, 2] = cp * st * cf + sp * sf
    R[1, 0] = sp * ct
    R[1, 1] = sp * st * sf + cp * cf
    R[1, 2] = sp * st * cf - cp * sf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf


@jit
def euler_rate_matrix_into(e: np.ndarray, W: np.ndarray) -> None:
    """:func:`euler_rate_matrix` into ``W`` (3, 3)."""
    cf, sf = math.cos(e[0]), math.sin(e[0])
    ct, st = math.cos(e[1]), math.sin(e[1])
    W[0, 0], W[0, 1], W[0, 2] = 1.0, 0.0, -st
    W[1, 0], W[1, 1], W[1, 2] = 0.0, cf, ct * sf
    W[2, 0], W[2, 1], W[2, 2] = 0.0, -sf, ct * cf


@jit
def euler_rate_matrix(e: np.ndarray) -> np.ndarray:
    """``W(delta)`` with ``omega = W(delta) delta_dot`` (paper, eq. after eqn:model:ss:full)."""
    W = np.empty((3, 3))
    euler_rate_matrix_into(e, W)
    return W


@jit
def euler_rate_matrix_dot_into(e: np.ndarray, e_dot: np.ndarray, Wd: np.ndarray) -> None:
    """:func:`euler_rate_matrix_dot` into ``Wd`` (3, 3)."""
    cf, sf = math.cos(e[0]), math.sin(e[0])
    ct, st = math.cos(e[1]), math.sin(e[1])
    fd, td = e_dot[0], e_dot[1]
    Wd[0, 0], Wd[0, 1], Wd[0, 2] = 0.0, 0.0, -ct * td
    Wd[1, 0], Wd[1, 1], Wd[1, 2] = 0.0, -sf * fd, -st * td * sf + ct * cf * fd
    Wd[2, 0], Wd[2, 1], Wd[2, 2] = 0.0, -cf * fd, -st * td * cf - ct * sf * fd


@jit
def euler_rate_matrix_dot(e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
    """Time derivative of ``W(delta)`` along ``delta_dot``."""
    Wd = np.empty((3, 3))
    euler_rate_matrix_dot_into(e, e_dot, Wd)
    return Wd


@jit
def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector (axis times angle)."""
    q = np.empty(4)
    quat_exp_into(rotvec, q)
    return q


@jit
def quat_exp_into(rotvec: np.ndarray, q: np.ndarray) -> None:
    """:func:`quat_exp` into ``q`` (4,)."""
    a = math.sqrt(rotvec[0] ** 2 + rotvec[1] ** 2 + rotvec[2] ** 2)
    q[0] = math.cos(0.5 * a)
    k = 0.5 - a * a / 48.0 if a < 1e-6 else math.sin(0.5 * a) / a
    q[1] = k * rotvec[0]
    q[2] = k * rotvec[1]
    q[3] = k * rotvec[2]


@jit
def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Geodesic distance ``2 arccos(|a . b|)`` [rad] (paper's e_a, sign-invariant)."""
    d = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    return 2.0 * math.acos(min(1.0, d))


@jit
def skew(v: np.ndarray) -> np.ndarray:
    """``[v]_x`` with ``[v]_x w = v x w``."""
    S = np.zeros((3, 3))
    S[0, 1] = -v[2]
    S[0, 2] = v[1]
    S[1, 0] = v[2]
    S[1, 2] = -v[0]
    S[2, 0] = -v[1]
    S[2, 1] = v[0]
    return S


@jit
def cross_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """a x b into ``out`` (3,), which may not alias a or b."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@jit
def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    cross_into(a, b, out)
    return out


def wrap_angle(a):
    """Wrap angles to (-pi, pi] (FC angle errors, docs/design.md §7)."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def Rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
