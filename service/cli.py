"""The `dibble` command line.

Each area of the project registers its own sub-commands through a module-level
``register(subparsers)`` function; this file only assembles them, so the engine,
the experiments, the calibration and the service client stay independent.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# Modules that contribute sub-commands, in the order they appear in --help.
COMMAND_MODULES = [
    "dem.commands",               # demo, verify, bench
    "dem.experiments.commands",   # aor, press, press-grid, measure
    "dem.calibration.commands",   # design, analyze, fit, calibrate, report
    "dem.diagnosis.commands",     # diagnose
    "service.commands",           # serve, worker, submit, jobs, status, cancel, fetch
]


class UsageError(Exception):
    """A bad argument or input: printed as one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dibble", description="Dibble: DEM calibration and validation for granular agricultural materials")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # an area not built yet
            if exc.name == name:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except (UsageError, ValueError, FileNotFoundError) as exc:
        print(f"dibble {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
