"""Measurements of the mechanisms behind the paper's table, with the in-process core.

Each sub-command flies a few short, seeded flights (``tedhr_fmu.loop.simulate``) or solves
small linear programmes and prints the numbers that docs/reproduction.md quotes:

``splits``
    FC and HC in scenario A with only the 12 ms delay, only the noise, both, and neither:
    which non-ideality costs what in e_p, e_a and u_e.
``wind``
    Scenario B under the paper's drag law ``f_w = rho A d_w`` and under the quadratic law
    ``0.5 rho C_d A |d_w| d_w`` (C_d = 1): the wind force magnitudes and what FC and HC do
    (``diverged_at`` per seed).
``qd-angle``
    HC's angle between its desired orientation q_d and the reference q_r, per attitude
    segment: eq:HC:omega_d_dot_f moves q_d towards q_r only about d*, so any misalignment
    perpendicular to d* stays (Remark rem:positionpriority).
``own-drag``
    Scenario A as the paper reads it (no aerodynamic force) and with the aerodynamic force of the
    vehicle's own motion (``--aerodynamics on``): with no wind the paper's law still gives the drag
    rho A (0 - v) of flying the circle, which HC answers by tilting q_d (position first) and FC by
    a position error.
``fc-b``
    What it takes to make FC diverge in B: stronger wind under the paper's law, or the
    quadratic law with C_d = 0.25, 0.5, 0.75, 1 (``diverged_at`` per seed, HC next to it).
``fc-wind``
    Why FC flies B better than A on e_a and u_n: FC (and HC) in A (the paper's reading, and with its own drag),
    in B with the mean wind blowing towards 0, 90, 180 and 270 deg, and in B with only the steady
    shear (no turbulence, no gust), with e_a and u_n per attitude segment.
``fc-edge``
    FC-A's e_a and u_e as its yaw loop's omega_n grows: where the 12 ms delay makes the FC
    attitude loop break away.
``tumble``
    FC and HC in scenario A at 20, 30 and 40 ms of delay: how each flight ends under the divergence
    rule (cause, time) and how often the attitude error passes 90 deg (flips per minute, the longest),
    which tells a vehicle that flips and recovers from one that holds.
``ramps``
    Scenario C: the steady yaw error of FC, HC and HC+ per ramp slope, against HC's
    2 psi_r' / k_q.
``yaw-start``
    Today's level take-off with the 90 deg yaw step at 10 s against a yaw reference at 90 deg
    from t = 0 (the paper's yaw "range [90, 270] deg" read literally): what each costs.
``yaw-floor``
    The time-optimal floor of e_a for the step schedule: every set-point change done as a
    rest-to-rest bang-bang rotation about its own eigen-axis with the vehicle's torque
    capacity about that axis (a linear programme over 0 <= u <= u_max at the force the
    circle needs). No controller can track the steps with a smaller mean angle error
    under the same actuators, so this bounds e_a from below.

Run ``python scripts/mechanisms.py all`` for everything (about 10 s of CPU), or one
sub-command; ``--profile NAME|FILE`` uses a profile's vehicle and gains (when the profile
loader is installed), ``--seeds N`` sets the seeds 1..N.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np
from scipy.optimize import linprog

from tedhr_fmu.orchestrator.scenarios import load_scenario  # noqa: E402
from tedhr_fmu.controllers import make_controller  # noqa: E402
from tedhr_fmu.geometry import allocation  # noqa: E402
from tedhr_fmu.loop import simulate  # noqa: E402
from tedhr_fmu.params import VehicleParams  # noqa: E402
from tedhr_fmu.rotations import quat_angle, quat_conj, quat_mul, quat_to_rotm  # noqa: E402

E3 = np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- set-up
class Setup:
    """Vehicle and gains of a profile (default: the default profile, as every command) and a helper
    that flies one run."""

    def __init__(self, profile: str | None = None) -> None:
        from tedhr_fmu.profiles import ProfileError, load_profile
        try:
            prof = load_profile(profile)
        except ProfileError as exc:
            raise SystemExit(f"error: {exc}") from None
        self.name, self.profile = prof.name, prof
        self.vehicle, self.fc, self.hc = prof.vehicle_params(), prof.fc_gains(), prof.hc_gains()

    def scenario(self, name: str, seed: int | None = None, **vehicle_changes):
        """Scenario ``name`` on this profile (the file's own keys win, e.g. A's aerodynamic force off),
        with ``vehicle_changes`` on top."""
        sc = load_scenario(name, self.profile)
        if vehicle_changes:
            sc = replace(sc, vehicle=sc.vehicle.replace(**vehicle_changes))
        return sc.with_seed(seed) if seed is not None else sc

    def fly(self, controller: str, sc, record: bool = False, wrap=None, reference=None):
        gains = self.fc if controller == "fc" else self.hc
        ctrl = make_controller(controller, sc.vehicle, gains, rate=sc.timing.rate)
        if wrap is not None:
            ctrl = wrap(ctrl)
        return simulate(ctrl, reference or sc.reference.build(), vehicle=sc.vehicle, wind=sc.wind,
                        sensors=sc.sensors, timing=sc.timing, kpi=sc.kpi, x0=sc.initial.state(), record=record)


def _fmt(k) -> str:
    if k.diverged:
        return f"diverged at {k.diverged_at:5.2f} s"
    return f"e_p {k.e_p:.4f} m  e_a {k.e_a:.3f} deg  u_n {k.u_n:.0f}  u_e {k.u_e:.4f} Hz"


def _angle_deg(q: np.ndarray, q_r: np.ndarray) -> np.ndarray:
    """Per sample, the angle between two quaternion series [deg] (the attitude error of e_a)."""
    return np.degrees([quat_angle(a, b) for a, b in zip(q, q_r)])


# --------------------------------------------------------------------------- splits
def cmd_splits(s: Setup, seeds: list[int]) -> None:
    """Delay-only and noise-only splits of scenario A (mean over the seeds where noise is on)."""
    print(f"== splits: scenario A, profile {s.name}, seeds {seeds}")
    cases = (("neither (= ideal)", 0.0, False), ("delay only", 0.012, False),
             ("noise only", 0.0, True), ("both (= A)", 0.012, True))
    for ctrl in ("fc", "hc"):
        base = None
        for label, delay, noise in cases:
            runs = []
            for seed in (seeds if noise else seeds[:1]):
                sc = s.scenario("A", seed)
                sc = replace(sc, timing=sc.timing.replace(delay=delay), sensors=sc.sensors.replace(enabled=noise))
                runs.append(s.fly(ctrl, sc).kpis)
            ok = [k for k in runs if not k.diverged]
            if not ok:
                print(f"  {ctrl} {label:18s} all diverged: {[k.diverged_at for k in runs]}")
                continue
            e_p, e_a, u_e = (float(np.mean([getattr(k, a) for k in ok])) for a in ("e_p", "e_a", "u_e"))
            base = base or (e_p, e_a, u_e)
            print(f"  {ctrl} {label:18s} e_p {e_p:.4f} m ({e_p / base[0]:.2f}x)  e_a {e_a:.3f} deg "
                  f"({e_a / base[1]:.2f}x)  u_e {u_e:.4f} Hz  diverged {len(runs) - len(ok)}/{len(runs)}")


# --------------------------------------------------------------------------- wind
WIND_WINDOWS = ((5.0, 10.0), (10.0, 25.0), (27.0, 60.0))
"""Circle before the first attitude step; steps before the gust; after the gust."""


def _window_mean(x: np.ndarray, t: np.ndarray, lo: float, hi: float) -> float:
    """Mean of x over lo <= t < hi (NaN when the flight ended before lo: it diverged)."""
    sel = (t >= lo) & (t < hi)
    return float(x[sel].mean()) if sel.any() else float("nan")

def cmd_wind(s: Setup, seeds: list[int]) -> None:
    """Scenario B under both drag laws: wind force magnitudes and FC/HC outcomes per seed."""
    print(f"== wind: scenario B, profile {s.name}, seeds {seeds}")
    for law in ("paper", "quadratic"):
        print(f"  drag law {law}" + (" (C_d = 1)" if law == "quadratic" else " (rho A d_w)"))
        for ctrl in ("fc", "hc"):
            div, forces = [], []
            for seed in seeds:
                sc = s.scenario("B", seed, drag_law=law, drag_coefficient=1.0)
                r = s.fly(ctrl, sc, record=True)
                t, f = r.series["t"], np.linalg.norm(r.series["f_aero"], axis=1)
                w = np.linalg.norm(r.series["wind"], axis=1)
                forces.append([_window_mean(f, t, lo, hi) for lo, hi in WIND_WINDOWS] + [f.max()])
                print(f"    {ctrl}-B seed {seed}: {_fmt(r.kpis)}; |wind| 5-10 s {_window_mean(w, t, 5, 10):.2f} m/s; "
                      f"|f_w| mean 5-10 s {forces[-1][0]:.2f} N, 10-25 s {forces[-1][1]:.2f} N, "
                      f"27-60 s {forces[-1][2]:.2f} N, max {forces[-1][3]:.2f} N")
                div.append(r.kpis.diverged_at)
            n_div = sum(d is not None for d in div)
            print(f"    {ctrl}-B: diverged {n_div}/{len(seeds)}, diverged_at {[d for d in div if d is not None]}; "
                  f"mean |f_w| 5-10 s over the seeds {np.nanmean([f[0] for f in forces]):.2f} N")


# --------------------------------------------------------------------------- q_d / q_r angle
class _RecordQd:
    """Wraps an HC and records, after each step, its q_d, d* and force mismatch f_Delta."""

    def __init__(self, inner) -> None:
        self.inner, self.rate = inner, inner.rate
        self.q_d: list[np.ndarray] = []
        self.d_star: list[np.ndarray] = []
        self.f_delta: list[np.ndarray] = []
        self.f_c: list[float] = []
        self.f_fb: list[np.ndarray] = []

    def reset(self) -> None:
        self.inner.reset()
        self.q_d, self.d_star, self.f_delta, self.f_c, self.f_fb = [], [], [], [], []

    def step(self, t, meas, ref):
        # the step uses q_d, f_c of the previous step and advances them: record them first
        started = self.inner.q_d is not None
        q_d, f_c = (self.inner.q_d, self.inner.f_c) if started else (None, None)
        u = self.inner.step(t, meas, ref)
        self.q_d.append(q_d if started else self.inner.q_d)
        self.f_c.append(f_c if started else self.inner.f_c)
        self.d_star.append(self.inner.d_star)
        self.f_delta.append(self.inner.last_f_delta.copy())
        g = self.inner.gains  # the position feedback of eq:HC:f_r, from what the controller measured
        self.f_fb.append(-g.k_pp * (meas.p - ref.p) - g.k_pd * (meas.v - ref.v))
        return u

    def get_state(self):
        return self.inner.get_state()

    def set_state(self, state) -> None:
        self.inner.set_state(state)


def qd_angles(s: Setup, scenario: str, seed: int = 1, controller: str = "hc",
              **vehicle_changes) -> dict[str, np.ndarray]:
    """Series of one HC flight: t, angle(q_d, q_r) and e_a [deg], the q_d/q_r rotation split into
    its part about d* (k_q removes it) and across d* [deg], |f_Delta| [N], the unmodelled
    f_c |d*'| / k_Delta [N] (eq:HC:omega_d_dot_f treats d* as constant) and e_p [m]."""
    box: list[_RecordQd] = []

    def wrap(c):
        box.append(_RecordQd(c))
        return box[0]

    r = s.fly(controller, s.scenario(scenario, seed, **vehicle_changes), record=True, wrap=wrap)
    rec = box[0]
    t, q_r, q = r.series["t"], r.series["q_r"], r.series["q"]
    qd, ds = np.array(rec.q_d), np.array(rec.d_star)
    along, across = np.empty(len(t)), np.empty(len(t))
    for k in range(len(t)):
        dq = quat_mul(quat_conj(q_r[k]), qd[k])
        dq = dq if dq[0] >= 0 else -dq
        ang = 2.0 * math.atan2(np.linalg.norm(dq[1:]), dq[0])
        rv = dq[1:] / max(np.linalg.norm(dq[1:]), 1e-15) * ang       # rotation vector in the q_r frame
        along[k] = abs(rv @ ds[k])
        across[k] = np.linalg.norm(rv - (rv @ ds[k]) * ds[k])
    d_dot = np.gradient(ds, t, axis=0)
    return {"t": t,
            "a_dr": _angle_deg(qd, q_r),
            "e_a": _angle_deg(q, q_r),
            "along": np.degrees(along), "across": np.degrees(across),
            "f_delta": np.linalg.norm(rec.f_delta, axis=1),
            "d_dot_term": np.asarray(rec.f_c) * np.linalg.norm(d_dot, axis=1) / s.hc.k_delta,
            "e_p": np.linalg.norm(r.series["p"] - r.series["p_r"], axis=1),
            "f_fb": np.linalg.norm(rec.f_fb, axis=1),
            "f_aero": np.linalg.norm(r.series["f_aero"], axis=1),
            # f_r + f_Delta - (m g e3 + m p_r'') = f_fb + f_Delta: the force q_d tilts towards, beyond q_r's
            "tilt_force_deg": np.degrees(np.linalg.norm(np.asarray(rec.f_fb) + np.asarray(rec.f_delta), axis=1)
                                         / np.asarray(rec.f_c))}


