"""The `dibble` command line.

Each area of the project registers its own sub-commands through a module-level
``register(subparsers)`` function; this file only assembles them, so the engine,
the experiments, the calibration and the service client stay independent.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# Modules that contribute sub-commands, in the order they appear in --help, each with the
# sub-commands it registers (a test holds this table to what the modules register): a command
# imports only its own module, so `dibble bench` does not wait for the calibration's and the
# service's libraries (scikit-learn, statsmodels, scipy.stats, FastAPI: about 2 s) to load.
COMMAND_MODULES = {
    "dem.commands": ("demo", "verify", "bench"),
    "dem.experiments.commands": ("aor", "press", "press-grid", "measure"),
    "dem.calibration.commands": ("design", "analyze", "fit", "calibrate", "report"),
    "dem.diagnosis.commands": ("diagnose",),
    "service.commands": ("serve", "worker", "submit", "jobs", "status", "cancel", "fetch"),
}


class UsageError(Exception):
    """A bad argument or input: printed as one line, exit code 2."""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every sub-command, or, given ``command``, of that one only (its module
    alone is imported)."""
    parser = argparse.ArgumentParser(
        prog="dibble", description="Dibble: DEM calibration and validation for granular agricultural materials")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, commands in COMMAND_MODULES.items():
        if command is not None and command not in commands:
            continue
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # an area not built yet
            if exc.name == name:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    known = {c for commands in COMMAND_MODULES.values() for c in commands}
    parser = build_parser(argv[0] if argv and argv[0] in known else None)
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
