"""``tedhr sweep``: a robustness atlas, parameter sweeps flown as a campaign on Dask.

``--param KEY=SPEC`` (grammar: :mod:`tedhr_fmu.sweepspec`, docs/sweeps.md), repeated for a grid.
Each grid cell and controller is one configuration of the campaign store
(``<controller>-<scenario>@<key>=<value>,...``), flown ``--runs`` times by the campaign's own
machinery (:func:`tedhr_fmu.orchestrator.campaign.fly_missing`): one row per flight, resumable after
SIGKILL, the same Dask LocalCluster or ``--scheduler``, the same progress with ETA. The sweep
spec itself (scenario, axes, controllers, seed, backend, profile) is registered in the store,
so a changed spec under the same folder is refused; only ``--runs`` may grow.

Seeds: flight i of every cell of controller c on scenario S is seeded as flight i of the
campaign configuration ``c-S`` (common random numbers), so cells differ only in the swept
values and the cell holding the scenario's own values reproduces ``tedhr campaign
--configs c-S`` exactly.

Outputs in ``--out``: ``atlas.json``, ``atlas.csv`` (per cell and controller: divergence rate
with its 95 % Wilson interval, median and quartiles of e_p, e_a, u_n, u_e over the flights that
held, of ``diverged_at`` over those that diverged, the campaign's mean and std, and the smallest
feasibility margin of the cell's reference for the cell's plant), and the figures
``atlas_heatmaps.png`` (2-D sweeps) or ``atlas_lines.png`` (1-D sweeps).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sqlite3
import sys
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from tedhr_fmu import __version__
from tedhr_fmu.controllers import NAMES as CONTROLLERS
from tedhr_fmu.profiles import Profile, ProfileError, load_profile
from tedhr_fmu.scenarios import Scenario
from tedhr_fmu.sweepspec import (Axis, SweepError, base_value, cell, cell_label, check_axes, format_value, grid,
                                 parse_param)

from .campaign import CampaignError, Flights, cause_counts, causes_text, check_counts, closed, fly_missing, summarise
from .cluster import ClusterError, Scheduler, add_scheduler_arguments, interrupted, scheduler_option, store_failed
from .configs import parse_config
from .feasibility import analyse_scenario
from .results import atomic_write, sweep_temporaries, write_json
from .options import add_profile_argument, apply_overrides
from .run import BACKENDS
from .scenarios import ScenarioError, load_scenario
from .store import KPI_NAMES, Store, StoreError

CONFIDENCE = 0.95
SPEC_NAME = "sweep"
"""The store's configuration row that holds the sweep spec (a cell's name always holds '@')."""

STUDIES: dict[str, dict[str, Any]] = {
    "paper-robustness": {
        "description": "the paper's claim, HC holds in wind and FC does not, mapped: wind speed x gust amplitude "
                       "on scenario B, feedback delay x sensor noise on scenario A, FC against HC",
        "runs": 3,
        "parts": {
            "wind-gust": {"scenario": "B", "params": ["wind.w20=0,10,20,30", "wind.gust_scale=0,1,2,4"]},
            "delay-noise": {"scenario": "A", "params": ["timing.delay=0,0.012,0.02,0.03,0.04",
                                                        "sensors.noise_scale=0,1,3,10"]},
        },
    },
}
"""Built-in studies: each part is a sweep of its own in ``<out>/<part>``."""


def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (no continuity correction):
    (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), z the normal quantile at (1+confidence)/2."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"a proportion needs 0 <= k <= n and n >= 1, got k = {k}, n = {n}")
    z = NormalDist().inv_cdf((1 + confidence) / 2)
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z / d * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # the interval always holds p; at k = 0 or k = n rounding left it 1e-17 off (0 of 10 gave a lower
    # end of 2.8e-17), which made the plot's error bars negative
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


def _quartiles(vals: list[float]) -> dict[str, float | None]:
    if not vals:
        return {"median": None, "q25": None, "q75": None, "iqr": None}
    q25, med, q75 = (float(x) for x in np.percentile(np.asarray(vals, dtype=float), [25, 50, 75]))
    return {"median": med, "q25": q25, "q75": q75, "iqr": q75 - q25}


def cell_stats(rows: list[dict]) -> dict[str, Any]:
    """Divergence rate with its Wilson interval, quartiles of the KPIs (flights that held) and of
    diverged_at (flights that diverged), and the campaign's mean and std (:func:`summarise`)."""
    n = len(rows)
    k = sum(1 for r in rows if r["diverged"])
    lo, hi = wilson_interval(k, n)
    ok = [r for r in rows if not r["diverged"]]
    out: dict[str, Any] = {"runs": n, "diverged": k, "divergence_rate": k / n, "divergence_ci": [lo, hi],
                           "diverged_cause": cause_counts(rows)}
    for key in KPI_NAMES:
        out[key] = _quartiles([r[key] for r in ok if r[key] is not None])
    out["diverged_at"] = _quartiles([r["diverged_at"] for r in rows if r["diverged"]])
    out["campaign"] = summarise(rows)
    return out