def cmd_qd_angle(s: Setup, seeds: list[int]) -> None:
    print(f"== qd-angle: HC angle(q_d, q_r) per attitude segment, profile {s.name}, seed {seeds[0]}")
    for scen, changes in (("ideal", {}), ("A", {}), ("A", {"aerodynamic_force": True}), ("B", {})):
        r = qd_angles(s, scen, seeds[0], **changes)
        t = r["t"]
        scen = scen + (" with its own drag (--aerodynamics on)" if changes else "")
        print(f"  scenario {scen}: mean angle(q_d, q_r) {r['a_dr'].mean():.3f} deg over the flight, "
              f"mean e_a {r['e_a'].mean():.3f} deg")
        for t0 in range(10, 60, 10):
            sel = (t >= t0 + 5) & (t < t0 + 10)  # the last 5 s of every segment: past the step transient
            if not sel.any():
                continue
            print(f"    {t0}-{t0 + 10} s, last 5 s: angle(q_d, q_r) mean {r['a_dr'][sel].mean():.3f} "
                  f"(about d* {r['along'][sel].mean():.3f}, across {r['across'][sel].mean():.3f}) deg, "
                  f"e_a {r['e_a'][sel].mean():.3f} deg; |f_D| {r['f_delta'][sel].mean():.3f} N, "
                  f"f_c|d*'|/k_D {r['d_dot_term'][sel].mean():.3f} N, |k_pp e_p + k_pd e_v| {r['f_fb'][sel].mean():.3f} N, "
                  f"|f_fb + f_D|/f_c {r['tilt_force_deg'][sel].mean():.3f} deg, e_p {r['e_p'][sel].mean():.4f} m, "
                  f"|f_w| {r['f_aero'][sel].mean():.3f} N")


