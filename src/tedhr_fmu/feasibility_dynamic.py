"""Wrench feasibility along a flight, not only at rest (issue 22): the flown, commanded and step-filtered wrenches.

:mod:`tedhr_fmu.feasibility` checks the reference's own wrench (eq:diff_input), whose attitude is
piecewise linear: a step has no rate and no acceleration there, so it asks no torque. Along a flight
three wrenches are checked against ``{G u : u_min <= u <= u_max}`` with the same margin lambda*
about hover (:func:`~tedhr_fmu.feasibility.margins`, or its linear programme):

- **flown**: the wrench the recorded motion needed over each control interval [t_k, t_k+1), over
  which u_k is held, by forward differences of the recorded v and omega, at the interval's mid
  attitude and rate, less the recorded aerodynamic force (eq:dyn_trasl and eq:dyn_rot solved for
  the control wrench)::

      f = R(q_mid)^T (m (v_k+1 - v_k) / h + m g e3 - f_aero,mid),
      tau = J (omega_k+1 - omega_k) / h + omega_mid x J omega_mid

  It is what the saturated rotors gave (G u_applied, to the differences' error), so its margin is
  about 1 where a rotor saturates and never much below;
- **commanded**: ``G u_k``, the controller's unsaturated command: margin < 1 exactly where some
  u_i is outside the box, and its value says how much more than the rotors have it asked;
- **bandwidth**: the reference with each attitude step (and rate change) passed through the
  controller's closed-loop attitude dynamics (:class:`AttitudeModel`), the needed wrench of
  eq:diff_input on it, with ``omega = W(delta) delta'``, ``omega' = W' delta' + W delta''``: the
  torque ``J omega' + omega x J omega`` a step demands at the controller's bandwidth, from the
  gains alone (no flight).

Where u_e comes from: the maximal runs of control instants where a rotor's command exceeds u_max
(:class:`Saturation`), and each run's share of u_e (the sample's excess
``sqrt(max_i u_i) - spin_max`` counted for the rotor that has the maximum; the shares add up to u_e).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .feasibility import (LOWER, UPPER, FeasibilityReport, margin_function, needed_wrench, segment_index,
                          segment_minima)
from .geometry import allocation
from .params import FCGains, HCGains, VehicleParams
from .references import REF_WORK, Reference, compose_into
from .rotations import quat_to_rotm


# --- the wrench of the flown motion --------------------------------------------------------------------

def flown_wrench(vehicle: VehicleParams, series: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(t_k, W_k) for every control interval [t_k, t_k+1) of a recorded flight (its last instant has
    none): the body wrench [force; moment] the motion needed of the rotors over it (module doc)."""
    t = np.asarray(series["t"], dtype=float)
    if len(t) < 2:
        raise ValueError("a flight of fewer than two control instants has no interval to difference")
    h = np.diff(t)[:, None]
    v, om, q = (np.asarray(series[k], dtype=float) for k in ("v", "omega", "q"))
    q1 = q[1:] * np.where(np.sum(q[:-1] * q[1:], axis=1) < 0.0, -1.0, 1.0)[:, None]
    q_mid = q[:-1] + q1
    q_mid /= np.linalg.norm(q_mid, axis=1, keepdims=True)
    R = np.array([quat_to_rotm(x) for x in q_mid])
    f_aero = np.asarray(series.get("f_aero", np.zeros_like(v)), dtype=float)
    world = vehicle.mass * (np.diff(v, axis=0) / h + np.array([0.0, 0.0, vehicle.gravity])) \
        - 0.5 * (f_aero[:-1] + f_aero[1:])
    force = np.einsum("nji,nj->ni", R, world)
    w_mid = 0.5 * (om[:-1] + om[1:])
    J = vehicle.J
    moment = (np.diff(om, axis=0) / h) @ J.T + np.cross(w_mid, w_mid @ J.T)
    return t[:-1], np.hstack([force, moment])


def commanded_wrench(vehicle: VehicleParams, u: np.ndarray) -> np.ndarray:
    """G u_k: the wrench the controller's unsaturated command asks (eq:control_force_moment)."""
    return np.atleast_2d(np.asarray(u, dtype=float)) @ allocation(vehicle).G.T


