"""Calibrate the built-in ``paper`` profile against the paper's Table kpis (in-process core).

What is fixed, what is searched, and why (docs/reproduction.md explains the mechanisms):

Fixed by the paper: m = 3.5 kg, alpha = 25 deg, beta = 10 deg, spin rates in [0, 83.5] Hz,
areas A_l = 0.111 m^2, A_u = 0.885 m^2 and its drag law; c_f keeps hover at ||u|| = 4011 Hz^2.

Fixed by mechanism, not searched:

* ``rotor_azimuth_offset = 30 deg`` (x_B between two arms, PX4's Hexa-X). With rotor 1 on x_B
  the last set-point of A/B, [7, 7, 270] deg while circling, asks for more body lateral force
  than the rotors have in that direction (feasibility margin < 1); at 30 deg every segment
  keeps a margin >= 1.1 (checked for every candidate, ``tedhr_fmu.feasibility.analyse``).
* ``rotor1_spin = -1``: the drag torques then add to the yaw torque of the tilted thrusts
  instead of opposing it, which raises the yaw torque the rotors can give at hover
  (``python scripts/mechanisms.py yaw-floor``). Yaw authority is what the 45-90 deg yaw steps
  need: e_a is a 60 s mean dominated by the step transients.
* ``arm_length = 0.28 m`` (0.8 m tip to tip with 0.12 m propellers, the paper's diameter) and
  ``c_tau_ratio = 0.015 m`` (a typical 10-inch propeller: c_tau/c_f = C_P D / (2 pi C_T)).

Searched, inside the issue's bounds: the inertia (J_x = J_y in [0.03, 0.09] kg m^2, J_z in
[0.8, 2.2] J_x), the paper does not give it and it sets how fast the attitude steps can be
taken; the LQR weights of FC (q_p, q_v, q_att, q_omega; r_f = 0.05, r_tau = 1 fixed, only the
ratios matter); the HC gains (k_pp, k_pd, k_delta, k_q, k_att, k_rate).

Cost, against the paper's Table kpis and the issue's bands. For a KPI x with the paper's value p
and relative band r, ``band(x, p, r) = 10 d^2 + 0.1 ln(x / p)^2`` where d is how far ln x lies
outside [ln((1 - r) p), ln((1 + r) p)] (0 inside): meeting the band is what counts, the small
second term pulls towards the paper's value inside it. With n_div diverged flights among n:

    C_FC    = band(e_a[FC-ideal], 0.466, 0.25) + band(e_a[FC-A], 0.556, 0.25)
              + band(e_a[FC-A, omega_n x 1.1], 0.556, 0.25) + band(e_p[FC-A], 0.042, 0.3)
              + 0.1 ln(u_e[FC-A] / 2.052)^2 + 10 n_div(FC-ideal, FC-A, FC-A x 1.1) / n
    C_HC    = band(e_a[HC-A], 0.439, 0.5) + band(e_p[HC-A], 0.041, 0.3) + band(e_p[HC-B], 0.064, 0.3)
              + band(e_a[HC-A, delay x 1.25], 0.439, 0.5)
              + 10 d(u_e[HC-A], [0.05, 0.25])^2 + 0.1 ln(u_e[HC-A] / 0.118)^2
              + 10 n_div(HC-A, HC-B, HC-A delay x 1.25) / n
    C_ratio = 10 max(0, ln(3 u_e[HC-A] / u_e[FC-A]))^2        (FC-A's u_e at least 3x HC-A's)
    C       = C_FC + C_HC + C_ratio

means over the seeds (``--seeds``, default 1 2; FC-ideal has no noise and no wind: one flight).
Scenarios A and ideal are flown as the paper reads them, without any aerodynamic force (their
files set ``aerodynamic_force = false``); B keeps the paper's drag law.
"FC-A, omega_n x 1.1" is FC-A with the attitude loop 10 % faster: with the 12 ms delay FC's e_a
in A jumps from ~0.7 to ~2 deg within a few percent of omega_n (``python scripts/mechanisms.py
fc-edge --profile paper``: between 37.0 and 38.7 rad/s for J_z = 0.036 kg m^2), and a tuning on
that edge would not survive 500 noisy flights; the term keeps the optimum 10 % away from it.
"HC-A, delay x 1.25" is HC-A with a 15 ms feedback delay, HC's counterpart: a search without it
found gains (k_rate 43.8, inner-loop damping 0.72) that met two seeds at 12 ms but sat on HC's
delay edge, e_a 1.4-1.9 deg at 15 ms, and in the 500-run table 14 of 500 HC-A flights lost the
first 90 deg step (e_a up to 2.7 deg) and 2 hit the ground; the term keeps HC 25 % of delay away
from that edge.
A vehicle whose reference of scenario A has a segment with feasibility margin < 1.1 is
refused before any flight.

Search: for every inertia of a short grid (``INERTIA_GRID``), Nelder-Mead in the logarithms of
the FC weights on C_FC (FC does not depend on the HC gains), then Nelder-Mead in the
logarithms of the HC gains on C_HC + C_ratio (with that FC's u_e). Each stage stops as soon
as its targets hold (``targets_fc``: the FC targets and FC-A u_e >= 0.3 Hz, so that the ratio
target leaves HC-A room; ``targets_hc``) or after ``--maxfev`` evaluations. The
inertia with the smallest C wins. A 60 s flight takes a few tens of ms in process (compiled); the
default search took 81 s on this 2-core machine (`time python scripts/calibrate_paper.py`).

Usage::

    python scripts/calibrate_paper.py                    # search, print the table, write nothing
    python scripts/calibrate_paper.py --write cal.toml   # ... and write the result as a profile file
    python scripts/calibrate_paper.py --check cal.toml   # evaluate it; adopting it as the default means
                                                         # copying its values into the parameter classes'
                                                         # defaults (src/tedhr_fmu/params.py), which are
                                                         # the default profile ``paper``
    python scripts/calibrate_paper.py --check paper      # evaluate a profile (no search)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

ROOT = Path(__file__).resolve().parents[1]

from tedhr_fmu.orchestrator.scenarios import load_scenario  # noqa: E402
from tedhr_fmu.controllers import make_controller  # noqa: E402
from tedhr_fmu.feasibility import analyse  # noqa: E402
from tedhr_fmu.loop import simulate  # noqa: E402
from tedhr_fmu.params import FCGains, HCGains, ParameterError, VehicleParams  # noqa: E402
from tedhr_fmu.profiles import Profile  # noqa: E402

PAPER = {"fc-ideal": {"e_a": 0.466, "u_e": 0.722}, "fc-A": {"e_p": 0.042, "e_a": 0.556, "u_e": 2.052},
         "hc-A": {"e_p": 0.041, "e_a": 0.439, "u_e": 0.118}, "hc-B": {"e_p": 0.064}}
"""The paper's Table kpis entries the cost uses."""

