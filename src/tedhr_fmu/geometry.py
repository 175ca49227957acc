"""Actuation geometry of the star-shaped tilted hexarotor: F, M and what follows from them.

``f_c = F u`` and ``tau_c = M u`` (paper, eq:control_force_moment), F and M in R^{3x6}
expressed in the body frame, u the squared spin rates [Hz^2]. Rotor i (1-based) sits at
``p_i = l Rz(psi_i) e1``, psi_i = (i-1) pi/3, spins about
``z_Pi = Rz(psi_i) Rx((-1)^i alpha) Ry(beta) e3`` and adds the drag torque
``(-1)^i c_tau u_i z_Pi`` (DESIGN.md section 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import null_space

from .params import VehicleParams
from .rotations import Rx, Ry, Rz

E3 = np.array([0.0, 0.0, 1.0])


def rotor_positions(vp: VehicleParams) -> np.ndarray:
    """Rotor hub positions p_i in the body frame (6, 3) [m]."""
    return np.array([vp.arm_length * Rz(i * np.pi / 3.0) @ np.array([1.0, 0.0, 0.0]) for i in range(6)])


def rotor_axes(vp: VehicleParams) -> np.ndarray:
    """Unit spin axes z_Pi in the body frame (6, 3)."""
    axes = []
    for i in range(1, 7):
        axes.append(Rz((i - 1) * np.pi / 3.0) @ Rx((-1) ** i * vp.tilt_alpha) @ Ry(vp.tilt_beta) @ E3)
    return np.array(axes)


def force_matrix(vp: VehicleParams) -> np.ndarray:
    """F in R^{3x6}: column i is c_f z_Pi [N/Hz^2]."""
    return vp.c_f * rotor_axes(vp).T


def moment_matrix(vp: VehicleParams) -> np.ndarray:
    """M in R^{3x6}: column i is p_i x c_f z_Pi + (-1)^i c_tau z_Pi [N m/Hz^2]."""
    P, Z = rotor_positions(vp), rotor_axes(vp)
    sigma = np.array([(-1.0) ** i for i in range(1, 7)])
    c_tau = vp.c_tau_ratio * vp.c_f
    return (vp.c_f * np.cross(P, Z) + (sigma * c_tau)[:, None] * Z).T


@dataclass(frozen=True)
class Allocation:
    """F, M, the 6x6 ``G = [F; M]`` and its inverse, computed once per vehicle."""

    F: np.ndarray
    M: np.ndarray
    G: np.ndarray
    G_inv: np.ndarray

    def wrench(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body force and moment of an input u (eq:control_force_moment)."""
        return self.F @ u, self.M @ u

    def input_for(self, force: np.ndarray, moment: np.ndarray) -> np.ndarray:
        """The unique u with F u = force and M u = moment (full actuation)."""
        return self.G_inv @ np.concatenate([force, moment])


@lru_cache(maxsize=64)
def allocation(vp: VehicleParams) -> Allocation:
    F, M = force_matrix(vp), moment_matrix(vp)
    G = np.vstack([F, M])
    if np.linalg.matrix_rank(G) < 6:
        raise ValueError(f"[F; M] is rank {np.linalg.matrix_rank(G)} < 6 for tilt "
                         f"({np.degrees(vp.tilt_alpha):.3g}, {np.degrees(vp.tilt_beta):.3g}) deg: not fully actuated")
    for a in (F, M, G):
        a.setflags(write=False)
    G_inv = np.linalg.inv(G)
    G_inv.setflags(write=False)
    return Allocation(F, M, G, G_inv)


def is_fully_actuated(vp: VehicleParams, tol: float = 1e-9) -> bool:
    """True when rank [F; M] = 6 (paper, remark after eq:control_force_moment)."""
    G = np.vstack([force_matrix(vp), moment_matrix(vp)])
    s = np.linalg.svd(G, compute_uv=False)
    return bool(s[-1] > tol * s[0])


def hc_condition_rank(vp: VehicleParams) -> int:
    """rk(M Fbar) with Im(Fbar) = ker(F): the HC needs it to be 3 (section HIERARCHICAL CONTROLLER)."""
    Fbar = null_space(force_matrix(vp))
    return int(np.linalg.matrix_rank(moment_matrix(vp) @ Fbar))


def hc_pseudo_inverse(vp: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """``H = Fbar Fbar^T`` and ``M_H^dagger = H M^T (M H M^T)^-1``; F M_H^dagger = 0."""
    F, M = force_matrix(vp), moment_matrix(vp)
    Fbar = null_space(F)
    H = Fbar @ Fbar.T
    return H, H @ M.T @ np.linalg.inv(M @ H @ M.T)


def zero_moment_input(vp: VehicleParams, d_star: np.ndarray) -> np.ndarray:
    """ubar in ker(M) with F ubar = d_star (eq:HC:input): the input per newton of force along d_star."""
    return allocation(vp).G_inv[:, :3] @ np.asarray(d_star, dtype=float)


def hover_input(vp: VehicleParams) -> np.ndarray:
    """Input that holds a level vehicle in hover: F u = m g R^T e3 = m g e3, M u = 0."""
    return allocation(vp).input_for(vp.mass * vp.gravity * E3, np.zeros(3))


def hover_spin_rate(vp: VehicleParams) -> float:
    """Equal spin rate of the hover input [Hz] (the six rotors share it by symmetry)."""
    return float(np.sqrt(hover_input(vp).mean()))
