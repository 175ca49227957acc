"""Hierarchical controller HC (paper, section HIERARCHICAL CONTROLLER) and HC+.

Controller states: the control-force intensity f_c and the desired orientation q_d.
At each step, with e_p = p - p_r, e_v = v - v_r:

    d    = R(q_r)^T (m g e3 + m p_r''),  d* = d / ||d||                      (eq:pref_direction)
    f_r  = m g e3 + m p_r'' - k_pp e_p - k_pd e_v                            (eq:HC:f_r)
    f_D  = R(q_d) d* f_c - f_r                                               (force mismatch)
    nu   = k_pd k_pp / m e_p + (k_pd^2 / m - k_pp) e_v - (k_pd / m + k_D) f_D + m p_r'''  (eq:HC:nu)
    w_d  = 1/f_c [d*]x R(q_d)^T nu - k_q d* d*^T s' eps'_D                   (eq:HC:omega_d_dot_f)
    f_c' = (R(q_d) d*)^T nu
    u    = M_H^dagger tau_r + ubar f_c = [F; M]^-1 [d* f_c; tau_r]            (eq:HC:input)

with q'_D = q_r^-1 o q_d = [eta', eps'] and s' = sign(eta') (shortest way, no unwinding).
Sign of the jerk term: the paper prints ``- m p_r'''``; differentiating eq:HC:f_r gives
f_r' = m p_r''' - k_pp e_v - k_pd e_v', so f_D' = -k_D f_D (the paper's remark) needs
``+ m p_r'''``. We use ``+`` (tests/test_controllers.py checks the remark numerically).

Inner attitude loop (the paper defers it to [michieletto2020hierarchical]; ours):
q_D = q_d^-1 o q = [eta, eps], s = sign(eta), w_e = omega - R(q_D)^T w_d,

    tau_r = omega x J omega + J (-k_att s eps - k_rate w_e [+ R(q_D)^T w_d'])

With V = 2 k_att (1 - s eta) + 1/2 w_e^T w_e one gets V' = -k_rate |w_e|^2 for a
constant w_d (the feed-forward term cancels its variation when w_d' is known): almost
global convergence of q to +-q_d without unwinding. See docs/controllers.md.

HC+ (``rate_feedforward``): adds the reference body rate, expressed in the desired frame
and projected on d* (the only rotation that leaves the force direction free), to w_d,
and its derivative as the inner loop's feed-forward, which removes the ramp error of
scenario C.

Guards: f_c is kept >= f_min = f_min_ratio m g and 1/f_c uses it; when ||d|| -> 0
(reference in free fall) d* keeps its last value.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import allocation
from ..params import HCGains, VehicleParams
from ..references import RefSample
from .._jit import jit
from ..rotations import (cross, cross_into, quat_exp_into, quat_mul, quat_mul_into, quat_normalize, quat_to_rotm,
                         quat_to_rotm_into)
from ..sensors import Measurement
from ..small_linalg import dot, matvec_into, rmatvec_into
from .base import IO_HOLD, IO_MEAS, IO_REF, IO_U, io_attitudes, io_put_u

E3 = np.array([0.0, 0.0, 1.0])
_EX = np.array([1.0, 0.0, 0.0])
_EY = np.array([0.0, 1.0, 0.0])


@jit
def _norm(a: np.ndarray) -> float:
    """|a|, the square root of the dot product (small_linalg: the same sum on every machine)."""
    return math.sqrt(dot(a, a))


@jit
def _quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c = dot(a, b)
    if c < -1.0 + 1e-12:  # opposite: any perpendicular axis
        axis = cross(a, _EX)
        if _norm(axis) < 1e-6:
            axis = cross(a, _EY)
        axis = axis / _norm(axis)
        q = np.empty(4)
        q[0], q[1], q[2], q[3] = 0.0, axis[0], axis[1], axis[2]
        return q
    axis = cross(a, b)
    q = np.empty(4)
    q[0], q[1], q[2], q[3] = 1.0 + c, axis[0], axis[1], axis[2]
    return q / _norm(q)


def quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation taking unit vector a to unit vector b."""
    return _quat_between(np.asarray(a, dtype=float), np.asarray(b, dtype=float))


