"""STL triangle meshes: reading, writing, a cone-head mesh, and point–triangle distance.

STL format: binary = 80-byte header, uint32 triangle count n, then n records of
50 bytes (normal, three vertices as little-endian float32, uint16 attribute);
ASCII = ``solid … facet normal … outer loop vertex ×3 endloop endfacet … endsolid``
(3D Systems, "StereoLithography Interface Specification", 1989). Binary files
may begin with the word ``solid`` too, so the size 84 + 50·n decides.

Triangles are arrays of shape (n_tri, 3, 3) float64 in metres; vertex order is
counter-clockwise seen from outside (right-hand rule gives the outward normal).
Stored facet normals are ignored on reading and recomputed on writing.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

import numba
import numpy as np

from ..atomic import write_bytes

__all__ = [
    "STLError",
    "read_stl",
    "write_stl",
    "triangle_normals",
    "cone_head_triangles",
    "closest_point_on_triangle",
    "closest_point_on_triangle_xyz",
]

_BINARY_RECORD = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
assert _BINARY_RECORD.itemsize == 50


class STLError(ValueError):
    """A file that is not a well-formed STL; the message names the file and the problem."""


# --------------------------------------------------------------------------- reading


def read_stl(path: str | os.PathLike) -> np.ndarray:
    """Read an ASCII or binary STL file into an (n_tri, 3, 3) float64 array."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: STL file not found") from None

    def fail(problem: str) -> STLError:
        return STLError(f"{path}: {problem}")

    size = len(data)
    binary_ok = False
    n_declared = None
    if size >= 84:
        (n_declared,) = struct.unpack_from("<I", data, 80)
        binary_ok = size == 84 + 50 * n_declared
    starts_solid = data.lstrip()[:5].lower() == b"solid"

    if binary_ok and not (starts_solid and _looks_like_ascii_stl(data)):
        tris = _parse_binary(data, n_declared)
    elif starts_solid:
        try:
            text = data.decode("ascii")
        except UnicodeDecodeError as exc:
            detail = (f"declares {n_declared} triangles, so it should be {84 + 50 * n_declared} bytes"
                      if n_declared is not None else "is shorter than a binary header (84 bytes)")
            raise fail(f"starts with 'solid' but is not ASCII STL (non-ASCII byte at offset "
                       f"{exc.start}), and not binary STL either: it is {size} bytes and its "
                       f"header {detail}") from None
        tris = _parse_ascii(text, fail)
    elif size < 84:
        raise fail(f"only {size} bytes: too short for a binary STL (84-byte header) and "
                   f"does not start with 'solid'")
    else:
        raise fail(f"binary STL header declares {n_declared} triangles, so the file should be "
                   f"84 + 50*{n_declared} = {84 + 50 * n_declared} bytes, but it is {size} bytes "
                   f"(truncated or not an STL file)")
    if tris.size and not np.all(np.isfinite(tris)):
        bad = int(np.flatnonzero(~np.isfinite(tris).all(axis=(1, 2)))[0])
        raise fail(f"triangle {bad} has a non-finite vertex coordinate")
    return tris


def _looks_like_ascii_stl(data: bytes) -> bool:
    """A file of exactly 84 + 50·n bytes that is still ASCII STL (rare but possible)."""
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        return False
    return "endsolid" in text.lower()


def _parse_binary(data: bytes, n: int) -> np.ndarray:
    rec = np.frombuffer(data, dtype=_BINARY_RECORD, count=n, offset=84)
    return rec["vertices"].astype(np.float64)


def _parse_ascii(text: str, fail) -> np.ndarray:
    """Line-oriented parser; several ``solid`` blocks in one file are accepted."""
    verts: list[list[float]] = []
    state = "start"  # start -> solid -> facet -> loop -> endloop -> (endfacet) solid
    n_loop = 0
    lines = text.splitlines()
    for lineno, raw in enumerate(lines, start=1):
        words = raw.split()
        if not words:
            continue
        key = words[0].lower()
        where = f"line {lineno}"
        if state == "start":
            if key != "solid":
                raise fail(f"{where}: expected 'solid', found {raw.strip()!r}")
            state = "solid"
        elif state == "solid":
            if key == "facet":
                if len(words) != 5 or words[1].lower() != "normal":
                    raise fail(f"{where}: expected 'facet normal nx ny nz', found {raw.strip()!r}")
                _floats(words[2:], fail, where)
                state = "facet"
            elif key == "endsolid":
                state = "start"
            else:
                raise fail(f"{where}: expected 'facet' or 'endsolid', found {raw.strip()!r}")
        elif state == "facet":
            if [w.lower() for w in words] != ["outer", "loop"]:
                raise fail(f"{where}: expected 'outer loop', found {raw.strip()!r}")
            state, n_loop = "loop", 0
        elif state == "loop":
            if key == "vertex":
                if len(words) != 4:
                    raise fail(f"{where}: expected 'vertex x y z', found {raw.strip()!r}")
                n_loop += 1
                if n_loop > 3:
                    raise fail(f"{where}: facet has more than 3 vertices (only triangles are allowed)")
                verts.append(_floats(words[1:], fail, where))
            elif key == "endloop":
                if n_loop != 3:
                    raise fail(f"{where}: facet has {n_loop} vertices, a triangle needs 3")
                state = "endloop"
            else:
                raise fail(f"{where}: expected 'vertex' or 'endloop', found {raw.strip()!r}")
        elif state == "endloop":
            if key != "endfacet":
                raise fail(f"{where}: expected 'endfacet', found {raw.strip()!r}")
            state = "solid"
    if state != "start":
        expected = {"solid": "'endsolid'", "facet": "'outer loop'", "loop": "'endloop'",
                    "endloop": "'endfacet'"}[state]
        raise fail(f"unexpected end of file (line {len(lines)}): expected {expected}")
    return np.array(verts, dtype=np.float64).reshape(-1, 3, 3)