# --------------------------------------------------------------------------- yaw floor
def torque_capacity(vehicle: VehicleParams, force_body: np.ndarray, axis: np.ndarray) -> float:
    """Largest s with F u = force_body, M u = s axis, u_min <= u <= u_max (a linear programme)."""
    al = allocation(vehicle)
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    # variables [u (6), s]; maximise s
    A_eq = np.zeros((6, 7))
    A_eq[:3, :6] = al.F
    A_eq[3:, :6] = al.M
    A_eq[3:, 6] = -axis
    b_eq = np.concatenate([force_body, np.zeros(3)])
    res = linprog(np.r_[np.zeros(6), -1.0], A_eq=A_eq, b_eq=b_eq,
                  bounds=[(vehicle.u_min, vehicle.u_max)] * 6 + [(None, None)], method="highs")
    return float(res.x[6]) if res.status == 0 else float("nan")


def time_optimal_rotation(theta: float, tau_acc, tau_dec, j_axis: float, n: int = 400) -> tuple[float, float]:
    """(duration, integral of the remaining angle over the manoeuvre) of the fastest rest-to-rest
    rotation by ``theta`` about a fixed axis, when the torque available for speeding up and for
    slowing down depends on how far the rotation has gone (``tau_acc(x)``, ``tau_dec(x)`` [N m],
    x in [0, theta]): phase-plane construction, w(x) = min(sqrt(2 int_0^x a_acc), sqrt(2 int_x^theta a_dec)),
    dt = dx / w, integral = int (theta - x) dt (per cell dt = 2 dx / (w_i + w_i+1), exact for piecewise
    constant acceleration).
    For constant, equal torques it is theta sqrt(theta / a) (duration 2 sqrt(theta / a))."""
    x = np.linspace(0.0, theta, n + 1)
    a_acc = np.array([tau_acc(v) for v in x]) / j_axis
    a_dec = np.array([tau_dec(v) for v in x]) / j_axis
    if not (np.all(a_acc > 0) and np.all(a_dec > 0)):  # no torque (or no feasible wrench) somewhere
        return float("inf"), float("inf")
    dx = theta / n
    cum_acc = np.concatenate([[0.0], np.cumsum(0.5 * (a_acc[1:] + a_acc[:-1]) * dx)])
    cum_dec = np.concatenate([np.cumsum((0.5 * (a_dec[1:] + a_dec[:-1]) * dx)[::-1])[::-1], [0.0]])
    w = np.sqrt(2.0 * np.minimum(cum_acc, cum_dec))
    dt = 2.0 * dx / (w[1:] + w[:-1])  # exact when w^2 is linear over the cell (constant acceleration)
    xm = 0.5 * (x[1:] + x[:-1])
    return float(np.sum(dt)), float(np.sum((theta - xm) * dt))


