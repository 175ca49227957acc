"""``tedhr feasibility``: is a scenario's reference feasible for the vehicle? (:mod:`tedhr_fmu.feasibility`)

Prints, per attitude segment, the smallest margin lambda* (the largest scale of the needed
wrench's deviation from hover that the rotors can give; < 1 is infeasible), where it is reached,
the binding rotor and bound; ``--json`` prints the same as one object. The results folder
(``--out``) holds ``feasibility.json``, ``feasibility.csv`` (every 100 Hz sample: margin, binding
rotor and bound, needed wrench) and ``feasibility.png`` (the margin over time).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from tedhr_fmu.feasibility import FeasibilityReport, analyse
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


def main(args: argparse.Namespace) -> int:
    from .options import apply_overrides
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
           "add_arguments", "main"]
