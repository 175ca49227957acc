"""The ``tedhr`` command line. Subcommands are thin: they parse, then call the packages."""

from __future__ import annotations

import argparse
import sys

from tedhr_fmu import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedhr",
        description="TedHR co-simulation suite: FMUs of a tilted hexarotor, its flatness-based and "
                    "hierarchical controllers, an fmpy orchestrator and a MAVLink bridge.")
    parser.add_argument("--version", action="version", version=f"tedhr-fmu {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    from . import run as run_cmd
    run_cmd.add_arguments(sub.add_parser(
        "run", help="fly configurations and print the KPI table (default: fc-ideal, fc-A, hc-A)",
        description="Fly the paper's configurations (default: scenario A with FC-ideal, FC and HC, one "
                    "seeded run each), print e_p, e_a, u_n, u_e and divergence, write time series, "
                    "KPIs and figures to a results folder."))
    from . import campaign
    campaign.add_arguments(sub.add_parser(
        "campaign", help="Monte-Carlo flights on Dask, resumable (default: the paper's table, 500 runs each)",
        description="Run N seeded flights per configuration on a Dask cluster (embedded LocalCluster or "
                    "--scheduler), store each as it finishes, resume on rerun, and write the paper's table."))
    from . import sweep
    sweep.add_arguments(sub.add_parser(
        "sweep", help="a robustness atlas: parameter sweeps (grids) flown as a campaign",
        description="Sweep scenario or profile keys (--param KEY=SPEC, repeat for a grid), fly every cell "
                    "and controller --runs times as a resumable campaign, write atlas.json, atlas.csv and "
                    "heat maps or line plots (docs/sweeps.md)."))
    from . import feasibility
    feasibility.add_arguments(sub.add_parser(
        "feasibility", help="the wrench a scenario's reference needs against what the rotors can give, per sample",
        description="For every 100 Hz sample of the scenario's reference: the body wrench the flat reference needs "
                    "(eq:diff_input) against {[F; M] u : u_min <= u <= u_max}; prints per attitude segment the "
                    "smallest margin (the largest scale of the needed wrench about hover that stays feasible; < 1 is "
                    "infeasible), the binding rotor and bound, and writes the margin over time."))
    p = sub.add_parser("build-fmus", help="build the FMUs (pythonfmu, FMI 2.0 co-simulation) into a folder",
                       description="Build TedhrPlant, TedhrWind, TedhrReference, TedhrSensors, TedhrFC and "
                                   "TedhrHC with pythonfmu, each carrying the tedhr_fmu package, with SI units "
                                   "declared in the model description.")
    p.add_argument("--out", default=None, help="output folder (default fmus/build/)")
    p.add_argument("--only", nargs="*", default=None, metavar="MODEL",
                   help="build only these models (e.g. TedhrPlant TedhrHC)")
    p.add_argument("--profile", default=None, metavar="NAME|FILE",
                   help="a profile whose vehicle and gains become the FMUs' start values (default: the core's "
                        "defaults)")
    from fmus import ssp
    ssp.add_arguments(sub.add_parser(
        "export-ssp", help="write the closed loop as an SSP 1.0 package (SystemStructure.ssd + the FMUs)",
        description="Write an SSP 1.0 package with the closed loop of reference, sensors, controller, plant and "
                    "wind FMUs, their connectors (types, units), connections, parameter bindings and the default "
                    "experiment; validated against the SSP 1.0 schema. The 12 ms feedback delay is not part of "
                    "SSP 1.0: a plain SSP master connects the feedback without it."))
    from mavlink_bridge import cli as bridge_cli
    bridge_cli.add_arguments(sub.add_parser(
        "bridge", help="the controller as a PX4-like vehicle over MAVLink 2/UDP (sitl or hil)",
        description="Run the TedHR controller as flight software over MAVLink 2 (common dialect): sitl "
                    "simulates the vehicle here at 100 Hz in real time (--speed), hil steps the controller in "
                    "lockstep with HIL_STATE_QUATERNION from an external simulator. See mavlink_bridge/README.md."))
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if args.command == "run":
        from . import run as run_cmd
        return run_cmd.main(args)
    if args.command == "campaign":
        from . import campaign
        return campaign.main(args)
    if args.command == "sweep":
        from . import sweep
        return sweep.main(args)
    if args.command == "feasibility":
        from . import feasibility
        return feasibility.main(args)
    if args.command == "bridge":
        from mavlink_bridge import cli as bridge_cli
        return bridge_cli.main(args)
    if args.command == "build-fmus":
        from fmus.build import run  # lazy: pythonfmu is needed only here
        return run(args)
    if args.command == "export-ssp":
        from fmus.ssp import run as export
        return export(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