def _feasibility(sc: Scenario, cache: dict[str, float | None]) -> float | None:
    """The smallest margin of the cell's reference for its plant (None: no hover inside the bounds)."""
    key = json.dumps([sc.reference.to_dict(), sc.vehicle.to_dict(), sc.timing.duration, sc.timing.rate],
                     sort_keys=True)
    if key not in cache:
        try:
            m = analyse_scenario(sc).margin_min
            cache[key] = m if math.isfinite(m) else None
        except ValueError:  # a vehicle that cannot hover inside its spin-rate bounds
            cache[key] = None
    return cache[key]


def run_sweep(scenario: str, controllers: list[str], axes: list[Axis], runs: int, seed: int, out: Path,
              workers: int | None = None, scheduler: Scheduler = None, backend: str = "core",
              duration: float | None = None, fmu_dir: str | None = None, quiet: bool = False,
              profile: Profile | None = None) -> dict:
    """Fly every cell of the grid (what the store lacks), then write the atlas and its figures."""
    check_counts(runs, workers)
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers or len(set(controllers)) != len(controllers):
        raise SweepError(f"--controllers {','.join(controllers)}: give distinct names among {', '.join(CONTROLLERS)}")
    profile = profile or load_profile()
    base = apply_overrides(load_scenario(scenario, profile), duration=duration)
    axes = check_axes(axes, base)
    if backend != "core" and any(a.key.startswith("mismatch.") for a in axes):
        raise SweepError("a mismatch key flies the controller on a model other than the plant: use --backend core")
    stem = Path(scenario).stem
    cells = []
    for assignment in grid(axes):
        plant, model = cell(base, assignment)
        # seeded as the campaign's configuration of the same controller and scenario argument
        cells.append((assignment, plant, [Flights(f"{c}-{stem}@{cell_label(assignment)}", c, plant,
                                                  parse_config(f"{c}-{scenario}").name, model) for c in controllers]))
    out = Path(out)
    store = Store(out / "store.sqlite")
    sweep_temporaries(out)  # half-written atlas files of a killed sweep
    try:
        store.register(SPEC_NAME, {"scenario": stem, "base": base.to_dict(),
                                   "axes": {a.key: list(a.values) for a in axes}, "axis_order": [a.key for a in axes],
                                   "controllers": list(controllers), "campaign_seed": seed, "backend": backend,
                                   "profile": profile.to_dict(), "version": __version__})
        fly_missing(store, [g for _, _, groups in cells for g in groups], runs, seed, backend, profile, fmu_dir,
                    workers, scheduler, quiet, label="sweep")
        cache: dict[str, float | None] = {}
        atlas = {"scenario": stem, "controllers": list(controllers), "axes": [a.to_dict() for a in axes],
                 "runs": runs, "campaign_seed": seed, "backend": backend, "profile": profile.name,
                 "confidence": CONFIDENCE, "base": {a.key: base_value(base, a.key) for a in axes},
                 "cells": [{"cell": assignment, "feasibility_margin_min": _feasibility(plant, cache),
                            "controllers": {g.controller: {"config": g.name, **cell_stats(store.rows(g.name, runs))}
                                            for g in groups}}
                           for assignment, plant, groups in cells]}
        write_atlas(atlas, out)
        return atlas
    finally:
        store.close()
        closed()


CSV_STATS = ("median", "q25", "q75")


