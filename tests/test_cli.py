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


# -- issue 32: the service commands fail in one line, before anything starts --------------
def _one_line(capsys, rc, *expected, command="serve"):
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.count("\n") == 0 and err.startswith(f"dibble {command}: error: "), err
    for text in expected:
        assert text in err, err
    return err


@pytest.mark.parametrize("port", ["99999", "65536", "-1"])
def test_serve_refuses_a_port_out_of_range(port, tmp_path, capsys):
    data = tmp_path / "data"
    rc = main(["serve", "--port", port, "--workers", "0", "--data", str(data)])
    _one_line(capsys, rc, f"--port {port}", "0-65535")
    assert not data.exists()


def test_serve_refuses_an_unwritable_data_folder(read_only, capsys):
    rc = main(["serve", "--workers", "0", "--data", str(read_only)])
    _one_line(capsys, rc, f"--data {read_only}: folder {read_only} is not writable")
    rc = main(["serve", "--workers", "0", "--data", str(read_only / "new")])
    _one_line(capsys, rc, f"--data {read_only / 'new'}", f"cannot create {read_only / 'new'}")


def test_serve_on_a_busy_port_says_so_before_serving(tmp_path, capsys):
    import socket

    data = tmp_path / "data"
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        rc = main(["serve", "--port", str(port), "--workers", "0", "--data", str(data)])
    err = _one_line(capsys, rc, f"port {port} is in use")
    assert "serving on" not in err and not data.exists()


def test_serve_on_port_0_takes_a_free_port_and_prints_it(tmp_path):
    import re
    import signal

    import httpx

    import dibble_testkit as kit

    env = {k: v for k, v in os.environ.items() if k != "DIBBLE_TOKEN"}
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve", "--port", "0",
                             "--workers", "0", "--data", str(tmp_path / "data")],
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stderr.readline()
        found = re.match(r"dibble: serving on (http://127\.0\.0\.1:(\d+)) ", line)
        assert found and int(found[2]) > 0, line

        def health():
            try:
                return httpx.get(found[1] + "/health", timeout=5).json()
            except httpx.TransportError:
                return None
        assert kit.wait_for(health, timeout=30, what="the service")["status"] == "ok"
    finally:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
        proc.stderr.close()
    assert rc == 0


@pytest.fixture
def service_app(tmp_path, monkeypatch):
    """An app with one thread worker; the client commands talk to it in-process."""
    from fastapi.testclient import TestClient

    import dibble_testkit as kit
    from service import commands
    from service.app import ServiceConfig, create_app
    from service.client import DibbleClient

    app = create_app(ServiceConfig(data_dir=tmp_path / "data", workers=1, worker_mode="thread",
                                   token=None, **kit.FAST))
    with TestClient(app) as http:
        monkeypatch.setattr(commands, "_client", lambda args: DibbleClient(http=http))
        yield app, DibbleClient(http=http)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("job_id", ["../health", "..", ".", "x/files", "../jobs", "%2e%2e%2fhealth",
                                    "", "0123456789ab"])
@pytest.mark.parametrize("command", ["status", "cancel", "fetch"])
def test_a_job_id_reaches_no_other_endpoint(command, job_id, service_app, tmp_path, capsys):
    argv = [command, job_id] + (["--out", str(tmp_path / "got")] if command == "fetch" else [])
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"dibble {command}: error: no job with id "
                                                   f"{job_id!r}"), err
    assert not (tmp_path / "got").exists()


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_job_ids_have_the_form_the_client_checks(service_app, capsys):
    from service.client import JOB_ID

    app, client = service_app
    job_id = client.submit({"kind": "count", "steps": 1})["id"]
    assert JOB_ID.fullmatch(job_id)
    client.wait(job_id, poll_s=0.05, timeout=30)
    assert main(["status", job_id]) == 0
    assert capsys.readouterr().out.startswith(f"job {job_id} (count): done")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_fetch_into_an_unwritable_folder_fails_before_downloading(service_app, read_only,
                                                                  tmp_path, capsys):
    app, client = service_app
    job_id = client.submit({"kind": "count", "steps": 1})["id"]
    assert client.wait(job_id, poll_s=0.05, timeout=30)["state"] == "done"
    before = sorted(os.listdir(read_only))
    _one_line(capsys, main(["fetch", job_id, "--out", str(read_only)]),
              f"--out {read_only}: folder {read_only} is not writable", command="fetch")
    _one_line(capsys, main(["fetch", job_id, "--out", str(read_only / "got")]),
              f"cannot create {read_only / 'got'}", command="fetch")
    assert sorted(os.listdir(read_only)) == before
    (tmp_path / "notes.txt").write_text("x")
    _one_line(capsys, main(["fetch", job_id, "--out", str(tmp_path / "notes.txt")]),
              "is not a folder", command="fetch")
    assert main(["fetch", job_id, "--out", str(tmp_path / "got")]) == 0
    assert sorted(p.name for p in (tmp_path / "got").iterdir()) == ["count.json", "notes.txt",
                                                                    "result.json"]


