"""Wrench feasibility margins against independent computations.

Truth: the convex hull of the 2^6 corners of the u box mapped through [F; M] (scipy's Qhull, no
use of G^-1), membership of wrenches made from random inputs inside/outside the box, the linear
programme solved by scipy.optimize.linprog, and the analytic hover case (pure thrust).
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from tedhr_fmu import feasibility as fz
from tedhr_fmu.geometry import allocation, hover_input
from tedhr_fmu.params import VehicleParams
from tedhr_fmu.profiles import load_profile
from tedhr_fmu.references import make_reference

VP = load_profile("legacy-design").vehicle_params()
"""The first design (rotor 1 on x_B, J = diag(0.06, 0.06, 0.11)): the facts below marked "legacy" are its."""
HEXA_X = VP.replace(rotor_azimuth_offset=math.radians(30.0))
BIN = Path(sys.executable).parent / "tedhr"


def hull_margin(vp: VehicleParams, W: np.ndarray) -> np.ndarray:
    """lambda* from the facets of conv{G c : c a corner of the box}: the ray w_h + lambda (w - w_h)
    leaves the hull at the first facet n.x + b = 0 it meets (n.x + b <= 0 inside)."""
    corners = np.array(list(itertools.product((vp.u_min, vp.u_max), repeat=6)))
    hull = ConvexHull(corners @ allocation(vp).G.T)
    n, b = hull.equations[:, :6], hull.equations[:, 6]
    w_h = fz.hover_wrench(vp)
    out = []
    for w in W:
        nd = n @ (w - w_h)
        slack = -(n @ w_h + b)          # > 0: w_h is inside
        out.append(np.min(np.where(nd > 1e-12, slack / np.where(nd > 1e-12, nd, 1.0), np.inf)))
    return np.array(out)


def random_wrenches(vp: VehicleParams, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scale = np.array([10.0, 10.0, 20.0, 2.0, 2.0, 3.0])
    return fz.hover_wrench(vp) + rng.standard_normal((n, 6)) * scale


@pytest.mark.parametrize("vp", [VP, HEXA_X, VP.replace(rotor1_spin=-1, spin_min=10.0)], ids=["plus", "x", "spin"])
def test_margin_equals_convex_hull_of_the_box_corners(vp):
    W = random_wrenches(vp, 200, 1)
    np.testing.assert_allclose(fz.margins(vp, W).margin, hull_margin(vp, W), rtol=1e-9)


def test_margin_decides_membership_of_random_inputs():
    """Inputs drawn inside the box give wrenches with lambda* >= 1; a rotor pushed past a bound gives < 1,
    with that rotor and bound named."""
    rng = np.random.default_rng(2)
    U = rng.uniform(VP.u_min, VP.u_max, (2000, 6))
    G = allocation(VP).G
    assert fz.margins(VP, U @ G.T).margin.min() >= 1.0 - 1e-12
    i = rng.integers(0, 6, 2000)
    upper = rng.random(2000) < 0.5
    U[np.arange(2000), i] = np.where(upper, VP.u_max * 1.05, -0.05 * VP.u_max)
    m = fz.margins(VP, U @ G.T)
    assert m.margin.max() < 1.0
    np.testing.assert_array_equal(m.rotor, i + 1)
    np.testing.assert_array_equal(m.bound, np.where(upper, "upper", "lower"))


def test_margin_equals_linprog_on_scenario_a():
    ref = make_reference("steps")
    t, S = fz.sample_reference(ref, 60.0, 100.0)
    W = fz.needed_wrench(VP, S[::40])           # 150 samples across every segment
    exact, lp = fz.margins(VP, W), fz.margins_lp(VP, W)
    ok = np.isfinite(exact.margin)
    np.testing.assert_allclose(lp.margin[ok], exact.margin[ok], rtol=1e-7)
    assert np.array_equal(np.isfinite(lp.margin), ok)
    np.testing.assert_array_equal(lp.rotor[ok], exact.rotor[ok])
    np.testing.assert_array_equal(lp.bound[ok], exact.bound[ok])


def test_analytic_hover():
    """Level hover: infinite margin, no binding rotor. k times the hover thrust: u = k u_h on every rotor,
    so lambda* = (u_max / u_h - 1) / (k - 1) for k > 1 (upper bound) and 1 / (1 - k) for k < 1 (lower)."""
    u_h = VP.mass * VP.gravity / (VP.c_f * np.sum(np.cos(VP.tilt_alpha) * np.cos(VP.tilt_beta) * np.ones(6)))
    np.testing.assert_allclose(hover_input(VP), u_h, rtol=1e-12)
    m = fz.margins(VP, fz.hover_wrench(VP))
    assert m.margin[0] == math.inf and m.rotor[0] == 0 and m.bound[0] == ""
    for k in (1.5, 2.0, 2.9):
        w = fz.hover_wrench(VP) * k
        assert fz.margins(VP, w).margin[0] == pytest.approx((VP.u_max / u_h - 1) / (k - 1), rel=1e-12)
        assert fz.margins(VP, w).bound[0] == "upper"
    assert fz.margins(VP, fz.hover_wrench(VP) * 0.5).margin[0] == pytest.approx(2.0, rel=1e-12)
    # a hover-level needed wrench through needed_wrench: at rest, level, the reference needs exactly w_h
    t, S = fz.sample_reference(make_reference("level", radius=0.0), 0.5, 100.0)
    np.testing.assert_allclose(fz.needed_wrench(VP, S[:1]), [fz.hover_wrench(VP)], atol=1e-12)


def test_needed_wrench_on_the_circle():
    """Level circle (r = 2 m, T = 10 s) at yaw 0: body force m (p'' + g e3), centripetal 3.5 (2 pi/10)^2 2 N."""
    ref = make_reference("level")
    t, S = fz.sample_reference(ref, 20.0, 100.0)
    W = fz.needed_wrench(VP, S)
    on = t >= 5.0
    np.testing.assert_allclose(np.hypot(W[on, 0], W[on, 1]), 3.5 * (2 * math.pi / 10) ** 2 * 2, rtol=1e-9)
    np.testing.assert_allclose(W[on, 2], 3.5 * 9.81, rtol=1e-12)
    np.testing.assert_allclose(W[:, 3:], 0.0, atol=1e-12)


def test_a_vehicle_that_cannot_hover_is_refused():
    with pytest.raises(ValueError, match="cannot hover"):
        fz.margins(VehicleParams(spin_max=40.0), fz.hover_wrench(VP))


def test_hover_capacities_layout_and_spin():
    """Legacy design: lateral force at hover 8.0-15.8 N, yaw torque 3.97 N m with its spins and 5.0 N m with the
    opposite assignment (re-measured; the issue's probe found the same)."""
    c = fz.hover_capacities(VP)
    assert c["lateral_force_min_N"] == pytest.approx(8.04, abs=0.01)
    assert c["lateral_force_max_N"] == pytest.approx(15.80, abs=0.01)
    assert c["yaw_torque_positive_N_m"] == pytest.approx(3.968, abs=1e-3)
    assert fz.hover_capacities(VP.replace(rotor1_spin=-1))["yaw_torque_positive_N_m"] == pytest.approx(4.998,
                                                                                                        abs=1e-3)
    # turning the layout by 30 deg turns the weak lateral directions by 30 deg, same values
    cx = fz.hover_capacities(HEXA_X)
    assert cx["lateral_force_min_N"] == pytest.approx(c["lateral_force_min_N"], rel=1e-9)


def test_scenario_a_last_set_point_infeasible_unless_the_layout_is_turned():
    """Legacy design's layout: the last set-point [7, 7, 270] deg asks, while circling, for more lateral force
    than the rotors have around 135-140 deg body azimuth (margin 0.93). Hexa-X layout: every segment of
    A feasible with margin >= 1.12."""
    ref = make_reference("steps")
    r = fz.analyse(ref, VP)
    bad = r.infeasible_segments()
    assert [s.index for s in bad] == [6] and bad[0].euler_deg == pytest.approx((7.0, 7.0, 270.0))
    assert bad[0].margin_min == pytest.approx(0.9275, abs=1e-3)
    assert 130.0 < bad[0].lateral_azimuth_deg < 145.0 and bad[0].bound == "lower"
    rx = fz.analyse(ref, HEXA_X)
    assert rx.feasible and min(s.margin_min for s in rx.segments) >= 1.12
    assert rx.margin_min == pytest.approx(1.1214, abs=1e-3)


def _margin_values(node, under=False):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _margin_values(v, under or "margin" in k)
    elif isinstance(node, list):
        for v in node:
            yield from _margin_values(v, under)
    elif under:
        yield node


def test_cli_json_and_results(tmp_path):
    out = tmp_path / "f"
    r = subprocess.run([str(BIN), "feasibility", "--scenario", "A", "--profile", "legacy-design", "--json",
                        "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["feasible"] is False and len(data["segments"]) == 6
    vals = list(_margin_values(data))
    assert len(vals) == 7 and min(vals) == pytest.approx(0.9275, abs=1e-3)  # overall + one per segment
    assert json.loads((out / "feasibility.json").read_text())["margin_min"] == data["margin_min"]
    rows = (out / "feasibility.csv").read_text().splitlines()
    assert rows[0].startswith("t [s],margin [-],rotor [-],bound [-]") and len(rows) == 6001
    assert (out / "feasibility.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = subprocess.run([str(BIN), "feasibility", "--scenario", "nope"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "unknown scenario 'nope'" in r.stderr and "Traceback" not in r.stderr


def test_run_warns_about_an_infeasible_set_point(tmp_path):
    r = subprocess.run([str(BIN), "run", "--config", "hc-A", "--backend", "core", "--duration", "51.5",
                        "--profile", "legacy-design", "--no-plots", "--quiet", "--out", str(tmp_path / "r")], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "warning: scenario A asks for an infeasible wrench at t = 50.87 s in segment 6 (50-51.5 s, " \
           "[7, 7, 270] deg)" in r.stderr
    r = subprocess.run([str(BIN), "run", "--config", "hc-A", "--backend", "core", "--duration", "45",
                        "--profile", "legacy-design", "--no-plots", "--quiet", "--out", str(tmp_path / "r2")], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and "infeasible" not in r.stderr