def atlas_csv(atlas: dict) -> str:
    keys = [a["key"] for a in atlas["axes"]]
    head = [*keys, "controller", "runs", "diverged", "divergence_rate", "ci_low", "ci_high", "feasibility_margin_min",
            "diverged_cause"]
    head += [f"{k}_{s}" for k in (*KPI_NAMES, "diverged_at") for s in CSV_STATS]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for c in atlas["cells"]:
        for name, s in c["controllers"].items():
            m = c["feasibility_margin_min"]
            row = [c["cell"][k] for k in keys] + [name, s["runs"], s["diverged"], repr(s["divergence_rate"]),
                                                   repr(s["divergence_ci"][0]), repr(s["divergence_ci"][1]),
                                                   "" if m is None else repr(m),
                                                   " ".join(f"{c}:{k}" for c, k in s["diverged_cause"].items())]
            row += ["" if s[k][q] is None else repr(s[k][q]) for k in (*KPI_NAMES, "diverged_at") for q in CSV_STATS]
            w.writerow(row)
    return buf.getvalue()


def write_atlas(atlas: dict, out: Path) -> list[Path]:
    """atlas.json, atlas.csv and the figure(s); returns the figures written."""
    write_json(out / "atlas.json", atlas)
    atomic_write(out / "atlas.csv", lambda f: f.write(atlas_csv(atlas)))
    if len(atlas["axes"]) == 1:
        return [plot_lines(atlas, out / "atlas_lines.png")]
    if len(atlas["axes"]) == 2:
        return [plot_heatmaps(atlas, out / "atlas_heatmaps.png")]
    return []  # a grid of three or more axes: the atlas files only (docs/sweeps.md)


def _positions(values: list) -> tuple[np.ndarray, bool]:
    """Numeric axis values as they are; words (drag_law) at 0, 1, 2, ..."""
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    return (np.asarray(values, dtype=float), True) if numeric else (np.arange(len(values), dtype=float), False)


def _base_position(values: list, base: Any) -> float | None:
    """Where the base scenario's value sits along an axis (by index), None outside it."""
    if base in values:
        return float(values.index(base))
    pos, numeric = _positions(values)
    if not numeric or not isinstance(base, (int, float)) or not pos.min() <= base <= pos.max() or len(pos) < 2:
        return None
    order = np.argsort(pos)
    return float(np.interp(base, pos[order], np.arange(len(pos))[order]))


def _figure(rows: int, cols: int, size: tuple[float, float]):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(rows, cols, figsize=size, squeeze=False)
    return plt, fig, axes


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=100), mode="wb")
    plt.close(fig)
    return path


def _value(stats: dict, metric: str) -> float:
    v = stats["divergence_rate"] if metric == "divergence_rate" else stats[metric]["median"]
    return math.nan if v is None else float(v)


HEAT_METRICS = (("divergence_rate", "divergence rate [-]"), ("e_p", "median e_p [m]"))


def plot_heatmaps(atlas: dict, path: Path) -> Path:
    """Divergence rate and median e_p over the 2-D grid, the controllers side by side, the base
    scenario's cell marked by a star."""
    (ax_y, ax_x) = atlas["axes"]
    ny, nx = len(ax_y["values"]), len(ax_x["values"])
    ctrls = atlas["controllers"]
    plt, fig, axes = _figure(len(HEAT_METRICS), len(ctrls), (4.6 * len(ctrls) + 1, 3.8 * len(HEAT_METRICS)))
    by = {(tuple(c["cell"].values())): c for c in atlas["cells"]}
    bx = _base_position(ax_x["values"], atlas["base"][ax_x["key"]])
    byy = _base_position(ax_y["values"], atlas["base"][ax_y["key"]])
    for row, (metric, label) in enumerate(HEAT_METRICS):
        grids = {c: np.array([[_value(by[(vy, vx)]["controllers"][c], metric) for vx in ax_x["values"]]
                              for vy in ax_y["values"]]) for c in ctrls}
        finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()])
        vmin, vmax = (0.0, 1.0) if metric == "divergence_rate" else (
            (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0))
        for col, c in enumerate(ctrls):
            ax = axes[row, col]
            # a cell where every flight diverged has no e_p: grey
            cmap = plt.get_cmap("magma_r" if metric == "divergence_rate" else "viridis").with_extremes(bad="lightgrey")
            im = ax.imshow(np.ma.masked_invalid(grids[c]), origin="lower", aspect="auto", cmap=cmap,
                           vmin=vmin, vmax=vmax if vmax > vmin else vmin + 1e-12)
            for (i, j), v in np.ndenumerate(grids[c]):
                # white on the dark end of each map (magma_r: high; viridis: low)
                dark = math.isfinite(v) and ((v > (vmin + vmax) / 2) == (metric == "divergence_rate"))
                ax.text(j, i, "all div." if not math.isfinite(v) else f"{v:.2g}", ha="center", va="center",
                        fontsize=7, color="white" if dark else "black")
            ax.set_xticks(range(nx), [format_value(v) for v in ax_x["values"]])
            ax.set_yticks(range(ny), [format_value(v) for v in ax_y["values"]])
            ax.set_xlabel(ax_x["key"])
            ax.set_ylabel(ax_y["key"])
            ax.set_title(f"{c.upper()}: {label}")
            if bx is not None and byy is not None:  # a frame round the base cell, a star between cells
                mark = f"scenario {atlas['scenario']}"
                if bx.is_integer() and byy.is_integer():
                    from matplotlib.patches import Rectangle
                    ax.add_patch(Rectangle((bx - 0.5, byy - 0.5), 1, 1, fill=False, edgecolor="cyan", lw=3,
                                           label=mark))
                else:
                    ax.plot([bx], [byy], marker="*", markersize=14, color="cyan", markeredgecolor="black",
                            linestyle="none", label=mark)
                ax.legend(loc="upper left", fontsize=7, framealpha=0.7)
            fig.colorbar(im, ax=ax, fraction=0.046)
    fig.suptitle(f"tedhr sweep on scenario {atlas['scenario']}: {atlas['runs']} flights per cell and controller")
    return _save(plt, fig, path)


