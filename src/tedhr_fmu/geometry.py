"""Actuation geometry of the star-shaped tilted hexarotor: F, M and what follows from them.

``f_c = F u`` and ``tau_c = M u`` (paper, eq:control_force_moment), F and M in R^{3x6}
expressed in the body frame (FLU), u the squared spin rates [Hz^2], as they enter
eq:dyn_trasl and eq:dyn_rot.

Layout. Rotor i (1-based) sits at ``p_i = l Rz(psi_i) e1`` with
``psi_i = psi_0 + (i-1) pi/3``, numbered counter-clockwise seen from above; psi_0
(``VehicleParams.rotor_azimuth_offset``) is the azimuth of rotor 1 from x_B. Its spin axis is
the paper's ``z_Pi = R_x((-1)^i alpha) R_y(beta) z_B`` (paper, section sec:scenario) turned to
the arm: ``z_Pi = Rz(psi_i) Rx((-1)^i alpha) Ry(beta) e3``. psi_0 = 0 puts an arm on x_B (PX4's
"Hexa +" layout); psi_0 = pi/6 puts x_B between two arms (PX4's "Hexa X", whose rotors sit at
azimuths +-30, +-90, +-150 deg).

Spin. Rotor i adds the drag (reaction) torque ``sigma_i c_tau u_i z_Pi`` with
``sigma_i = s (-1)^i``, s = ``VehicleParams.rotor1_spin``: s = +1 means rotor 1 turns
counter-clockwise about +z_P1 seen from above, so its reaction torque on the body is clockwise
and sigma_1 = -1; the rotors alternate (the paper says only "in alternate directions"). In PX4's terms (``CA_ROTORn_KM`` > 0 for a counter-clockwise
rotor, moment ``ct p x a - ct km a`` with a the thrust axis) km_i = -sigma_i c_tau/c_f; RotorPy's
``rotor_directions`` are the sigma_i themselves (the sign of each rotor's yaw moment), so a
counter-clockwise rotor is KM > 0 in PX4 and -1 in RotorPy. The defaults psi_0 = 0, s = +1 are the
first design of this project (the `legacy-design` profile).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .params import VehicleParams
from .rotations import Rx, Ry, Rz

E3 = np.array([0.0, 0.0, 1.0])


def rotor_azimuths(vp: VehicleParams) -> np.ndarray:
    """psi_i = psi_0 + (i-1) pi/3, i = 1..6 [rad]."""
    # psi_0 + k pi/3 with psi_0 = 0.0 is bit for bit the k pi/3 of the first layout
    return np.array([vp.rotor_azimuth_offset + k * np.pi / 3.0 for k in range(6)])


def drag_signs(vp: VehicleParams) -> np.ndarray:
    """sigma_i = s (-1)^i: the sign of rotor i's drag torque along z_Pi (see the module doc)."""
    return np.array([vp.rotor1_spin * (-1.0) ** i for i in range(1, 7)])


def rotor_positions(vp: VehicleParams) -> np.ndarray:
    """Rotor hub positions p_i = l Rz(psi_i) e1 in the body frame (6, 3) [m]."""
    return np.array([vp.arm_length * Rz(psi) @ np.array([1.0, 0.0, 0.0]) for psi in rotor_azimuths(vp)])


def rotor_axes(vp: VehicleParams) -> np.ndarray:
    """Unit spin axes z_Pi = Rz(psi_i) Rx((-1)^i alpha) Ry(beta) e3 in the body frame (6, 3)."""
    axes = []
    for i, psi in enumerate(rotor_azimuths(vp), start=1):
        axes.append(Rz(psi) @ Rx((-1) ** i * vp.tilt_alpha) @ Ry(vp.tilt_beta) @ E3)
    return np.array(axes)


def force_matrix(vp: VehicleParams) -> np.ndarray:
    """F in R^{3x6}: column i is c_f z_Pi [N/Hz^2]."""
    return vp.c_f * rotor_axes(vp).T


def moment_matrix(vp: VehicleParams) -> np.ndarray:
    """M in R^{3x6}: column i is p_i x c_f z_Pi + sigma_i c_tau z_Pi [N m/Hz^2]."""
    P, Z = rotor_positions(vp), rotor_axes(vp)
    sigma = drag_signs(vp)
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
    from scipy.linalg import null_space  # here, not at the top: flying needs no scipy
    Fbar = null_space(force_matrix(vp))
    return int(np.linalg.matrix_rank(moment_matrix(vp) @ Fbar))


def hc_pseudo_inverse(vp: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """``H = Fbar Fbar^T`` and ``M_H^dagger = H M^T (M H M^T)^-1``; F M_H^dagger = 0."""
    from scipy.linalg import null_space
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
