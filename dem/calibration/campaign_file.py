"""The resumable campaign file: one HDF5 file per campaign (:mod:`dem.calibration.campaign`).

It holds the configuration, every stage's design, every run's spec, seed and result, every
fitted model's metrics and the final answer, as JSON attributes and datasets.  Each update
is a copy-on-write transaction (:meth:`CampaignStore.write`): the file is copied to a
temporary name beside it, updated, flushed to disk and renamed over the original
(:mod:`dem.atomic`), so a campaign killed at any moment leaves the last complete file
behind.  One process drives a campaign at a time (:meth:`CampaignStore.lock`).
Reading a finished or running file as plain data: :mod:`dem.calibration.campaign_report`.
"""
from __future__ import annotations

import json
import os
import shutil
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

from ..atomic import atomic_path, temporary_path
from ..experiments.common import to_jsonable

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "CampaignStore", "dumps", "json_attr", "utc_now",
           "first_difference"]

FORMAT_NAME = "dibble-calibration-campaign"
FORMAT_VERSION = 1


def utc_now() -> str:
    """Now, UTC, to the second (ISO 8601): the time stamps of the file."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def dumps(value) -> str:
    """The JSON of an attribute (numpy values converted, keys sorted)."""
    return json.dumps(to_jsonable(value), sort_keys=True)


class CampaignStore:
    """The campaign HDF5 file, updated by atomic copy-on-write transactions."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        # One writer (the lock below): a fixed temporary name, so the copy a killed
        # update left behind is replaced by the next one.
        self.tmp_path = temporary_path(self.path, unique=False)

    def exists(self) -> bool:
        return self.path.exists()

    @contextmanager
    def read(self):
        import h5py

        with h5py.File(self.path, "r") as handle:
            yield handle

    @contextmanager
    def write(self):
        """Open a copy for writing; on success it atomically replaces the file."""
        import h5py

        with atomic_path(self.path, unique=False, durable=True) as tmp:
            # Persistent free-space tracking lets later updates reuse the space freed by
            # rewritten attributes, instead of growing the file on every run.
            if self.path.exists():
                shutil.copyfile(self.path, tmp)
                mode, options = "a", {}
            else:
                mode, options = "w", {"fs_strategy": "fsm", "fs_persist": True}
            with h5py.File(tmp, mode, **options) as handle:
                yield handle
                handle.flush()

    def compact(self) -> None:
        """Rewrite the file without the free space left by updated attributes (atomic)."""
        import h5py

        with atomic_path(self.path, unique=False, durable=True) as tmp:
            with h5py.File(self.path, "r") as src, h5py.File(tmp, "w") as dst:
                for key, value in src.attrs.items():
                    dst.attrs[key] = value
                for key in src:
                    src.copy(src[key], dst, name=key)

    @contextmanager
    def lock(self):
        """Hold an exclusive lock so two processes never drive the same campaign.

        The lock is an ``flock`` on a ``<file>.lock`` sidecar (the HDF5 file itself is
        replaced on every update, so it cannot carry the lock); the sidecar is left behind.
        """
        import fcntl

        lock_path = self.path.with_name(self.path.name + ".lock")
        with open(lock_path, "a+") as fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RuntimeError(f"campaign {self.path} is being run by another process") from None
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def first_difference(old, new, prefix=""):
    """(dotted key, old value, new value) of the first entry where two JSON trees differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            if old.get(key) != new.get(key):
                return first_difference(old.get(key), new.get(key), f"{prefix}{key}.")
    return prefix.rstrip(".") or "setup", old, new


def json_attr(group, name, default=None):
    """The JSON attribute ``name`` of an HDF5 group or file, decoded (``default`` if absent)."""
    if name not in group.attrs:
        return default
    value = group.attrs[name]
    if isinstance(value, bytes):
        value = value.decode()
    return json.loads(value)
