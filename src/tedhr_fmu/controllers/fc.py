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
from .base import IO_HOLD, IO_MEAS, IO_REF, IO_U, io_attitudes, io_put_u



def lqr_gain(vehicle: VehicleParams, gains: FCGains) -> np.ndarray:
    """K_f (6 x 12) of the LQR on eqn:model:ss:full at hover, weights of ``gains`` (a new array).

    K_f = R^-1 B^T X with X the stabilising solution of the continuous algebraic Riccati equation
    A^T X + X A - X B R^-1 B^T X + Q = 0, from scipy (``solve_continuous_are``, then ``solve``): what
    python-control's ``lqr`` computes with its scipy method, bit for bit (tests/test_controllers.py
    holds the two together). Not ``control.lqr`` itself: it takes slycot instead where slycot is
    installed, which would give another gain on another machine (one result everywhere), and importing
    python-control imports matplotlib (some 77 MB and 0.5 s in every campaign worker). The gain
    depends on the mass, the inertia and the six weights only: it is cached on them (a campaign or an
    FMU reset rebuilds FC with the same values many times)."""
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


@lru_cache(maxsize=64)
def _lqr_gain(key: tuple) -> np.ndarray:
    from scipy.linalg import solve_continuous_are
    A, B, Q, R = lqr_problem(key)
    X = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ X)
    K.setflags(write=False)  # shared by every caller with these values: lqr_gain hands out copies
    return K


@jit
def _mu_r_into(a_r: np.ndarray, omega_dot_r: np.ndarray, m: float, g: float, J: np.ndarray, mu: np.ndarray) -> None:
    np.dot(J, omega_dot_r, mu[3:6])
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
    np.dot(R.T, mu[0:3], wr[0:3])
    np.dot(J, omega, w[15:18])
    cross_into(omega, w[15:18], w[18:21])
    for i in range(3):
        wr[3 + i] = mu[3 + i] + w[18 + i]
    np.dot(G_inv, wr, u)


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
    np.dot(K, err, ke)
    for i in range(6):
        mu[i] = mu[i] - ke[i]
    _invert_into(G_inv, J, mu, euler, omega, w[24:48], u)


@jit
def fc_kernel(p, v, euler, omega, p_r, v_r, a_r, euler_r, omega_r, omega_dot_r, K, m, g, J, G_inv):
    """One FC step: mu = mu_r - K_f (x - x_r), angle errors wrapped, then the inversion (matrix-vector
    products as BLAS calls into one scratch array: the roundings of the array code it replaces)."""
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
