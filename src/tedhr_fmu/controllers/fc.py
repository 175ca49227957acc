"""Flatness-based controller FC (paper, section FLATNESS-BASED CONTROLLER).

State x = [p, v, delta, omega] (12), flat output y = [p, delta]. From the reference and
its derivatives the differential flatness transformation gives

    x_r  = [p_r, v_r, delta_r, W(delta_r) delta_r']                  (eq:diff_state)
    mu_r = [m (p_r'' + g e3), J omega_r']                             (eq:diff_input via eqn:model:ss:input)

with omega_r' = W'(delta_r) delta_r' + W(delta_r) delta_r''. The feedback is
``mu = mu_r - K_f (x - x_r)`` (angle errors wrapped to (-pi, pi]), K_f from LQR on the
flat model eqn:model:ss:full linearised at hover (W = I):

    A = [[0, I, 0, 0], [0, 0, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]],  B = [[0, 0], [I/m, 0], [0, 0], [0, J^-1]]

and u follows by inverting eqn:model:ss:input with the measured state:

    u = [F; M]^-1 [R(delta)^T mu_1; mu_2 + omega x J omega].

Note: the paper's eq:diff_state writes W(delta)^-1 delta' in the omega slot; with its own
definition omega = W(delta) delta' the slot is W(delta) delta' (a typo we correct).
"""

from __future__ import annotations

import math

import control
import numpy as np

from ..geometry import allocation
from ..params import FCGains, VehicleParams
from ..references import RefSample
from .._jit import jit
from ..rotations import cross, euler_to_rotm
from ..sensors import Measurement



def lqr_gain(vehicle: VehicleParams, gains: FCGains) -> np.ndarray:
    """K_f (6 x 12) of the LQR on eqn:model:ss:full at hover, weights of ``gains``."""
    Z, I = np.zeros((3, 3)), np.eye(3)
    A = np.block([[Z, I, Z, Z], [Z, Z, Z, Z], [Z, Z, Z, I], [Z, Z, Z, Z]])
    B = np.block([[Z, Z], [I / vehicle.mass, Z], [Z, Z], [Z, np.linalg.inv(vehicle.J)]])
    Q = np.diag(np.repeat([gains.q_p, gains.q_v, gains.q_att, gains.q_omega], 3))
    R = np.diag(np.repeat([gains.r_f, gains.r_tau], 3))
    K, _, _ = control.lqr(A, B, Q, R)
    return np.asarray(K)


@jit
def flat_input_mu_r(a_r: np.ndarray, omega_dot_r: np.ndarray, m: float, g: float, J: np.ndarray) -> np.ndarray:
    """mu_r = [m (p_r'' + g e3), J omega_r'] (eq:diff_input through eqn:model:ss:input)."""
    mu = np.empty(6)
    Jw = J @ omega_dot_r
    for i in range(3):
        mu[i] = m * a_r[i]
        mu[3 + i] = Jw[i]
    mu[2] += m * g
    return mu


@jit
def invert_flat_input(G_inv: np.ndarray, J: np.ndarray, mu: np.ndarray, euler: np.ndarray,
                      omega: np.ndarray) -> np.ndarray:
    """Invert eqn:model:ss:input: u = [F; M]^-1 [R(delta)^T mu_1; mu_2 + omega x J omega]."""
    fb = euler_to_rotm(euler).T @ mu[:3]
    mom = mu[3:] + cross(omega, J @ omega)
    w = np.empty(6)
    for i in range(3):
        w[i] = fb[i]
        w[3 + i] = mom[i]
    return G_inv @ w


@jit
def _wrap(a: float) -> float:
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


@jit
def fc_kernel(p, v, euler, omega, p_r, v_r, a_r, euler_r, omega_r, omega_dot_r, K, m, g, J, G_inv):
    """One FC step: mu = mu_r - K_f (x - x_r), angle errors wrapped, then the inversion."""
    err = np.empty(12)
    for i in range(3):
        err[i] = p[i] - p_r[i]
        err[3 + i] = v[i] - v_r[i]
        err[6 + i] = _wrap(euler[i] - euler_r[i])
        err[9 + i] = omega[i] - omega_r[i]
    mu = flat_input_mu_r(a_r, omega_dot_r, m, g, J) - K @ err
    return invert_flat_input(G_inv, J, mu, euler, omega)


def flat_reference(vehicle: VehicleParams, ref: RefSample) -> tuple[np.ndarray, np.ndarray]:
    """(x_r, mu_r) of the differential flatness transformation (eq:diff_state, eq:diff_input)."""
    x_r = np.concatenate([ref.p, ref.v, ref.euler, ref.omega])
    return x_r, flat_input_mu_r(ref.a, ref.omega_dot, vehicle.mass, vehicle.gravity, vehicle.J)


def flat_input_to_u(G_inv: np.ndarray, J: np.ndarray, mu: np.ndarray, euler: np.ndarray,
                    omega: np.ndarray) -> np.ndarray:
    """Invert eqn:model:ss:input: the u that realises flat input mu at attitude euler, rate omega."""
    return invert_flat_input(G_inv, J, np.asarray(mu, float), np.asarray(euler, float), np.asarray(omega, float))


class FlatnessController:
    """FC: flatness feed-forward plus LQR feedback, inverted to squared spin rates."""

    def __init__(self, vehicle: VehicleParams | None = None, gains: FCGains | None = None,
                 rate: float = 100.0) -> None:
        self.vehicle = vehicle or VehicleParams()
        self.gains = gains or FCGains()
        self.rate = float(rate)
        self.K = np.ascontiguousarray(lqr_gain(self.vehicle, self.gains))
        self._G_inv = np.ascontiguousarray(allocation(self.vehicle).G_inv)
        self._J = np.ascontiguousarray(self.vehicle.J)
        self._m, self._g = float(self.vehicle.mass), float(self.vehicle.gravity)

    def reset(self) -> None:
        """FC is static: nothing to reset."""

    def get_state(self) -> tuple:
        return ()

    def set_state(self, state: tuple) -> None:
        pass

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray:
        return fc_kernel(meas.p, meas.v, meas.euler, meas.omega, ref.p, ref.v, ref.a, ref.euler, ref.omega,
                         ref.omega_dot, self.K, self._m, self._g, self._J, self._G_inv)
