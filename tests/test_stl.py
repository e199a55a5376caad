"""Tests for dem.geometry.stl: STL reading/writing, cone head mesh, closest point."""

import math
import struct
from collections import Counter

import numba
import numpy as np
import pytest

from dem.geometry.stl import (STLError, closest_point_on_triangle, closest_point_on_triangle_xyz,
                              cone_head_triangles, read_stl, triangle_normals, write_stl)


def random_triangles(rng, n):
    return rng.normal(scale=0.05, size=(n, 3, 3))


# --------------------------------------------------------------------------- STL files


def test_binary_round_trip(tmp_path):
    tris = random_triangles(np.random.default_rng(0), 200)
    path = write_stl(tmp_path / "m.stl", tris, binary=True)
    data = path.read_bytes()
    assert len(data) == 84 + 50 * 200
    assert not data.startswith(b"solid")
    assert struct.unpack_from("<I", data, 80)[0] == 200
    got = read_stl(path)
    assert got.dtype == np.float64 and got.shape == (200, 3, 3)
    np.testing.assert_array_equal(got, tris.astype(np.float32).astype(np.float64))
    stored_normals = np.frombuffer(data, dtype="<f4", count=3, offset=84)
    np.testing.assert_allclose(stored_normals, triangle_normals(tris[:1])[0], rtol=1e-6)


def test_ascii_round_trip_is_exact(tmp_path):
    tris = random_triangles(np.random.default_rng(1), 50)
    path = write_stl(tmp_path / "m.stl", tris, binary=False)
    assert path.read_text().startswith("solid")
    np.testing.assert_array_equal(read_stl(path), tris)


def test_ascii_variants(tmp_path):
    text = (
        "solid part one\r\n"
        "facet normal 0 0 1\r\n outer loop\r\n"
        "\tvertex 0 0 0\r\n  vertex 1.5e-3 0 0\r\n vertex 0 1E-3 0\r\n"
        " endloop\r\nendfacet\r\n"
        "endsolid part one\r\n"
        "SOLID second\n FACET NORMAL 0 0 0\n OUTER LOOP\n VERTEX 1 1 1\n VERTEX 2 1 1\n"
        " VERTEX 1 2 1\n ENDLOOP\n ENDFACET\nENDSOLID\n"
    )
    p = tmp_path / "a.stl"
    p.write_bytes(text.encode("ascii"))
    got = read_stl(p)
    np.testing.assert_array_equal(got, [[[0, 0, 0], [1.5e-3, 0, 0], [0, 1e-3, 0]],
                                        [[1, 1, 1], [2, 1, 1], [1, 2, 1]]])


def test_empty_solids(tmp_path):
    p = tmp_path / "e.stl"
    p.write_text("solid empty\nendsolid empty\n")
    assert read_stl(p).shape == (0, 3, 3)
    write_stl(tmp_path / "e2.stl", np.zeros((0, 3, 3)))
    assert read_stl(tmp_path / "e2.stl").shape == (0, 3, 3)


