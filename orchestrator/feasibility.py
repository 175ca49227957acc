"""``tedhr feasibility``: is a scenario's reference feasible for the vehicle? (:mod:`tedhr_fmu.feasibility`)

Prints, per attitude segment, the smallest margin lambda* (the largest scale of the needed
wrench's deviation from hover that the rotors can give; < 1 is infeasible), where it is reached,
the binding rotor and bound; ``--json`` prints the same as one object. The results folder
(``--out``) holds ``feasibility.json``, ``feasibility.csv`` (every 100 Hz sample: margin, binding
rotor and bound, needed wrench) and ``feasibility.png`` (the margin over time).

``--dynamic`` flies each ``--controller`` in process (the core backend) and checks the wrenches
along the flight (:mod:`tedhr_fmu.feasibility_dynamic`): the flown, the commanded and the
step-filtered reference's wrench, and where u exceeds u_max (the source of u_e). Its results folder
holds ``feasibility-dynamic.json`` (the summary), ``feasibility-dynamic-<controller>.csv`` (every
control instant) and ``feasibility-dynamic.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from tedhr_fmu.feasibility import FeasibilityReport, analyse
from tedhr_fmu.feasibility_dynamic import DynamicReport, analyse_flight, attitude_model
from tedhr_fmu.params import ParameterError
from tedhr_fmu.profiles import ProfileError, load_profile
from tedhr_fmu.scenarios import Scenario

from .results import atomic_write, write_json
from .scenarios import ScenarioError, builtin_names, load_scenario

CSV_COLUMNS = ["t [s]", "margin [-]", "rotor [-]", "bound [-]", "f_x [N]", "f_y [N]", "f_z [N]",
               "tau_x [N.m]", "tau_y [N.m]", "tau_z [N.m]"]


def analyse_scenario(sc: Scenario, method: str = "exact") -> FeasibilityReport:
    """The margins of a scenario's reference for its vehicle, at its control rate over its duration."""
    return analyse(sc.reference.build(), sc.vehicle, sc.timing.duration, sc.timing.rate, method)


def infeasibility_warnings(name: str, report: FeasibilityReport) -> list[str]:
    """One line per attitude segment that asks for a wrench the rotors cannot give."""
    return [f"scenario {name} asks for an infeasible wrench at t = {s.t_min:.2f} s in {s.label}: margin "
            f"{s.margin_min:.3f} < 1 (rotor {s.rotor} at its {s.bound} bound); see `tedhr feasibility "
            f"--scenario {name}`" for s in report.infeasible_segments()]


def summary_table(report: FeasibilityReport) -> str:
    w = max([len("segment")] + [len(s.label) for s in report.segments])
    lines = [f"{'segment':<{w}} {'min margin':>10} {'at t [s]':>9} {'rotor':>6} {'bound':>6} "
             f"{'f_lat [N]':>9} {'az [deg]':>8}"]
    for s in report.segments:
        lines.append(f"{s.label:<{w}} {s.margin_min:>10.4f} {s.t_min:>9.2f} {s.rotor:>6d} {s.bound:>6} "
                     f"{s.lateral_force_N:>9.3f} {s.lateral_azimuth_deg:>8.1f}")
    c = report.capacities
    lines.append(f"overall: min margin {report.margin_min:.4f} ({'feasible' if report.feasible else 'INFEASIBLE'}); "
                 f"at hover the rotors add {c['lateral_force_min_N']:.2f}-{c['lateral_force_max_N']:.2f} N of "
                 f"lateral force (least at {c['lateral_force_min_azimuth_deg']:g} deg body azimuth) and "
                 f"{c['yaw_torque_positive_N_m']:.3f} N m of yaw torque")
    return "\n".join(lines)


def write_results(out: Path, name: str, report: FeasibilityReport, extra: dict) -> None:
    out = Path(out)
    write_json(out / "feasibility.json", {"scenario": name, **extra, **report.to_dict()})
    m = report.margins
    # the hover wrench itself has no bound (infinite margin): an empty cell in the CSV
    margin = [repr(float(x)) if np.isfinite(x) else "" for x in m.margin]

    def write(f):
        f.write(",".join(CSV_COLUMNS) + "\n")
        for k in range(len(report.t)):
            f.write(",".join([repr(float(report.t[k])), margin[k], str(int(m.rotor[k])), str(m.bound[k])]
                             + [repr(float(x)) for x in report.wrench[k]]) + "\n")
    atomic_write(out / "feasibility.csv", write)
    plot_margins(report, out / "feasibility.png", title=f"scenario {name}")


