"""Rigid-body dynamics (eq:dyn) against analytic solutions, invariants and scipy's DOP853."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tedhr_fmu import dynamics, geometry
from tedhr_fmu.dynamics import Plant, initial_state
from tedhr_fmu.params import VehicleParams
from tedhr_fmu.rotations import euler_to_quat, quat_to_rotm

VP = VehicleParams()
G = 9.81
ZERO_U = np.zeros(6)


def run(plant, seconds, u, dt=0.01, **kw):
    for _ in range(int(round(seconds / dt))):
        plant.advance(dt, u, **kw)
    return plant.x


# ---------------------------------------------------------------- hover, free fall, ground
def test_hover_input_holds_position():
    pl = Plant(VP, x0=initial_state(p=(0.0, 0.0, 1.0)))
    u = geometry.hover_input(VP)
    drift = 0.0
    for _ in range(1000):  # 10 s at 100 Hz
        pl.advance(0.01, u)
        drift = max(drift, np.linalg.norm(pl.p - [0.0, 0.0, 1.0]))
    assert drift < 1e-3
    assert np.linalg.norm(pl.v) < 1e-3
    assert np.linalg.norm(pl.omega) < 1e-6


def test_free_fall_matches_analytic():
    pl = Plant(VP, x0=initial_state(p=(0.0, 0.0, 100.0)))
    for k in range(1, 301):
        pl.advance(0.01, ZERO_U, rho=0.0)
        t = 0.01 * k
        if k % 50 == 0:
            assert pl.p[2] == pytest.approx(100.0 - 0.5 * G * t * t, abs=1e-9)
            assert pl.v[2] == pytest.approx(-G * t, abs=1e-9)
            np.testing.assert_allclose(pl.p[:2], 0.0, atol=1e-12)


def test_parked_stays_on_ground():
    pl = Plant(VP)
    run(pl, 5.0, ZERO_U)
    np.testing.assert_array_equal(pl.p, 0.0)
    np.testing.assert_array_equal(pl.v, 0.0)
    pl.reset()
    run(pl, 5.0, 0.5 * geometry.hover_input(VP))
    np.testing.assert_allclose(pl.p, 0.0, atol=1e-12)
    np.testing.assert_allclose(pl.v, 0.0, atol=1e-12)
    np.testing.assert_allclose(pl.q, [1, 0, 0, 0], atol=1e-12)


def test_takes_off_with_more_than_hover_thrust():
    pl = Plant(VP)
    run(pl, 1.0, 1.2 * geometry.hover_input(VP), rho=0.0)
    # a = 0.2 g upward: z = 0.1 g t^2 at t = 1
    assert pl.p[2] == pytest.approx(0.1 * G, rel=1e-6)


def test_drop_from_one_metre_ends_at_rest_on_ground():
    pl = Plant(VP, x0=initial_state(p=(0.0, 0.0, 1.0)))
    run(pl, 2.0, ZERO_U)
    assert pl.p[2] == 0.0
    np.testing.assert_array_equal(pl.v, 0.0)
    np.testing.assert_array_equal(pl.omega, 0.0)
    x = pl.x.copy()
    run(pl, 1.0, ZERO_U)
    np.testing.assert_array_equal(pl.x, x)


# ---------------------------------------------------------------- torque-free rigid body
def test_torque_free_body_conserves_momentum_and_energy():
    vp = VehicleParams(inertia=(0.06, 0, 0, 0, 0.09, 0, 0, 0, 0.11))
    J = vp.J
    pl = Plant(vp, x0=initial_state(p=(0.0, 0.0, 1e4), omega=(1.0, 0.5, 2.0)))

    def L(x):
        return quat_to_rotm(x[6:10]) @ J @ x[10:13]

    def E(x):
        return 0.5 * x[10:13] @ J @ x[10:13]

    L0, E0 = L(pl.x), E(pl.x)
    w0 = pl.omega.copy()
    worst_L = worst_E = worst_q = 0.0
    for _ in range(2000):  # 20 s
        pl.advance(0.01, ZERO_U, rho=0.0)
        worst_L = max(worst_L, np.linalg.norm(L(pl.x) - L0) / np.linalg.norm(L0))
        worst_E = max(worst_E, abs(E(pl.x) - E0) / E0)
        worst_q = max(worst_q, abs(np.linalg.norm(pl.q) - 1.0))
    assert worst_L < 1e-6
    assert worst_E < 1e-6
    assert worst_q < 1e-12
    assert np.linalg.norm(pl.omega - w0) > 0.1  # the body rate did change (not trivially constant)
    # the centre of mass only fell
    assert pl.p[2] == pytest.approx(1e4 - 0.5 * G * 400.0, abs=1e-6)


def test_gyroscopic_term_sign():
    """J w' = -w x J w: with J = diag(1, 2, 3) and w = (1, 1, 0): w' = (0, 0, (J1 - J2) w1 w2 / J3)."""
    vp = VehicleParams(inertia=(1.0, 2.0, 3.0))
    c = dynamics.pack_constants(vp)
    x = initial_state(p=(0, 0, 10), omega=(1.0, 1.0, 0.0))
    dx = dynamics.rhs(x, np.zeros(6), np.zeros(3), c)
    np.testing.assert_allclose(dx[10:13], [0.0, 0.0, (1.0 - 2.0) / 3.0], atol=1e-15)
    # quaternion kinematics q' = 1/2 q o [0, w]
    np.testing.assert_allclose(dx[6:10], [0.0, 0.5, 0.5, 0.0], atol=1e-15)


# ---------------------------------------------------------------- convergence order
def test_rk4_fourth_order_against_dop853():
    vp = VehicleParams(inertia=(0.06, 0, 0, 0, 0.09, 0, 0, 0, 0.11))
    u = geometry.hover_input(vp) * (1 + 0.01 * np.array([1.0, -1.0, 0.5, -0.3, 0.2, 0.8]))
    wind = np.array([2.0, 1.0, -3.0])
    x0 = initial_state(p=(0, 0, 10), v=(0.5, -0.3, 0.2), q=euler_to_quat(np.radians([10.0, -5.0, 30.0])),
                       omega=(0.8, -0.6, 1.5))
    f = dynamics.rhs_for_solver(vp, u, wind, 1.225)
    ref = solve_ivp(f, (0.0, 2.0), x0, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    assert np.linalg.norm(ref[:3] - x0[:3]) > 1.0  # non-trivial motion
    errs = []
    for h in (0.02, 0.01, 0.005):  # Plant.advance -> rk4_advance with max_step h
        pl = Plant(vp, max_step=h, x0=x0)
        pl.advance(2.0, u, wind, 1.225)
        errs.append(np.abs(pl.x - ref).max())
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 10 < r1 < 22 and 10 < r2 < 22, errs
    assert errs[-1] < 1e-8


def test_split_advance_equals_single_advance():
    u = geometry.hover_input(VP) * (1 + 0.02 * np.arange(6))
    x0 = initial_state(p=(0, 0, 5), omega=(0.1, 0.2, -0.3))
    a, b = Plant(VP, x0=x0), Plant(VP, x0=x0)
    a.advance(0.02, u, np.array([1.0, 0, 0]))
    b.advance(0.01, u, np.array([1.0, 0, 0]))
    b.advance(0.01, u, np.array([1.0, 0, 0]))
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-14)


# ---------------------------------------------------------------- saturation
def test_saturation():
    pl = Plant(VP)
    u = np.array([-100.0, 0.0, 100.0, 6972.25, 7000.0, 1e6])
    np.testing.assert_array_equal(pl.applied_input(u), [0.0, 0.0, 100.0, 6972.25, 6972.25, 6972.25])
    # saturated input gives the same motion as the clipped one
    x0 = initial_state(p=(0, 0, 5))
    a, b = Plant(VP, x0=x0), Plant(VP, x0=x0)
    a.advance(0.1, u)
    b.advance(0.1, pl.applied_input(u))
    np.testing.assert_array_equal(a.x, b.x)


# ---------------------------------------------------------------- invalid inputs
@pytest.mark.parametrize("kwargs, match", [
    (dict(u=np.array([1.0, 2, 3, 4, 5, np.nan])), "u must be 6 finite"),
    (dict(u=np.ones(5)), "u must be 6 finite"),
    (dict(u=np.ones((2, 3))), "u must be 6 finite"),
    (dict(u=np.ones(6), rho=-1.0), "rho"),
    (dict(u=np.ones(6), rho=math.nan), "rho"),
    (dict(u=np.ones(6), wind=np.array([1.0, np.inf, 0.0])), "wind"),
    (dict(u=np.ones(6), wind=np.ones(2)), "wind"),
    (dict(u=np.ones(6), dt=-0.01), "dt"),
])
def test_invalid_advance_inputs_raise(kwargs, match):
    pl = Plant(VP)
    x = pl.x.copy()
    kwargs = dict(kwargs)
    dt = kwargs.pop("dt", 0.01)
    with pytest.raises(ValueError, match=match):
        pl.advance(dt, **kwargs)
    np.testing.assert_array_equal(pl.x, x)


def test_invalid_construction_raises():
    with pytest.raises(ValueError, match="max_step"):
        Plant(VP, max_step=0.0)
    with pytest.raises(ValueError, match="quaternion"):
        initial_state(q=(0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        initial_state(p=(0.0, math.nan, 0.0))


# ---------------------------------------------------------------- aerodynamics
RHO = 1.225
AL, AU = 0.111, 0.885


def aero(x, w, vp=VP, rho=RHO):
    return dynamics.aero_force(x, np.asarray(w, float), rho, dynamics.pack_constants(vp))


def test_aero_paper_law_horizontal_wind_on_level_vehicle():
    x = initial_state(p=(0, 0, 5))
    np.testing.assert_allclose(aero(x, [5.0, 0, 0]), [RHO * AL * 5.0, 0, 0], rtol=1e-14)
    assert aero(x, [5.0, 0, 0])[0] == pytest.approx(1.225 * 0.111 * 5, rel=1e-14)


def test_aero_paper_law_vertical_wind():
    x = initial_state(p=(0, 0, 5))
    np.testing.assert_allclose(aero(x, [0, 0, -3.0]), [0, 0, -RHO * AU * 3.0], rtol=1e-14)
    np.testing.assert_allclose(aero(x, [0, 0, 2.0]), [0, 0, RHO * AU * 2.0], rtol=1e-14)


def test_aero_paper_law_relative_velocity_and_tilt():
    # vehicle moving at (0, 2, 0) in still air: d_w = (0, -2, 0)
    x = initial_state(p=(0, 0, 5), v=(0, 2.0, 0))
    np.testing.assert_allclose(aero(x, [0, 0, 0]), [0, -RHO * AL * 2.0, 0], rtol=1e-14)
    # 30 deg roll, wind along y: z_B = (0, -1/2, sqrt3/2), |d_v| = 1/2, A = (A_l + A_u)/2
    x = initial_state(p=(0, 0, 5), q=euler_to_quat(np.array([math.radians(30), 0, 0])))
    np.testing.assert_allclose(aero(x, [0, 4.0, 0]), [0, RHO * 0.5 * (AL + AU) * 4.0, 0], rtol=1e-12)
    # level vehicle, wind at 45 deg elevation: |d_v| = 1/sqrt2
    x = initial_state(p=(0, 0, 5))
    w = np.array([3.0, 0.0, 3.0])
    A = (1 - 2 ** -0.5) * AL + 2 ** -0.5 * AU
    np.testing.assert_allclose(aero(x, w), RHO * A * w, rtol=1e-12)


def test_aero_zero_without_relative_wind():
    x = initial_state(p=(0, 0, 5), v=(1.0, 2.0, 3.0))
    np.testing.assert_array_equal(aero(x, [1.0, 2.0, 3.0]), 0.0)


def test_aero_quadratic_law():
    vp = VehicleParams(drag_law="quadratic", drag_coefficient=1.2)
    x = initial_state(p=(0, 0, 5))
    w = np.array([5.0, 0.0, 0.0])
    np.testing.assert_allclose(aero(x, w, vp), 0.5 * RHO * 1.2 * AL * 5.0 * w, rtol=1e-14)
    w = np.array([3.0, -1.0, 2.0])
    n = np.linalg.norm(w)
    dv = abs(w[2]) / n
    A = (1 - dv) * AL + dv * AU
    np.testing.assert_allclose(aero(x, w, vp), 0.5 * RHO * 1.2 * A * n * w, rtol=1e-13)


def test_aero_force_enters_translational_dynamics():
    pl = Plant(VP, x0=initial_state(p=(0, 0, 5)))
    u = geometry.hover_input(VP)
    c = dynamics.pack_constants(VP)
    fw = pl.aero_force(np.array([5.0, 0, 0]), RHO)
    dx = dynamics.rhs(pl.x, u, fw, c)
    np.testing.assert_allclose(dx[3:6], [RHO * AL * 5.0 / 3.5, 0, 0], atol=1e-10)
    np.testing.assert_allclose(dx[10:13], 0.0, atol=1e-12)  # wind force acts at the centre of mass