def test_binary_whose_header_begins_with_solid(tmp_path):
    tris = random_triangles(np.random.default_rng(2), 7).astype(np.float32)
    rec = np.zeros(7, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tris
    header = b"solid exported by some CAD tool".ljust(80, b"\0")
    p = tmp_path / "b.stl"
    p.write_bytes(header + struct.pack("<I", 7) + rec.tobytes())
    np.testing.assert_array_equal(read_stl(p), tris.astype(np.float64))


def _expect_error(path, *fragments):
    with pytest.raises(STLError) as info:
        read_stl(path)
    msg = str(info.value)
    assert str(path) in msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


def test_malformed_files_raise_clear_errors(tmp_path):
    good = write_stl(tmp_path / "good.stl", random_triangles(np.random.default_rng(3), 4))
    data = good.read_bytes()

    trunc = tmp_path / "trunc.stl"
    trunc.write_bytes(data[:-10])
    _expect_error(trunc, "declares 4 triangles", str(84 + 200), str(len(data) - 10))

    short = tmp_path / "short.stl"
    short.write_bytes(b"\x00garbage")
    _expect_error(short, "too short")

    solid_binary_wrong_size = tmp_path / "sb.stl"
    solid_binary_wrong_size.write_bytes(b"solid x" + b"\xff" * 73 + struct.pack("<I", 3) + b"\x01" * 20)
    _expect_error(solid_binary_wrong_size, "not ASCII STL", "declares 3 triangles")

    cases = {
        "two_vertices": ("solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
                         "endloop\nendfacet\nendsolid s\n", ["line 6", "2 vertices"]),
        "quad": ("solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
                 "vertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid s\n",
                 ["line 7", "more than 3"]),
        "bad_number": ("solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 zero 0\n",
                       ["line 4", "cannot read numbers"]),
        "no_end": ("solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
                   "vertex 1 1 0\nendloop\nendfacet\n", ["unexpected end", "endsolid"]),
        "junk": ("solid s\nhello world\n", ["line 2", "expected 'facet' or 'endsolid'"]),
        "nan": ("solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 nan\nvertex 1 0 0\n"
                "vertex 1 1 0\nendloop\nendfacet\nendsolid s\n", ["triangle 0", "non-finite"]),
    }
    for name, (text, fragments) in cases.items():
        p = tmp_path / f"{name}.stl"
        p.write_text(text)
        _expect_error(p, *fragments)

    with pytest.raises(FileNotFoundError, match="missing.stl"):
        read_stl(tmp_path / "missing.stl")
    with pytest.raises(ValueError, match="shape"):
        write_stl(tmp_path / "w.stl", np.zeros((3, 3)))


# --------------------------------------------------------------------------- cone head


def _edge_counts(tris):
    undirected, directed = Counter(), Counter()
    for t in tris:
        keys = [tuple(v) for v in t]  # vertices are bit-identical where shared
        for i in range(3):
            a, b = keys[i], keys[(i + 1) % 3]
            directed[(a, b)] += 1
            undirected[frozenset((a, b))] += 1
    return undirected, directed


@pytest.mark.parametrize("angle,n", [(100.0, 48), (60.0, 7), (150.0, 3)])
def test_cone_head_is_closed_and_outward(angle, n):
    radius = 0.02
    tris = cone_head_triangles(angle, radius, n_segments=n)
    assert tris.shape == (2 * n, 3, 3)
    undirected, directed = _edge_counts(tris)
    assert set(undirected.values()) == {2}  # closed: every edge in exactly two triangles
    assert set(directed.values()) == {1}  # consistently oriented
    # tip at the origin pointing in -z: the lowest point, on the axis
    h = radius / math.tan(math.radians(angle) / 2)
    assert tris[..., 2].min() == 0.0
    lowest = tris.reshape(-1, 3)[np.argmin(tris.reshape(-1, 3)[:, 2])]
    np.testing.assert_array_equal(lowest, [0.0, 0.0, 0.0])
    assert tris[..., 2].max() == pytest.approx(h, rel=1e-14)
    rim = tris.reshape(-1, 3)[np.isclose(tris.reshape(-1, 3)[:, 2], h)]
    r_rim = np.hypot(rim[:, 0], rim[:, 1])
    assert np.all((np.isclose(r_rim, radius, rtol=1e-14)) | (r_rim == 0.0))
    # outward: every normal points away from an interior point of the (convex) solid
    normals = triangle_normals(tris)
    centroids = tris.mean(axis=1)
    interior = np.array([0.0, 0.0, 0.75 * h])
    assert np.all(np.einsum("ij,ij->i", normals, centroids - interior) > 0)
    assert np.all(normals[:n, 2] < 0)  # lateral faces look down and out
    # divergence theorem: V = sum (a . (b x c)) / 6 equals the n-gon pyramid volume
    volume = np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum() / 6
    expected = 0.5 * n * radius**2 * math.sin(2 * math.pi / n) * h / 3
    assert volume == pytest.approx(expected, rel=1e-12)


def test_cone_head_without_cap_is_open_and_args_checked():
    tris = cone_head_triangles(100.0, 0.01, n_segments=12, with_cap=False)
    undirected, _ = _edge_counts(tris)
    assert Counter(undirected.values()) == Counter({2: 12, 1: 12})  # the rim is open
    with pytest.raises(ValueError):
        cone_head_triangles(180.0, 0.01)
    with pytest.raises(ValueError):
        cone_head_triangles(100.0, -1.0)
    with pytest.raises(ValueError):
        cone_head_triangles(100.0, 0.01, n_segments=2)
    with pytest.raises(TypeError):
        cone_head_triangles(100.0)


def test_cone_head_survives_stl_round_trip(tmp_path):
    tris = cone_head_triangles(100.0, 0.015)
    write_stl(tmp_path / "cone.stl", tris, binary=False)
    np.testing.assert_array_equal(read_stl(tmp_path / "cone.stl"), tris)


# --------------------------------------------------------------------------- closest point


def dense_samples(a, b, c, m=150):
    i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
    keep = i + j <= m
    s, t = i[keep] / m, j[keep] / m
    return a + s[:, None] * (b - a) + t[:, None] * (c - a)


def barycentric(q, a, b, c):
    """(u, v, w) with q = u a + v b + w c, and the distance of q from the triangle's plane."""
    m = np.stack([b - a, c - a], axis=1)
    (v, w), *_ = np.linalg.lstsq(m, q - a, rcond=None)
    off = np.linalg.norm(a + m @ [v, w] - q)
    return np.array([1 - v - w, v, w]), off


def region_of(bary, tol=1e-9):
    zero = bary < tol
    if zero.sum() == 2:
        return "vertex_" + "abc"[int(np.argmax(~zero))]
    if zero.sum() == 1:
        return "edge_" + {0: "bc", 1: "ac", 2: "ab"}[int(np.argmax(zero))]
    return "face"


def region_probes(a, b, c, rng):
    """Points placed in each of the seven Voronoi regions of the triangle."""
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm)
    scale = max(np.linalg.norm(b - a), np.linalg.norm(c - a), np.linalg.norm(c - b))
    pts = [(a + b + c) / 3 + nrm * rng.uniform(-1, 1) * scale]
    for v, o1, o2 in ((a, b, c), (b, c, a), (c, a, b)):
        d = -((o1 - v) / np.linalg.norm(o1 - v) + (o2 - v) / np.linalg.norm(o2 - v))
        pts.append(v + d * rng.uniform(0.1, 1) * scale + nrm * rng.uniform(-1, 1) * scale)
    for p0, p1, opp in ((a, b, c), (b, c, a), (c, a, b)):
        e = (p1 - p0) / np.linalg.norm(p1 - p0)
        out = np.cross(e, nrm)
        if np.dot(out, opp - p0) > 0:
            out = -out
        mid = p0 + (p1 - p0) * rng.uniform(0.2, 0.8)
        pts.append(mid + out * rng.uniform(0.1, 1) * scale + nrm * rng.uniform(-1, 1) * scale)
    return pts


