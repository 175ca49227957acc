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

import numpy as np
import control

from ..geometry import allocation
from ..params import FCGains, VehicleParams
from ..references import RefSample
from ..rotations import euler_to_rotm, wrap_angle
from ..sensors import Measurement

E3 = np.array([0.0, 0.0, 1.0])


def lqr_gain(vehicle: VehicleParams, gains: FCGains) -> np.ndarray:
    """K_f (6 x 12) of the LQR on eqn:model:ss:full at hover, weights of ``gains``."""
    Z, I = np.zeros((3, 3)), np.eye(3)
    A = np.block([[Z, I, Z, Z], [Z, Z, Z, Z], [Z, Z, Z, I], [Z, Z, Z, Z]])
    B = np.block([[Z, Z], [I / vehicle.mass, Z], [Z, Z], [Z, np.linalg.inv(vehicle.J)]])
    Q = np.diag(np.repeat([gains.q_p, gains.q_v, gains.q_att, gains.q_omega], 3))
    R = np.diag(np.repeat([gains.r_f, gains.r_tau], 3))
    K, _, _ = control.lqr(A, B, Q, R)
    return np.asarray(K)


def flat_reference(vehicle: VehicleParams, ref: RefSample) -> tuple[np.ndarray, np.ndarray]:
    """(x_r, mu_r) of the differential flatness transformation (eq:diff_state, eq:diff_input)."""
    x_r = np.concatenate([ref.p, ref.v, ref.euler, ref.omega])
    mu_r = np.concatenate([vehicle.mass * (ref.a + vehicle.gravity * E3), vehicle.J @ ref.omega_dot])
    return x_r, mu_r


def flat_input_to_u(G_inv: np.ndarray, J: np.ndarray, mu: np.ndarray, euler: np.ndarray,
                    omega: np.ndarray) -> np.ndarray:
    """Invert eqn:model:ss:input: the u that realises flat input mu at attitude euler, rate omega.

    ``G_inv = [F; M]^-1``, J the inertia.
    """
    force_b = euler_to_rotm(euler).T @ mu[:3]
    moment = mu[3:] + np.cross(omega, J @ omega)
    return G_inv @ np.concatenate([force_b, moment])


class FlatnessController:
    """FC: flatness feed-forward plus LQR feedback, inverted to squared spin rates."""

    def __init__(self, vehicle: VehicleParams | None = None, gains: FCGains | None = None,
                 rate: float = 100.0) -> None:
        self.vehicle = vehicle or VehicleParams()
        self.gains = gains or FCGains()
        self.rate = float(rate)
        self.K = lqr_gain(self.vehicle, self.gains)
        self._G_inv = allocation(self.vehicle).G_inv
        self._J = self.vehicle.J

    def reset(self) -> None:
        """FC is static: nothing to reset."""

    def get_state(self) -> tuple:
        return ()

    def set_state(self, state: tuple) -> None:
        pass

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray:
        x = np.concatenate([meas.p, meas.v, meas.euler, meas.omega])
        x_r, mu_r = flat_reference(self.vehicle, ref)
        err = x - x_r
        err[6:9] = wrap_angle(err[6:9])
        mu = mu_r - self.K @ err
        return flat_input_to_u(self._G_inv, self._J, mu, meas.euler, meas.omega)