def plot_margins(report: FeasibilityReport, path: Path, title: str = "") -> None:
    """The margin over time, the feasibility line lambda* = 1 and the segments' boundaries and minima."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(10, 4))
    lam = np.where(np.isfinite(report.margins.margin), report.margins.margin, np.nan)
    ax.plot(report.t, lam, lw=1.0, label="margin lambda*")
    ax.axhline(1.0, color="r", lw=1.0, ls="--", label="feasibility limit")
    for s in report.segments:
        ax.axvline(s.t_start, color="0.7", lw=0.6)
        if np.isfinite(s.margin_min):
            ax.plot([s.t_min], [s.margin_min], "kv", ms=5)
            ax.annotate(f"{s.margin_min:.3f}", (s.t_min, s.margin_min), textcoords="offset points", xytext=(3, -12),
                        fontsize=8)
    finite = lam[np.isfinite(lam)]
    if len(finite):
        ax.set_ylim(0.0, min(float(np.nanpercentile(finite, 95)) * 1.2, 10.0) if finite.max() > 1.0 else 1.5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("margin about hover [-]")
    ax.set_title(f"{title}: wrench feasibility (segment minima marked)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=100), mode="wb")
    plt.close(fig)


CONTROLLERS = ("fc", "hc", "hcplus")
DYNAMIC_CSV_COLUMNS = ["t [s]", "segment [-]", "flown margin [-]", "flown rotor [-]", "flown bound [-]",
                       "f_x [N]", "f_y [N]", "f_z [N]", "tau_x [N.m]", "tau_y [N.m]", "tau_z [N.m]",
                       "commanded margin [-]", "commanded rotor [-]", "commanded bound [-]",
                       "bandwidth margin [-]", "bandwidth rotor [-]", "bandwidth bound [-]",
                       "bandwidth tau_x [N.m]", "bandwidth tau_y [N.m]", "bandwidth tau_z [N.m]", "u_e term [Hz]"]


def fly_core(controller: str, sc: Scenario):
    """The flight of :func:`tedhr_fmu.orchestrator.run.fly` with the core backend (the same call; run
    imports this module, so it is not imported back)."""
    from tedhr_fmu.controllers import make_controller
    from tedhr_fmu.loop import simulate
    return simulate(make_controller(controller, sc.vehicle, sc.gains(controller), sc.timing.rate),
                    sc.reference.build(), vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors, timing=sc.timing,
                    kpi=sc.kpi, x0=sc.initial.state())


def analyse_flight_of(controller: str, sc: Scenario, flight, method: str = "exact") -> DynamicReport:
    """The wrenches along a recorded flight (a FlightResult of ``controller`` in ``sc``)."""
    model = attitude_model(controller, sc.vehicle, sc.gains(controller))
    return analyse_flight(controller, flight.series, sc.reference.build(), sc.vehicle, model, sc.timing.duration,
                          sc.timing.rate, flight.kpis.to_dict(), method)


def _rb(rotor: int, bound: str) -> str:
    return f"{rotor} {bound[:2]}" if rotor else "-"


def dynamic_table(name: str, r: DynamicReport) -> str:
    """Per attitude segment, the least margin of the flown, commanded and bandwidth wrenches (where,
    which rotor at which bound) and the samples and u_e share of u > u_max; then the runs of u > u_max."""
    k = r.kpis
    head = (f"{r.controller} in scenario {name}: {len(r.commanded.t)} control instants, e_p "
            f"{k.get('e_p', float('nan')):.4f} m, u_e {r.u_e:.4f} Hz; attitude loop {r.model.label}")
    w = max([len("segment")] + [len(s.label) for s in r.flown.segments])
    cols = ("flown (u held)", "commanded (G u)", "bandwidth reference")
    lines = [head, f"{'':<{w}} " + " ".join(f"{c:<24}" for c in cols) + " u > u_max (runs)",
             f"{'segment':<{w}} " + " ".join(f"{'margin':>8} {'t [s]':>7} {'rotor':<7}" for _ in cols)
             + f" {'samples':>7} {'u_e [Hz]':>8}"]
    up = r.upper()
    for i, s in enumerate(r.flown.segments):
        parts = [s, r.commanded.segments[i], r.bandwidth.segments[i]]
        runs = [x for x in up if x.segment == s.index]
        lines.append(f"{s.label:<{w}} " + " ".join(f"{x.margin_min:>8.4f} {x.t_min:>7.2f} {_rb(x.rotor, x.bound):<7}"
                                                   for x in parts)
                     + f" {sum(x.samples for x in runs):>7d} {sum(x.u_e_share for x in runs):>8.4f}")
    d = r.to_dict()
    lines.append("overall: " + "; ".join(
        f"{c} {d[c]['margin_min'] if d[c]['margin_min'] is None else round(d[c]['margin_min'], 4)} at "
        f"{d[c]['t_min']:.2f} s (segment {d[c]['segment']}, rotor {d[c]['rotor']} {d[c]['bound']})"
        for c in ("flown", "commanded", "bandwidth")))
    sat = d["saturation"]
    lines.append(f"u > u_max at {sat['instants_above_u_max']} instants ({sat['rotor_samples_above_u_max']} rotor "
                 f"samples in {len(up)} runs): u_e {r.u_e:.4f} Hz, {sat['u_e_from_runs_Hz']:.4f} Hz of it from the runs "
                 f"below; u < u_min at {sat['instants_below_u_min']} instants ({sat['rotor_samples_below_u_min']} rotor "
                 "samples; no part of u_e)")
    if up:
        lines.append(f"  {'rotor':>5} {'from [s]':>8} {'to [s]':>8} {'samples':>7} {'segment':>7} {'peak [Hz]':>9} "
                     f"{'u_e share [Hz]':>14}")
        for x in up:
            lines.append(f"  {x.rotor:>5d} {x.t_start:>8.2f} {x.t_end:>8.2f} {x.samples:>7d} {x.segment:>7d} "
                         f"{x.u_peak ** 0.5:>9.2f} {x.u_e_share:>14.4f}")
    return "\n".join(lines)


def write_dynamic_results(out: Path, name: str, reports: dict[str, DynamicReport], extra: dict) -> None:
    out = Path(out)
    write_json(out / "feasibility-dynamic.json",
               {"scenario": name, **extra, "controllers": {c: r.to_dict() for c, r in reports.items()}})
    for c, r in reports.items():
        atomic_write(out / f"feasibility-dynamic-{c}.csv", lambda f, r=r: _dynamic_csv(f, r))
    plot_dynamic(reports, out / "feasibility-dynamic.png", title=f"scenario {name}")


def _cells(rep: FeasibilityReport, k: int, wrench: slice | None = None) -> list[str]:
    if k >= len(rep.t):
        return [""] * (3 + (wrench.stop - wrench.start if wrench else 0))
    m = rep.margins
    cells = [repr(float(m.margin[k])) if np.isfinite(m.margin[k]) else "", str(int(m.rotor[k])), str(m.bound[k])]
    return cells + ([repr(float(x)) for x in rep.wrench[k, wrench]] if wrench else [])


def _dynamic_csv(f, r: DynamicReport) -> None:
    from tedhr_fmu.feasibility import segment_index
    f.write(",".join(DYNAMIC_CSV_COLUMNS) + "\n")
    t = r.bandwidth.t if len(r.bandwidth.t) >= len(r.commanded.t) else r.commanded.t
    seg = segment_index(t, [s.t_start for s in r.flown.segments])
    excess = r.excess
    for k in range(len(t)):
        f.write(",".join([repr(float(t[k])), str(int(seg[k]))] + _cells(r.flown, k, slice(0, 6))
                         + _cells(r.commanded, k) + _cells(r.bandwidth, k, slice(3, 6))
                         + [repr(float(excess[k])) if k < len(excess) else ""]) + "\n")


def plot_dynamic(reports: dict[str, DynamicReport], path: Path, title: str = "") -> None:
    """Per controller the three margins over time (log scale), the limit 1 and the runs of u > u_max."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(reports), 1, figsize=(10, 3.2 * len(reports)), squeeze=False, sharex=True)
    for ax, (c, r) in zip(axes[:, 0], reports.items()):
        for part, style in (("flown", dict(color="C0", lw=0.8)), ("commanded", dict(color="C1", lw=0.8)),
                            ("bandwidth", dict(color="k", lw=0.8, alpha=0.6, ls=":"))):
            rep = getattr(r, part)
            lam = np.where(np.isfinite(rep.margins.margin), rep.margins.margin, np.nan)
            ax.semilogy(rep.t, np.clip(lam, 1e-3, None), label=part, **style)
        for x in r.upper():
            ax.axvspan(x.t_start, x.t_end, color="r", alpha=0.25, lw=0)
        ax.axhline(1.0, color="r", lw=1.0, ls="--")
        ax.set_ylim(0.03, 100.0)
        ax.set_ylabel(f"{c}: margin [-]")
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s] (red: u > u_max)")
    axes[0, 0].set_title(f"{title}: wrench margins along the flight")
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=100), mode="wb")
    plt.close(fig)


