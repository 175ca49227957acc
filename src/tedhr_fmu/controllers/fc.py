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
from functools import lru_cache

import numpy as np

from ..geometry import allocation
from ..params import FCGains, VehicleParams
from ..references import RefSample
from .._jit import jit
from ..rotations import cross_into, euler_to_rotm_into
from ..sensors import Measurement
from ..small_linalg import matvec_into, rmatvec_into
from .base import IO_HOLD, IO_MEAS, IO_REF, IO_U, io_attitudes, io_put_u



def lqr_gain(vehicle: VehicleParams, gains: FCGains) -> np.ndarray:
    """K_f (6 x 12) of the LQR on eqn:model:ss:full at hover, weights of ``gains`` (a new array).

    K_f = R^-1 B^T X with X the stabilising solution of the continuous algebraic Riccati equation
    A^T X + X A - X B R^-1 B^T X + Q = 0. At hover the model is two double integrators,
    p'' = f / m and delta'' = J^-1 tau, and Q, R are multiples of the identity on each block, so the
    Riccati equation has a closed form (:func:`lqr_closed_form`): no iterative solver, and the same
    gain on every machine. tests/test_controllers.py holds it to scipy's ``solve_continuous_are`` and
    python-control's ``lqr`` (to 1e-12) and checks the Riccati residual. Neither is used here: importing
    scipy's linear algebra costs a campaign worker 13-15 MB, python-control also imports matplotlib,
    and ``control.lqr`` takes slycot where slycot is installed (another gain on another machine). The
    gain depends on the mass, the inertia and the six weights only: it is cached on them (a campaign
    or an FMU reset rebuilds FC with the same values many times)."""
    return _lqr_gain(gain_key(vehicle, gains)).copy()


def gain_key(vehicle: VehicleParams, gains: FCGains) -> tuple:
    """What K_f depends on: the mass, the inertia and the six weights, as exact floats."""
    J = np.asarray(vehicle.J, dtype=float)
    return (float(vehicle.mass), tuple(J.reshape(-1).tolist()), float(gains.q_p), float(gains.q_v),
            float(gains.q_att), float(gains.q_omega), float(gains.r_f), float(gains.r_tau))


def lqr_problem(key: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, Q, R) of eqn:model:ss:full at hover for :func:`gain_key`'s values."""
    mass, J, q_p, q_v, q_att, q_omega, r_f, r_tau = key
    Z, I = np.zeros((3, 3)), np.eye(3)
    A = np.block([[Z, I, Z, Z], [Z, Z, Z, Z], [Z, Z, Z, I], [Z, Z, Z, Z]])
    B = np.block([[Z, Z], [I / mass, Z], [Z, Z], [Z, np.linalg.inv(np.reshape(J, (3, 3)))]])
    Q = np.diag(np.repeat([q_p, q_v, q_att, q_omega], 3))
    R = np.diag(np.repeat([r_f, r_tau], 3))
    return A, B, Q, R


def _sqrtm_spd(S: np.ndarray) -> np.ndarray:
    """The symmetric positive definite square root of S (3 x 3): elementwise on a diagonal S (exact
    to the rounding of one square root), else V diag(sqrt(lambda)) V^T from ``eigh``."""
    if not np.any(S - np.diag(np.diag(S))):
        return np.diag(np.sqrt(np.diag(S)))
    lam, V = np.linalg.eigh(S)
    return (V * np.sqrt(lam)) @ V.T


def lqr_closed_form(key: tuple) -> np.ndarray:
    """K_f of :func:`lqr_problem` in closed form (a new 6 x 12 array).

    For one double integrator x1' = x2, x2' = b w with Q = diag(q1, q2), R = r, the Riccati equation
    gives X12 = sqrt(q1 r) / b and X22 = sqrt(r (2 X12 + q2)) / b, so w = -k1 x1 - k2 x2 with
    k1 = sqrt(q1 / r), k2 = sqrt((2 X12 + q2) / r). Translation: b = 1/m on each axis, so
    K_p = sqrt(q_p / r_f) I and K_v = sqrt((2 m sqrt(q_p r_f) + q_v) / r_f) I. Rotation: B = J^-1;
    with J = V Lambda V^T (V orthogonal, which leaves Q and R unchanged) the three axes of V decouple
    with b_i = 1/lambda_i, so K_delta = sqrt(q_att / r_tau) I and
    K_omega = V diag(k2_i) V^T = sqrtm((2 sqrt(q_att r_tau) J + q_omega I) / r_tau)."""
    mass, J, q_p, q_v, q_att, q_omega, r_f, r_tau = key
    J = np.reshape(np.asarray(J, dtype=float), (3, 3))
    I = np.eye(3)
    K = np.zeros((6, 12))
    K[0:3, 0:3] = np.sqrt(q_p / r_f) * I
    K[0:3, 3:6] = np.sqrt((2.0 * mass * np.sqrt(q_p * r_f) + q_v) / r_f) * I
    K[3:6, 6:9] = np.sqrt(q_att / r_tau) * I
    K[3:6, 9:12] = _sqrtm_spd((2.0 * np.sqrt(q_att * r_tau) * J + q_omega * I) / r_tau)
    return K


@lru_cache(maxsize=64)
def _lqr_gain(key: tuple) -> np.ndarray:
    K = lqr_closed_form(key)
    K.setflags(write=False)  # shared by every caller with these values: lqr_gain hands out copies
    return K