FIXED_VEHICLE = {"rotor_azimuth_offset": math.radians(30.0), "rotor1_spin": -1, "arm_length": 0.28,
                 "c_tau_ratio": 0.015}
"""Vehicle parameters fixed by mechanism (module docstring)."""

INERTIA_GRID = ((0.03, 0.036), (0.03, 0.045), (0.04, 0.05), (0.05, 0.06))
"""(J_x = J_y, J_z) [kg m^2], J_z/J_x from 1.2 to 1.5. FC-ideal's e_a is torque-limited, not
gain-limited (flat in omega_n: ``mechanisms.py fc-edge``), and scales with sqrt(J_z): below
J_z ~ 0.03 it falls under its band whatever the gains; HC-A's e_a grows with J_z
(docs/reproduction.md)."""

FC_KEYS = ("q_p", "q_v", "omega_n", "zeta_excess")
FC_START = {"q_p": 41.6758, "q_v": 6.4045, "omega_n": 33.66, "zeta_excess": 0.873 - 0.7072}
HC_KEYS = ("k_pp", "k_pd", "k_delta", "k_q", "k_att", "k_rate")
HC_START = {"k_pp": 53.9298, "k_pd": 48.3889, "k_delta": 12.3393, "k_q": 31.3833, "k_att": 941.6478,
            "k_rate": 53.7713}
