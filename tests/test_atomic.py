"""dem.atomic: the one atomic writer (temporary beside the target, os.replace on success)."""
import os

import pytest

from dem import atomic


def names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_success_replaces_the_target(tmp_path):
    target = tmp_path / "run.json"
    target.write_text("old")
    with atomic.atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".run.json.")
        assert tmp.name.endswith(".partial") and tmp.exists() and tmp.stat().st_size == 0
        assert target.read_text() == "old"          # untouched until the block ends
        tmp.write_text("new")
    assert target.read_text() == "new" and names(tmp_path) == ["run.json"]


def test_an_exception_leaves_the_target_untouched_and_no_temporary(tmp_path):
    target = tmp_path / "run.json"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="crash"):
        with atomic.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert target.read_text() == "old" and names(tmp_path) == ["run.json"]
    with pytest.raises(KeyboardInterrupt):
        with atomic.atomic_path(tmp_path / "new.json") as tmp:
            raise KeyboardInterrupt
    assert names(tmp_path) == ["run.json"]


@pytest.mark.parametrize("given", ["folder", "folder/", "missing/"])
def test_a_folder_given_as_the_target_is_a_clear_error(tmp_path, given):
    (tmp_path / "folder").mkdir()
    ran = []
    with pytest.raises(IsADirectoryError, match="folder"):
        with atomic.atomic_path(str(tmp_path) + os.sep + given):
            ran.append(True)
    assert not ran and names(tmp_path) == ["folder"] and names(tmp_path / "folder") == []


def test_a_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="its folder .*nowhere does not exist"):
        atomic.write_text(tmp_path / "nowhere" / "x.txt", "x")
    (tmp_path / "file").write_text("")
    with pytest.raises(NotADirectoryError, match="does not exist"):
        atomic.write_text(tmp_path / "file" / "x.txt", "x")


def test_helpers_write_text_bytes_and_copy(tmp_path):
    assert atomic.write_text(tmp_path / "a.txt", "grüße\n") == tmp_path / "a.txt"
    assert (tmp_path / "a.txt").read_bytes() == "grüße\n".encode()
    atomic.write_text(tmp_path / "b.csv", "x\n", newline="\r\n")
    assert (tmp_path / "b.csv").read_bytes() == b"x\r\n"
    atomic.write_bytes(tmp_path / "c.bin", b"\0\1", durable=True)
    assert (tmp_path / "c.bin").read_bytes() == b"\0\1"
    atomic.copy(tmp_path / "c.bin", tmp_path / "d.bin")
    assert (tmp_path / "d.bin").read_bytes() == b"\0\1"
    with pytest.raises(FileNotFoundError):
        atomic.copy(tmp_path / "ghost", tmp_path / "d.bin")
    assert (tmp_path / "d.bin").read_bytes() == b"\0\1"
    assert names(tmp_path) == ["a.txt", "b.csv", "c.bin", "d.bin"]


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_modes(tmp_path, umask):
    old = os.umask(umask)
    try:
        atomic.write_text(tmp_path / "public", "x")
        atomic.write_text(tmp_path / "private", "x", mode=0o600)
        atomic.copy(tmp_path / "private", tmp_path / "copied")
    finally:
        os.umask(old)
    mode = lambda name: (tmp_path / name).stat().st_mode & 0o777
    assert mode("public") == 0o666 & ~umask        # as open() and h5py create files
    assert mode("private") == 0o600
    assert mode("copied") == 0o666 & ~umask        # the copy takes the mode asked for


def test_a_fixed_temporary_replaces_a_leftover(tmp_path):
    target = tmp_path / "campaign.h5"
    leftover = tmp_path / ".campaign.h5.partial"
    leftover.write_text("from a killed run")
    with atomic.atomic_path(target, unique=False) as tmp:
        assert tmp == leftover and tmp.stat().st_size == 0
        tmp.write_text("whole")
    assert names(tmp_path) == ["campaign.h5"] and target.read_text() == "whole"
    unique = {atomic.temporary_path(target) for _ in range(5)}
    assert len(unique) == 5 and all(p.name.endswith(".partial") for p in unique)