def exact_reference(p, a, b, c):
    """Independent exact answer: plane projection if inside, else the best edge point."""
    bary, _ = barycentric(p, a, b, c)
    if np.all(bary >= 0):
        return bary[0] * a + bary[1] * b + bary[2] * c
    best, best_d = None, np.inf
    for s0, s1 in ((a, b), (b, c), (c, a)):
        u = s1 - s0
        t = np.clip(np.dot(p - s0, u) / np.dot(u, u), 0.0, 1.0)
        q = s0 + t * u
        d = np.linalg.norm(p - q)
        if d < best_d:
            best, best_d = q, d
    return best


def test_closest_point_matches_dense_sampling_in_every_region():
    rng = np.random.default_rng(7)
    seen = Counter()
    for _ in range(30):
        a, b, c = rng.normal(size=(3, 3))
        samples = dense_samples(a, b, c)
        spacing = max(np.linalg.norm(b - a), np.linalg.norm(c - a)) / 150 * math.sqrt(2)
        points = region_probes(a, b, c, rng) + list(rng.uniform(-3, 3, size=(8, 3)))
        for p in points:
            q = closest_point_on_triangle(p, a, b, c)
            assert q.shape == (3,) and q.dtype == np.float64
            d_alg = np.linalg.norm(p - q)
            d_brute = np.min(np.linalg.norm(samples - p, axis=1))
            # q is on the triangle, no sample is closer, and it is as close as the grid allows
            bary, off = barycentric(q, a, b, c)
            assert off < 1e-12 and np.all(bary > -1e-12)
            assert d_alg <= d_brute + 1e-12
            assert d_brute - d_alg <= spacing
            np.testing.assert_allclose(q, exact_reference(p, a, b, c), atol=1e-12)
            seen[region_of(bary)] += 1
    assert set(seen) == {"face", "vertex_a", "vertex_b", "vertex_c",
                         "edge_ab", "edge_bc", "edge_ac"}, seen


