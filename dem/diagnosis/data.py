"""Measured pressing data for the diagnosis: conditions, mean depths, optional profiles.

CSV layout (a superset of ``reference/pressing_measured.csv``; extra columns optional)::

    depth_mm,speed_mm_s,ZE_mm[,centre_depth_mm,end_depth_mm,sample_x_mm,sample_depth_mm
    [,loaded_sample_depth_mm]]

``sample_x_mm`` / ``sample_depth_mm`` hold a profile as space-separated numbers (depths below the
undisturbed surface at the sampling points, positive down); ``loaded_sample_depth_mm`` the same
points with the head at maximum depth, when measured.  A long layout with one row per sampling
point (columns ``x_mm`` and ``z_mm`` beside depth_mm, speed_mm_s, ZE_mm) is read as well.
Depth-level centre / end ranges (``reference/pressing_measured_ranges.csv`` layout) may be given
separately; their midpoints become observations shared by all speeds at that depth.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dem.atomic import atomic_path
from dem.data import read_csv

COLUMNS = ("depth_mm", "speed_mm_s", "ZE_mm")
PROFILE_COLUMNS = ("centre_depth_mm", "end_depth_mm", "sample_x_mm", "sample_depth_mm",
                   "loaded_sample_depth_mm")


@dataclass(frozen=True, order=True)
class Condition:
    depth_mm: float
    speed_mm_s: float

    @property
    def label(self) -> str:
        return f"{self.depth_mm:g} mm, {self.speed_mm_s:g} mm/s"


@dataclass
class MeasuredCondition:
    condition: Condition
    ZE_mm: float
    centre_depth_mm: float | None = None
    end_depth_mm: float | None = None
    sample_x_mm: list | None = None
    sample_depth_mm: list | None = None
    loaded_sample_depth_mm: list | None = None

    @property
    def has_profile(self) -> bool:
        return bool(self.sample_x_mm) and bool(self.sample_depth_mm)


@dataclass
class MeasuredData:
    conditions: list[MeasuredCondition]
    ranges: dict = field(default_factory=dict)   # depth_mm -> {"centre": [lo, hi], "end": [lo, hi]}
    source: str = ""

    def keys(self) -> list[Condition]:
        return [m.condition for m in self.conditions]

    def depths(self) -> list[float]:
        return sorted({c.depth_mm for c in self.keys()})

    def speeds(self) -> list[float]:
        return sorted({c.speed_mm_s for c in self.keys()})

    def to_rows(self) -> list[dict]:
        rows = []
        for m in self.conditions:
            r = {"depth_mm": m.condition.depth_mm, "speed_mm_s": m.condition.speed_mm_s, "ZE_mm": m.ZE_mm}
            for k in PROFILE_COLUMNS:
                v = getattr(m, k)
                if v is not None:
                    r[k] = v
            rows.append(r)
        return rows


def _num(v, what):
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: {v!r} is not a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{what}: {v!r} is not finite")
    return x


def _list(v, what):
    if v is None or str(v).strip() == "":
        return None
    return [_num(t, what) for t in str(v).replace(";", " ").replace(",", " ").split()]


def read_measured(path, ranges=None) -> MeasuredData:
    """Read a measured CSV (wide or long layout, module docstring); ``ranges`` an optional
    ranges CSV path, or "reference" for the paper's published ranges."""
    text = Path(path).read_text(encoding="utf-8")
    rows = list(csv.DictReader(io.StringIO(text)))
    if not rows:
        raise ValueError(f"{path}: no data rows")
    missing = [c for c in COLUMNS if c not in rows[0]]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}; need {', '.join(COLUMNS)}")
    long = "x_mm" in rows[0] and "z_mm" in rows[0]
    conds: dict[Condition, MeasuredCondition] = {}
    for i, r in enumerate(rows, start=2):
        where = f"{path} line {i}"
        c = Condition(_num(r["depth_mm"], where), _num(r["speed_mm_s"], where))
        if not (0 < c.depth_mm <= 40 and 0 < c.speed_mm_s <= 100):
            raise ValueError(f"{where}: depth_mm must be in (0, 40] and speed_mm_s in (0, 100]")
        ze = _num(r["ZE_mm"], where)
        if long:
            m = conds.setdefault(c, MeasuredCondition(c, ze, sample_x_mm=[], sample_depth_mm=[]))
            m.sample_x_mm.append(_num(r["x_mm"], where))
            m.sample_depth_mm.append(_num(r["z_mm"], where))
            continue
        if c in conds:
            raise ValueError(f"{where}: condition {c.label} appears twice")
        m = MeasuredCondition(c, ze)
        for k in ("centre_depth_mm", "end_depth_mm"):
            if r.get(k, "") not in ("", None):
                setattr(m, k, _num(r[k], where))
        for k in ("sample_x_mm", "sample_depth_mm", "loaded_sample_depth_mm"):
            setattr(m, k, _list(r.get(k), where))
        if (m.sample_x_mm is None) != (m.sample_depth_mm is None) or (
                m.sample_x_mm and len(m.sample_x_mm) != len(m.sample_depth_mm)):
            raise ValueError(f"{where}: sample_x_mm and sample_depth_mm must both be given, same length")
        conds[c] = m
    data = MeasuredData(sorted(conds.values(), key=lambda m: m.condition), source=str(path))
    if ranges:
        data.ranges = reference_ranges() if ranges == "reference" else _read_ranges(ranges)
    return data


