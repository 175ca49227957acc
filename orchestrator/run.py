"""``tedhr run``: fly configurations, print the KPI table, write the results folder.

Results folder layout (``--out``, default ``results/<timestamp>``):
    kpis.json                 {configuration: {e_p, e_a, u_n, u_e, diverged[, diverged_at, diverged_cause], samples}}
                              (standard JSON: a KPI without samples is null)
    <configuration>.csv       time series, one header row of names with units (the name with any
                              character that could leave the folder, such as "/", made "_")
    pose.png, mismatch.png    figures like the paper's, configurations side by side
    run.json                  the settings of the run: configurations, overrides, CSV file names,
                              every section of every scenario and where each value came from
                              ("sources": default, profile NAME, scenario NAME or option --X), written last
The folder is written whole: into a hidden ``.<name>.part-<pid>`` beside it that replaces it
when complete (:func:`tedhr_fmu.orchestrator.results.staged_folder`), so a reused ``--out`` holds only the
last run's files and a killed run leaves only that hidden folder, swept by the next run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from tedhr_fmu.controllers import make_controller
from tedhr_fmu.loop import FlightResult, simulate
from tedhr_fmu.params import ParameterError, VehicleParams
from tedhr_fmu.profiles import Profile, ProfileError, load_profile
from tedhr_fmu.scenarios import Scenario

from .configs import DEFAULT_RUN, PAPER_TABLE, Config, parse_config
from .host.progress import Progress
from .results import check_results_folder, file_name, kpi_table, staged_folder, write_json, write_series_csv
from .options import add_aerodynamics_argument, add_profile_argument, apply_overrides, override_sources
from .scenarios import ScenarioError, builtin_names, load_scenario, scenario_sources

BACKENDS = ("fmu", "core")


class RunError(RuntimeError):
    """A run cannot proceed; the message says what to do."""


def fly(controller: str, sc: Scenario, backend: str = "core", progress=None, fmu_dir: Path | None = None,
        hil: str | None = None, model: VehicleParams | None = None, record: bool = True) -> FlightResult:
    """One flight of a controller in a scenario, through the FMUs or in process; ``hil`` replaces the
    controller FMU by a ``tedhr bridge --mode hil`` at that pymavlink URL (FMU backend); ``model``: the
    vehicle the controller is built for when it is not the plant's (model mismatch, core backend);
    ``record=False``: the KPIs only, no time series (what a campaign keeps)."""
    if hil is not None and backend != "fmu":
        raise RunError("--hil-bridge replaces the controller FMU: use it with --backend fmu")
    if model is not None and backend != "core":
        raise RunError("a controller model that differs from the plant (model mismatch) needs --backend core")
    if backend == "core":
        return simulate(make_controller(controller, model or sc.vehicle, sc.gains(controller), sc.timing.rate),
                        sc.reference.build(),
                        vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors, timing=sc.timing, kpi=sc.kpi,
                        x0=sc.initial.state(), progress=progress, record=record)
    if backend == "fmu":
        from .host.cache import fly_fmus
        return fly_fmus(controller, sc, fmu_dir=fmu_dir, progress=progress, hil=hil, record=record)
    raise RunError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")


def run(configs: list[Config], overrides: dict[str, Any], out: Path | None, backend: str = "core",
        quiet: bool = False, as_json: bool = False, plots: bool = True, fmu_dir: Path | None = None,
        hil: str | None = None, profile: Profile | None = None) -> dict:
    profile = profile or load_profile()
    scenarios = {c.name: apply_overrides(load_scenario(c.scenario, profile), **overrides) for c in configs}
    for line in feasibility_warnings({Path(c.scenario).stem: scenarios[c.name] for c in configs}):
        print(f"tedhr run: warning: {line}", file=sys.stderr)
    if out is not None:
        check_results_folder(Path(out), "run.json")  # before the flights, not after them
    results: dict[str, FlightResult] = {}
    for c in configs:
        bar = Progress(c.name, quiet=quiet or as_json)
        # a flight that reports progress runs on the timeline's driver: only where a bar is drawn
        results[c.name] = fly(c.controller, scenarios[c.name], backend, bar if bar.live else None, fmu_dir, hil)
        bar.done()
    kpis = {name: r.kpis.to_dict() for name, r in results.items()}
    if out is not None:
        files = {name: file_name(name) for name in results}
        if len(set(files.values())) != len(files):
            raise RunError(f"configurations {sorted(files)} give the same file names; rename the scenario files")
        with staged_folder(Path(out), "run.json") as stage:  # the folder appears whole, or not at all
            for name, r in results.items():
                if len(r.series.get("t", [])):
                    write_series_csv(stage / f"{files[name]}.csv", r.column_names(), r.table())
            if plots:
                from .plots import plot_flights
                plot_flights({n: r.series for n, r in results.items() if len(r.series.get("t", []))}, stage,
                             title=", ".join(results))
            write_json(stage / "kpis.json", kpis)
            write_json(stage / "run.json", {"configs": [c.name for c in configs], "backend": backend,
                                             "overrides": overrides, "files": files, "profile": profile.to_dict(),
                                             "scenarios": {n: _scenario_dict(s) for n, s in scenarios.items()},
                                             "sources": {c.name: override_sources(scenario_sources(c.scenario, profile),
                                                                                  overrides) for c in configs}})
    return kpis


def feasibility_warnings(scenarios: dict[str, Scenario]) -> list[str]:
    """What each distinct scenario asks beyond the rotors' wrenches (time, segment, margin)."""
    from .feasibility import analyse_scenario, infeasibility_warnings
    out: list[str] = []
    for name, sc in scenarios.items():
        try:
            out += infeasibility_warnings(name, analyse_scenario(sc))
        except ValueError as exc:  # e.g. a vehicle that cannot hover inside its spin-rate bounds
            out.append(f"scenario {name}: no feasibility check ({exc})")
    return out