def test_closest_point_on_degenerate_and_sliver_triangles():
    rng = np.random.default_rng(8)
    a, b, c = rng.normal(size=(3, 3))
    cases = [(a, a.copy(), b), (a, b, a.copy()), (b, a, a.copy()),  # two coincident vertices
             (a, b, 0.3 * a + 0.7 * b), (a, a.copy(), a.copy())]  # collinear; a single point
    for eps in (1e-13, 1e-9, 1e-6):  # thin but not flat: slivers seen from each corner
        cases += [(a, b, 0.3 * a + 0.7 * b + eps * rng.normal(size=3)),
                  (a, a + eps * rng.normal(size=3), c), (c, a, a + eps * rng.normal(size=3))]
    for tri in cases:
        edges = [s0 + np.linspace(0, 1, 3001)[:, None] * (s1 - s0)
                 for s0, s1 in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))]
        samples = np.concatenate(edges + [dense_samples(*tri, m=100)])
        for p in rng.uniform(-3, 3, size=(12, 3)):
            q = closest_point_on_triangle(p, *tri)
            assert np.all(np.isfinite(q))
            assert np.min(np.linalg.norm(samples - q, axis=1)) < 3e-3  # q lies on the triangle
            d_brute = np.min(np.linalg.norm(samples - p, axis=1))
            assert np.linalg.norm(p - q) <= d_brute + 1e-9
            assert d_brute - np.linalg.norm(p - q) < 3e-3


@numba.njit
def _kernel_closest(points, tris, out, out_xyz):
    for i in range(points.shape[0]):
        for k in range(tris.shape[0]):
            out[i, k] = closest_point_on_triangle(points[i], tris[k, 0], tris[k, 1], tris[k, 2])
            x, y, z = closest_point_on_triangle_xyz(
                points[i, 0], points[i, 1], points[i, 2], tris[k, 0, 0], tris[k, 0, 1],
                tris[k, 0, 2], tris[k, 1, 0], tris[k, 1, 1], tris[k, 1, 2], tris[k, 2, 0],
                tris[k, 2, 1], tris[k, 2, 2])
            out_xyz[i, k, 0] = x
            out_xyz[i, k, 1] = y
            out_xyz[i, k, 2] = z


def test_closest_point_callable_from_a_numba_loop():
    rng = np.random.default_rng(9)
    points = rng.normal(size=(20, 3))
    tris = np.concatenate([rng.normal(size=(6, 3, 3)), cone_head_triangles(100.0, 0.5, 8)])
    out = np.empty((20, len(tris), 3))
    out_xyz = np.empty_like(out)
    _kernel_closest(points, tris, out, out_xyz)
    np.testing.assert_array_equal(out, out_xyz)
    for i in range(20):
        for k in range(len(tris)):
            np.testing.assert_allclose(out[i, k], exact_reference(points[i], *tris[k]), atol=1e-12)