"""Starting points: the previous calibration (with the drag of the vehicle's own motion in A), which
itself started from the issue's probe position weights with a yaw loop at omega_n = 35 rad/s,
zeta = 0.9, and an HC inner loop near critical damping (k_rate^2 ~ 2 k_att) with k_q fast enough
for the steps (HC's gains are per unit of J already)."""


def fc_gains(vehicle: VehicleParams, q_p: float, q_v: float, omega_n: float, zeta_excess: float) -> FCGains:
    """FC weights from the yaw loop's natural frequency and damping (r_tau = 1, r_f = 0.05).

    For J theta'' = tau the LQR gains are K_att = sqrt(q_att / r_tau) and
    K_omega = sqrt((q_omega + 2 J K_att r_tau) / r_tau), and the closed loop
    J theta'' + K_omega theta' + K_att theta = 0 has omega_n^2 = K_att / J, 2 zeta omega_n = K_omega / J.
    So q_att = (J omega_n^2)^2 and q_omega = (2 zeta omega_n J)^2 - 2 J^2 omega_n^2, positive for
    zeta > 1/sqrt(2) (an LQR never gives less): zeta = 0.7072 + zeta_excess. J is J_z: the yaw steps
    dominate e_a; roll and pitch get omega_n sqrt(J_z / J_x) with the same weights."""
    j = vehicle.J[2, 2]
    zeta = 0.7072 + zeta_excess
    return FCGains(q_p=q_p, q_v=q_v, q_att=(j * omega_n ** 2) ** 2,
                   q_omega=(2.0 * zeta * omega_n * j) ** 2 - 2.0 * j * j * omega_n ** 2)


def fc_loop(vehicle: VehicleParams, gains: FCGains) -> dict:
    """The inverse of :func:`fc_gains` (r_tau = 1): q_p, q_v, omega_n and zeta_excess of an FC's weights."""
    j = vehicle.J[2, 2]
    k_att = math.sqrt(gains.q_att / gains.r_tau)
    k_omega = math.sqrt((gains.q_omega + 2.0 * j * k_att * gains.r_tau) / gains.r_tau)
    omega_n = math.sqrt(k_att / j)
    return {"q_p": gains.q_p, "q_v": gains.q_v, "omega_n": omega_n,
            "zeta_excess": k_omega / (2.0 * omega_n * j) - 0.7072}


def fc_kpis(vehicle: VehicleParams, values: dict, seeds) -> dict:
    """FC-ideal, FC-A and FC-A with omega_n x 1.1 ("fc-A+10%") for the FC of ``values``."""
    k = kpis(("fc-ideal", "fc-A"), Candidate(vehicle, fc_gains(vehicle, **values), HCGains()), seeds)
    faster = fc_gains(vehicle, **{**values, "omega_n": 1.1 * values["omega_n"]})
    k["fc-A+10%"] = kpis(("fc-A",), Candidate(vehicle, faster, HCGains()), seeds)["fc-A"]
    return k


def hc_kpis(cand: Candidate, seeds) -> dict:
    """HC-A, HC-B and HC-A with the feedback delay x 1.25 ("hc-A+25%", 15 ms) for the HC of ``cand``."""
    k = kpis(("hc-A", "hc-B"), cand, seeds)
    k["hc-A+25%"] = kpis(("hc-A",), cand, seeds, delay_scale=1.25)["hc-A"]
    return k


MARGIN_MIN = 1.1


def within(x: float, target: float, rel: float) -> bool:
    return math.isfinite(x) and abs(x - target) <= rel * target


FC_U_E_MIN = 0.3
"""FC-A's u_e must reach 3x HC-A's, and HC-A's must lie in [0.05, 0.25] Hz: the FC stage asks for
0.3 Hz, which leaves HC-A room up to 0.1 Hz."""


