"""Actuation geometry: F, M re-derived from the docs/design.md §3 formulas with numpy.

Rotor i = 1..6 at psi_i = psi_0 + (i-1) pi/3, p_i = l Rz(psi_i) e1,
z_Pi = Rz(psi_i) Rx((-1)^i alpha) Ry(beta) e3, f_i = c_f u_i z_Pi,
reaction torque s (-1)^i c_tau u_i z_Pi; F = [c_f z_Pi], M = [p_i x c_f z_Pi + s (-1)^i c_tau z_Pi].
"""

import math

import numpy as np
import pytest

from tedhr_fmu import geometry
from tedhr_fmu.params import ParameterError, VehicleParams
from tedhr_fmu.profiles import load_profile

LEGACY = load_profile("legacy-design").vehicle_params()
"""The first design (rotor 1 on x_B, s = +1), which these formulas' defaults psi_0 = 0, s = 1 describe;
the default vehicle is the Hexa-X layout with s = -1 (test_the_default_vehicle_is_hexa_x_with_s_minus_1)."""


def _Rx(a):
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _Ry(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _Rz(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def design_FM(alpha, beta, l=0.28, c_f=3.9156e-3, c_tau_ratio=0.015, psi0=0.0, s=1):
    c_tau = c_tau_ratio * c_f
    F = np.zeros((3, 6))
    M = np.zeros((3, 6))
    for i in range(1, 7):
        psi = psi0 + (i - 1) * np.pi / 3
        p = l * _Rz(psi) @ [1.0, 0.0, 0.0]
        z = _Rz(psi) @ _Rx((-1) ** i * alpha) @ _Ry(beta) @ [0.0, 0.0, 1.0]
        F[:, i - 1] = c_f * z
        M[:, i - 1] = np.cross(p, c_f * z) + s * (-1) ** i * c_tau * z
    return F, M


VP = LEGACY
ALPHA, BETA = math.radians(25), math.radians(10)


def test_force_and_moment_matrices_match_design_formulas():
    F, M = design_FM(ALPHA, BETA)
    np.testing.assert_allclose(geometry.force_matrix(VP), F, rtol=0, atol=1e-15)
    np.testing.assert_allclose(geometry.moment_matrix(VP), M, rtol=0, atol=1e-15)


def test_other_vehicle_matches_design_formulas():
    vp = LEGACY.replace(tilt_alpha=-0.3, tilt_beta=0.05, arm_length=0.4, c_f=2e-3, c_tau_ratio=0.02)
    F, M = design_FM(-0.3, 0.05, 0.4, 2e-3, 0.02)
    np.testing.assert_allclose(geometry.force_matrix(vp), F, atol=1e-15)
    np.testing.assert_allclose(geometry.moment_matrix(vp), M, atol=1e-15)


def test_rotor_positions_and_axes():
    P = geometry.rotor_positions(VP)
    Z = geometry.rotor_axes(VP)
    np.testing.assert_allclose(np.linalg.norm(P, axis=1), 0.28)
    np.testing.assert_allclose(np.linalg.norm(Z, axis=1), 1.0)
    np.testing.assert_allclose(P[0], [0.28, 0, 0], atol=1e-15)          # rotor 1 on body x
    np.testing.assert_allclose(P[1], [0.28 * 0.5, 0.28 * math.sqrt(3) / 2, 0], atol=1e-15)  # 60 deg, towards y (left)


@pytest.mark.parametrize("psi0, s", [(math.pi / 6, 1), (math.pi / 6, -1), (-1.0, -1), (math.pi, 1)])
def test_layout_offset_and_spin_match_design_formulas(psi0, s):
    vp = LEGACY.replace(rotor_azimuth_offset=psi0, rotor1_spin=s)
    F, M = design_FM(ALPHA, BETA, psi0=psi0, s=s)
    np.testing.assert_allclose(geometry.force_matrix(vp), F, rtol=0, atol=1e-15)
    np.testing.assert_allclose(geometry.moment_matrix(vp), M, rtol=0, atol=1e-15)
    np.testing.assert_allclose(geometry.drag_signs(vp), [s * (-1) ** i for i in range(1, 7)], rtol=0, atol=0)


def test_hexa_x_layout_has_no_arm_on_x():
    """psi_0 = 30 deg is PX4's Hexa X: rotors at +-30, +-90, +-150 deg, x_B between rotors 1 and 6."""
    P = geometry.rotor_positions(LEGACY.replace(rotor_azimuth_offset=math.radians(30)))
    az = np.degrees(np.arctan2(P[:, 1], P[:, 0]))
    np.testing.assert_allclose(az, [30, 90, 150, -150, -90, -30], atol=1e-12)


def test_turning_the_layout_by_120_deg_renumbers_the_rotors():
    """psi_0 = 2 pi/3 keeps every rotor's tilt and spin parity: rotor i takes the place of rotor i + 2."""
    F0, M0 = geometry.force_matrix(VP), geometry.moment_matrix(VP)
    vp = LEGACY.replace(rotor_azimuth_offset=2 * math.pi / 3)
    np.testing.assert_allclose(geometry.force_matrix(vp), np.roll(F0, -2, axis=1), atol=1e-15)
    np.testing.assert_allclose(geometry.moment_matrix(vp), np.roll(M0, -2, axis=1), atol=1e-15)


def test_spin_flip_changes_only_the_drag_torque():
    flipped = LEGACY.replace(rotor1_spin=-1)
    np.testing.assert_array_equal(geometry.force_matrix(flipped), geometry.force_matrix(VP))
    thrust_moment = VP.c_f * np.cross(geometry.rotor_positions(VP), geometry.rotor_axes(VP)).T
    np.testing.assert_allclose(geometry.moment_matrix(flipped) + geometry.moment_matrix(VP), 2 * thrust_moment,
                               rtol=0, atol=1e-15)
    drag = VP.c_tau_ratio * VP.c_f * geometry.rotor_axes(VP).T
    np.testing.assert_allclose(geometry.moment_matrix(VP) - geometry.moment_matrix(flipped),
                               2 * drag * [(-1) ** i for i in range(1, 7)], rtol=0, atol=1e-15)


def test_the_default_vehicle_is_hexa_x_with_s_minus_1():
    """The default profile: psi_0 = 30 deg (x_B between rotors 1 and 6, PX4's Hexa X), rotor 1 clockwise."""
    v = VehicleParams()
    assert v.rotor_azimuth_offset == math.pi / 6 and v.rotor1_spin == -1
    np.testing.assert_allclose(geometry.rotor_azimuths(v), [math.pi / 6 + k * np.pi / 3.0 for k in range(6)],
                               rtol=0, atol=1e-15)
    np.testing.assert_array_equal(geometry.drag_signs(v), [1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    F, M = design_FM(ALPHA, BETA, psi0=math.pi / 6, s=-1)
    np.testing.assert_allclose(geometry.force_matrix(v), F, rtol=0, atol=1e-15)
    np.testing.assert_allclose(geometry.moment_matrix(v), M, rtol=0, atol=1e-15)


def test_legacy_design_layout_is_the_first_design():
    """legacy-design: psi_0 = 0, s = +1: rotor 1 exactly on x_B and turning counter-clockwise (drag along -z_P1)."""
    assert VP.rotor_azimuth_offset == 0.0 and VP.rotor1_spin == 1
    np.testing.assert_array_equal(geometry.rotor_azimuths(VP), [k * np.pi / 3.0 for k in range(6)])
    np.testing.assert_array_equal(geometry.drag_signs(VP), [-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])


def test_legacy_layout_is_bit_identical_to_the_code_before_the_layout_parameters():
    """The F and M of the legacy design, with the arithmetic (same operations, same order) the geometry had
    before psi_0 and s existed: every flight of the first design stays the same bit for bit."""
    from tedhr_fmu.rotations import Rx, Ry, Rz
    P = np.array([VP.arm_length * Rz(i * np.pi / 3.0) @ np.array([1.0, 0.0, 0.0]) for i in range(6)])
    Z = np.array([Rz((i - 1) * np.pi / 3.0) @ Rx((-1) ** i * VP.tilt_alpha) @ Ry(VP.tilt_beta) @ geometry.E3
                  for i in range(1, 7)])
    sigma = np.array([(-1.0) ** i for i in range(1, 7)])
    M = (VP.c_f * np.cross(P, Z) + (sigma * VP.c_tau_ratio * VP.c_f)[:, None] * Z).T
    np.testing.assert_array_equal(geometry.force_matrix(VP), VP.c_f * Z.T)
    np.testing.assert_array_equal(geometry.moment_matrix(VP), M)


def test_full_rank_at_design_tilt():
    G = np.vstack([geometry.force_matrix(VP), geometry.moment_matrix(VP)])
    assert np.linalg.matrix_rank(G) == 6
    assert geometry.is_fully_actuated(VP)
    al = geometry.allocation(VP)
    np.testing.assert_allclose(al.G_inv @ al.G, np.eye(6), atol=1e-9)


def test_coplanar_vehicle_is_refused_and_rank_deficient():
    with pytest.raises(ParameterError, match="tilt"):
        LEGACY.replace(tilt_alpha=0.0, tilt_beta=0.0)
    F, M = design_FM(0.0, 0.0)
    assert np.linalg.matrix_rank(np.vstack([F, M])) == 4   # no lateral force: rank 6 - 2
    assert np.linalg.matrix_rank(F) == 1


def test_nearly_coplanar_is_not_fully_actuated():
    assert not geometry.is_fully_actuated(LEGACY.replace(tilt_alpha=0.0, tilt_beta=1e-12))
    assert geometry.is_fully_actuated(LEGACY.replace(tilt_alpha=0.0, tilt_beta=0.1))


def test_equal_inputs_give_vertical_force_and_zero_moment():
    u = np.full(6, 1234.5)
    f = geometry.force_matrix(VP) @ u
    m = geometry.moment_matrix(VP) @ u
    assert f[2] > 0
    np.testing.assert_allclose(f[:2], 0.0, atol=1e-12 * f[2])
    np.testing.assert_allclose(m, 0.0, atol=1e-12 * f[2])


def test_hover_input():
    u = geometry.hover_input(VP)
    F, M = design_FM(ALPHA, BETA)
    np.testing.assert_allclose(F @ u, [0, 0, 3.5 * 9.81], atol=1e-10)
    np.testing.assert_allclose(M @ u, 0.0, atol=1e-12)
    assert np.linalg.norm(u) == pytest.approx(4011.0, abs=1.0)      # the paper's u_n
    # by symmetry all six equal: u_i = m g / (c_f sum_i z_Pi,z)
    ui = 3.5 * 9.81 / F[2].sum()
    np.testing.assert_allclose(u, ui, rtol=1e-10)
    assert geometry.hover_spin_rate(VP) == pytest.approx(math.sqrt(ui), rel=1e-10)


def test_allocation_round_trip():
    rng = np.random.default_rng(5)
    al = geometry.allocation(VP)
    for _ in range(10):
        f, m = rng.standard_normal(3) * 10, rng.standard_normal(3)
        u = al.input_for(f, m)
        ff, mm = al.wrench(u)
        np.testing.assert_allclose(ff, f, atol=1e-10)
        np.testing.assert_allclose(mm, m, atol=1e-10)


def test_hc_condition_rank():
    assert geometry.hc_condition_rank(VP) == 3


def test_zero_moment_input():
    F, M = design_FM(ALPHA, BETA)
    for d in ([0, 0, 1.0], [0.3, -0.2, 0.9], [1.0, 0, 0]):
        d = np.asarray(d) / np.linalg.norm(d)
        ub = geometry.zero_moment_input(VP, d)
        np.testing.assert_allclose(M @ ub, 0.0, atol=1e-12)
        np.testing.assert_allclose(F @ ub, d, atol=1e-12)


def test_hc_pseudo_inverse():
    F, M = design_FM(ALPHA, BETA)
    H, Mdag = geometry.hc_pseudo_inverse(VP)
    assert Mdag.shape == (6, 3)
    np.testing.assert_allclose(F @ Mdag, 0.0, atol=1e-10)
    np.testing.assert_allclose(M @ Mdag, np.eye(3), atol=1e-10)
    # H = Fbar Fbar^T is the orthogonal projector onto ker F
    np.testing.assert_allclose(H, H.T, atol=1e-14)
    np.testing.assert_allclose(H @ H, H, atol=1e-12)
    np.testing.assert_allclose(F @ H, 0.0, atol=1e-15)
    assert np.linalg.matrix_rank(H) == 3
