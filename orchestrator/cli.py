"""The ``tedhr`` command line. Subcommands are thin: they parse, then call the packages."""

from __future__ import annotations

import argparse
import importlib
import sys

from tedhr_fmu import __version__


# Each subcommand: (name, module, its entry point, help, description). The module defines
# ``add_arguments(parser)``; modules are imported when the parser is built, their heavy
# dependencies (pythonfmu, Dask, fmpy) only inside the entry points.
COMMANDS: tuple[tuple[str, str, str, str, str], ...] = (
    ("run", "tedhr_fmu.orchestrator.run", "main",
     "fly configurations and print the KPI table (default: fc-ideal, fc-A, hc-A)",
     "Fly the paper's configurations (default: scenario A with FC-ideal, FC and HC, one seeded run each), "
     "print e_p, e_a, u_n, u_e and divergence, write time series, KPIs and figures to a results folder."),
    ("campaign", "tedhr_fmu.orchestrator.campaign", "main",
     "Monte-Carlo flights on Dask, resumable (default: the paper's table, 500 runs each)",
     "Run N seeded flights per configuration on a Dask cluster (embedded LocalCluster or --scheduler), store "
     "each as it finishes, resume on rerun, and write the paper's table."),
    ("sweep", "tedhr_fmu.orchestrator.sweep", "main",
     "a robustness atlas: parameter sweeps (grids) flown as a campaign",
     "Sweep scenario or profile keys (--param KEY=SPEC, repeat for a grid), fly every cell and controller "
     "--runs times as a resumable campaign, write atlas.json, atlas.csv and heat maps or line plots "
     "(docs/sweeps.md)."),
    ("feasibility", "tedhr_fmu.orchestrator.feasibility", "main",
     "the wrench a scenario's reference needs against what the rotors can give, per sample",
     "For every 100 Hz sample of the scenario's reference: the body wrench the flat reference needs "
     "(eq:diff_input) against {[F; M] u : u_min <= u <= u_max}; prints per attitude segment the smallest "
     "margin (the largest scale of the needed wrench about hover that stays feasible; < 1 is infeasible), "
     "the binding rotor and bound, and writes the margin over time. --dynamic: the same along flown flights "
     "(the wrench the motion needed, the controller's command, the steps at its bandwidth) and where u_e comes from."),
    ("build-fmus", "tedhr_fmu.fmus.build", "run",
     "build the FMUs (pythonfmu, FMI 2.0 co-simulation) into a folder",
     "Build TedhrPlant, TedhrWind, TedhrReference, TedhrSensors, TedhrFC and TedhrHC with pythonfmu, each "
     "carrying the tedhr_fmu package, with SI units declared in the model description."),
    ("export-ssp", "tedhr_fmu.fmus.ssp", "run",
     "write the closed loop as an SSP 1.0 package (SystemStructure.ssd + the FMUs)",
     "Write an SSP 1.0 package with the closed loop of reference, sensors, controller, plant and wind FMUs, "
     "their connectors (types, units), connections, parameter bindings and the default experiment; validated "
     "against the SSP 1.0 schema. The 12 ms feedback delay is not part of SSP 1.0: a plain SSP master "
     "connects the feedback without it."),
)

PLUGIN_GROUP = "tedhr_fmu.commands"
"""Entry points of this group add subcommands: each names a module with ``add_arguments(parser)``,
``main(args)``, ``HELP`` and ``DESCRIPTION`` (the MAVLink bridge adds ``tedhr bridge`` so, which keeps
the orchestrator from importing the bridge; pyproject.toml declares it)."""


def commands() -> tuple[tuple[str, str, str, str, str], ...]:
    """:data:`COMMANDS` and those of the :data:`PLUGIN_GROUP` entry points, by name after them."""
    from importlib.metadata import entry_points
    extra = []
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        if any(ep.name == c[0] for c in COMMANDS + tuple(extra)):
            continue  # a second installation's entry point of the same command
        module = importlib.import_module(ep.value)
        extra.append((ep.name, ep.value, "main", module.HELP, module.DESCRIPTION))
    return COMMANDS + tuple(extra)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedhr",
        description="TedHR co-simulation suite: FMUs of a tilted hexarotor, its flatness-based and "
                    "hierarchical controllers, an fmpy orchestrator and a MAVLink bridge.")
    parser.add_argument("--version", action="version", version=f"tedhr-fmu {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, _, help_, description in commands():
        importlib.import_module(module).add_arguments(sub.add_parser(name, help=help_, description=description))
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from tedhr_fmu.orchestrator.host.progress import quiet_notices
    for name, module, entry, _, _ in commands():
        if args.command == name:
            # --quiet (and --json, which implies no progress) also silences notices written below
            # the command (the FMUs' build)
            with quiet_notices(bool(getattr(args, "quiet", False) or getattr(args, "json", False))):
                return getattr(importlib.import_module(module), entry)(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