def targets_fc(k: dict) -> bool:
    """FC-ideal and FC-A e_a within 25 % of the paper's (FC-A also with omega_n x 1.1), FC-A e_p
    within 30 %, FC-A u_e >= FC_U_E_MIN, no divergence."""
    return (all(k[n]["n_div"] == 0 for n in ("fc-ideal", "fc-A", "fc-A+10%"))
            and within(k["fc-ideal"]["e_a"], 0.466, 0.25) and within(k["fc-A"]["e_a"], 0.556, 0.25)
            and within(k["fc-A"]["e_p"], 0.042, 0.3)
            and within(k["fc-A+10%"]["e_a"], 0.556, 0.25) and k["fc-A"]["u_e"] >= FC_U_E_MIN)


def targets_hc(k: dict, u_e_fc_a: float) -> bool:
    """HC-A e_a within 50 %, HC-A and HC-B e_p within 30 %, HC-A u_e in [0.05, 0.25] Hz and <= FC-A's / 3."""
    u = k["hc-A"]["u_e"]
    return (k["hc-A"]["n_div"] == 0 and k["hc-B"]["n_div"] == 0 and within(k["hc-A"]["e_a"], 0.439, 0.5)
            and k["hc-A+25%"]["n_div"] == 0 and within(k["hc-A+25%"]["e_a"], 0.439, 0.5)
            and within(k["hc-A"]["e_p"], 0.041, 0.3)
            and within(k["hc-B"]["e_p"], 0.064, 0.3) and 0.05 <= u <= 0.25 and u_e_fc_a >= 3 * u)


def issue_targets(k: dict) -> list[tuple[str, bool, str]]:
    """The issue's targets for the ``paper`` profile: (target, met, measured)."""
    fi, fa, ha, hb = k["fc-ideal"], k["fc-A"], k["hc-A"], k["hc-B"]
    return [
        ("FC-ideal e_a within 25 % of 0.466 deg", within(fi["e_a"], 0.466, 0.25), f"{fi['e_a']:.3f}"),
        ("FC-A e_a within 25 % of 0.556 deg", within(fa["e_a"], 0.556, 0.25), f"{fa['e_a']:.3f}"),
        ("HC-A e_a within 50 % of 0.439 deg", within(ha["e_a"], 0.439, 0.5), f"{ha['e_a']:.3f}"),
        ("FC-A e_p within 30 % of 0.042 m", within(fa["e_p"], 0.042, 0.3), f"{fa['e_p']:.4f}"),
        ("HC-A e_p within 30 % of 0.041 m", within(ha["e_p"], 0.041, 0.3), f"{ha['e_p']:.4f}"),
        ("HC-B e_p within 30 % of 0.064 m", within(hb["e_p"], 0.064, 0.3), f"{hb['e_p']:.4f}"),
        ("HC-A u_e in [0.05, 0.25] Hz", 0.05 <= ha["u_e"] <= 0.25, f"{ha['u_e']:.4f}"),
        ("FC-A u_e >= 3 x HC-A u_e", fa["u_e"] >= 3 * ha["u_e"], f"{fa['u_e']:.4f} = {fa['u_e'] / ha['u_e']:.2f} x"),
        ("no divergence in ideal or A", fi["n_div"] + fa["n_div"] + ha["n_div"] == 0,
         f"{fi['n_div'] + fa['n_div'] + ha['n_div']}/{fi['n'] + fa['n'] + ha['n']}"),
    ]


# --------------------------------------------------------------------------- flights
@dataclass(frozen=True)
class Candidate:
    vehicle: VehicleParams
    fc: FCGains
    hc: HCGains