# --- the closed-loop attitude dynamics of a controller -------------------------------------------------

@dataclass(frozen=True)
class AttitudeModel:
    """The attitude error ``e = delta - delta_r`` of a controller, linearised about level flight
    (W(delta) = I, small angles): ``z' = A z + B delta_r'`` with ``e = C z``, ``e' = Cd z``; at a
    schedule boundary ``z += P (jump of delta_r) + Q (jump of delta_r')`` (angle jumps wrapped to
    (-pi, pi], the controllers' shortest way). Per axis (roll, pitch, yaw): the natural frequency
    and damping of the inner loop, and for HC the rate at which q_d turns to q_r."""

    controller: str
    A: np.ndarray
    B: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    C: np.ndarray
    Cd: np.ndarray
    omega_n: tuple[float, float, float]
    zeta: tuple[float, float, float]
    q_d_rate: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        out = {"controller": self.controller, "omega_n_rad_s": list(self.omega_n), "zeta": list(self.zeta)}
        if self.q_d_rate:
            out["q_d_rate_1_s"] = list(self.q_d_rate)
        return out

    @property
    def label(self) -> str:
        s = (f"omega_n {'/'.join(f'{x:.1f}' for x in self.omega_n)} rad/s, zeta "
             f"{'/'.join(f'{x:.2f}' for x in self.zeta)}")
        if self.q_d_rate:
            s += f", q_d -> q_r at {'/'.join(f'{x:.1f}' for x in self.q_d_rate)} 1/s"
        return s


def fc_attitude_model(vehicle: VehicleParams, gains: FCGains) -> AttitudeModel:
    """FC: mu_2 = J omega_r' - K_att e - K_omega e' and ``J omega' = mu_2`` (the inversion cancels
    omega x J omega), so ``e'' = -J^-1 (K_att e + K_omega e')``, z = [e, e'], with the attitude
    blocks of the LQR gain K_f (:func:`~tedhr_fmu.controllers.fc.lqr_gain`); the ramps are fed
    forward (no input). Per axis omega_n^2 = K_att,ii / J_ii, 2 zeta omega_n = K_omega,ii / J_ii."""
    from .controllers.fc import lqr_gain
    K = lqr_gain(vehicle, gains)
    Ka, Kw = K[3:6, 6:9], K[3:6, 9:12]
    J = np.asarray(vehicle.J, dtype=float)
    Ji = np.linalg.inv(J)
    Z, I = np.zeros((3, 3)), np.eye(3)
    A = np.block([[Z, I], [-Ji @ Ka, -Ji @ Kw]])
    wn = np.sqrt(np.diag(Ka) / np.diag(J))
    zeta = np.diag(Kw) / np.diag(J) / (2.0 * wn)
    return AttitudeModel("fc", A, np.zeros((6, 3)), np.vstack([-I, Z]), np.vstack([Z, -I]), np.hstack([I, Z]),
                         np.hstack([Z, I]), tuple(map(float, wn)), tuple(map(float, zeta)))


def hc_attitude_model(vehicle: VehicleParams, gains: HCGains) -> AttitudeModel:
    """HC and HC+: q_d turns towards q_r, ``e_d' = -a e_d - (1 - ff) delta_r'`` (e_d = delta_d - delta_r),
    about d* (yaw) at a = k_q / 2 (eq:HC:omega_d_dot_f, -k_q eps' with eps' ~ e_d / 2; the true rate
    k_q sin(e_d / 2) is lower by up to 11 % at a 90 deg step) and across it (roll, pitch) at the
    initial rate of the force-mismatch term of eq:HC:nu, a = k_pd / m + k_delta; HC+ feeds the yaw
    rate forward (ff = 1 on yaw). The inner loop ``e'' = -(k_att / 2)(e - e_d) - k_rate (e' - e_d')``
    (eps ~ angle / 2): omega_n^2 = k_att / 2, 2 zeta omega_n = k_rate. z = [e_d, e, e']."""
    a = np.array([gains.k_pd / vehicle.mass + gains.k_delta] * 2 + [gains.k_q / 2.0])
    ff = np.diag([0.0, 0.0, 1.0 if gains.rate_feedforward else 0.0])
    Z, I = np.zeros((3, 3)), np.eye(3)
    ka, kr = gains.k_att / 2.0, gains.k_rate
    Da = np.diag(a)
    A = np.block([[-Da, Z, Z], [Z, Z, I], [ka * I - kr * Da, -ka * I, -kr * I]])
    B = np.vstack([-(I - ff), Z, -kr * (I - ff)])
    wn = math.sqrt(ka)
    return AttitudeModel("hcplus" if gains.rate_feedforward else "hc", A, B, np.vstack([-I, -I, Z]),
                         np.vstack([Z, Z, -I]), np.hstack([Z, I, Z]), np.hstack([Z, Z, I]), (wn,) * 3,
                         (kr / (2.0 * wn),) * 3, tuple(map(float, a)))


