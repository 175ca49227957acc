"""Wrench feasibility along real flights (``tedhr feasibility --dynamic``) against independent truths.

Truth: a linear programme written here (scipy.optimize.linprog with the box as explicit inequalities,
the binding rotor read from its duals, no G^-1), the plant's own applied wrench G u_applied, the
recorded u series and the flight's u_e KPI, the closed-form step response of a damped oscillator,
flights of small attitude steps (where nothing saturates), and the static analysis on a reference
without attitude steps. Flights: scenario A, 16 s (the take-off and the first step), in process.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from tedhr_fmu import feasibility as fz
from tedhr_fmu import feasibility_dynamic as fd
from tedhr_fmu.controllers import make_controller
from tedhr_fmu.geometry import allocation
from tedhr_fmu.loop import simulate
from tedhr_fmu.orchestrator import feasibility as ofz
from tedhr_fmu.orchestrator.options import apply_overrides
from tedhr_fmu.orchestrator.run import fly
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.profiles import load_profile
from tedhr_fmu.references import CircleWithTakeoff, EulerSchedule, Reference

BIN = Path(sys.executable).parent / "tedhr"
PROFILE = load_profile()
SC = apply_overrides(load_scenario("A", PROFILE), seed=1, duration=16.0)
VP = SC.vehicle


@pytest.fixture(scope="module")
def flights():
    """fc and hc in scenario A for 16 s, flown by the orchestrator's run.fly (core backend), and their reports."""
    out = {}
    for c in ("fc", "hc"):
        r = fly(c, SC, "core")
        out[c] = (r, ofz.analyse_flight_of(c, SC, r))
    return out


def lp_margin(vp, w):
    """max lambda s.t. G u = w_h + lambda (w - w_h), u_min <= u <= u_max as 12 inequality rows, lambda >= 0;
    the binding rotor and bound from the largest dual of the 12 rows."""
    G = allocation(vp).G
    w_h = np.array([0.0, 0.0, vp.mass * vp.gravity, 0.0, 0.0, 0.0])
    A_eq = np.hstack([G, -(w - w_h)[:, None]])
    I = np.hstack([np.eye(6), np.zeros((6, 1))])
    A_ub = np.vstack([I, -I, -np.eye(7)[6:]])
    b_ub = np.concatenate([np.full(6, vp.u_max), np.full(6, -vp.u_min), [0.0]])
    c = np.zeros(7)
    c[6] = -1.0
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=w_h, bounds=[(None, None)] * 7, method="highs")
    assert res.status == 0, res.message
    i = int(np.argmax(np.abs(res.ineqlin.marginals[:12])))
    return res.x[6], i % 6 + 1, "upper" if i < 6 else "lower"


def test_the_cli_flies_what_run_flies():
    """``tedhr feasibility --dynamic`` flies with orchestrator.feasibility.fly_core (run.fly's core call, which
    it cannot import back): the same series bit for bit."""
    sc = apply_overrides(SC, duration=3.0)
    for c in ("fc", "hcplus"):
        a, b = ofz.fly_core(c, sc).series, fly(c, sc, "core").series
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_margins_equal_an_independent_lp(flights):
    """On recorded samples of the three wrenches (the minima, the step instants and random ones), the LP gives
    the report's margins to 1e-6 and the same binding rotor and bound."""
    rng = np.random.default_rng(3)
    checked = 0
    for c, (_, rep) in flights.items():
        for part in (rep.flown, rep.commanded, rep.bandwidth):
            lam = part.margins.margin
            ks = {int(np.argmin(lam))} | {int(k) for k in np.flatnonzero((part.t >= 10.0) & (part.t < 10.05))}
            ks |= {int(k) for k in rng.choice(np.flatnonzero(np.isfinite(lam) & (lam < 100.0)), 6, replace=False)}
            for k in sorted(ks):
                m, rotor, bound = lp_margin(VP, part.wrench[k])
                assert m == pytest.approx(lam[k], rel=1e-6, abs=1e-9), (c, k)
                assert (rotor, bound) == (part.margins.rotor[k], part.margins.bound[k]), (c, k)
                checked += 1
    assert checked >= 60


def test_flown_wrench_is_what_the_rotors_gave(flights):
    """The flown wrench (differences of the recorded v, omega) equals the plant's G u_applied over each interval
    in the air, to the differences' error: 0.15 N, 2e-3 N m; so its margin never drops far below 1. The error is
    largest where u jumps between its bounds right after a step (measured: FC 0.048 N at 10.17 s, HC 0.110 N at
    10.38 s); where the applied force changes by less than 0.05 N from one sample to the next it is below 0.01 N."""
    G = allocation(VP).G
    for c, (r, rep) in flights.items():
        s = r.series
        air = s["p"][:-1, 2] > 0.01
        err = np.abs(rep.flown.wrench - s["u_applied"][:-1] @ G.T)[air]
        assert err[:, :3].max() < 0.15 and err[:, 3:].max() < 2e-3, c
        jump = np.abs(np.diff(s["u_applied"], axis=0) @ G.T)[:, :3].max(axis=1)
        steady = (jump < 0.05) & np.r_[True, jump[:-1] < 0.05]
        assert err[steady[air], :3].max() < 0.01, c
        assert rep.flown.margin_min > 0.98
        # where a rotor saturates the applied wrench is on the boundary: flown margin 1 to that error
        sat = np.any(s["u"][:-1] != s["u_applied"][:-1], axis=1)
        assert np.all(np.abs(rep.flown.margins.margin[sat & air] - 1.0) < 0.02)


