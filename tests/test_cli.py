"""The command line's table of sub-commands, and a command that imports only its own module."""
import argparse
import importlib
import subprocess
import sys

from service.cli import COMMAND_MODULES, build_parser


def test_the_command_table_names_what_each_module_registers():
    for name, commands in COMMAND_MODULES.items():
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers(dest="command")
        importlib.import_module(name).register(sub)
        assert tuple(sub.choices) == commands, name
    everything = build_parser()
    sub = next(a for a in everything._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == [c for commands in COMMAND_MODULES.values() for c in commands]


def test_one_command_parses_with_its_module_alone():
    args = build_parser("bench").parse_args(["bench", "--state", "x.txt", "--threads", "2"])
    assert args.command == "bench" and args.threads == 2
    # in a fresh interpreter: `dibble bench` loads none of the calibration's or service's libraries
    code = ("import sys; from service.cli import build_parser; build_parser('bench'); "
            "print(sorted(m for m in ('sklearn', 'statsmodels', 'scipy.stats', 'fastapi', 'deap', 'pyDOE3') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