def step_floor(vehicle: VehicleParams, schedule, position, n_attitudes: int = 9, circle: bool = True) -> list[dict]:
    """Per set-point change: eigen-axis angle, torque capacities along the way and the time-optimal
    error integral (:func:`time_optimal_rotation`). The force the capacity leaves room for is
    m (p_r'' + g e3) of the circle at the step time, in the body frame of the attitude part-way
    along the eigen-axis rotation (capacities at ``n_attitudes`` points, interpolated); with
    ``circle = False`` only gravity, m g e3 (the vehicle hovering)."""
    from tedhr_fmu.rotations import euler_to_quat, quat_exp
    times, angles = schedule._arrays[0], schedule._arrays[1]
    rows = []
    for i in range(1, len(times)):
        q0, q1 = euler_to_quat(angles[i - 1]), euler_to_quat(angles[i])
        dq = quat_mul(quat_conj(q0), q1)          # body-frame rotation from q0 to q1
        dq = dq if dq[0] >= 0 else -dq
        theta = 2.0 * math.atan2(np.linalg.norm(dq[1:]), dq[0])
        axis = dq[1:] / np.linalg.norm(dq[1:])
        _, _, a, _ = position(times[i])
        f_world = vehicle.mass * ((a if circle else 0.0) + vehicle.gravity * E3)
        xs = np.linspace(0.0, theta, n_attitudes)
        cap_p, cap_m = [], []
        for xv in xs:
            f_body = quat_to_rotm(quat_mul(q0, quat_exp(axis * xv))).T @ f_world
            cap_p.append(torque_capacity(vehicle, f_body, axis))
            cap_m.append(torque_capacity(vehicle, f_body, -axis))
        j_axis = float(axis @ vehicle.J @ axis)
        T, integral = time_optimal_rotation(theta, lambda v: np.interp(v, xs, cap_p),
                                            lambda v: np.interp(v, xs, cap_m), j_axis)
        rows.append({"t": times[i], "theta_deg": math.degrees(theta), "axis": axis,
                     "tau_acc": (min(cap_p), max(cap_p)), "tau_dec": (min(cap_m), max(cap_m)),
                     "J_axis": j_axis, "T": T, "integral_deg_s": math.degrees(integral)})
    return rows