def _floats(words, fail, where) -> list[float]:
    try:
        return [float(w) for w in words]
    except ValueError:
        raise fail(f"{where}: cannot read numbers from {' '.join(words)!r}") from None


# --------------------------------------------------------------------------- writing


def triangle_normals(triangles: np.ndarray) -> np.ndarray:
    """Unit normals (b−a)×(c−a)/|…| of (n,3,3) triangles; zero for degenerate ones."""
    t = np.asarray(triangles, dtype=np.float64)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def write_stl(path: str | os.PathLike, triangles: np.ndarray, binary: bool = True,
              name: str = "dibble") -> Path:
    """Write triangles (n,3,3) as binary (float32) or ASCII (17 significant digits) STL.

    The binary header never begins with 'solid'. The file is written to a
    temporary name and renamed.
    """
    path = Path(path)
    t = np.asarray(triangles, dtype=np.float64)
    if t.ndim != 3 or t.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (n, 3, 3), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("triangles contain non-finite coordinates")
    if any(c.isspace() for c in name) or not name.isascii():
        raise ValueError(f"solid name must be ASCII without spaces, got {name!r}")
    normals = triangle_normals(t)
    if binary:
        rec = np.zeros(len(t), dtype=_BINARY_RECORD)
        rec["normal"] = normals
        rec["vertices"] = t
        header = f"binary STL {name}".encode("ascii")[:80].ljust(80, b" ")
        payload = header + struct.pack("<I", len(t)) + rec.tobytes()
    else:
        out = [f"solid {name}"]
        for nrm, tri in zip(normals, t):
            out.append("  facet normal {:.9e} {:.9e} {:.9e}".format(*nrm))
            out.append("    outer loop")
            for v in tri:
                out.append("      vertex {!r} {!r} {!r}".format(*(float(x) for x in v)))
            out.append("    endloop")
            out.append("  endfacet")
        out.append(f"endsolid {name}\n")
        payload = "\n".join(out).encode("ascii")
    write_bytes(path, payload, mode=0o600)  # 0600, as tempfile.mkstemp made it
    return path


# --------------------------------------------------------------------------- cone head


def cone_head_triangles(tip_angle_deg: float = 100.0, radius_m: float | None = None,
                        n_segments: int = 48, with_cap: bool = True) -> np.ndarray:
    """Closed cone with its tip at the origin pointing in −z (a pressing head).

    The base circle of radius ``radius_m`` lies at z = h = R / tan(tip_angle/2),
    approximated by a regular ``n_segments``-gon; ``with_cap`` closes it with a
    flat disc fan. Vertex order gives outward normals. Returns (n_tri, 3, 3).
    """
    if radius_m is None:
        raise TypeError("cone_head_triangles() needs radius_m")
    if not 0.0 < tip_angle_deg < 180.0:
        raise ValueError(f"tip_angle_deg must be in (0, 180), got {tip_angle_deg}")
    if not radius_m > 0.0:
        raise ValueError(f"radius_m must be positive, got {radius_m}")
    if int(n_segments) != n_segments or n_segments < 3:
        raise ValueError(f"n_segments must be an integer >= 3, got {n_segments}")
    n = int(n_segments)
    h = radius_m / math.tan(math.radians(tip_angle_deg) / 2.0)
    theta = 2.0 * np.pi * np.arange(n) / n
    rim = np.stack([radius_m * np.cos(theta), radius_m * np.sin(theta), np.full(n, h)], axis=1)
    nxt = np.roll(rim, -1, axis=0)  # the same vertex values, so rim edges match exactly
    tip = np.zeros((n, 3))
    tris = [np.stack([tip, nxt, rim], axis=1)]  # (tip, p_{i+1}, p_i): normal points out and down
    if with_cap:
        centre = np.tile([0.0, 0.0, h], (n, 1))
        tris.append(np.stack([centre, rim, nxt], axis=1))  # normal +z
    return np.concatenate(tris, axis=0)