def _read_ranges(path) -> dict:
    out: dict = {}
    with open(path, newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            out.setdefault(float(r["depth_mm"]), {})[r["point"]] = [float(r["min_depth_mm"]),
                                                                    float(r["max_depth_mm"])]
    return out


def reference_ranges() -> dict:
    out: dict = {}
    for r in read_csv("pressing_measured_ranges.csv"):
        out.setdefault(float(r["depth_mm"]), {})[r["point"]] = [float(r["min_depth_mm"]),
                                                                float(r["max_depth_mm"])]
    return out


def reference_measured() -> MeasuredData:
    """The paper's Table 2 Z_E (nine conditions) with its centre / end ranges."""
    conds = [MeasuredCondition(Condition(float(r["depth_mm"]), float(r["speed_mm_s"])), float(r["ZE_mm"]))
             for r in read_csv("pressing_measured.csv")]
    return MeasuredData(sorted(conds, key=lambda m: m.condition), reference_ranges(),
                        source="reference (Xia et al. 2025, Table 2)")


def from_rows(rows) -> MeasuredData:
    """MeasuredData from dict rows (service spec ``measured``: depth_mm, speed_mm_s, ZE_mm, ...)."""
    conds = []
    for r in rows:
        c = Condition(float(r["depth_mm"]), float(r["speed_mm_s"]))
        conds.append(MeasuredCondition(c, float(r["ZE_mm"]), r.get("centre_depth_mm"), r.get("end_depth_mm"),
                                       r.get("sample_x_mm"), r.get("sample_depth_mm"),
                                       r.get("loaded_sample_depth_mm")))
    return MeasuredData(sorted(conds, key=lambda m: m.condition), source="rows")


def _fmt_list(v) -> str:
    return " ".join(f"{x:.4f}" for x in v)


def write_measured(data: MeasuredData | list, path) -> Path:
    """Write the wide CSV layout (atomically: temporary name, then rename)."""
    rows = data.to_rows() if isinstance(data, MeasuredData) else list(data)
    cols = list(COLUMNS) + [k for k in PROFILE_COLUMNS if any(k in r for r in rows)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, unique=False) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            out = []
            for k in cols:
                v = r.get(k)
                if v is None:
                    out.append("")
                elif isinstance(v, (list, tuple, np.ndarray)):
                    out.append(_fmt_list(v))
                elif k in ("depth_mm", "speed_mm_s"):
                    out.append(f"{float(v):g}")
                else:
                    out.append(f"{float(v):.4f}")
            w.writerow(out)
    return path