def fly(controller: str, scenario: str, vehicle: VehicleParams, gains, seed: int, delay_scale: float = 1.0):
    # the candidate as a profile under the scenario file, so that the file's own keys still win (A and
    # ideal switch the aerodynamic force off, the paper's reading)
    sc = load_scenario(scenario, Profile("candidate", vehicle=vehicle.to_dict())).with_seed(seed)
    if delay_scale != 1.0:
        sc = replace(sc, timing=sc.timing.replace(delay=delay_scale * sc.timing.delay))
    ctrl = make_controller(controller, sc.vehicle, gains, rate=sc.timing.rate)
    return simulate(ctrl, sc.reference.build(), vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors,
                    timing=sc.timing, kpi=sc.kpi, x0=sc.initial.state(), record=False).kpis


def kpis(configs: tuple[str, ...], cand: Candidate, seeds: tuple[int, ...], delay_scale: float = 1.0) -> dict:
    """Per configuration: mean e_p, e_a, u_e over the flights that did not diverge, and n_div, n
    (``delay_scale``: the scenario's feedback delay times this)."""
    out = {}
    for name in configs:
        ctrl, scen = name.split("-", 1)
        gains = cand.fc if ctrl == "fc" else cand.hc
        runs = [fly(ctrl, scen, cand.vehicle, gains, s, delay_scale) for s in (seeds[:1] if scen == "ideal" else seeds)]
        ok = [r for r in runs if not r.diverged]
        mean = {a: float(np.mean([getattr(r, a) for r in ok])) if ok else math.nan for a in ("e_p", "e_a", "u_n", "u_e")}
        out[name] = {**mean, "n_div": len(runs) - len(ok), "n": len(runs),
                     "diverged_at": [r.diverged_at for r in runs if r.diverged]}
    return out


def _ln(x: float) -> float:
    """ln x, or ln(1e-6) for a missing or non-positive value (a flight that diverged everywhere)."""
    return math.log(x) if math.isfinite(x) and x > 0 else math.log(1e-6)


def outside(x: float, lo: float, hi: float) -> float:
    """How far ln x lies outside [ln lo, ln hi] (0 inside)."""
    v = _ln(x)
    return max(0.0, math.log(lo) - v, v - math.log(hi))


def band(x: float, p: float, r: float) -> float:
    """10 d^2 + 0.1 ln(x / p)^2, d = outside(x, (1 - r) p, (1 + r) p)."""
    return 10.0 * outside(x, (1 - r) * p, (1 + r) * p) ** 2 + 0.1 * (_ln(x) - math.log(p)) ** 2


def cost_fc(k: dict) -> float:
    """C_FC of the module docstring (``fc-A+10%``: FC-A with omega_n x 1.1)."""
    names = ("fc-ideal", "fc-A", "fc-A+10%")
    n = sum(k[m]["n"] for m in names)
    return (band(k["fc-ideal"]["e_a"], 0.466, 0.25) + band(k["fc-A"]["e_a"], 0.556, 0.25)
            + band(k["fc-A+10%"]["e_a"], 0.556, 0.25) + band(k["fc-A"]["e_p"], 0.042, 0.3) + 0.1 * (_ln(k["fc-A"]["u_e"]) - math.log(2.052)) ** 2
            + 10.0 * sum(k[m]["n_div"] for m in names) / n)


def cost_hc(k: dict, u_e_fc_a: float) -> float:
    """C_HC + C_ratio of the module docstring."""
    n = k["hc-A"]["n"] + k["hc-B"]["n"]
    u = k["hc-A"]["u_e"]
    ratio = 10.0 * max(0.0, math.log(3.0) + _ln(u) - _ln(u_e_fc_a)) ** 2
    n += k["hc-A+25%"]["n"]
    return (band(k["hc-A"]["e_a"], 0.439, 0.5) + band(k["hc-A"]["e_p"], 0.041, 0.3)
            + band(k["hc-A+25%"]["e_a"], 0.439, 0.5) + band(k["hc-B"]["e_p"], 0.064, 0.3)
            + 10.0 * outside(u, 0.05, 0.25) ** 2 + 0.1 * (_ln(u) - math.log(0.118)) ** 2 + ratio
            + 10.0 * (k["hc-A"]["n_div"] + k["hc-B"]["n_div"] + k["hc-A+25%"]["n_div"]) / n)


