"""The command line's table of sub-commands, a command that imports only its own module, and
output paths checked before any run."""
import argparse
import importlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from service.cli import COMMAND_MODULES, build_parser, main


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


# -- issue 32: a bad --out fails up front, before any simulation, and leaves nothing -------
def _writable(folder: Path) -> bool:
    try:
        tempfile.TemporaryFile(dir=folder).close()
        return True
    except OSError:
        return False


@pytest.fixture
def read_only(tmp_path):
    """A folder this process cannot write in: a chmod 555 one, or /sys where we are root."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        if not _writable(folder):
            yield folder
        elif Path("/sys").is_dir() and not _writable(Path("/sys")):
            yield Path("/sys")
        else:
            pytest.skip("no read-only folder here")
    finally:
        folder.chmod(0o755)


@pytest.fixture
def no_simulation(monkeypatch):
    """Record the experiments' run calls (the CLI passes them its checked --out)."""
    from dem.calibration import campaign
    from dem.experiments import angle_of_repose, pressing

    calls = []

    def run(name):
        def record(*args, **kwargs):
            calls.append((name, args, kwargs))
            return {"png": "x.png"}
        return record

    monkeypatch.setattr(angle_of_repose, "run_aor", run("aor"))
    monkeypatch.setattr(pressing, "run_press", run("press"))
    monkeypatch.setattr(campaign.Campaign, "run", lambda self: calls.append(("calibrate",)))
    return calls


COMMANDS = {
    "press": ["press", "--depth-mm", "5", "--speed-mm-s", "6", "--fidelity", "quick", "--json"],
    "aor": ["aor", "--fidelity", "quick", "--json"],
    "calibrate": ["calibrate", "--fidelity", "quick", "--response", "synthetic", "--workers", "0",
                  "--quiet"],
}


def _fails_up_front(capsys, command, out, *expected):
    rc = main(COMMANDS[command] + ["--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.count("\n") == 0 and err.startswith(f"dibble {command}: error: --out {out}")
    for text in expected:
        assert text in err, err


@pytest.mark.parametrize("command", list(COMMANDS))
def test_out_in_a_read_only_folder_fails_before_the_run(command, read_only, capsys,
                                                        no_simulation):
    before = sorted(os.listdir(read_only))
    _fails_up_front(capsys, command, read_only / "x.h5", f"folder {read_only} is not writable")
    _fails_up_front(capsys, command, read_only / "new" / "x.h5",
                    f"folder {read_only} is not writable", f"cannot create {read_only / 'new'}")
    assert no_simulation == [] and sorted(os.listdir(read_only)) == before


@pytest.mark.parametrize("command", list(COMMANDS))
def test_out_below_a_file_or_without_h5_fails_before_the_run(command, tmp_path, capsys,
                                                              no_simulation):
    (tmp_path / "notes.txt").write_text("x")
    _fails_up_front(capsys, command, tmp_path / "notes.txt" / "x.h5", "notes.txt is not a folder")
    _fails_up_front(capsys, command, tmp_path / "result", "must end in .h5")
    _fails_up_front(capsys, command, tmp_path / "result.xdmf", "must end in .h5")
    assert no_simulation == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]  # no debris


@pytest.mark.parametrize("command, name, documented", [
    ("press", "press_d5_v6.h5", "press_d<depth>_v<speed>.h5"), ("aor", "aor.h5", "aor.h5")])
def test_out_naming_an_existing_folder_writes_the_result_inside_it(command, name, documented,
                                                                  tmp_path, capsys, no_simulation):
    assert main(COMMANDS[command] + ["--out", str(tmp_path)]) == 0, capsys.readouterr().err
    ((_, args, _),) = no_simulation
    out = args[5] if command == "press" else args[3]  # run_press(depth, speed, params,
    assert Path(out) == tmp_path / name               # fidelity, seed, out); run_aor(.., seed, out)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main([command, "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert ("a name ending in .h5 (any other name is refused), or an existing folder, in which "
            f"the result is written as {documented}") in help_text


def test_calibrate_refuses_a_folder_and_creates_a_missing_one(tmp_path, capsys):
    _fails_up_front(capsys, "calibrate", tmp_path, "is a folder", "ending in .h5")
    out = tmp_path / "new" / "c.h5"
    assert main(COMMANDS["calibrate"] + ["--out", str(out), "--json"]) == 0
    assert out.is_file() and capsys.readouterr().err == ""