@jit
def _preferred_direction_into(q_r, a_r, m, g, d_prev, R, acc, out) -> None:
    """d* = d / |d|, d = R(q_r)^T (m g e3 + m p_r'') (eq:pref_direction) into ``out``; d_prev when |d| -> 0.
    R (3, 3), acc (3,): scratch; out may not alias d_prev."""
    for i in range(3):
        acc[i] = m * a_r[i]
    acc[2] += m * g
    quat_to_rotm_into(q_r, R)
    rmatvec_into(R, acc, out)  # R(q_r)^T acc
    nd = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if nd > 1e-6 * m * g:
        for i in range(3):
            out[i] = out[i] / nd
    else:
        for i in range(3):
            out[i] = d_prev[i]


@jit
def preferred_direction(q_r, a_r, m, g, d_prev):
    """d* = d / |d|, d = R(q_r)^T (m g e3 + m p_r'') (eq:pref_direction); d_prev when |d| -> 0."""
    w = np.empty(15)
    _preferred_direction_into(q_r, a_r, m, g, d_prev, w[0:9].reshape((3, 3)), w[9:12], w[12:15])
    return w[12:15]


@jit
def _force_reference_into(p, v, p_r, v_r, a_r, m, g, k_pp, k_pd, f) -> None:
    for i in range(3):
        f[i] = m * a_r[i] - k_pp * (p[i] - p_r[i]) - k_pd * (v[i] - v_r[i])
    f[2] += m * g


@jit
def force_reference(p, v, p_r, v_r, a_r, m, g, k_pp, k_pd):
    """f_r = m g e3 + m p_r'' - k_pp e_p - k_pd e_v (eq:HC:f_r) [N, world]."""
    f = np.empty(3)
    _force_reference_into(p, v, p_r, v_r, a_r, m, g, k_pp, k_pd, f)
    return f


_HC_WORK = 80


@jit
def hc_kernel(p, v, q, omega, p_r, v_r, a_r, j_r, q_r, omega_r, omega_r_dot, state, gains, consts, u_out, f_delta_out):
    """One HC step (equations of the module docstring); ``state`` = [f_c, q_d (4), d* (3)] advanced in place.

    gains = [k_pp, k_pd, k_delta, k_q, k_att, k_rate, rate_feedforward]; consts = [m, g, f_min, dt, J (9), G^-1 (36)].
    One scratch array per call, no other allocation; the matrix-vector products are the loops of
    :mod:`tedhr_fmu.small_linalg` into that scratch (no BLAS: the same roundings on every machine).
    """
    k_pp, k_pd, k_delta, k_q, k_att, k_rate, ff = gains[0], gains[1], gains[2], gains[3], gains[4], gains[5], gains[6]
    m, g, f_min, dt = consts[0], consts[1], consts[2], consts[3]
    J = consts[4:13].reshape(3, 3)
    G_inv = consts[13:49].reshape(6, 6)
    w = np.empty(_HC_WORK)
    R = w[0:9].reshape((3, 3))
    a, b, c = w[9:12], w[12:15], w[15:18]
    d_star, f_r, f_world, nu, w_d, w_d_dot = w[18:21], w[21:24], w[24:27], w[27:30], w[30:33], w[33:36]
    q_d, q4, q_dr, q_e = w[36:40], w[40:44], w[44:48], w[48:52]
    wrench, u, f_delta, w_e = w[52:58], w[58:64], w[64:67], w[67:70]
    _preferred_direction_into(q_r, a_r, m, g, state[5:8], R, a, d_star)   # eq:pref_direction
    for i in range(3):
        state[5 + i] = d_star[i]
    _force_reference_into(p, v, p_r, v_r, a_r, m, g, k_pp, k_pd, f_r)    # eq:HC:f_r
    f_c = state[0]
    for i in range(4):
        q_d[i] = state[1 + i]
    quat_to_rotm_into(q_d, R)
    matvec_into(R, d_star, f_world)
    c1, c2, c3 = k_pd * k_pp / m, k_pd * k_pd / m - k_pp, k_pd / m + k_delta
    for i in range(3):
        f_delta[i] = f_world[i] * f_c - f_r[i]
        nu[i] = c1 * (p[i] - p_r[i]) + c2 * (v[i] - v_r[i]) - c3 * f_delta[i] + m * j_r[i]   # eq:HC:nu
    rmatvec_into(R, nu, a)
    cross_into(d_star, a, w_d)
    fm = max(f_c, f_min)
    for i in range(3):
        w_d[i] = w_d[i] / fm                                               # eq:HC:omega_d_dot_f
    q4[0], q4[1], q4[2], q4[3] = q_r[0], -q_r[1], -q_r[2], -q_r[3]
    quat_mul_into(q4, q_d, q_dr)
    s_r = 1.0 if q_dr[0] >= 0.0 else -1.0
    kq = k_q * s_r * (d_star[0] * q_dr[1] + d_star[1] * q_dr[2] + d_star[2] * q_dr[3])
    for i in range(3):
        w_d[i] = w_d[i] - kq * d_star[i]
        w_d_dot[i] = 0.0
    if ff != 0.0:  # HC+: reference rate in the desired frame, projected on d*
        quat_to_rotm_into(q_dr, R)
        rmatvec_into(R, omega_r, a)
        rmatvec_into(R, omega_r_dot, b)
        sw = d_star[0] * a[0] + d_star[1] * a[1] + d_star[2] * a[2]
        swd = d_star[0] * b[0] + d_star[1] * b[1] + d_star[2] * b[2]
        for i in range(3):
            w_d[i] = w_d[i] + sw * d_star[i]
            w_d_dot[i] = swd * d_star[i]
    f_c_dot = f_world[0] * nu[0] + f_world[1] * nu[1] + f_world[2] * nu[2]
    # inner attitude loop
    q4[0], q4[1], q4[2], q4[3] = q_d[0], -q_d[1], -q_d[2], -q_d[3]
    quat_mul_into(q4, q, q_e)
    s = 1.0 if q_e[0] >= 0.0 else -1.0
    quat_to_rotm_into(q_e, R)
    rmatvec_into(R, w_d, a)
    for i in range(3):
        w_e[i] = omega[i] - a[i]
    rmatvec_into(R, w_d_dot, b)
    ks = -k_att * s
    for i in range(3):
        c[i] = ks * q_e[1 + i] - k_rate * w_e[i] + b[i]
    matvec_into(J, omega, a)
    cross_into(omega, a, b)
    matvec_into(J, c, a)
    for i in range(3):
        wrench[i] = d_star[i] * f_c
        wrench[3 + i] = b[i] + a[i]                                        # tau_r
    matvec_into(G_inv, wrench, u)                                               # eq:HC:input
    for i in range(6):
        u_out[i] = u[i]
    for i in range(3):
        f_delta_out[i] = f_delta[i]
    # advance the controller states by one period
    state[0] = max(f_c + dt * f_c_dot, f_min)
    for i in range(3):
        a[i] = w_d[i] * dt
    quat_exp_into(a, q4)
    quat_mul_into(q_d, q4, q_e)
    nq = math.sqrt(q_e[0] * q_e[0] + q_e[1] * q_e[1] + q_e[2] * q_e[2] + q_e[3] * q_e[3])
    for i in range(4):
        state[1 + i] = q_e[i] / nq


