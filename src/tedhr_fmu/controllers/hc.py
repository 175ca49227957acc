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

import numpy as np

from ..geometry import allocation
from ..params import HCGains, VehicleParams
from ..references import RefSample
from ..rotations import cross, quat_conj, quat_exp, quat_mul, quat_normalize, quat_to_rotm
from ..sensors import Measurement

E3 = np.array([0.0, 0.0, 1.0])


def quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation taking unit vector a to unit vector b."""
    c = float(np.dot(a, b))
    axis = np.cross(a, b)
    if c < -1.0 + 1e-12:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


class HierarchicalController:
    """HC (``gains.rate_feedforward = False``) or HC+ (True)."""

    def __init__(self, vehicle: VehicleParams | None = None, gains: HCGains | None = None,
                 rate: float = 100.0) -> None:
        self.vehicle = vehicle or VehicleParams()
        self.gains = gains or HCGains()
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        self._G_inv = allocation(self.vehicle).G_inv
        self._J = self.vehicle.J
        self._m, self._g = self.vehicle.mass, self.vehicle.gravity
        self.f_min = self.gains.f_min_ratio * self._m * self._g
        self.reset()

    def reset(self) -> None:
        """Back to the start: the states are initialised from the first step's inputs."""
        self.f_c: float | None = None
        self.q_d: np.ndarray | None = None
        self.d_star = E3.copy()

    def get_state(self) -> tuple:
        return (self.f_c, None if self.q_d is None else self.q_d.copy(), self.d_star.copy())

    def set_state(self, state: tuple) -> None:
        self.f_c = state[0]
        self.q_d = None if state[1] is None else np.array(state[1])
        self.d_star = np.array(state[2])

    def preferred_direction(self, ref: RefSample) -> np.ndarray:
        """d* of eq:pref_direction (body frame), keeping the last one when ||d|| -> 0."""
        d = quat_to_rotm(ref.q).T @ (self._m * (self._g * E3 + ref.a))
        n = np.linalg.norm(d)
        if n > 1e-6 * self._m * self._g:
            self.d_star = d / n
        return self.d_star

    def force_reference(self, e_p: np.ndarray, e_v: np.ndarray, ref: RefSample) -> np.ndarray:
        """f_r of eq:HC:f_r [N, world]."""
        g = self.gains
        return self._m * (self._g * E3 + ref.a) - g.k_pp * e_p - g.k_pd * e_v

    def _initialise(self, f_r: np.ndarray, d_star: np.ndarray, q_r: np.ndarray) -> None:
        # f_D = 0 at start: f_c = |f_r| and q_d the rotation nearest q_r with R(q_d) d* = f_r/|f_r|.
        n = float(np.linalg.norm(f_r))
        self.f_c = max(n, self.f_min)
        a = quat_to_rotm(q_r) @ d_star
        self.q_d = quat_normalize(quat_mul(quat_between(a, f_r / n), q_r)) if n > 0 else q_r.copy()

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray:
        g, m = self.gains, self._m
        e_p = meas.p - ref.p
        e_v = meas.v - ref.v
        d_star = self.preferred_direction(ref)
        f_r = self.force_reference(e_p, e_v, ref)
        if self.f_c is None:
            self._initialise(f_r, d_star, ref.q)
        f_c, q_d = self.f_c, self.q_d
        R_d = quat_to_rotm(q_d)
        f_world = R_d @ d_star
        f_delta = f_world * f_c - f_r
        nu = ((g.k_pd * g.k_pp / m) * e_p + (g.k_pd ** 2 / m - g.k_pp) * e_v
              - (g.k_pd / m + g.k_delta) * f_delta + m * ref.j)
        # eq:HC:omega_d_dot_f
        w_d = cross(d_star, R_d.T @ nu) / max(f_c, self.f_min)
        q_dr = quat_mul(quat_conj(ref.q), q_d)
        s_r = 1.0 if q_dr[0] >= 0.0 else -1.0
        w_d -= g.k_q * s_r * float(d_star @ q_dr[1:]) * d_star
        w_d_dot = np.zeros(3)
        if g.rate_feedforward:  # HC+
            R_dr_T = quat_to_rotm(q_dr).T
            w_d += float(d_star @ (R_dr_T @ ref.omega)) * d_star
            w_d_dot = float(d_star @ (R_dr_T @ ref.omega_dot)) * d_star
        f_c_dot = float(f_world @ nu)
        # inner attitude loop
        q_e = quat_mul(quat_conj(q_d), meas.q)
        s = 1.0 if q_e[0] >= 0.0 else -1.0
        R_e_T = quat_to_rotm(q_e).T
        w = meas.omega
        w_e = w - R_e_T @ w_d
        J = self._J
        tau = cross(w, J @ w) + J @ (-g.k_att * s * q_e[1:] - g.k_rate * w_e + R_e_T @ w_d_dot)
        u = self._G_inv @ np.concatenate([d_star * f_c, tau])
        # advance the controller states by one period
        self.f_c = max(f_c + self.dt * f_c_dot, self.f_min)
        self.q_d = quat_normalize(quat_mul(q_d, quat_exp(w_d * self.dt)))
        self.last_f_delta = f_delta
        return u


__all__ = ["HierarchicalController", "quat_between"]