@jit
def _mu_r_into(a_r: np.ndarray, omega_dot_r: np.ndarray, m: float, g: float, J: np.ndarray, mu: np.ndarray) -> None:
    matvec_into(J, omega_dot_r, mu[3:6])
    for i in range(3):
        mu[i] = m * a_r[i]
    mu[2] += m * g


@jit
def flat_input_mu_r(a_r: np.ndarray, omega_dot_r: np.ndarray, m: float, g: float, J: np.ndarray) -> np.ndarray:
    """mu_r = [m (p_r'' + g e3), J omega_r'] (eq:diff_input through eqn:model:ss:input)."""
    mu = np.empty(6)
    _mu_r_into(a_r, omega_dot_r, m, g, J, mu)
    return mu


@jit
def _invert_into(G_inv: np.ndarray, J: np.ndarray, mu: np.ndarray, euler: np.ndarray, omega: np.ndarray,
                 w: np.ndarray, u: np.ndarray) -> None:
    """u = [F; M]^-1 [R(delta)^T mu_1; mu_2 + omega x J omega] into ``u`` (6,); w: 24 floats of scratch."""
    R = w[0:9].reshape((3, 3))
    euler_to_rotm_into(euler, R)
    wr = w[9:15]
    rmatvec_into(R, mu[0:3], wr[0:3])
    matvec_into(J, omega, w[15:18])
    cross_into(omega, w[15:18], w[18:21])
    for i in range(3):
        wr[3 + i] = mu[3 + i] + w[18 + i]
    matvec_into(G_inv, wr, u)


@jit
def invert_flat_input(G_inv: np.ndarray, J: np.ndarray, mu: np.ndarray, euler: np.ndarray,
                      omega: np.ndarray) -> np.ndarray:
    """Invert eqn:model:ss:input: u = [F; M]^-1 [R(delta)^T mu_1; mu_2 + omega x J omega]."""
    u = np.empty(6)
    _invert_into(G_inv, J, np.ascontiguousarray(mu), euler, omega, np.empty(24), u)
    return u


@jit
def _wrap(a: float) -> float:
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


@jit
def _fc_into(p, v, euler, omega, p_r, v_r, a_r, euler_r, omega_r, omega_dot_r, K, m, g, J, G_inv, u) -> None:
    w = np.empty(60)  # the one scratch array: err (12), mu (6), K err (6), inversion (24)
    err, mu, ke = w[0:12], w[12:18], w[18:24]
    for i in range(3):
        err[i] = p[i] - p_r[i]
        err[3 + i] = v[i] - v_r[i]
        err[6 + i] = _wrap(euler[i] - euler_r[i])
        err[9 + i] = omega[i] - omega_r[i]
    _mu_r_into(a_r, omega_dot_r, m, g, J, mu)
    matvec_into(K, err, ke)
    for i in range(6):
        mu[i] = mu[i] - ke[i]
    _invert_into(G_inv, J, mu, euler, omega, w[24:48], u)


@jit
def fc_kernel(p, v, euler, omega, p_r, v_r, a_r, euler_r, omega_r, omega_dot_r, K, m, g, J, G_inv):
    """One FC step: mu = mu_r - K_f (x - x_r), angle errors wrapped, then the inversion (matrix-vector
    products as :mod:`tedhr_fmu.small_linalg`'s loops into one scratch array)."""
    u = np.empty(6)
    _fc_into(p, v, euler, omega, p_r, v_r, a_r, euler_r, omega_r, omega_dot_r, K, m, g, J, G_inv, u)
    return u


@jit
def fc_step_into(meas: np.ndarray, ref: np.ndarray, K: np.ndarray, consts: np.ndarray, u_out: np.ndarray) -> None:
    """One FC step (:func:`fc_kernel`: eq:diff_state, eq:diff_input, the LQR feedback, the inversion of
    eqn:model:ss:input) on flat vectors, in one compiled call: ``meas`` (16,) in sensors.MEASUREMENT_OUTPUTS
    order, ``ref`` (31,) in RefSample order, K (6, 12), consts = [m, g, J (9), [F; M]^-1 (36)] (as
    :class:`FlatnessController` packs them), u into ``u_out`` (6,)."""
    J = consts[2:11].reshape(3, 3)
    G_inv = consts[11:47].reshape(6, 6)
    _fc_into(meas[0:3], meas[3:6], meas[6:9], meas[13:16], ref[0:3], ref[3:6], ref[6:9], ref[12:15],
             ref[25:28], ref[28:31], K, consts[0], consts[1], J, G_inv, u_out)


@jit
def fc_io_step(io: np.ndarray, K: np.ndarray, consts: np.ndarray, u: np.ndarray, tol: float) -> int:
    """The FC FMU's doStep in one compiled call: :func:`hc.hc_io_step` with :func:`fc_step_into`."""
    if not io_attitudes(io, tol):
        return IO_HOLD
    fc_step_into(io[IO_MEAS:IO_REF], io[IO_REF:IO_U], K, consts, u)
    return io_put_u(io, u)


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
        self._consts = np.concatenate([[self._m, self._g], self._J.reshape(-1), self._G_inv.reshape(-1)])

    def kernel_args(self) -> tuple:
        """(K, consts): the arrays :func:`fc_step_into` takes for this controller."""
        return self.K, self._consts

    def reset(self) -> None:
        """FC is static: nothing to reset."""

    def get_state(self) -> tuple:
        return ()

    def set_state(self, state: tuple) -> None:
        pass

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray:
        return fc_kernel(meas.p, meas.v, meas.euler, meas.omega, ref.p, ref.v, ref.a, ref.euler, ref.omega,
                         ref.omega_dot, self.K, self._m, self._g, self._J, self._G_inv)