HC_STATE = 9
"""Size of the HC state array: [f_c, q_d (4), d* (3), started (1/0)]."""


@jit
def hc_initialise(p, v, p_r, v_r, a_r, q_r, state, gains, consts) -> None:
    """The states at the first step: f_D = 0, i.e. f_c = |f_r| (eq:HC:f_r) and q_d the rotation nearest
    q_r with R(q_d) d* = f_r / |f_r| (d* of eq:pref_direction); q_d = q_r when f_r = 0."""
    m, g, f_min = consts[0], consts[1], consts[2]
    d_star = preferred_direction(q_r, a_r, m, g, E3)
    f_r = force_reference(p, v, p_r, v_r, a_r, m, g, gains[0], gains[1])
    n = _norm(f_r)
    a = np.empty(3)
    matvec_into(quat_to_rotm(q_r), d_star, a)  # R(q_r) d*
    if n > 0:
        q_d = quat_normalize(quat_mul(_quat_between(a, f_r / n), q_r))
    else:
        q_d = q_r.copy()
    state[0] = max(n, f_min)
    for i in range(4):
        state[1 + i] = q_d[i]
    for i in range(3):
        state[5 + i] = d_star[i]
    state[8] = 1.0


@jit
def hc_step(p, v, q, omega, p_r, v_r, a_r, j_r, q_r, omega_r, omega_r_dot, state, gains, consts, u_out,
            f_delta_out) -> None:
    """One HC/HC+ step in one compiled call: :func:`hc_initialise` at the first step (state[8] = 0), then
    :func:`hc_kernel` (eq:pref_direction, eq:HC:f_r, eq:HC:nu, eq:HC:omega_d_dot_f, eq:HC:input)."""
    if state[8] == 0.0:
        hc_initialise(p, v, p_r, v_r, a_r, q_r, state, gains, consts)
    hc_kernel(p, v, q, omega, p_r, v_r, a_r, j_r, q_r, omega_r, omega_r_dot, state, gains, consts, u_out,
              f_delta_out)


