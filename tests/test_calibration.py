"""The calibration study's tools and the `paper` profile they produced (scripts/, docs/reproduction.md).

Independent truths: the LQR gain that python-control computes for the weights of
``fc_gains`` (its closed-loop poles must be the requested omega_n, zeta), the analytic
bang-bang rotation, and the issue's bounds and feasibility requirement for the profile.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import calibrate_paper as cal  # noqa: E402
import mechanisms as mech  # noqa: E402
from tedhr_fmu.controllers.fc import lqr_gain  # noqa: E402
from tedhr_fmu.feasibility import analyse  # noqa: E402
from tedhr_fmu.params import VehicleParams  # noqa: E402
from tedhr_fmu.profiles import load_profile  # noqa: E402
from tedhr_fmu.references import make_reference  # noqa: E402


@pytest.mark.parametrize("omega_n, zeta", [(33.66, 0.873), (20.0, 0.75), (35.0, 1.3)])  # q_att <= 3000: inside its bound
def test_fc_gains_give_the_requested_yaw_loop(omega_n, zeta):
    """The LQR of the flat model with fc_gains' weights closes the yaw loop J_z s^2 + K_w s + K_a
    with natural frequency omega_n and damping zeta, and fc_loop inverts fc_gains."""
    vp = VehicleParams(inertia=(0.03, 0.03, 0.036))
    gains = cal.fc_gains(vp, 40.0, 6.0, omega_n, zeta - 0.7072)
    K = lqr_gain(vp, gains)
    k_att, k_omega = K[5, 8], K[5, 11]  # yaw torque row, yaw angle and yaw rate columns
    j = vp.J[2, 2]
    # J s^2 + K_w s + K_a = J (s^2 + 2 zeta omega_n s + omega_n^2)
    assert k_att / j == pytest.approx(omega_n ** 2, rel=1e-6)
    assert k_omega / j == pytest.approx(2.0 * zeta * omega_n, rel=1e-6)
    back = cal.fc_loop(vp, gains)
    assert back["omega_n"] == pytest.approx(omega_n, rel=1e-9)
    assert back["zeta_excess"] + 0.7072 == pytest.approx(zeta, rel=1e-9)


def test_band_is_zero_inside_and_grows_outside():
    assert cal.band(0.466, 0.466, 0.25) == 0.0
    assert cal.outside(0.5, 0.35, 0.58) == 0.0
    assert cal.outside(0.29, 0.35, 0.58) == pytest.approx(math.log(0.35 / 0.29))
    assert cal.outside(0.8, 0.2195, 0.6585) == pytest.approx(math.log(0.8 / 0.6585))
    assert cal.band(0.8, 0.439, 0.5) > cal.band(0.65, 0.439, 0.5)
    assert cal.outside(float("nan"), 0.05, 0.25) > 10  # a missing value costs a lot


def test_time_optimal_rotation_matches_bang_bang():
    """Constant torques: duration 2 sqrt(theta / a), remaining-angle integral theta sqrt(theta / a);
    unequal ones: peak rate sqrt(2 theta a1 a2 / (a1 + a2))."""
    T, integral = mech.time_optimal_rotation(1.0, lambda x: 2.0, lambda x: 2.0, 1.0)
    assert T == pytest.approx(2.0 * math.sqrt(0.5), rel=1e-9)
    assert integral == pytest.approx(math.sqrt(0.5), rel=1e-9)
    a1, a2, theta = 2.0, 1.0, 1.0
    w = math.sqrt(2 * theta * a1 * a2 / (a1 + a2))
    t1, t2 = w / a1, w / a2
    T, integral = mech.time_optimal_rotation(theta, lambda x: a1, lambda x: a2, 1.0)
    # the switch falls between grid points: the 400-cell grid is good to a few 1e-5
    assert T == pytest.approx(t1 + t2, rel=1e-4)
    assert integral == pytest.approx(theta * t1 - a1 * t1 ** 3 / 6 + a2 * t2 ** 3 / 6, rel=1e-4)


def test_torque_capacity_at_hover_matches_the_feasibility_analyser():
    """The yaw torque left at hover by the LP of mechanisms.py equals the analyser's ratio test."""
    from tedhr_fmu.feasibility import hover_capacities
    for vp in (VehicleParams(), load_profile("paper").vehicle_params()):
        hover = vp.mass * vp.gravity * mech.E3
        caps = hover_capacities(vp)
        assert mech.torque_capacity(vp, hover, mech.E3) == pytest.approx(caps["yaw_torque_positive_N_m"], rel=1e-6)
        assert mech.torque_capacity(vp, hover, -mech.E3) == pytest.approx(caps["yaw_torque_negative_N_m"], rel=1e-6)


def test_paper_profile_is_inside_the_issue_bounds_and_feasible():
    """J_x = J_y in [0.03, 0.09], J_z in [0.8, 2.2] J_x, l in [0.25, 0.32] m, |c_tau/c_f| in
    [0.005, 0.03] m, the paper's m, alpha, beta and 83.5 Hz; every segment of A has margin >= 1.1."""
    vp = load_profile("paper").vehicle_params()
    J = vp.J
    assert J[0, 0] == J[1, 1] and 0.03 <= J[0, 0] <= 0.09
    assert 0.8 * J[0, 0] <= J[2, 2] <= 2.2 * J[0, 0]
    assert np.count_nonzero(J - np.diag(np.diag(J))) == 0
    assert 0.25 <= vp.arm_length <= 0.32 and 0.005 <= abs(vp.c_tau_ratio) <= 0.03
    assert vp.mass == 3.5 and vp.spin_max == 83.5
    assert math.degrees(vp.tilt_alpha) == pytest.approx(25.0) and math.degrees(vp.tilt_beta) == pytest.approx(10.0)
    report = analyse(make_reference("steps"), vp)
    assert min(s.margin_min for s in report.segments) >= cal.MARGIN_MIN
    # and the first design's last segment is not feasible (the reason for the layout offset)
    legacy = analyse(make_reference("steps"), load_profile("legacy-design").vehicle_params())
    assert legacy.segments[-1].margin_min < 1.0