def attitude_model(controller: str, vehicle: VehicleParams, gains: FCGains | HCGains) -> AttitudeModel:
    """The :class:`AttitudeModel` of 'fc', 'hc' or 'hcplus' with its gains."""
    if controller == "fc":
        return fc_attitude_model(vehicle, gains)
    if controller in ("hc", "hcplus"):
        return hc_attitude_model(vehicle, gains.replace(rate_feedforward=(controller == "hcplus")))
    raise ValueError(f"unknown controller {controller!r}; choose fc, hc or hcplus")


def _wrap(x: np.ndarray) -> np.ndarray:
    return (np.asarray(x) + math.pi) % (2.0 * math.pi) - math.pi


def schedule_jumps(attitude) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(t_i, jump of delta_r (wrapped), jump of delta_r') at each boundary of a piecewise-linear Euler
    schedule (``times``, ``angles``, ``rates``; its first segment held, at zero rate, before it)."""
    times = [float(x) for x in attitude.times]
    ang, rate = np.asarray(attitude.angles, dtype=float), np.asarray(attitude.rates, dtype=float)
    out = []
    for i, ti in enumerate(times):
        before = (ang[0], np.zeros(3)) if i == 0 else (ang[i - 1] + rate[i - 1] * (ti - times[i - 1]), rate[i - 1])
        out.append((ti, _wrap(ang[i] - before[0]), rate[i] - before[1]))
    return out


def filtered_attitude(model: AttitudeModel, attitude, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(delta, delta', delta'') (n, 3) at the increasing instants ``t`` >= 0: the schedule through the
    model, exactly (the matrix exponential of [z, delta_r'] between instants and boundaries), from
    zero error at t = 0 (a boundary at t <= 0 is where the flight starts, on the reference)."""
    from scipy.linalg import expm
    n = model.A.shape[0]
    Aa = np.zeros((n + 3, n + 3))
    Aa[:n, :n], Aa[:n, n:] = model.A, model.B
    cache: dict[float, np.ndarray] = {}

    def go(Z, tau):
        if tau <= 0.0:
            return Z
        key = round(tau, 12)
        if key not in cache:
            cache[key] = expm(Aa * tau)
        return cache[key] @ Z

    t = np.asarray(t, dtype=float)
    ref = np.array([np.concatenate(attitude(float(tk))[:2]) for tk in t]) if len(t) else np.zeros((0, 6))
    jumps = [j for j in schedule_jumps(attitude) if j[0] > 0.0]
    Z = np.zeros(n + 3)
    Z[n:] = attitude(0.0)[1]
    now, b = 0.0, 0
    e, ed, edd = np.zeros((len(t), 3)), np.zeros((len(t), 3)), np.zeros((len(t), 3))
    for k, tk in enumerate(t):
        while b < len(jumps) and jumps[b][0] <= tk:
            Z = go(Z, jumps[b][0] - now)
            now = jumps[b][0]
            Z[:n] += model.P @ jumps[b][1] + model.Q @ jumps[b][2]
            Z[n:] += jumps[b][2]
            b += 1
        Z = go(Z, tk - now)
        now = tk
        z = Z[:n]
        e[k], ed[k] = model.C @ z, model.Cd @ z
        edd[k] = model.Cd @ (model.A @ z + model.B @ Z[n:])
    return ref[:, :3] + e, ref[:, 3:] + ed, edd


def bandwidth_reference(reference: Reference, model: AttitudeModel, t: np.ndarray) -> np.ndarray:
    """Reference vectors (n, 31) at ``t``: the position reference as it is, the attitude through the
    model (:func:`filtered_attitude`), and q, omega, omega' of that attitude (eq:diff_state)."""
    delta, delta_d, delta_dd = filtered_attitude(model, reference.attitude, t)
    S = np.array([reference.sample_vector(float(tk)) for tk in t])
    work = np.empty(REF_WORK)
    for k in range(len(S)):
        S[k, 12:15], S[k, 15:18], S[k, 18:21] = delta[k], delta_d[k], delta_dd[k]
        compose_into(S[k], work)
    return S


# --- saturation: where u_e comes from ------------------------------------------------------------------

@dataclass(frozen=True)
class Saturation:
    """A maximal run of control instants where rotor ``rotor``'s command is beyond one bound."""

    rotor: int
    bound: str             # 'upper' (u > u_max: u_e) or 'lower' (u < u_min)
    t_start: float         # first instant [s]
    t_end: float           # last instant + one period: the command is held until then [s]
    samples: int
    segment: int           # attitude segment of the first instant
    u_peak: float          # the command's extreme over the run [Hz^2]
    u_e_share: float       # its part of u_e [Hz] (0 for 'lower')

    def to_dict(self) -> dict[str, Any]:
        return {"rotor": self.rotor, "bound": self.bound, "t_start": self.t_start, "t_end": self.t_end,
                "samples": self.samples, "segment": self.segment, "u_peak_Hz2": self.u_peak,
                "spin_peak_Hz": math.copysign(math.sqrt(abs(self.u_peak)), self.u_peak),
                "u_e_share_Hz": self.u_e_share}


def u_excess(u: np.ndarray, spin_max: float) -> np.ndarray:
    """Per instant, u_e's term: ``max(0, sqrt(max_i u_i) - spin_max)``, negative u_i as 0 (docs/design.md §8)."""
    top = np.max(np.clip(np.atleast_2d(u), 0.0, None), axis=1)
    return np.maximum(0.0, np.sqrt(top) - spin_max)


def saturations(t: np.ndarray, u: np.ndarray, vehicle: VehicleParams, attitude) -> tuple[Saturation, ...]:
    """Every run, per rotor and bound, of consecutive instants with u_i > u_max or u_i < u_min, in time
    order; the u_e share of an upper run: its instants' excess where this rotor has the largest
    command, over the number of instants (so the shares add up to the mean of :func:`u_excess`)."""
    t, u = np.asarray(t, dtype=float), np.atleast_2d(np.asarray(u, dtype=float))
    n = len(t)
    dt = float(t[1] - t[0]) if n > 1 else 0.0
    excess = u_excess(u, vehicle.spin_max)
    top = np.argmax(u, axis=1)
    seg = segment_index(t, attitude.times)
    out = []
    for i in range(u.shape[1]):
        for bound, mask in ((UPPER, u[:, i] > vehicle.u_max), (LOWER, u[:, i] < vehicle.u_min)):
            edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
            for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
                run = slice(a, b)
                peak = float(u[run, i].max() if bound == UPPER else u[run, i].min())
                share = float(np.sum(excess[run][top[run] == i]) / n) if bound == UPPER else 0.0
                out.append(Saturation(i + 1, bound, float(t[a]), round(float(t[b - 1]) + dt, 9), int(b - a), int(seg[a]),
                                      peak, share))
    return tuple(sorted(out, key=lambda s: (s.t_start, s.rotor, s.bound)))


# --- the report ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DynamicReport:
    """One flight of a controller: the flown, commanded and bandwidth wrenches' margins (each a
    :class:`~tedhr_fmu.feasibility.FeasibilityReport` with its segment minima), and the saturations."""

    controller: str
    flown: FeasibilityReport
    commanded: FeasibilityReport
    bandwidth: FeasibilityReport
    model: AttitudeModel
    saturations: tuple[Saturation, ...]
    excess: np.ndarray          # u_e's term at every control instant (:func:`u_excess`) [Hz]
    kpis: dict[str, Any]
    instants_above: int = 0     # control instants with some u_i > u_max (where u_e's term is > 0)
    instants_below: int = 0     # control instants with some u_i < u_min

    @property
    def u_e(self) -> float:
        """The mean of :attr:`excess`: u_e of the flight's instants [Hz]."""
        return float(np.mean(self.excess)) if len(self.excess) else math.nan

    def upper(self) -> list[Saturation]:
        return [s for s in self.saturations if s.bound == UPPER]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; every margin under a key containing 'margin' (inf -> None)."""
        def part(r: FeasibilityReport, infeasible: bool = True) -> dict[str, Any]:
            d = r.to_dict()
            d.pop("hover_capacity", None)
            k = int(np.argmin(r.margins.margin))
            d["segment"] = int(segment_index(r.t[k:k + 1], [s.t_start for s in r.segments])[0])
            if infeasible:  # not for the flown wrench: what the saturated rotors gave, < 1 by the differences' error
                d["samples_infeasible"] = int(np.sum(r.margins.margin < 1.0))
            return d
        up = self.upper()
        lo = [s for s in self.saturations if s.bound == LOWER]
        return {"controller": self.controller, "model": self.model.to_dict(), "kpis": self.kpis,
                "flown": part(self.flown, False), "commanded": part(self.commanded), "bandwidth": part(self.bandwidth),
                "saturation": {"u_e_Hz": self.u_e, "u_e_from_runs_Hz": float(sum(s.u_e_share for s in up)),
                               "instants_above_u_max": self.instants_above, "instants_below_u_min": self.instants_below,
                               "rotor_samples_above_u_max": int(sum(s.samples for s in up)),
                               "rotor_samples_below_u_min": int(sum(s.samples for s in lo)),
                               "runs": [s.to_dict() for s in self.saturations]}}


def analyse_flight(controller: str, series: dict[str, np.ndarray], reference: Reference, vehicle: VehicleParams,
                   model: AttitudeModel, duration: float, rate: float, kpis: dict[str, Any] | None = None,
                   method: str = "exact") -> DynamicReport:
    """The three wrenches of a recorded flight (``series``: :data:`~tedhr_fmu.signals.SERIES` columns,
    at least t, v, q, omega, u; f_aero when there is air) of ``controller`` with its ``model``, against
    the vehicle's rotors; ``duration`` and ``rate``: the scenario's (the bandwidth reference is sampled
    at its control instants, as :func:`~tedhr_fmu.feasibility.analyse` samples the reference)."""
    margin_of = margin_function(method)
    att = reference.attitude

    def report(t, W):
        m = margin_of(vehicle, W)
        return FeasibilityReport(t, W, m, segment_minima(t, W, m, att, duration), vehicle, method, {})

    t = np.asarray(series["t"], dtype=float)
    u = np.asarray(series["u"], dtype=float)
    flown = report(*flown_wrench(vehicle, series))
    commanded = report(t, commanded_wrench(vehicle, u))
    t_ref = np.array([k / rate for k in range(int(round(duration * rate)))])
    bandwidth = report(t_ref, needed_wrench(vehicle, bandwidth_reference(reference, model, t_ref)))
    return DynamicReport(controller, flown, commanded, bandwidth, model, saturations(t, u, vehicle, att),
                         u_excess(u, vehicle.spin_max), dict(kpis or {}), int(np.sum(np.any(u > vehicle.u_max, axis=1))),
                         int(np.sum(np.any(u < vehicle.u_min, axis=1))))


__all__ = ["flown_wrench", "commanded_wrench", "AttitudeModel", "fc_attitude_model", "hc_attitude_model",
           "attitude_model", "schedule_jumps", "filtered_attitude", "bandwidth_reference", "Saturation", "u_excess",
           "saturations", "DynamicReport", "analyse_flight"]