def test_saturation_runs_are_where_u_exceeds_u_max(flights):
    """The runs of the report cover exactly the recorded samples of u beyond a bound, per rotor and bound; the
    u_e shares add up to the flight's u_e KPI; the commanded margin is < 1 exactly there; every run of u > u_max
    starts within 0.4 s of the step of 10 s (none in the take-off; HC's last one at 10.37 s, FC's at 10.10 s)."""
    for c, (r, rep) in flights.items():
        t, u = r.series["t"], r.series["u"]
        for bound, beyond in (("upper", u > VP.u_max), ("lower", u < VP.u_min)):
            covered = np.zeros_like(beyond)
            for s in rep.saturations:
                if s.bound == bound:
                    k = np.flatnonzero(np.isclose(t, s.t_start))[0]
                    assert not covered[k:k + s.samples, s.rotor - 1].any()
                    covered[k:k + s.samples, s.rotor - 1] = True
                    assert s.t_end == pytest.approx(t[k + s.samples - 1] + 0.01)
            np.testing.assert_array_equal(covered, beyond)
        up = rep.upper()
        assert sum(s.samples for s in up) == int(np.sum(u > VP.u_max)) > 0
        assert sum(s.u_e_share for s in up) == pytest.approx(r.kpis.u_e, rel=1e-12) and r.kpis.u_e > 0
        sat = rep.to_dict()["saturation"]
        assert sat["rotor_samples_above_u_max"] == int(np.sum(u > VP.u_max))
        assert sat["rotor_samples_below_u_min"] == int(np.sum(u < VP.u_min))
        assert sat["instants_above_u_max"] == int(np.sum(np.any(u > VP.u_max, axis=1))) == int(np.sum(rep.excess > 0))
        np.testing.assert_array_equal(rep.commanded.margins.margin < 1.0,
                                      np.any((u > VP.u_max) | (u < VP.u_min), axis=1))
        assert all(10.0 <= s.t_start < 10.4 and s.segment == 2 for s in up), c


def test_a_step_demands_its_bandwidth_torque(flights):
    """The reference at the controller's bandwidth predicts the command at the step of 10 s: the commanded and
    bandwidth margins there agree to 10 % and bind the same rotor at its lower bound; the static reference has
    margin > 1 there."""
    for c, (_, rep) in flights.items():
        k = int(np.flatnonzero(np.isclose(rep.commanded.t, 10.0))[0])
        j = int(np.flatnonzero(np.isclose(rep.bandwidth.t, 10.0))[0])
        com, bw = rep.commanded.margins, rep.bandwidth.margins
        assert bw.margin[j] == pytest.approx(com.margin[k], rel=0.1) and bw.margin[j] < 0.2
        assert (bw.rotor[j], bw.bound[j]) == (com.rotor[k], com.bound[k]) == (2, "lower")
    static = fz.analyse(SC.reference.build(), VP, 16.0)
    assert static.margins.margin[1000] > 1.0