# --------------------------------------------------------------------------- closest point


_SLIVER_SIN2 = 1e-16


@numba.njit(cache=True, inline="always")
def _closest_on_segment(px, py, pz, ax, ay, az, bx, by, bz):
    ux, uy, uz = bx - ax, by - ay, bz - az
    uu = ux * ux + uy * uy + uz * uz
    if uu <= 0.0:
        return ax, ay, az
    t = ((px - ax) * ux + (py - ay) * uy + (pz - az) * uz) / uu
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    return ax + t * ux, ay + t * uy, az + t * uz


@numba.njit(cache=True)
def _closest_degenerate(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Zero-area triangle: the nearest of the closest points on its three edges."""
    best_x, best_y, best_z = _closest_on_segment(px, py, pz, ax, ay, az, bx, by, bz)
    best = (px - best_x) ** 2 + (py - best_y) ** 2 + (pz - best_z) ** 2
    qx, qy, qz = _closest_on_segment(px, py, pz, bx, by, bz, cx, cy, cz)
    d = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
    if d < best:
        best, best_x, best_y, best_z = d, qx, qy, qz
    qx, qy, qz = _closest_on_segment(px, py, pz, cx, cy, cz, ax, ay, az)
    d = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
    if d < best:
        best_x, best_y, best_z = qx, qy, qz
    return best_x, best_y, best_z


@numba.njit(cache=True)
def closest_point_on_triangle_xyz(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point of triangle abc to p, as a tuple (x, y, z); allocation-free.

    Voronoi-region method of Ericson, *Real-Time Collision Detection* (2005),
    §5.1.5 ``ClosestPtPointTriangle``, with the barycentric numerators va, vb, vc
    taken in the scalar-triple-product form Ericson derives them from (equal by
    the Lagrange identity, but accurate for thin triangles). Triangles whose
    smallest angle at a has sin < 1e-8 (slivers, collinear or coincident
    vertices) use the closest point on the three edges instead; the error of
    that is below 1e-8 times the triangle's size.
    """
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    nx = aby * acz - abz * acy  # n = ab x ac
    ny = abz * acx - abx * acz
    nz = abx * acy - aby * acx
    nn = nx * nx + ny * ny + nz * nz
    # sliver (sin of the angle at a below 1e-8), collinear or coincident vertices:
    # the region tests lose their meaning, the edges give the answer
    if nn <= _SLIVER_SIN2 * (abx * abx + aby * aby + abz * abz) * (acx * acx + acy * acy + acz * acz):
        return _closest_degenerate(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az  # vertex region A
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz  # vertex region B
    # vc = d1*d4 - d3*d2 = n . (ap x bp) (Lagrange identity); the triple product form
    # keeps its sign reliable for thin triangles, where the difference cancels badly.
    vc = nx * (apy * bpz - apz * bpy) + ny * (apz * bpx - apx * bpz) + nz * (apx * bpy - apy * bpx)
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)  # edge region AB
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz  # vertex region C
    vb = nx * (cpy * apz - cpz * apy) + ny * (cpz * apx - cpx * apz) + nz * (cpx * apy - cpy * apx)
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)  # edge region AC
        return ax + w * acx, ay + w * acy, az + w * acz
    va = nx * (bpy * cpz - bpz * cpy) + ny * (bpz * cpx - bpx * cpz) + nz * (bpx * cpy - bpy * cpx)
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))  # edge region BC
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz)
    denom = va + vb + vc  # = |n|^2 in exact arithmetic
    if denom <= 0.0:
        return _closest_degenerate(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
    v = vb / denom  # face region: barycentric (u, v, w) with u = 1 - v - w
    w = vc / denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@numba.njit(cache=True)
def closest_point_on_triangle(p, a, b, c):
    """Closest point of triangle abc to point p (1-D float64 arrays of length 3).

    Ericson, *Real-Time Collision Detection* (2005), §5.1.5. Returns a new
    length-3 array; inside hot kernels prefer ``closest_point_on_triangle_xyz``,
    which returns a tuple and allocates nothing.
    """
    x, y, z = closest_point_on_triangle_xyz(p[0], p[1], p[2], a[0], a[1], a[2],
                                            b[0], b[1], b[2], c[0], c[1], c[2])
    out = np.empty(3)
    out[0] = x
    out[1] = y
    out[2] = z
    return out