def plot_lines(atlas: dict, path: Path) -> Path:
    """Divergence rate (95 % Wilson interval as error bars) and median e_p (interquartile band)
    along a 1-D sweep, one line per controller, the base scenario's value dashed."""
    (axis,) = atlas["axes"]
    values = axis["values"]
    x, numeric = _positions(values)
    plt, fig, axes = _figure(1, 2, (11, 4))
    # the controllers' error bars side by side, not on top of each other
    step = 0.015 * (float(np.ptp(x)) or 1.0)
    for n, c in enumerate(atlas["controllers"]):
        dodge = (n - (len(atlas["controllers"]) - 1) / 2) * step
        st = [cl["controllers"][c] for cl in atlas["cells"]]
        rate = np.array([s["divergence_rate"] for s in st])
        lo = np.array([s["divergence_ci"][0] for s in st])
        hi = np.array([s["divergence_ci"][1] for s in st])
        line = axes[0, 0].errorbar(x + dodge, rate, yerr=[rate - lo, hi - rate], marker="o", capsize=3, label=c.upper())
        med = np.array([_value(s, "e_p") for s in st])
        q25 = np.array([math.nan if s["e_p"]["q25"] is None else s["e_p"]["q25"] for s in st])
        q75 = np.array([math.nan if s["e_p"]["q75"] is None else s["e_p"]["q75"] for s in st])
        color = line[0].get_color()
        axes[0, 1].plot(x, med, marker="o", color=color, label=c.upper())
        axes[0, 1].fill_between(x, q25, q75, color=color, alpha=0.2)
    b = atlas["base"][axis["key"]]
    bpos = (float(b) if numeric and isinstance(b, (int, float)) else _base_position(values, b))
    for ax, title in zip(axes[0], ("divergence rate [-] (95 % Wilson interval)", "median e_p [m] (IQR band)")):
        if bpos is not None:
            ax.axvline(bpos, color="grey", linestyle="--", label=f"scenario {atlas['scenario']}")
        if not numeric:
            ax.set_xticks(x, [format_value(v) for v in values])
        ax.set_xlabel(axis["key"])
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].set_ylim(-0.05, 1.05)
    fig.suptitle(f"tedhr sweep on scenario {atlas['scenario']}: {atlas['runs']} flights per value and controller")
    return _save(plt, fig, path)