@jit
def hc_step_into(meas: np.ndarray, ref: np.ndarray, state: np.ndarray, gains: np.ndarray, consts: np.ndarray,
                 u_out: np.ndarray, f_delta_out: np.ndarray) -> None:
    """:func:`hc_step` on flat vectors: ``meas`` (16,) in sensors.MEASUREMENT_OUTPUTS order, ``ref`` (31,) in
    RefSample order; state (HC_STATE,), gains and consts as :class:`HierarchicalController` packs them."""
    hc_step(meas[0:3], meas[3:6], meas[9:13], meas[13:16], ref[0:3], ref[3:6], ref[6:9], ref[9:12], ref[21:25],
            ref[25:28], ref[28:31], state, gains, consts, u_out, f_delta_out)


@jit
def hc_io_step(io: np.ndarray, state: np.ndarray, gains: np.ndarray, consts: np.ndarray, f_delta_out: np.ndarray,
               u: np.ndarray, tol: float) -> int:
    """The HC/HC+ FMU's doStep in one compiled call on its input/output vector ``io``
    (controllers.base: CONTROLLER_INPUTS then u): when q and q_r are unit quaternions within ``tol``,
    :func:`hc_step_into` into the scratch ``u`` (6,) and u copied to io's output if finite. Returns a
    controllers.base IO_* code; IO_HOLD steps nothing."""
    if not io_attitudes(io, tol):
        return IO_HOLD
    hc_step_into(io[IO_MEAS:IO_REF], io[IO_REF:IO_U], state, gains, consts, u, f_delta_out)
    return io_put_u(io, u)


class HierarchicalController:
    """HC (``gains.rate_feedforward = False``) or HC+ (True)."""

    def __init__(self, vehicle: VehicleParams | None = None, gains: HCGains | None = None,
                 rate: float = 100.0) -> None:
        self.vehicle = vehicle or VehicleParams()
        self.gains = gains or HCGains()
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        self._m, self._g = self.vehicle.mass, self.vehicle.gravity
        self.f_min = self.gains.f_min_ratio * self._m * self._g
        g = self.gains
        self._gains = np.array([g.k_pp, g.k_pd, g.k_delta, g.k_q, g.k_att, g.k_rate, float(g.rate_feedforward)])
        self._consts = np.concatenate([[self._m, self._g, self.f_min, self.dt], self.vehicle.J.reshape(-1),
                                       allocation(self.vehicle).G_inv.reshape(-1)])
        self.last_f_delta = np.zeros(3)
        self.reset()

    def reset(self) -> None:
        """Back to the start: the states are initialised from the first step's inputs."""
        self._state = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # [f_c, q_d, d*, started]

    @property
    def _started(self) -> bool:
        return bool(self._state[8])

    # controller states, as attributes for inspection and tests
    @property
    def f_c(self) -> float | None:
        return float(self._state[0]) if self._started else None

    @f_c.setter
    def f_c(self, value: float) -> None:
        self._state[0] = value

    @property
    def q_d(self) -> np.ndarray | None:
        return self._state[1:5].copy() if self._started else None

    @property
    def d_star(self) -> np.ndarray:
        return self._state[5:8].copy()

    def kernel_args(self) -> tuple:
        """(state, gains, consts): the arrays :func:`hc_step_into` takes for this controller."""
        return self._state, self._gains, self._consts

    def get_state(self) -> tuple:
        return (self._state[:8].copy(), self._started, self.last_f_delta.copy())

    def set_state(self, state: tuple) -> None:
        self._state = np.append(np.asarray(state[0], dtype=float), 1.0 if state[1] else 0.0)
        self.last_f_delta = np.array(state[2], dtype=float)

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray:
        u = np.empty(6)
        hc_step(meas.p, meas.v, meas.q, meas.omega, ref.p, ref.v, ref.a, ref.j, ref.q, ref.omega,
                ref.omega_dot, self._state, self._gains, self._consts, u, self.last_f_delta)
        return u


__all__ = ["HierarchicalController", "hc_kernel", "hc_step", "hc_step_into", "hc_io_step", "hc_initialise", "quat_between",
           "HC_STATE"]