# -- issue 32: the first run's experience -----------------------------------------------
def _screen(text: str) -> list[str]:
    """The lines a terminal shows for ``text``: a carriage return writes over the line."""
    lines = []
    for raw in text.split("\n"):
        shown: list[str] = []
        for part in raw.split("\r"):
            shown[:len(part)] = part
        lines.append("".join(shown).rstrip())
    return lines


def _fake_aor(fail=False, seconds=1.0):
    """A run_aor that reports progress as fast as it can for ``seconds``, then ends or fails."""
    def run(*args, progress=None, **kwargs):
        import time

        start, i = time.monotonic(), 0
        while time.monotonic() - start < seconds:
            progress(min(i / 50000, 1.0), "pouring")
            i += 1
        if fail:
            raise ValueError("fidelity = 'quick': boom")
        return {"angle_of_repose_deg": 30.0, "front_view_deg": 30.0, "left_deg": 30.0,
                "right_deg": 30.0, "particles": 600, "sim_time_s": 0.1, "wall_time_s": 1.0,
                "png": "x.png"}
    return run


@pytest.mark.parametrize("cached", [False, True])
def test_a_first_run_says_it_compiles_before_its_bar(cached, tmp_path, capsys, monkeypatch):
    import dem.commands
    from dem.experiments import angle_of_repose

    monkeypatch.setattr(dem.commands, "kernels_cached", lambda: cached, raising=False)
    monkeypatch.setattr(angle_of_repose, "run_aor", _fake_aor(seconds=0.1))
    assert main(["aor", "--fidelity", "quick", "--out", str(tmp_path / "a.h5")]) == 0
    err = capsys.readouterr().err
    notice = "compiling kernels (first run only, "
    if cached:
        assert notice not in err
    else:
        assert err.startswith(notice) and err.index("\n") < err.index("%|"), err[:200]
        assert err.count(notice) == 1


def test_kernels_count_as_cached_once_numbas_index_of_the_force_kernel_loads(tmp_path,
                                                                            monkeypatch):
    from dem.commands import kernels_cached
    from dem.engine.kernel import compute_forces

    index = compute_forces._cache._cache_file
    monkeypatch.setattr(index, "_index_path", str(tmp_path / "kernel.compute_forces.nbi"))
    assert kernels_cached() is False                      # no index: the first run
    index._save_index({})
    assert kernels_cached() is False                      # an index without a signature
    index._save_index({"a signature": "kernel.compute_forces.0.nbc"})
    assert kernels_cached() is True
    monkeypatch.setattr(index, "_source_stamp", b"another source")
    assert kernels_cached() is False                      # stale: numba would recompile


def test_the_bar_redraws_at_most_4_times_a_second(tmp_path, capsys, monkeypatch):
    import dem.commands
    from dem.experiments import angle_of_repose

    monkeypatch.setattr(dem.commands, "kernels_cached", lambda: True, raising=False)
    monkeypatch.setattr(angle_of_repose, "run_aor", _fake_aor(seconds=1.0))
    assert main(["aor", "--fidelity", "quick", "--out", str(tmp_path / "a.h5")]) == 0
    err = capsys.readouterr().err
    # 1 s at <= 4 redraws a second, the first draw and the clearing of the line on close
    assert err.count("\r") <= 8 and len(err) < 1500, (err.count("\r"), len(err))


def test_an_error_line_follows_no_bar_fragment(tmp_path, capsys, monkeypatch):
    import dem.commands
    from dem.experiments import angle_of_repose

    monkeypatch.setattr(dem.commands, "kernels_cached", lambda: True, raising=False)
    monkeypatch.setattr(angle_of_repose, "run_aor", _fake_aor(fail=True, seconds=0.3))
    assert main(["aor", "--fidelity", "quick", "--out", str(tmp_path / "a.h5")]) == 2
    shown = [line for line in _screen(capsys.readouterr().err) if line]
    assert shown == ["dibble aor: error: fidelity = 'quick': boom"], shown


def _help(capsys, *argv) -> str:
    with pytest.raises(SystemExit):
        main([*argv, "--help"])
    return " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("command", ["aor", "press", "press-grid", "calibrate"])
def test_help_of_every_experiment_states_what_a_run_of_each_preset_costs(command, capsys):
    from dem.calibration.campaign import FIDELITY_PRESETS
    from dem.experiments.fidelity import PRESETS

    text = _help(capsys, command)
    bare = "".join(text.split())  # argparse wraps lines at spaces and after hyphens ("8-11")
    names = sorted(FIDELITY_PRESETS) if command == "calibrate" else list(PRESETS)
    for name in names:
        assert "".join(f"{name}: {PRESETS[name].cost}".split()) in bare, (name, text)
    assert "Cost per run" in text


def _options(parser, path):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _options(sub, path + [name])
        elif not isinstance(action, argparse._HelpAction):
            yield " ".join(path), "/".join(action.option_strings) or action.dest, action