def cmd_yaw_floor(s: Setup, seeds: list[int]) -> None:
    from tedhr_fmu.references import make_reference
    ref = make_reference("steps")
    v = s.vehicle
    print(f"== yaw-floor: time-optimal e_a floor of the step schedule, profile {s.name}")
    print(f"  J diag {np.diag(v.J).round(4).tolist()} kg m^2, c_tau/c_f {v.c_tau_ratio} m, arm {v.arm_length} m")
    hover = v.mass * v.gravity * E3
    print(f"  hover yaw torque capacity +z {torque_capacity(v, hover, E3):.3f} N m, "
          f"-z {torque_capacity(v, hover, -E3):.3f} N m")
    for circle in (False, True):
        print("  torque left by " + ("the circle's force m (p_r'' + g e3)" if circle else "the hover force m g e3"))
        rows = step_floor(v, ref.attitude, ref.position, circle=circle)
        total = 0.0
        for r in rows:
            total += r["integral_deg_s"]
            print(f"    step at {r['t']:4.0f} s: {r['theta_deg']:6.2f} deg about {np.round(r['axis'], 3).tolist()}, "
                  f"tau+ {r['tau_acc'][0]:.2f}..{r['tau_acc'][1]:.2f}, tau- {r['tau_dec'][0]:.2f}..{r['tau_dec'][1]:.2f}"
                  f" N m, J_n {r['J_axis']:.4f}, T {r['T']:.3f} s, integral {r['integral_deg_s']:.2f} deg s")
        first = rows[0]["integral_deg_s"]
        bad = [f"{r['t']:.0f} s" for r in rows if not math.isfinite(r["integral_deg_s"])]
        if bad:
            print(f"    steps at {', '.join(bad)}: no torque about the axis somewhere along the way (the force "
                  "leaves none, or is itself infeasible): no finite floor")
        print(f"    floor of e_a over 60 s: {total / 60:.3f} deg  (without the first step: {(total - first) / 60:.3f} deg)")