def feasibility_margins(vehicle: VehicleParams) -> list[float]:
    """Minimum margin of every attitude segment of scenario A's reference for this vehicle."""
    sc = load_scenario("A")
    rep = analyse(sc.reference.build(), vehicle, sc.timing.duration, sc.timing.rate)
    return [s.margin_min for s in rep.segments]


# --------------------------------------------------------------------------- search
class _Done(Exception):
    """A stage's targets hold: stop its search here."""


def _search(evaluate, keys: tuple[str, ...], start: dict, maxfev: int):
    """Nelder-Mead over the logarithms of ``keys`` from ``start``; ``evaluate(values) -> (cost, kpis, met)``.
    Returns (values, kpis, cost, evaluations) of the first point that meets the targets, else of the cheapest."""
    best: dict = {"c": math.inf, "n": 0}

    def f(x: np.ndarray) -> float:
        values = dict(zip(keys, (float(v) for v in np.exp(x))))
        best["n"] += 1
        try:
            c, k, met = evaluate(values)
        except ParameterError:  # a gain outside params.BOUNDS: not a candidate the suite would accept
            return math.inf
        if met or c < best["c"]:
            best.update(c=c, values=values, k=k)
        if met:
            raise _Done
        return c

    try:
        minimize(f, np.log([start[n] for n in keys]), method="Nelder-Mead",
                 options={"maxfev": maxfev, "xatol": 0.02, "fatol": 1e-3})
    except _Done:
        pass
    if "values" not in best:  # every candidate outside params.BOUNDS (e.g. q_att scaled up with J_z)
        return None
    return best["values"], best["k"], best["c"], best["n"]


def search_fc(vehicle: VehicleParams, seeds, maxfev: int, log):
    def evaluate(values):
        gains = fc_gains(vehicle, **values)
        k = fc_kpis(vehicle, values, seeds)
        c = cost_fc(k)
        log({"stage": "fc", "J": list(np.diag(vehicle.J)), "search": values, "gains": gains.to_dict(), "kpis": k,
             "cost": c})
        return c, k, targets_fc(k)

    found = _search(evaluate, FC_KEYS, FC_START, maxfev)
    if found is None:
        return None
    values, k, c, n = found
    return fc_gains(vehicle, **values), k, c, n, values


def search_hc(vehicle: VehicleParams, u_e_fc_a: float, seeds, maxfev: int, log):
    def evaluate(values):
        k = hc_kpis(Candidate(vehicle, FCGains(), HCGains(**values)), seeds)
        c = cost_hc(k, u_e_fc_a)
        log({"stage": "hc", "J": list(np.diag(vehicle.J)), "gains": values, "kpis": k, "cost": c})
        return c, k, targets_hc(k, u_e_fc_a)

    found = _search(evaluate, HC_KEYS, HC_START, maxfev)
    if found is None:
        return None
    values, k, c, n = found
    return HCGains(**values), k, c, n


def calibrate(seeds: tuple[int, ...], maxfev: int, log, grid=INERTIA_GRID) -> dict:
    """The search of the module docstring; returns the winner and every inertia's result."""
    results = []
    for jx, jz in grid:
        vehicle = VehicleParams(inertia=(jx, jx, jz), **FIXED_VEHICLE)
        margins = feasibility_margins(vehicle)
        if min(margins) < MARGIN_MIN:
            print(f"J = ({jx}, {jx}, {jz}): segment margins {np.round(margins, 3).tolist()} < {MARGIN_MIN}: refused")
            continue
        t0 = time.time()
        fc_found = search_fc(vehicle, seeds, maxfev, log)
        hc_found = fc_found and search_hc(vehicle, fc_found[1]["fc-A"]["u_e"], seeds, maxfev, log)
        if not hc_found:
            print(f"J = ({jx}, {jx}, {jz}): every {'FC' if not fc_found else 'HC'} candidate of the search is "
                  "outside params.BOUNDS: refused")
            continue
        fc, kf, cf, nf, fc_search = fc_found
        hc, kh, ch, nh = hc_found
        r = {"J": (jx, jx, jz), "vehicle": vehicle, "fc": fc, "fc_search": fc_search, "hc": hc, "kpis": {**kf, **kh},
             "cost": cf + ch, "margins": margins, "evaluations": nf + nh}
        print(f"J = ({jx}, {jx}, {jz}): C = {cf + ch:.3f} (C_FC {cf:.3f} after {nf}, C_HC {ch:.3f} after {nh} "
              f"evaluations, {time.time() - t0:.0f} s)")
        print(table(r["kpis"]))
        results.append(r)
    if not results:
        raise SystemExit("no inertia of the grid gives a feasible reference")
    return {"best": min(results, key=lambda r: r["cost"]), "all": results}