def _scenario_dict(sc: Scenario) -> dict:
    """The whole scenario, every section and field (:meth:`Scenario.to_dict`): what run.json records
    and a campaign fingerprints, so a changed vehicle, timing or sensor value is never mixed in."""
    return sc.to_dict()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=None,
                   help=f"built-in scenario ({', '.join(builtin_names())}) or a TOML file; "
                        "default: the paper's scenario A comparison fc-ideal, fc-A, hc-A")
    add_profile_argument(p)
    p.add_argument("--controller", default=None, choices=("fc", "hc", "hcplus"),
                   help="controller (default: fc and hc; with --scenario A and no --controller the default set)")
    p.add_argument("--config", action="append", default=None, metavar="NAME",
                   help="configuration <controller>-<scenario> (repeatable), e.g. hcplus-C")
    p.add_argument("--seed", type=int, default=1, help="seed of noise and turbulence (default 1)")
    p.add_argument("--delay", type=float, default=None, help="feedback delay t_f [s] (default 0.012)")
    p.add_argument("--duration", type=float, default=None, help="flight duration [s] (default 60)")
    p.add_argument("--no-noise", action="store_true", help="no sensor noise")
    p.add_argument("--no-wind", action="store_true", help="no shear, turbulence or gust")
    add_aerodynamics_argument(p)
    p.add_argument("--out", default=None, help="results folder (default results/<timestamp>)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--backend", default="fmu", choices=BACKENDS,
                   help="'fmu': through the built FMUs with fmpy (default); 'core': the same loop in process")
    p.add_argument("--fmu-dir", default=None, help="folder of built FMUs (default fmus/build, built if missing)")
    p.add_argument("--hil-bridge", default=None, metavar="URL",
                   help="replace the controller FMU by a `tedhr bridge --mode hil` at this pymavlink URL, "
                        "e.g. udpout:127.0.0.1:14560 (lockstep over MAVLink)")
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by configuration")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no table")


def select_configs(args: argparse.Namespace) -> list[Config]:
    if args.config:
        return [parse_config(c) for c in args.config]
    if args.scenario is None and args.controller is None:
        return [parse_config(c) for c in DEFAULT_RUN]
    scenario = args.scenario or "A"
    controllers = [args.controller] if args.controller else ["fc", "hc"]
    return [Config(f"{c}-{Path(scenario).stem}", c, scenario) for c in controllers]


def main(args: argparse.Namespace) -> int:
    try:
        configs = select_configs(args)
        overrides = {"seed": args.seed, "delay": args.delay, "duration": args.duration,
                     "no_noise": args.no_noise, "no_wind": args.no_wind,
                     "aerodynamics": args.aerodynamics}
        out = Path(args.out) if args.out else Path("results") / time.strftime("%Y%m%d-%H%M%S")
        t0 = time.perf_counter()
        kpis = run(configs, overrides, out, backend=args.backend, quiet=args.quiet, as_json=args.json,
                   plots=not args.no_plots, fmu_dir=Path(args.fmu_dir) if args.fmu_dir else None,
                   hil=args.hil_bridge, profile=load_profile(args.profile))
    except (ScenarioError, ProfileError, ParameterError, RunError, ValueError, RuntimeError, OSError) as exc:
        # FmuMissing and FMU errors are RuntimeErrors with a message naming the FMU and what to do
        print(f"tedhr run: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(kpis))
    elif not args.quiet:
        print(kpi_table(kpis, PAPER_TABLE))
        print(f"\n{len(configs)} flight(s) in {time.perf_counter() - t0:.1f} s; results in {out}/")
        for path in written_files(out):
            print(f"  {path}")
    return 0


def written_files(out: Path) -> list[Path]:
    """The files of the results folder ``out`` as the run left them (CSVs, kpis.json, figures, run.json;
    the folder holds this run's files only, :func:`~tedhr_fmu.orchestrator.results.staged_folder`)."""
    order = {".csv": 0, ".json": 1, ".png": 2}
    files = [p for p in Path(out).iterdir() if p.is_file()] if Path(out).is_dir() else []
    return sorted(files, key=lambda p: (order.get(p.suffix, 3), p.name == "run.json", p.name))