def test_every_option_of_every_command_has_help_text():
    missing = [f"{command} {option}" for command, option, action in _options(build_parser(), ["dibble"])
               if not (action.help or "").strip()]
    assert missing == []
    texts = {f"{c} {o}": a.help for c, o, a in _options(build_parser(), ["dibble"])}
    for option in ("dibble demo --particles", "dibble press-grid --depths-mm", "dibble fit --csv"):
        assert len(texts[option]) > 20, option


def test_twin_effect_takes_the_registered_effects_only(capsys):
    from dem.diagnosis.effects import effect_names

    (effect,) = [a for c, o, a in _options(build_parser("diagnose"), ["dibble"])
                 if c == "dibble diagnose twin" and o == "--effect"]
    assert list(effect.choices) == effect_names()
    text = _help(capsys, "diagnose", "twin")
    assert all(name in text for name in effect_names())
    with pytest.raises(SystemExit) as exit_:
        main(["diagnose", "twin", "--effect", "gremlins", "--out", "x.csv"])
    assert exit_.value.code == 2 and "invalid choice: 'gremlins'" in capsys.readouterr().err


def test_make_bench_without_the_anchor_state_says_what_is_missing(tmp_path):
    import shutil

    make = shutil.which("make")
    if make is None:
        pytest.skip("no make here")
    checkout = tmp_path / "checkout"          # a checkout with nothing beside it
    checkout.mkdir()
    shutil.copy(Path(__file__).resolve().parents[1] / "Makefile", checkout)
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    run = subprocess.run([make, "-s", "-C", str(checkout), "bench"], capture_output=True,
                         text=True, env=env, timeout=60)
    assert run.returncode != 0
    assert "make bench: missing ../shared/anchors/bed100ms_10000.txt" in run.stderr
    assert "BENCH_STATE=" in run.stderr and "Traceback" not in run.stderr + run.stdout
    assert sorted(p.name for p in checkout.iterdir()) == ["Makefile"]  # no .venv made


def test_the_diagnosis_progress_line_is_throttled_and_ended_before_an_error(capsys):
    import time

    from dem.diagnosis.commands import _progress_line

    with pytest.raises(ValueError):
        with _progress_line() as progress:
            start = time.monotonic()
            while time.monotonic() - start < 0.6:
                progress(0.5, "grid runs")
            raise ValueError("boom")
    print("dibble diagnose: error: boom", file=sys.stderr)
    err = capsys.readouterr().err
    assert err.count("\r") <= 4, err.count("\r")
    assert _screen(err)[-2:] == ["dibble diagnose: error: boom", ""]


# -- one contract: the direct experiments take the options of their job specs ---------------
def _spec_actions(parser_argv):
    parser = build_parser(parser_argv[0])
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for word in parser_argv:
        parser = action.choices[word]
        action = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    return {a.dest: a for a in parser._actions if a.option_strings}


@pytest.mark.parametrize("command, model", [("aor", "AorSpec"), ("press", "PressSpec"),
                                            ("press-grid", "PressGridSpec")])
def test_the_direct_experiment_takes_the_options_of_its_job_spec(command, model):
    from dem import specs

    fields = [name for name in getattr(specs, model).model_fields if name != "kind"]
    direct, submit = _spec_actions([command]), _spec_actions(["submit", command])
    for name in fields:
        assert direct[name].option_strings == submit[name].option_strings == ["--" + name.replace("_", "-")]
        assert direct[name].help == submit[name].help and direct[name].required == submit[name].required
        assert direct[name].choices == submit[name].choices and direct[name].type == submit[name].type
    assert {"threads", "out", "json"} <= set(direct) - set(fields)  # the run's own options stay


def test_a_press_deeper_than_the_presets_cell_is_refused_before_the_run(capsys, no_simulation):
    rc = main(["press", "--depth-mm", "10", "--speed-mm-s", "6", "--fidelity", "quick", "--json"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and no_simulation == []
    assert err.startswith("dibble press: error: depth_mm: ") and err.count("\n") == 0
    assert "(0, 5] mm for fidelity quick" in err


def test_a_press_reads_its_spec_from_the_model_and_a_parameter_file_stays_a_path(
        tmp_path, capsys, no_simulation):
    import json
    good, bad = tmp_path / "mine.json", tmp_path / "bad.json"
    good.write_text(json.dumps({"factors": {"A": 0.7}}))
    bad.write_text(json.dumps({"factors": {"A": 5}}))
    assert main(["press", "--depth-mm", "5", "--speed-mm-s", "6", "--params", str(good),
                 "--out", str(tmp_path / "p.h5"), "--json"]) == 0, capsys.readouterr().err
    ((_, args, kwargs),) = no_simulation
    assert args[:5] == (5.0, 6.0, str(good), "standard", 0) and kwargs["threads"] == 1
    rc = main(["press", "--depth-mm", "5", "--speed-mm-s", "6", "--params", str(bad), "--json"])
    err = capsys.readouterr().err
    assert rc == 2 and f"params file {bad}: factors.A" in err and "[0, 2]" in err
    assert len(no_simulation) == 1  # nothing ran for the bad file