# --------------------------------------------------------------------------- output
def table(k: dict) -> str:
    rows = []
    for name in ("fc-ideal", "fc-A", "fc-A+10%", "hc-A", "hc-A+25%", "hc-B"):
        if name not in k:
            continue
        v = k[name]
        paper = PAPER.get(name.replace("+10%", "").replace("+25%", ""), {})
        cells = []
        for a in ("e_p", "e_a", "u_e"):
            p = paper.get(a)
            cells.append(f"{a} {v[a]:.4g}" + (f" (paper {p})" if p is not None else ""))
        rows.append(f"  {name:9s} " + ", ".join(cells) + f", diverged {v['n_div']}/{v['n']}")
    return "\n".join(rows)


def profile_toml(vehicle: VehicleParams, fc: FCGains, hc: HCGains, command: str) -> str:
    """A calibrated profile file: every value written out (as the legacy-design profile)."""
    v = vehicle
    J = [float(x) for x in np.diag(v.J)]
    lines = [
        "# The vehicle and gains calibrated against the paper's Table kpis by",
        f"#     {command}",
        "# (scripts/calibrate_paper.py: cost function, fixed and searched values and why; results and",
        "# mechanisms in docs/reproduction.md). The paper fixes m = 3.5 kg, alpha = 25 deg, beta = 10 deg,",
        "# 83.5 Hz and a diameter of about 0.8 m; layout, spins, l and c_tau/c_f are set by mechanism,",
        "# J and the gains are searched inside the bounds of the issue.",
        'description = "calibrated to the paper\'s table: Hexa-X layout, drag torque with the tilt\'s yaw torque, '
        f'J = diag({J[0]:.4g}, {J[1]:.4g}, {J[2]:.4g}), l = {v.arm_length:g} m, c_tau/c_f = {v.c_tau_ratio:g} m; its FC/HC gains"',
        "",
        "[vehicle]",
        f"mass = {v.mass!r}",
        f"tilt_alpha = {v.tilt_alpha!r}  # 25 deg",
        f"tilt_beta = {v.tilt_beta!r}  # 10 deg",
        f"arm_length = {v.arm_length!r}",
        f"inertia = [{J[0]!r}, {J[1]!r}, {J[2]!r}]  # J_x, J_y, J_z [kg m^2]",
        f"c_f = {v.c_f!r}",
        f"c_tau_ratio = {v.c_tau_ratio!r}",
        f"rotor_azimuth_offset = {v.rotor_azimuth_offset!r}  # 30 deg: x_B between two arms (Hexa-X)",
        f"rotor1_spin = {v.rotor1_spin!r}  # drag torques along the tilted thrusts' yaw torque",
        f"spin_min = {v.spin_min!r}",
        f"spin_max = {v.spin_max!r}",
        f"area_lateral = {v.area_lateral!r}",
        f"area_upper = {v.area_upper!r}",
        f'drag_law = "{v.drag_law}"',
        f"drag_coefficient = {v.drag_coefficient!r}",
        f"gravity = {v.gravity!r}",
        "",
        "[fc]",
        *[f"{n} = {round(float(getattr(fc, n)), 4)!r}" for n in ("q_p", "q_v", "q_att", "q_omega", "r_f", "r_tau")],
        "",
        "[hc]",
        *[f"{n} = {round(float(getattr(hc, n)), 4)!r}" for n in (*HC_KEYS, "f_min_ratio")],
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="seeds per candidate (default 1 2)")
    p.add_argument("--maxfev", type=int, default=300, help="evaluations per Nelder-Mead stage (default 300)")
    p.add_argument("--write", type=Path, metavar="FILE",
                   help="write the calibrated vehicle and gains as a profile file (to adopt them as the default, "
                        "set them as the defaults of VehicleParams, FCGains and HCGains in src/tedhr_fmu/params.py)")
    p.add_argument("--check", metavar="PROFILE", help="only evaluate this profile (name or file)")
    p.add_argument("--log", type=Path, help="append every evaluation as a JSON line to this file")
    p.add_argument("--inertia", type=float, nargs=2, action="append", metavar=("J_X", "J_Z"),
                   help="search only these inertias (repeatable; default: INERTIA_GRID)")
    args = p.parse_args(argv)
    seeds = tuple(args.seeds)
    sink = args.log.open("a") if args.log else None

    def log(entry: dict) -> None:
        if sink:
            sink.write(json.dumps(entry, default=float) + "\n")
            sink.flush()

    if args.check:
        from tedhr_fmu.profiles import ProfileError, load_profile
        try:
            prof = load_profile(args.check)
        except ProfileError as exc:
            raise SystemExit(f"error: {exc}") from None
        cand = Candidate(prof.vehicle_params(), prof.fc_gains(), prof.hc_gains())
        loop = fc_loop(cand.vehicle, cand.fc)
        print(f"FC yaw loop: omega_n {loop['omega_n']:.3f} rad/s, zeta {loop['zeta_excess'] + 0.7072:.3f}")
        k = {**fc_kpis(cand.vehicle, loop, seeds), **hc_kpis(cand, seeds)}
        print(f"profile {args.check}, seeds {list(seeds)}: C = {cost_fc(k) + cost_hc(k, k['fc-A']['u_e']):.3f}")
        print(table(k))
        margins = feasibility_margins(cand.vehicle)
        print("  feasibility margins per segment of A:", np.round(margins, 3).tolist())
        for name, met, value in issue_targets(k) + [("every segment of A: margin >= 1.1", min(margins) >= MARGIN_MIN,
                                                     f"{min(margins):.3f}")]:
            print(f"  {'met   ' if met else 'MISSED'} {name}: {value}")
        return 0
    grid = tuple(tuple(j) for j in args.inertia) if args.inertia else INERTIA_GRID
    for jx, jz in grid:  # the issue's bounds
        if not (0.03 <= jx <= 0.09 and 0.8 * jx <= jz <= 2.2 * jx):
            raise SystemExit(f"error: inertia ({jx}, {jz}) is outside J_x in [0.03, 0.09], J_z in [0.8, 2.2] J_x")
    out = calibrate(seeds, args.maxfev, log, grid)
    b = out["best"]
    print(f"best: J = {b['J']}, C = {b['cost']:.3f}; margins {np.round(b['margins'], 3).tolist()}")
    print(table(b["kpis"]))
    print("FC:", {n: round(v, 4) for n, v in b["fc_search"].items()}, "->",
          {n: round(getattr(b["fc"], n), 4) for n in ("q_p", "q_v", "q_att", "q_omega")})
    print("HC:", {n: round(getattr(b["hc"], n), 4) for n in HC_KEYS})
    if args.write:
        given = list(argv if argv is not None else sys.argv[1:])
        if "--log" in given:  # where the evaluations went is no part of the result
            i = given.index("--log")
            del given[i:i + 2]
        cmd = "python scripts/calibrate_paper.py " + " ".join(given)
        path = args.write
        path.write_text(profile_toml(b["vehicle"], b["fc"], b["hc"], cmd.strip()))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
