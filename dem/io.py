"""HDF5 result files with an XDMF 3 sidecar, and bit-exact checkpoints.

Layout of a result file (all quantities SI)::

    /                       attrs: complete (bool), dibble_format, metadata, versions
    /snapshots/000000/      attrs: time_s, step, n_particles
        position (N,3), radius (N,), velocity (N,3), ...   one dataset per array
    /series/<name>/<column> resizable 1-D (rows,) or (rows, k...) datasets
    /results/...            free-form groups written by ``set_group``
    /xdmf/vertex_ids        0..N_max-1, the Polyvertex connectivity used by the sidecar

A result is written to ``<path>.partial`` and renamed onto ``path`` only when it
is closed cleanly (DESIGN.md: "the job record points only to complete files"),
so a file at ``path`` is always complete; its ``complete`` attribute says so too.
One exception: the worker marks the result files of a job that was cancelled or
failed after they were written ``complete=False`` in place (:func:`mark_incomplete`),
so they can still be fetched and inspected but are never taken for a result.

:func:`check_result_path` and :func:`check_output_folder` check an output option
before a run starts, so a bad path fails in a second, not after the simulation.

The sidecar follows the XDMF 3 model (https://www.xdmf.org/index.php/XDMF_Model_and_Format):
a temporal collection of Uniform grids with Polyvertex topology, ``XYZ`` geometry
from ``position`` and one node-centred Attribute per other per-particle array.
The Polyvertex connectivity is a HyperSlab of ``/xdmf/vertex_ids``, because
ParaView's Xdmf3 reader builds no cells for a Polyvertex topology without one.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import xml.etree.ElementTree as ET
from importlib import metadata as _importlib_metadata
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from .atomic import PARTIAL_SUFFIX, atomic_path, write_text

__all__ = [
    "ResultWriter",
    "write_xdmf",
    "xdmf_path_for",
    "read_snapshot",
    "list_snapshots",
    "read_series",
    "list_series",
    "read_group",
    "read_metadata",
    "is_complete",
    "open_result",
    "mark_incomplete",
    "check_result_path",
    "check_output_folder",
    "write_checkpoint",
    "read_checkpoint",
    "library_versions",
    "FORMAT_VERSION",
]

FORMAT_VERSION = 1
_JSON_KEYS_ATTR = "_json_attrs"
_RESERVED_ROOT_ATTRS = {"complete", "dibble_format", _JSON_KEYS_ATTR}
_RESERVED_GROUPS = {"snapshots", "series", "xdmf"}


# --------------------------------------------------------------------------- helpers


def library_versions() -> dict[str, str]:
    """Versions of Dibble, Python and the numerical libraries, for run metadata."""
    out = {"python": platform.python_version(), "hdf5": h5py.version.hdf5_version}
    for pkg in ("dibble", "numpy", "numba", "h5py"):
        try:
            out[pkg] = _importlib_metadata.version(pkg)
        except _importlib_metadata.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "not installed"
    return out


def xdmf_path_for(path: str | os.PathLike) -> Path:
    """The sidecar name for a result file: ``<dir>/<stem>.xdmf``."""
    p = Path(path)
    return p.with_suffix(".xdmf")


def _is_plain_attr(value: Any) -> bool:
    return isinstance(value, (str, bytes, bool, int, float, np.generic)) or (
        isinstance(value, np.ndarray) and value.dtype.kind in "biuf"
    )


def _write_attrs(obj: h5py.HLObject, values: Mapping[str, Any]) -> None:
    """Store values as attributes; dicts, lists, tuples and None go in as JSON strings."""
    json_keys = set(str(obj.attrs.get(_JSON_KEYS_ATTR, "")).split())
    for key, value in values.items():
        if not isinstance(key, str) or not key or " " in key:
            raise ValueError(f"attribute name must be a non-empty string without spaces, got {key!r}")
        if _is_plain_attr(value):
            obj.attrs[key] = value
            json_keys.discard(key)
        else:
            try:
                obj.attrs[key] = json.dumps(value, sort_keys=True, default=_json_default)
            except TypeError as exc:
                raise TypeError(f"attribute {key!r}: cannot store {type(value).__name__}: {exc}") from None
            json_keys.add(key)
    obj.attrs[_JSON_KEYS_ATTR] = " ".join(sorted(json_keys))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _read_attrs(obj: h5py.HLObject, skip: set[str] = frozenset()) -> dict[str, Any]:
    json_keys = set(str(obj.attrs.get(_JSON_KEYS_ATTR, "")).split())
    out: dict[str, Any] = {}
    for key, value in obj.attrs.items():
        if key in skip or key == _JSON_KEYS_ATTR:
            continue
        if isinstance(value, bytes):
            value = value.decode("utf-8")
        if key in json_keys:
            value = json.loads(value)
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out


def _as_storable(name: str, array: Any) -> np.ndarray:
    a = np.asarray(array)
    if a.dtype.kind == "b":
        a = a.astype(np.uint8)  # XDMF has no boolean number type
    if a.dtype.kind not in "iuf":
        raise TypeError(f"array {name!r}: dtype {a.dtype} is not a real number type")
    return np.asarray(a, order="C")  # (ascontiguousarray would turn 0-d into 1-d)


# --------------------------------------------------------------------------- output paths


def _writable_folder(folder: Path, option: str, given: str) -> None:
    """Raise ValueError unless ``folder`` is, or can be made as, a folder we can write in."""
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{option} {given}: {existing} is not a folder")
    try:  # a real probe: also right for read-only mounts, ACLs and root
        fd, probe = tempfile.mkstemp(prefix=".dibble-write-test-", dir=existing)
    except OSError:
        where = f"folder {existing} is not writable"
        if existing != folder:
            where += f" (cannot create {folder})"
        raise ValueError(f"{option} {given}: {where}") from None
    os.close(fd)
    os.unlink(probe)


def check_result_path(path: str | os.PathLike, option: str = "--out",
                      folder_name: str | None = None) -> Path:
    """The result file an output option names, checked before any work is done.

    The rule: a file name ending in ``.h5`` (missing folders above it are created when the
    result is written), or, when ``folder_name`` is given, an existing folder, in which the
    result is written as ``folder_name``. The folder must be writable: the .xdmf sidecar,
    the PNGs and the ``.partial`` file are written beside the result. Raises ValueError with
    one line naming ``option``.
    """
    given = os.fspath(path)
    out = Path(given)
    if out.is_dir():
        if folder_name is None:
            raise ValueError(f"{option} {given}: is a folder; give a file name ending in .h5")
        out = out / folder_name
    elif out.suffix.lower() != ".h5":
        raise ValueError(f"{option} {given}: a result file name must end in .h5"
                         + (" (or name an existing folder)" if folder_name else ""))
    elif out.exists() and not out.is_file():
        raise ValueError(f"{option} {given}: exists and is not a file")
    _writable_folder(out.parent, option, given)
    return out


def check_output_folder(path: str | os.PathLike, option: str = "--out") -> Path:
    """An output folder option, checked before any work: an existing writable folder, or
    one that can be created (it is not created here). Raises ValueError naming ``option``."""
    given = os.fspath(path)
    out = Path(given)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{option} {given}: is not a folder")
    _writable_folder(out, option, given)
    return out


def open_result(path: str | os.PathLike, mode: str = "r") -> h5py.File:
    """Open a result file for reading without HDF5 file locking, so a running writer's flushed
    data can be inspected (h5py ``locking`` option, HDF5 >= 1.12.1 / 1.10.7)."""
    try:
        return h5py.File(path, mode, locking=False)
    except FileNotFoundError:
        raise FileNotFoundError(f"{os.fspath(path)}: no such result file") from None
    except OSError as exc:
        if "locking" not in str(exc):
            raise
        # already open in this process with locking on: open it the same way
        return h5py.File(path, mode)


def _snapshot_names(f: h5py.File) -> list[str]:
    if "snapshots" not in f:
        return []
    return sorted(f["snapshots"].keys(), key=int)


# --------------------------------------------------------------------------- writer


class ResultWriter:
    """Write one result file atomically (temporary name, rename on a clean close).

    Example::

        with ResultWriter("run.h5", {"spec": spec, "seed": 1, "threads": 4}) as w:
            w.add_snapshot(0.0, 0, {"position": x, "radius": r})
            w.append_series("wall_head", {"time_s": 0.0, "force_N": f})

    If the ``with`` block raises, the data stay in ``<path>.partial`` with
    ``complete=False`` and nothing is written at ``path``.
    """

    def __init__(self, path: str | os.PathLike, metadata: Mapping[str, Any] | None = None,
                 *, compression: str | None = None):
        self.path = Path(path)
        if self.path.suffix.lower() == ".xdmf":
            raise ValueError(f"{self.path}: a result file must not end in .xdmf (that is the sidecar)")
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        self.xdmf_path = xdmf_path_for(self.path)
        self.compression = compression
        meta = dict(metadata or {})
        for key in meta:
            if key in _RESERVED_ROOT_ATTRS:
                raise ValueError(f"metadata key {key!r} is reserved")
        meta.setdefault("versions", library_versions())
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # No HDF5 file lock: a monitor (or this process) may read the flushed data
        # while the run writes; there is only ever one writer per result file.
        self._file: h5py.File | None = h5py.File(self.partial_path, "w", locking=False)
        self._n_snapshots = 0
        self._series_columns: dict[str, dict[str, tuple]] = {}
        self.closed = False
        f = self._file
        try:
            f.attrs["complete"] = False
            f.attrs["dibble_format"] = FORMAT_VERSION
            _write_attrs(f, meta)
            f.create_group("snapshots")
            f.create_group("series")
            f.flush()
        except BaseException:
            self.abort()
            raise

    # -- context manager
    def __enter__(self) -> "ResultWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    @property
    def file(self) -> h5py.File:
        if self._file is None:
            raise ValueError(f"{self.path}: result writer is closed")
        return self._file

    @property
    def n_snapshots(self) -> int:
        return self._n_snapshots

    def update_metadata(self, values: Mapping[str, Any]) -> None:
        """Add or overwrite root attributes (e.g. wall time at the end of a run)."""
        for key in values:
            if key in _RESERVED_ROOT_ATTRS:
                raise ValueError(f"metadata key {key!r} is reserved")
        _write_attrs(self.file, values)

    def add_snapshot(self, time_s: float, step: int, arrays: Mapping[str, Any]) -> int:
        """Store per-particle arrays, shape (N,) or (N,3), as snapshot number k; returns k.

        ``position`` (N,3) is required (it is the XDMF geometry). N may differ
        between snapshots.
        """
        if "position" not in arrays:
            raise ValueError("snapshot needs a 'position' array of shape (N, 3)")
        stored: dict[str, np.ndarray] = {}
        n = None
        for name, value in arrays.items():
            if not isinstance(name, str) or not name or "/" in name:
                raise ValueError(f"array name must be a non-empty string without '/', got {name!r}")
            a = _as_storable(name, value)
            if a.ndim not in (1, 2) or (a.ndim == 2 and a.shape[1] != 3):
                raise ValueError(f"array {name!r}: shape {a.shape} is neither (N,) nor (N, 3)")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"array {name!r} has {a.shape[0]} rows, other arrays have {n}")
            stored[name] = a
        if stored["position"].ndim != 2:
            raise ValueError("'position' must have shape (N, 3)")
        if stored["position"].dtype.kind != "f":
            raise TypeError("'position' must be floating point")
        k = self._n_snapshots
        g = self.file["snapshots"].create_group(f"{k:06d}", track_order=True)
        g.attrs["time_s"] = float(time_s)
        g.attrs["step"] = int(step)
        g.attrs["n_particles"] = int(n)
        for name, a in stored.items():
            kw = {}
            if self.compression and a.size:
                kw = {"compression": self.compression, "shuffle": True}
            g.create_dataset(name, data=a, **kw)
        self._n_snapshots += 1
        self.file.flush()
        return k

    def append_series(self, name: str, row: Mapping[str, Any]) -> int:
        """Append one row to the time series /series/<name>; returns the row count.

        Each column holds a float, int or fixed-shape array per row (e.g. a wall's
        force vector). Every row must carry the same columns with the same shapes.
        The file is flushed so a reader opening it (without locking) sees the row.
        """
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"series name must be a non-empty string without '/', got {name!r}")
        if not row:
            raise ValueError(f"series {name!r}: empty row")
        values = {col: _as_storable(f"{name}/{col}", v) for col, v in row.items()}
        grp = self.file["series"]
        layout = self._series_columns.get(name)
        if layout is None:
            if name in grp:
                raise ValueError(f"series {name!r} already exists")
            g = grp.create_group(name)
            layout = {}
            for col, v in values.items():
                if not isinstance(col, str) or not col or "/" in col:
                    raise ValueError(f"series {name!r}: bad column name {col!r}")
                chunk_rows = max(1, min(1024, 65536 // max(1, v.itemsize * max(1, v.size))))
                g.create_dataset(col, shape=(0,) + v.shape, maxshape=(None,) + v.shape,
                                 dtype=v.dtype, chunks=(chunk_rows,) + v.shape)
                layout[col] = (v.shape, v.dtype)
            self._series_columns[name] = layout
        else:
            if set(values) != set(layout):
                missing = sorted(set(layout) - set(values))
                extra = sorted(set(values) - set(layout))
                raise ValueError(f"series {name!r}: columns differ from the first row "
                                 f"(missing {missing}, unexpected {extra})")
            for col, v in values.items():
                shape, dtype = layout[col]
                if v.shape != shape:
                    raise ValueError(f"series {name!r} column {col!r}: shape {v.shape}, "
                                     f"first row had {shape}")
                if not np.can_cast(v.dtype, dtype, casting="same_kind"):
                    raise TypeError(f"series {name!r} column {col!r}: {v.dtype} value does not fit "
                                    f"the column type {dtype} set by the first row (write the first "
                                    f"row as float if the column holds real numbers)")
        g = grp[name]
        n_rows = None
        for col, v in values.items():
            ds = g[col]
            n_rows = ds.shape[0] + 1
            ds.resize(n_rows, axis=0)
            ds[n_rows - 1] = v
        self.file.flush()
        return int(n_rows)

    def set_group(self, name: str, data: Mapping[str, Any]) -> None:
        """Write a free-form group (replacing any previous one of that name).

        numpy arrays and lists become datasets, nested dicts become subgroups,
        scalars and strings become attributes.
        """
        top = name.strip("/").split("/")[0]
        if not top or top in _RESERVED_GROUPS:
            raise ValueError(f"group name {name!r} is empty or reserved ({sorted(_RESERVED_GROUPS)})")
        f = self.file
        if name in f:
            del f[name]
        _write_tree(f.create_group(name), data)
        f.flush()

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        """Mark complete, write the XDMF sidecar, and rename onto the final path."""
        if self.closed:
            return
        f = self.file
        max_n = 0
        for k in _snapshot_names(f):
            max_n = max(max_n, int(f["snapshots"][k].attrs["n_particles"]))
        if "xdmf" in f:
            del f["xdmf"]
        f.create_group("xdmf").create_dataset("vertex_ids", data=np.arange(max_n, dtype=np.int32))
        # sidecar first: if it cannot be written the result stays incomplete
        # (0666 less the umask, as h5py creates the .h5: Issue 32)
        write_text(self.xdmf_path, _xdmf_text(f, self.path.name))
        f.attrs["complete"] = True
        f.flush()
        f.close()
        self._file = None
        self.closed = True
        os.replace(self.partial_path, self.path)

    def abort(self) -> None:
        """Close without marking complete; the data stay in the .partial file."""
        if self.closed:
            return
        if self._file is not None:
            try:
                self._file.attrs["complete"] = False
                self._file.flush()
            finally:
                self._file.close()
                self._file = None
        self.closed = True


def _write_tree(g: h5py.Group, data: Mapping[str, Any]) -> None:
    attrs: dict[str, Any] = {}
    for key, value in data.items():
        if not isinstance(key, str) or not key or "/" in key:
            raise ValueError(f"bad name {key!r} in group {g.name}")
        if isinstance(value, Mapping):
            _write_tree(g.create_group(key), value)
        elif isinstance(value, (np.ndarray, list, tuple)):
            a = np.asarray(value)
            if a.dtype.kind in "US":
                g.create_dataset(key, data=a.astype(object), dtype=h5py.string_dtype())
            elif a.dtype.kind in "biuf":
                g.create_dataset(key, data=a)
            else:
                raise TypeError(f"{g.name}/{key}: cannot store array of dtype {a.dtype}")
        else:
            attrs[key] = value
    _write_attrs(g, attrs)


def _read_tree(g: h5py.Group) -> dict[str, Any]:
    out: dict[str, Any] = _read_attrs(g)
    for key, item in g.items():
        if isinstance(item, h5py.Group):
            out[key] = _read_tree(item)
        elif h5py.check_string_dtype(item.dtype) is not None:
            out[key] = np.array(item.asstr()[()], dtype=object)
        else:
            out[key] = item[()]
    return out


# --------------------------------------------------------------------------- XDMF

_XDMF_NUMBER = {"f": "Float", "i": "Int", "u": "UInt"}


def _data_item(parent: ET.Element, h5_name: str, dset: h5py.Dataset) -> ET.Element:
    dt = dset.dtype
    number = _XDMF_NUMBER[dt.kind]
    if dt.itemsize == 1:
        number = "Char" if dt.kind == "i" else "UChar"
    item = ET.SubElement(parent, "DataItem", {
        "Dimensions": " ".join(str(d) for d in dset.shape),
        "NumberType": number,
        "Precision": str(dt.itemsize),
        "Format": "HDF",
    })
    item.text = f"{h5_name}:{dset.name}"
    return item


def write_xdmf(h5_path: str | os.PathLike, xdmf_path: str | os.PathLike | None = None,
               *, h5_name: str | None = None) -> Path:
    """Write the XDMF 3 sidecar for a result file and return its path.

    ``h5_name`` is the file name the sidecar refers to (relative to the sidecar's
    folder); it defaults to the name of ``h5_path``. Snapshots with no particles
    are left out (there is nothing to draw, and an empty grid is not worth
    the risk of a reader choking on zero-sized datasets). Written via a temporary file
    and renamed, so a sidecar is never half-written.
    """
    h5_path = Path(h5_path)
    xdmf_path = Path(xdmf_path) if xdmf_path is not None else xdmf_path_for(h5_path)
    with open_result(h5_path) as f:
        text = _xdmf_text(f, h5_name or h5_path.name)
    write_text(xdmf_path, text)
    return xdmf_path


def _xdmf_text(f: h5py.File, h5_name: str) -> str:
    root = ET.Element("Xdmf", {"Version": "3.0"})
    domain = ET.SubElement(root, "Domain")
    coll = ET.SubElement(domain, "Grid", {"Name": "particles", "GridType": "Collection",
                                          "CollectionType": "Temporal"})
    ids = f["xdmf/vertex_ids"] if "xdmf/vertex_ids" in f else None
    for k in _snapshot_names(f):
        g = f["snapshots"][k]
        n = int(g.attrs["n_particles"])
        if n == 0:
            continue
        if ids is None or ids.shape[0] < n:
            raise ValueError(f"{f.filename}: /xdmf/vertex_ids missing or shorter than {n}")
        grid = ET.SubElement(coll, "Grid", {"Name": f"snapshot_{k}", "GridType": "Uniform"})
        ET.SubElement(grid, "Time", {"Value": repr(float(g.attrs["time_s"]))})
        topo = ET.SubElement(grid, "Topology", {"TopologyType": "Polyvertex",
                                               "NumberOfElements": str(n),
                                               "NodesPerElement": "1"})
        slab = ET.SubElement(topo, "DataItem", {"ItemType": "HyperSlab", "Dimensions": str(n),
                                               "Type": "HyperSlab"})
        sel = ET.SubElement(slab, "DataItem", {"Dimensions": "3 1", "Format": "XML"})
        sel.text = f"0 1 {n}"  # start, stride, count
        _data_item(slab, h5_name, ids)
        geom = ET.SubElement(grid, "Geometry", {"GeometryType": "XYZ"})
        _data_item(geom, h5_name, g["position"])
        for name, dset in g.items():
            if name == "position":
                continue
            kind = "Scalar" if dset.ndim == 1 else "Vector"
            attr = ET.SubElement(grid, "Attribute", {"Name": name, "AttributeType": kind,
                                                     "Center": "Node"})
            _data_item(attr, h5_name, dset)
    ET.indent(root)
    return '<?xml version="1.0" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# --------------------------------------------------------------------------- readers


def is_complete(path: str | os.PathLike) -> bool:
    """True if ``path`` is a result file closed cleanly (root attribute complete=True)."""
    try:
        with open_result(path) as f:
            return bool(f.attrs.get("complete", False))
    except (FileNotFoundError, OSError):
        return False


def mark_incomplete(path: str | os.PathLike) -> bool:
    """Set ``complete=False`` on a result file (a cancelled or failed job's); checkpoint
    files and files that are not Dibble result files are left alone. True if it was
    marked complete before."""
    try:
        with open_result(path, "r+") as f:
            if "dibble_format" not in f.attrs or f.attrs.get("kind") == _CHECKPOINT_KIND:
                return False
            was = bool(f.attrs.get("complete", False))
            if was:
                f.attrs["complete"] = False
            return was
    except (FileNotFoundError, OSError):
        return False


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """Root attributes of a result file, JSON values decoded (``complete`` excluded)."""
    with open_result(path) as f:
        return _read_attrs(f, skip={"complete"})


def list_snapshots(path: str | os.PathLike) -> list[tuple[float, int, int]]:
    """``[(time_s, step, n_particles), ...]`` in the order written."""
    with open_result(path) as f:
        out = []
        for k in _snapshot_names(f):
            a = f["snapshots"][k].attrs
            out.append((float(a["time_s"]), int(a["step"]), int(a["n_particles"])))
        return out


def read_snapshot(path: str | os.PathLike, index: int = -1) -> tuple[float, int, dict[str, np.ndarray]]:
    """``(time_s, step, {name: array})`` of snapshot ``index`` (negative counts from the end)."""
    with open_result(path) as f:
        names = _snapshot_names(f)
        if not names:
            raise IndexError(f"{os.fspath(path)}: no snapshots")
        try:
            g = f["snapshots"][names[index]]
        except IndexError:
            raise IndexError(f"{os.fspath(path)}: snapshot {index} out of range "
                             f"({len(names)} snapshots)") from None
        arrays = {name: d[()] for name, d in g.items()}
        return float(g.attrs["time_s"]), int(g.attrs["step"]), arrays


def list_series(path: str | os.PathLike) -> list[str]:
    with open_result(path) as f:
        return list(f["series"].keys()) if "series" in f else []


def read_series(path: str | os.PathLike, name: str) -> dict[str, np.ndarray]:
    """All columns of the time series ``name`` as arrays with one row per entry."""
    with open_result(path) as f:
        key = f"series/{name}"
        if key not in f:
            raise KeyError(f"{os.fspath(path)}: no series {name!r}")
        return {col: d[()] for col, d in f[key].items()}


def read_group(path: str | os.PathLike, name: str) -> dict[str, Any]:
    """A group written by ``ResultWriter.set_group``: datasets, subgroups and attributes."""
    with open_result(path) as f:
        if name not in f:
            raise KeyError(f"{os.fspath(path)}: no group {name!r}")
        return _read_tree(f[name])


# --------------------------------------------------------------------------- checkpoints

_CHECKPOINT_KIND = "dibble-checkpoint"


def write_checkpoint(path: str | os.PathLike, state: Mapping[str, np.ndarray],
                     scalars: Mapping[str, Any] | None = None) -> Path:
    """Write named arrays and scalars to ``path`` atomically (temp file + ``os.replace``).

    Arrays keep dtype, shape and every bit (no filters, no conversion); names may
    contain '/' to nest. Scalars may be bool, int, float, str or numpy scalars.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scalars = dict(scalars or {})
    for key, value in scalars.items():
        if key == "_python_types":
            raise ValueError("checkpoint scalar name '_python_types' is reserved")
        if not isinstance(value, (bool, int, float, str, np.generic)):
            raise TypeError(f"checkpoint scalar {key!r}: unsupported type {type(value).__name__}")
        if isinstance(value, int) and not isinstance(value, bool) and not -2**63 <= value < 2**63:
            raise OverflowError(f"checkpoint scalar {key!r} does not fit in int64")
    # 0600, as tempfile.mkstemp made it
    with atomic_path(path, mode=0o600) as tmp:
        with h5py.File(tmp, "w", track_order=True) as f:
            f.attrs["kind"] = _CHECKPOINT_KIND
            f.attrs["dibble_format"] = FORMAT_VERSION
            st = f.create_group("state", track_order=True)
            for name, value in state.items():
                a = np.asarray(value)
                if a.dtype.kind not in "biufc":
                    raise TypeError(f"checkpoint array {name!r}: unsupported dtype {a.dtype}")
                st.create_dataset(name, data=a, track_order=True)
            sc = f.create_group("scalars", track_order=True)
            types = {}
            for key, value in scalars.items():
                sc.attrs[key] = value
                types[key] = type(value).__name__ if type(value) in (bool, int, float, str) else "numpy"
            sc.attrs["_python_types"] = json.dumps(types)
            f.attrs["complete"] = True
    return path


def read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``(state, scalars)`` exactly as given to ``write_checkpoint``."""
    with open_result(path) as f:
        if f.attrs.get("kind") != _CHECKPOINT_KIND or not f.attrs.get("complete", False):
            raise ValueError(f"{os.fspath(path)}: not a complete Dibble checkpoint")
        state: dict[str, np.ndarray] = {}

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                state[name] = obj[()] if obj.shape != () else np.array(obj[()], dtype=obj.dtype)

        f["state"].visititems(visit)
        sc = f["scalars"]
        types = json.loads(sc.attrs["_python_types"])
        scalars: dict[str, Any] = {}
        for key, kind in types.items():
            value = sc.attrs[key]
            if kind == "str":
                value = value.decode("utf-8") if isinstance(value, bytes) else str(value)
            elif kind in ("bool", "int", "float"):
                value = {"bool": bool, "int": int, "float": float}[kind](value)
            scalars[key] = value
        return state, scalars