def run_study(name: str, out: Path, runs: int | None = None, **kwargs: Any) -> dict:
    """Every part of a built-in study, each a sweep in ``<out>/<part>``."""
    if name not in STUDIES:
        raise SweepError(f"--study {name}: unknown; built-in studies: {', '.join(STUDIES)}")
    study = STUDIES[name]
    return {part: run_sweep(spec["scenario"], ["fc", "hc"], [parse_param(p) for p in spec["params"]],
                            runs or study["runs"], out=Path(out) / part, **kwargs)
            for part, spec in study["parts"].items()}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=None, help="built-in scenario or a TOML file, the grid's base (default B)")
    p.add_argument("--controllers", default=None, help=f"comma-separated, among {', '.join(CONTROLLERS)} "
                   "(default fc,hc)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=SPEC",
                   help="a swept key and its values: lo:hi:n, log:lo:hi:n or a comma list (repeat for a grid), "
                        "e.g. wind.w20=0:20:11, wind.gust_scale=0:3:7, timing.delay=0:0.04:5, "
                        "sensors.noise_scale=log:0.1:10:5, mismatch.mass=0.8:1.2:5, vehicle.drag_law=paper,quadratic "
                        "(docs/sweeps.md)")
    p.add_argument("--study", default=None, choices=sorted(STUDIES),
                   help="a built-in study instead of --param (paper-robustness: wind x gust on B, delay x noise "
                        "on A, FC against HC)")
    p.add_argument("--runs", type=int, default=None, help="flights per cell and controller (default 20; a study's own)")
    add_profile_argument(p)
    p.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: every core)")
    add_scheduler_arguments(p)
    p.add_argument("--out", default=None, help="sweep folder (default ./sweep, or ./sweep-<study>); rerun to resume")
    p.add_argument("--backend", default="fmu", choices=BACKENDS,
                   help="'fmu': through the FMUs (default); 'core': the same loop in process (mismatch keys need it)")
    p.add_argument("--fmu-dir", default=None, help="folder of built FMUs for --backend fmu")
    p.add_argument("--duration", type=float, default=None, help="flight duration [s] (default: the scenario's)")
    p.add_argument("--json", action="store_true", help="print the atlas as one JSON object")
    p.add_argument("--quiet", action="store_true")


def _summary(atlas: dict) -> str:
    keys = [a["key"] for a in atlas["axes"]]
    lines = [f"| {' | '.join(keys)} | controller | diverged | rate (95 % CI) | median e_p [m] | median u_e [Hz] "
             "| min margin |", "|" + "---|" * (len(keys) + 6)]
    for c in atlas["cells"]:
        for name, s in c["controllers"].items():
            m = c["feasibility_margin_min"]
            ep, ue = s["e_p"]["median"], s["u_e"]["median"]
            causes = f" ({causes_text(s['diverged_cause'])})" if s["diverged"] else ""
            lines.append(f"| {' | '.join(format_value(c['cell'][k]) for k in keys)} | {name} | {s['diverged']}/"
                         f"{s['runs']}{causes} | {s['divergence_rate']:.2f} ({s['divergence_ci'][0]:.2f}-"
                         f"{s['divergence_ci'][1]:.2f}) | {'--' if ep is None else f'{ep:.4g}'} | "
                         f"{'--' if ue is None else f'{ue:.4g}'} | {'--' if m is None else f'{m:.3f}'} |")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else Path(f"sweep-{args.study}" if args.study else "sweep")
    try:
        common = dict(seed=args.seed, workers=args.workers, scheduler=scheduler_option(args), backend=args.backend,
                      duration=args.duration, fmu_dir=args.fmu_dir, quiet=args.quiet or args.json,
                      profile=load_profile(args.profile))
        if args.study:
            if args.param or args.scenario or args.controllers:
                raise SweepError("--study chooses its own scenarios, parameters and controllers: give either "
                                 "--study or --scenario/--controllers/--param")
            result: dict = run_study(args.study, out, args.runs, **common)
            atlases = {f"{out}/{part}": a for part, a in result.items()}
        else:
            axes = [parse_param(p) for p in args.param]
            controllers = [c.strip() for c in (args.controllers or "fc,hc").split(",") if c.strip()]
            result = run_sweep(args.scenario or "B", controllers, axes, 20 if args.runs is None else args.runs,
                               out=out, **common)
            atlases = {str(out): result}
    except KeyboardInterrupt:
        return interrupted("sweep", out)
    except (SweepError, CampaignError, ClusterError, StoreError, ScenarioError, ProfileError, ValueError) as exc:
        print(f"tedhr sweep: error: {exc}", file=sys.stderr)
        return 2
    except sqlite3.DatabaseError as exc:
        return store_failed("sweep", out, exc)
    except OSError as exc:
        print(f"tedhr sweep: error: cannot write to {out}: {exc.strerror or exc} ({exc.filename or out}); "
              "choose a writable --out folder", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    elif not args.quiet:
        for folder, atlas in atlases.items():
            print(_summary(atlas))
            print(f"atlas in {folder}/ (atlas.json, atlas.csv, figures, store.sqlite)\n")
    return 0


__all__ = ["run_sweep", "run_study", "wilson_interval", "cell_stats", "write_atlas", "plot_heatmaps", "plot_lines",
           "STUDIES", "main", "add_arguments"]