def test_hover_dynamic_margin_equals_static():
    """A reference without attitude steps (hover) is its own bandwidth reference: the same margins as the
    static analysis at every sample. Flown in the ideal set-up (no delay, no noise), once the take-off has
    settled the flown wrench is the hover wrench (1e-3) and its margin, like the static one, unbounded (> 1e3)."""
    sc = apply_overrides(load_scenario("hover", PROFILE), delay=0.0, no_noise=True, duration=12.0)
    static = fz.analyse(sc.reference.build(), sc.vehicle, 12.0)
    for c in ("fc", "hc"):
        rep = ofz.analyse_flight_of(c, sc, fly(c, sc, "core"))
        np.testing.assert_allclose(rep.bandwidth.wrench, static.wrench, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(rep.bandwidth.margins.margin, static.margins.margin)
        np.testing.assert_array_equal(rep.bandwidth.margins.rotor, static.margins.rotor)
        assert rep.bandwidth.margin_min == static.margin_min
        late = rep.flown.t >= 9.0
        np.testing.assert_allclose(rep.flown.wrench[late], np.tile(fz.hover_wrench(sc.vehicle), (late.sum(), 1)),
                                   atol=1e-3)
        assert rep.flown.margins.margin[late].min() > 1e3 and np.all(np.isinf(static.margins.margin[static.t >= 9.0]))
        assert rep.saturations == () and rep.u_e == 0.0


def test_fc_model_is_the_damped_oscillator():
    """FC's attitude model of a yaw step: e(tau) = -D exp(-zeta w tau) (cos w_d tau + zeta / sqrt(1 - zeta^2)
    sin w_d tau), w = sqrt(K_att / J_z), 2 zeta w = K_omega / J_z, e'' from the same closed form."""
    model = fd.attitude_model("fc", VP, SC.fc)
    sched = EulerSchedule.steps_deg([0.0, 1.0], [[0, 0, 0], [0, 0, 20]])
    t = np.arange(0.0, 1.5, 0.01)
    delta, _, delta_dd = fd.filtered_attitude(model, sched, t)
    w, z, D = model.omega_n[2], model.zeta[2], math.radians(20.0)
    wd = w * math.sqrt(1 - z * z)
    tau = np.clip(t - 1.0, 0.0, None)
    e = -D * np.exp(-z * w * tau) * (np.cos(wd * tau) + z / math.sqrt(1 - z * z) * np.sin(wd * tau))
    after = t >= 1.0
    np.testing.assert_allclose(delta[after, 2] - D, e[after], atol=1e-10)
    # e'' = -w^2 e - 2 zeta w e' with e' = D w / sqrt(1 - z^2) exp(-z w tau) sin(w_d tau)
    e_d = D * w / math.sqrt(1 - z * z) * np.exp(-z * w * tau) * np.sin(wd * tau)
    np.testing.assert_allclose(delta_dd[after, 2], -w * w * e[after] - 2 * z * w * e_d[after], atol=1e-8)
    assert np.all(delta[~after] == 0.0) and np.all(delta_dd[:, :2] == 0.0)


@pytest.mark.parametrize("controller", ["fc", "hc"])
@pytest.mark.parametrize("step", [(3.0, 0.0, 0.0), (0.0, 0.0, 5.0)], ids=["roll 3 deg", "yaw 5 deg"])
def test_model_predicts_the_step_acceleration_of_a_flight(controller, step):
    """Small steps (nothing saturates), ideal set-up: the angular acceleration flown over the first interval
    after the step equals the bandwidth reference's omega' at the step, to 1 %."""
    sc = apply_overrides(load_scenario("hover", PROFILE), delay=0.0, no_noise=True, duration=8.5)
    ref = Reference(CircleWithTakeoff(0.0, 1.0, 10.0, 5.0), EulerSchedule.steps_deg([0.0, 8.0], [[0, 0, 0], step]))
    r = simulate(make_controller(controller, sc.vehicle, sc.gains(controller), 100.0), ref, vehicle=sc.vehicle,
                 wind=sc.wind, sensors=sc.sensors, timing=sc.timing, kpi=sc.kpi, x0=sc.initial.state())
    om = r.series["omega"]
    flown = (om[801] - om[800]) / 0.01
    model = fd.attitude_model(controller, sc.vehicle, sc.gains(controller))
    S = fd.bandwidth_reference(ref, model, np.array([7.99, 8.0]))
    ax = int(np.argmax(np.abs(step)))
    assert S[0, 28 + ax] == pytest.approx(0.0, abs=1e-9)
    assert flown[ax] == pytest.approx(S[1, 28 + ax], rel=0.01)
    assert not np.any(r.series["u"] != r.series["u_applied"])


def test_cli_dynamic_json_and_results(tmp_path):
    out = tmp_path / "d"
    r = subprocess.run([str(BIN), "feasibility", "--dynamic", "--scenario", "A", "--duration", "12", "--controller",
                        "fc", "--json", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["dynamic"] is True and list(data["controllers"]) == ["fc"]
    fc = data["controllers"]["fc"]
    assert fc["commanded"]["margin_min"] < 0.2 and fc["commanded"]["t_min"] == 10.0
    assert fc["commanded"]["segment"] == 2 and fc["commanded"]["bound"] in ("upper", "lower")
    assert 0.98 < fc["flown"]["margin_min"] < 1.0 + 1e-9 and "samples_infeasible" not in fc["flown"]
    sat = fc["saturation"]
    assert sat["u_e_Hz"] == pytest.approx(fc["kpis"]["u_e"], rel=1e-12) and sat["u_e_Hz"] > 0
    assert sat["u_e_from_runs_Hz"] == pytest.approx(sat["u_e_Hz"], rel=1e-12)
    assert json.loads((out / "feasibility-dynamic.json").read_text())["controllers"]["fc"]["saturation"] == sat
    rows = (out / "feasibility-dynamic-fc.csv").read_text().splitlines()
    assert rows[0].split(",") == ofz.DYNAMIC_CSV_COLUMNS and len(rows) == 1201
    assert (out / "feasibility-dynamic.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = subprocess.run([str(BIN), "feasibility", "--dynamic", "--scenario", "A", "--duration", "11", "--out",
                        str(tmp_path / "t")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "fc in scenario A" in r.stdout and "hc in scenario A" in r.stdout
    assert "u > u_max at" in r.stdout and "segment 2 (10-20 s, [-7, 0, 90] deg)" in r.stdout
    assert "segment 3" not in r.stdout  # it starts after the flight
    for bad in (["--dynamic", "--controller", "pid"], ["--controller", "fc"]):
        r = subprocess.run([str(BIN), "feasibility", *bad, "--out", str(tmp_path / "x")], capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 2 and "Traceback" not in r.stderr and "--controller" in r.stderr