def main_dynamic(args: argparse.Namespace) -> int:
    from .options import apply_overrides
    try:
        controllers = [c.strip() for c in (args.controller or "fc,hc").split(",") if c.strip()]
        bad = [c for c in controllers if c not in CONTROLLERS]
        if bad or not controllers:
            raise ValueError(f"--controller {args.controller!r}: choose among {', '.join(CONTROLLERS)}")
        profile = load_profile(args.profile)
        sc = apply_overrides(load_scenario(args.scenario, profile), seed=1 if args.seed is None else args.seed,
                             duration=args.duration, no_noise=args.no_noise, aerodynamics=args.aerodynamics)
        reports = {c: analyse_flight_of(c, sc, fly_core(c, sc), args.method) for c in dict.fromkeys(controllers)}
        out = Path(args.out) if args.out else Path("results") / (time.strftime("%Y%m%d-%H%M%S") + "-feasibility")
        name = Path(args.scenario).stem
        extra = {"profile": profile.to_dict(), "method": args.method, "duration": sc.timing.duration,
                 "seed": sc.sensors.seed}
        write_dynamic_results(out, name, reports, extra)
    except (ScenarioError, ProfileError, ParameterError, ValueError, OSError) as exc:
        print(f"tedhr feasibility: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"scenario": name, "profile": profile.name, "dynamic": True, "method": args.method,
                          "controllers": {c: r.to_dict() for c, r in reports.items()}}))
    else:
        print("\n\n".join(dynamic_table(name, r) for r in reports.values()))
        print(f"results in {out}/ (feasibility-dynamic.json, feasibility-dynamic-<controller>.csv, "
              "feasibility-dynamic.png)")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="A", help=f"built-in scenario ({', '.join(builtin_names())}) or a TOML "
                                                   "file (default A)")
    from .options import add_profile_argument
    add_profile_argument(p)
    p.add_argument("--duration", type=float, default=None, help="analysed duration [s] (default: the scenario's)")
    p.add_argument("--method", default="exact", choices=("exact", "lp"),
                   help="'exact': the closed-form ratio test (default); 'lp': scipy.optimize.linprog per sample "
                        "(the same margins, about 1 ms per sample)")
    p.add_argument("--out", default=None, help="results folder (default results/<timestamp>-feasibility)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--dynamic", action="store_true",
                   help="along the flight, not only the reference: fly each --controller in process and check the "
                        "wrench the flown motion needed, the controller's command and the reference with its "
                        "attitude steps filtered by the controller's attitude loop; where u exceeds u_max (u_e)")
    p.add_argument("--controller", default=None, metavar="LIST",
                   help="--dynamic: comma-separated controllers to fly (fc, hc, hcplus; default fc,hc)")
    p.add_argument("--seed", type=int, default=None, help="--dynamic: seed of noise and turbulence (default 1)")
    p.add_argument("--no-noise", action="store_true", help="--dynamic: no sensor noise")
    from .options import add_aerodynamics_argument
    add_aerodynamics_argument(p)