def cmd_yaw_start(s: Setup, seeds: list[int]) -> None:
    """Where the schedule's yaw starts: today's level take-off then 90 deg at 10 s, against the
    yaw at 90 deg from t = 0 (the paper's "range [90, 270] deg" read as the first value)."""
    from tedhr_fmu.references import CircleWithTakeoff, EulerSchedule, Reference, steps_schedule
    later = [[-7, 0, 90], [-7, 3.5, 135], [0, 3.5, 180], [0, 7, 225], [7, 7, 270]]
    schedules = {"level take-off, 90 deg at 10 s (today)": steps_schedule(),
                 "yaw 90 deg from t = 0, level roll/pitch until 10 s":
                     EulerSchedule.steps_deg([0, 10, 20, 30, 40, 50], [[0, 0, 90], *later]),
                 "[-7, 0, 90] deg from t = 0": EulerSchedule.steps_deg([0, 20, 30, 40, 50], later)}
    print(f"== yaw-start: scenario ideal (no delay, no noise), profile {s.name}")
    for label, schedule in schedules.items():
        ref = Reference(CircleWithTakeoff(), schedule)
        for ctrl in ("fc", "hc"):
            r = s.fly(ctrl, s.scenario("ideal"), record=True, reference=ref)
            t = r.series["t"]
            e_a = _angle_deg(r.series["q"], r.series["q_r"])
            print(f"  {label}: {ctrl} {_fmt(r.kpis)}; e_a integral 0-2 s {e_a[t < 2].sum() / 100:.1f} deg s, "
                  f"height at 0.5 s {r.series['p'][50, 2]:.3f} m (reference {r.series['p_r'][50, 2]:.3f} m)")


def cmd_own_drag(s: Setup, seeds: list[int]) -> None:
    """Scenario A as the paper reads it (no aerodynamic force) and with the aerodynamic force of the vehicle's
    own motion (``aerodynamic_force`` on): no wind, so f_w = rho A (0 - v) is the drag of flying the circle
    at 1.26 m/s. The force on with both areas zero is the cross-check: it must give the paper's reading."""
    print(f"== own-drag: scenario A without and with the drag of its own motion, profile {s.name}, seeds {seeds}")
    for label, changes in (("no aerodynamic force (A)", {}), ("own drag, A_l 0.111, A_u 0.885", {"aerodynamic_force": True}),
                           ("own drag, A_l = A_u = 0", {"aerodynamic_force": True, "area_lateral": 0.0, "area_upper": 0.0})):
        for ctrl in ("fc", "hc"):
            ks = [s.fly(ctrl, s.scenario("A", seed, **changes)).kpis for seed in seeds]
            ok = [k for k in ks if not k.diverged]
            print(f"  {label:26s} {ctrl}-A: e_p {np.mean([k.e_p for k in ok]):.4f} m, e_a {np.mean([k.e_a for k in ok]):.3f} deg, "
                  f"u_e {np.mean([k.u_e for k in ok]):.4f} Hz, diverged {len(ks) - len(ok)}/{len(ks)}")


def cmd_fc_b(s: Setup, seeds: list[int]) -> None:
    """What it takes to make FC diverge in B: the paper's drag law with stronger wind (W20), the
    quadratic law with C_d from 0.25 to 1; HC next to it."""
    print(f"== fc-b: FC and HC in B under stronger wind or the quadratic law, profile {s.name}, seeds {seeds}")
    cases = [("paper law, W20 = 10 m/s (B)", {}, 10.0), ("paper law, W20 = 20 m/s", {}, 20.0),
             ("paper law, W20 = 30 m/s", {}, 30.0)]
    cases += [(f"quadratic C_d = {cd:g}, W20 = 10 m/s", {"drag_law": "quadratic", "drag_coefficient": cd}, 10.0)
              for cd in (0.25, 0.5, 0.75, 1.0)]
    for label, changes, w20 in cases:
        for ctrl in ("fc", "hc"):
            ks = []
            for seed in seeds:
                sc = s.scenario("B", seed, **changes)
                sc = replace(sc, wind=sc.wind.replace(w20=w20))
                ks.append(s.fly(ctrl, sc).kpis)
            ok = [k for k in ks if not k.diverged]
            div = sorted(round(k.diverged_at, 2) for k in ks if k.diverged)
            mean = (f"e_p {np.mean([k.e_p for k in ok]):.3f} m, e_a {np.mean([k.e_a for k in ok]):.2f} deg, "
                    f"u_e {np.mean([k.u_e for k in ok]):.3f} Hz over the others" if ok else "")
            print(f"  {label:34s} {ctrl}-B: diverged {len(div)}/{len(ks)} at {div} s; {mean}")


