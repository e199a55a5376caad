"""Atomic file writes: a file under its final name is always whole.

:func:`atomic_path` yields a temporary path in the target's folder; the caller writes the
file there by any means (``open``, h5py, ``shutil.copyfile``) and, when the ``with`` block
ends cleanly, the temporary is renamed onto the target with :func:`os.replace` (atomic
within one file system).  If the block raises, the temporary is removed and the target is
left as it was (absent, or the old file).  :func:`write_text`, :func:`write_bytes` and
:func:`copy` are built on it.

>>> with atomic_path(folder / "run.h5") as tmp:       # doctest: +SKIP
...     write_hdf5(tmp)

The temporary is ``.<name>.<12 hex digits>.partial`` beside the target; with
``unique=False`` it is ``.<name>.partial``, for a writer that is alone by construction (a
locked campaign file, one download) and wants the leftover of a killed run to be replaced
by its next write instead of piling up.  Either name starts with a dot and ends in
``.partial``, so the service never serves it (:mod:`worker.tasks`).  The result files of
:class:`dem.io.ResultWriter` are the one exception: ``<name>.partial``, kept after a failed
run for inspection.

The temporary is created with ``mode`` less the umask (default 0o666, as ``open`` and h5py
create files) and the rename keeps it.  ``durable=True`` also fsyncs the file before the
rename and the folder after it, so the new file survives a power cut.
"""
from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "write_text", "write_bytes", "copy", "temporary_path", "PARTIAL_SUFFIX"]

PARTIAL_SUFFIX = ".partial"


def temporary_path(target: str | os.PathLike, *, unique: bool = True) -> Path:
    """The temporary name of ``target``: with ``unique``, a fresh random one each call."""
    target = Path(target)
    tag = f".{os.urandom(6).hex()}" if unique else ""
    return target.with_name(f".{target.name}{tag}{PARTIAL_SUFFIX}")


def _checked_target(target: str | os.PathLike) -> Path:
    raw = os.fsdecode(os.fspath(target))
    if raw.endswith(tuple(s for s in (os.sep, os.altsep) if s)):
        raise IsADirectoryError(f"{raw}: names a folder; an atomic write needs a file's path")
    path = Path(raw)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder; an atomic write needs a file's path "
                                f"(a file inside it, e.g. {path / 'name.ext'})")
    if not path.parent.is_dir():
        kind = NotADirectoryError if path.parent.exists() else FileNotFoundError
        raise kind(f"{path}: its folder {path.parent} does not exist")
    return path


def _create(target: Path, mode: int, unique: bool) -> Path:
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    if not unique:
        tmp = temporary_path(target, unique=False)
        tmp.unlink(missing_ok=True)   # left by a writer that was killed
        os.close(os.open(tmp, flags, mode))
        return tmp
    for _ in range(100):
        tmp = temporary_path(target)
        try:
            os.close(os.open(tmp, flags, mode))
            return tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{target}: no free temporary name beside it")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_folder(folder: Path) -> None:
    try:
        _fsync(folder)
    except OSError:  # pragma: no cover - platforms without directory fsync
        pass


@contextmanager
def atomic_path(target: str | os.PathLike, *, mode: int = 0o666, unique: bool = True,
                durable: bool = False) -> Iterator[Path]:
    """Yield a new, empty temporary file beside ``target``; on a clean exit rename it onto
    ``target``, on an exception remove it (``target`` is then untouched).

    Raises :class:`IsADirectoryError` at once when ``target`` is (or, ending in a slash,
    names) a folder, and :class:`FileNotFoundError` when its folder does not exist; the
    ``with`` block does not run then.
    """
    target = _checked_target(target)
    tmp = _create(target, mode, unique)
    try:
        yield tmp
        if durable:
            _fsync(tmp)
        os.replace(tmp, target)
    except BaseException:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise
    if durable:
        _fsync_folder(target.parent)


def write_bytes(target: str | os.PathLike, data: bytes, **options) -> Path:
    """Write ``data`` to ``target`` atomically; ``options`` as :func:`atomic_path`."""
    with atomic_path(target, **options) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return Path(target)


def write_text(target: str | os.PathLike, text: str, *, encoding: str = "utf-8",
               newline: str | None = None, **options) -> Path:
    """Write ``text`` to ``target`` atomically; ``options`` as :func:`atomic_path`."""
    with atomic_path(target, **options) as tmp:
        with open(tmp, "w", encoding=encoding, newline=newline) as fh:
            fh.write(text)
    return Path(target)


def copy(src: str | os.PathLike, target: str | os.PathLike, **options) -> Path:
    """Copy the contents of ``src`` to ``target`` atomically (the mode is ``options``'
    ``mode``, not ``src``'s); ``options`` as :func:`atomic_path`."""
    with atomic_path(target, **options) as tmp:
        shutil.copyfile(src, tmp)
    return Path(target)