def main(args: argparse.Namespace) -> int:
    from .options import apply_overrides
    if args.dynamic:
        return main_dynamic(args)
    if args.controller is not None or args.seed is not None or args.no_noise or args.aerodynamics is not None:
        print("tedhr feasibility: error: --controller, --seed, --no-noise and --aerodynamics choose the flights "
              "of --dynamic",
              file=sys.stderr)
        return 2
    try:
        profile = load_profile(args.profile)
        sc = apply_overrides(load_scenario(args.scenario, profile), duration=args.duration)
        report = analyse_scenario(sc, args.method)
        out = Path(args.out) if args.out else Path("results") / (time.strftime("%Y%m%d-%H%M%S") + "-feasibility")
        name = Path(args.scenario).stem
        write_results(out, name, report, {"profile": profile.to_dict()})
    except (ScenarioError, ProfileError, ParameterError, ValueError, OSError) as exc:
        print(f"tedhr feasibility: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"scenario": name, "profile": profile.name, **report.to_dict()}))
    else:
        print(summary_table(report))
        print(f"results in {out}/ (feasibility.json, feasibility.csv, feasibility.png)")
    return 0


__all__ = ["analyse_scenario", "infeasibility_warnings", "summary_table", "write_results", "plot_margins",
           "fly_core", "analyse_flight_of", "dynamic_table", "write_dynamic_results", "plot_dynamic", "main_dynamic",
           "add_arguments", "main"]