def cmd_fc_wind(s: Setup, seeds: list[int]) -> None:
    """FC with and without wind, the wind's direction turned: e_p, e_a, u_n, u_e and, per attitude
    segment (0-10, ..., 50-60 s), the mean angle error and ||u||^2; the mean wind force's direction
    against the body lateral force each set-point needs decides whether the wind helps."""
    print(f"== fc-wind: FC and HC in A and B, the wind's direction turned, profile {s.name}, seeds {seeds}")
    cases = [("A (no aerodynamic force)", "A", {}, {}), ("A with its own drag", "A", {"aerodynamic_force": True}, {})]
    cases += [(f"B, wind towards {d:g} deg", "B", {}, {"direction_deg": float(d)}) for d in (0, 90, 180, 270)]
    cases += [("B, steady shear only", "B", {}, {"turbulence": False, "gust_amplitude": (0.0, 0.0, 0.0)})]
    for (label, scen, vehicle, wind), ctrl in ((c, k) for c in cases for k in ("fc", "hc")):
        runs = []
        for seed in seeds:
            sc = s.scenario(scen, seed, **vehicle)
            runs.append(s.fly(ctrl, replace(sc, wind=sc.wind.replace(**wind)), record=True))
        ok = [r for r in runs if not r.kpis.diverged]
        div = ", ".join(f"{r.kpis.diverged_cause} {r.kpis.diverged_at:.2f} s" for r in runs if r.kpis.diverged)
        label = f"{ctrl}: {label}"
        if not ok:
            print(f"  {label:32s} diverged {len(runs)}/{len(runs)} ({div})")
            continue
        t = ok[0].series["t"]
        seg_ea, seg_un, seg_fw = [], [], []
        for t0 in range(0, 60, 10):
            sel = (t >= t0) & (t < t0 + 10)
            seg_ea.append(np.mean([_angle_deg(r.series["q"][sel], r.series["q_r"][sel]).mean() for r in ok]))
            seg_un.append(np.mean([np.linalg.norm(r.series["u_applied"][sel], axis=1).mean() for r in ok]))
            seg_fw.append(np.mean([np.linalg.norm(r.series["f_aero"][sel], axis=1).mean() for r in ok]))
        k = {a: float(np.mean([getattr(r.kpis, a) for r in ok])) for a in ("e_p", "e_a", "u_n", "u_e")}
        print(f"  {label:32s} e_p {k['e_p']:.4f} m, e_a {k['e_a']:.3f} deg, u_n {k['u_n']:.0f}, u_e {k['u_e']:.4f} Hz, "
              f"diverged {len(runs) - len(ok)}/{len(runs)}" + (f" ({div})" if div else ""))
        print("    per segment: e_a " + " ".join(f"{x:.3f}" for x in seg_ea) + " deg; ||u|| "
              + " ".join(f"{x:.0f}" for x in seg_un) + " Hz^2; |f_w| " + " ".join(f"{x:.2f}" for x in seg_fw) + " N")


def cmd_tumble(s: Setup, seeds: list[int]) -> None:
    """Per delay and controller: diverged (cause, time) per seed, and the attitude error's passes beyond
    90 deg (the rule's attitude bound) with the longest of them; the rule needs 0.5 s beyond it."""
    print(f"== tumble: scenario A at longer delays, profile {s.name}, seeds {seeds}")
    for delay in (0.02, 0.03, 0.04):
        for ctrl in ("fc", "hc"):
            ends, flips, longest, e_a = [], [], 0.0, []
            for seed in seeds:
                sc = s.scenario("A", seed)
                r = s.fly(ctrl, replace(sc, timing=sc.timing.replace(delay=delay)), record=True)
                k, t = r.kpis, r.series["t"]
                err = _angle_deg(r.series["q"], r.series["q_r"])
                over = err > 90.0
                starts = np.flatnonzero(over[1:] & ~over[:-1]) + 1
                stops = np.flatnonzero(~over[1:] & over[:-1]) + 1
                flips.append(len(starts) / (t[-1] / 60.0))
                longest = max([longest] + [float(t[stops[stops > a][0]] - t[a]) for a in starts if (stops > a).any()])
                ends.append(f"{k.diverged_cause} {k.diverged_at:.2f} s" if k.diverged else "held")
                if not k.diverged:
                    e_a.append(k.e_a)
            held = f"; e_a of the held {min(e_a):.1f}-{max(e_a):.1f} deg" if e_a else ""
            print(f"  {delay * 1000:.0f} ms {ctrl}: {', '.join(ends)}; beyond 90 deg {min(flips):.0f}-{max(flips):.0f} times a "
                  f"minute, the longest {longest:.2f} s{held}")


