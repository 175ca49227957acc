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
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