def cmd_ramps(s: Setup, seeds: list[int]) -> None:
    """Scenario C: mean |psi - psi_r| over the last 5 s of the 9, 18 and 36 deg/s ramps for FC, HC, HC+,
    without delay and noise and with them; next to HC's prediction 2 psi_r' / k_q (eq:HC:omega_d_dot_f:
    q_d follows q_r about d* at the rate k_q sin(theta/2), so a ramp leaves theta = 2 psi_r' / k_q)."""
    from tedhr_fmu.rotations import wrap_angle
    windows = ((9.0, 20.0, 25.0), (18.0, 35.0, 40.0), (36.0, 55.0, 60.0))
    print(f"== ramps: scenario C, profile {s.name}, seed {seeds[0]}; HC's 2 psi_r'/k_q = "
          + ", ".join(f"{math.degrees(2 * math.radians(w) / s.hc.k_q):.3f}" for w, _, _ in windows) + " deg")
    for label, delay, noise in (("no delay, no noise", 0.0, False), ("12 ms delay and noise (C)", 0.012, True)):
        for ctrl in ("fc", "hc", "hcplus"):
            sc = s.scenario("C", seeds[0])
            sc = replace(sc, timing=sc.timing.replace(delay=delay), sensors=sc.sensors.replace(enabled=noise))
            r = s.fly(ctrl, sc, record=True)
            t, e = r.series["t"], np.degrees(np.abs(wrap_angle(r.series["euler"][:, 2] - r.series["euler_r"][:, 2])))
            errs = [float(e[(t >= a) & (t < b)].mean()) for _, a, b in windows]
            print(f"  {label:26s} {ctrl:6s}: |psi - psi_r| " + ", ".join(
                f"{w:g} deg/s {x:.3f} deg" for (w, _, _), x in zip(windows, errs))
                  + f"; ratio 36/9 {errs[2] / errs[0]:.2f}" + ("" if not r.kpis.diverged else " (diverged)"))


def cmd_fc_edge(s: Setup, seeds: list[int]) -> None:
    """FC-A's e_a and u_e as the yaw loop's omega_n grows (zeta kept): where the 12 ms delay makes
    the FC attitude loop break away, and how much u_e there is before it does."""
    from calibrate_paper import fc_gains, fc_loop
    loop = fc_loop(s.vehicle, s.fc)
    print(f"== fc-edge: FC-A with omega_n scaled, profile {s.name} (omega_n {loop['omega_n']:.2f} rad/s, "
          f"zeta {loop['zeta_excess'] + 0.7072:.3f}), seeds {seeds}")
    fc = s.fc
    from tedhr_fmu.params import ParameterError
    for scale in (0.9, 1.0, 1.05, 1.1, 1.15, 1.2):
        try:
            s.fc = fc_gains(s.vehicle, **{**loop, "omega_n": scale * loop["omega_n"]})
        except ParameterError as exc:  # q_att grows as omega_n^4: past params.BOUNDS no command would fly it
            print(f"  omega_n x {scale:4.2f} = {scale * loop['omega_n']:6.2f} rad/s: not flown, {exc}")
            continue
        ks = [s.fly("fc", s.scenario("A", seed)).kpis for seed in seeds]
        ideal = s.fly("fc", s.scenario("ideal")).kpis
        ok = [k for k in ks if not k.diverged]
        print(f"  omega_n x {scale:4.2f} = {scale * loop['omega_n']:6.2f} rad/s: FC-ideal e_a {ideal.e_a:.3f} deg, "
              f"FC-A e_a {np.mean([k.e_a for k in ok]) if ok else float('nan'):.3f} deg, "
              f"u_e {np.mean([k.u_e for k in ok]) if ok else float('nan'):.3f} Hz, diverged {len(ks) - len(ok)}/{len(ks)}")
    s.fc = fc


COMMANDS = {"splits": cmd_splits, "wind": cmd_wind, "qd-angle": cmd_qd_angle, "yaw-floor": cmd_yaw_floor,
            "yaw-start": cmd_yaw_start,
            "own-drag": cmd_own_drag, "fc-b": cmd_fc_b, "fc-wind": cmd_fc_wind, "tumble": cmd_tumble, "ramps": cmd_ramps,
            "fc-edge": cmd_fc_edge}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("command", choices=[*COMMANDS, "all"])
    p.add_argument("--profile", default=None, help="profile name or TOML file (default: the default profile, paper)")
    p.add_argument("--seeds", type=int, default=3, help="seeds 1..N (default 3)")
    args = p.parse_args(argv)
    s = Setup(args.profile)
    seeds = list(range(1, args.seeds + 1))
    for name in (COMMANDS if args.command == "all" else [args.command]):
        COMMANDS[name](s, seeds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
