"""Tests for dem.io: result files, XDMF sidecar, series, checkpoints."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

from dem import io

REPO = Path(__file__).resolve().parents[1]


def make_arrays(rng, n):
    return {
        "position": rng.normal(size=(n, 3)),
        "radius": rng.uniform(1e-3, 2e-3, n),
        "velocity": rng.normal(size=(n, 3)).astype(np.float32),
        "angular_velocity": rng.normal(size=(n, 3)),
        "material": rng.integers(0, 3, n).astype(np.int8),
        "clump_id": np.arange(n, dtype=np.int64) // 8,
        "coordination": rng.integers(0, 12, n).astype(np.int32),
    }


def write_run(path, sizes=(0, 5, 12), seed=0):
    rng = np.random.default_rng(seed)
    written = []
    with io.ResultWriter(path, {"spec": {"experiment": "settle", "n": [1, 2]}, "seed": 7,
                                "threads": 2}) as w:
        for k, n in enumerate(sizes):
            arrays = make_arrays(rng, n)
            w.add_snapshot(0.01 * k, 100 * k, arrays)
            written.append((0.01 * k, 100 * k, arrays))
    return written


def test_snapshots_round_trip_with_growing_particle_count(tmp_path):
    path = tmp_path / "run.h5"
    written = write_run(path, sizes=(0, 5, 12, 30))
    assert io.list_snapshots(path) == [(t, s, len(a["radius"])) for t, s, a in written]
    for k, (t, s, arrays) in enumerate(written):
        t2, s2, got = io.read_snapshot(path, k)
        assert (t2, s2) == (t, s)
        assert list(got) == list(arrays)  # order kept
        for name, a in arrays.items():
            assert got[name].dtype == a.dtype and got[name].shape == a.shape
            np.testing.assert_array_equal(got[name], a)
    t_last, _, last = io.read_snapshot(path)  # default index -1 is the newest
    assert t_last == written[-1][0] and len(last["radius"]) == 30
    with pytest.raises(IndexError):
        io.read_snapshot(path, 4)


def test_complete_file_is_renamed_and_marked(tmp_path):
    path = tmp_path / "out" / "run.h5"
    write_run(path)
    assert path.exists()
    assert not (tmp_path / "out" / "run.h5.partial").exists()
    assert io.is_complete(path)
    with h5py.File(path, "r") as f:
        assert bool(f.attrs["complete"]) is True


def _xdmf_grids(xdmf_path):
    root = ET.parse(xdmf_path).getroot()  # raises if the XML is malformed
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    coll = root.find("Domain/Grid")
    assert coll.get("GridType") == "Collection" and coll.get("CollectionType") == "Temporal"
    return coll.findall("Grid")


def _resolve(xdmf_path, text):
    fname, dset = text.strip().split(":", 1)
    assert not os.path.isabs(fname) and fname == os.path.basename(fname)
    return xdmf_path.parent / fname, dset


def test_xdmf_sidecar_names_every_array(tmp_path):
    path = tmp_path / "run.h5"
    written = write_run(path, sizes=(0, 5, 12))
    xdmf_path = tmp_path / "run.xdmf"
    grids = _xdmf_grids(xdmf_path)
    nonempty = [(t, s, a) for t, s, a in written if len(a["radius"])]
    assert len(grids) == len(nonempty)  # the empty snapshot is left out
    assert ".partial" not in xdmf_path.read_text()
    with h5py.File(path, "r") as f:
        for grid, (t, _, arrays) in zip(grids, nonempty):
            n = len(arrays["radius"])
            assert float(grid.find("Time").get("Value")) == t
            topo = grid.find("Topology")
            assert topo.get("TopologyType") == "Polyvertex"
            assert int(topo.get("NumberOfElements")) == n
            geom = grid.find("Geometry")
            assert geom.get("GeometryType") == "XYZ"
            item = geom.find("DataItem")
            h5file, dset = _resolve(xdmf_path, item.text)
            assert h5file == path and dset.endswith("/position")
            np.testing.assert_array_equal(f[dset][()], arrays["position"])
            attrs = {a.get("Name"): a for a in grid.findall("Attribute")}
            assert set(attrs) == set(arrays) - {"position"}
            for name, el in attrs.items():
                expected_type = "Vector" if arrays[name].ndim == 2 else "Scalar"
                assert el.get("AttributeType") == expected_type and el.get("Center") == "Node"
                item = el.find("DataItem")
                h5file, dset = _resolve(xdmf_path, item.text)
                assert h5file == path
                assert tuple(int(d) for d in item.get("Dimensions").split()) == arrays[name].shape
                assert int(item.get("Precision")) == arrays[name].dtype.itemsize
                np.testing.assert_array_equal(f[dset][()], arrays[name])
            # the connectivity hyperslab selects n vertex ids from a dataset that exists
            slab = topo.find("DataItem")
            assert slab.get("ItemType") == "HyperSlab"
            start, stride, count = (int(x) for x in slab.find("DataItem").text.split())
            assert (start, stride, count) == (0, 1, n)
            _, ids = _resolve(xdmf_path, slab.findall("DataItem")[1].text)
            assert f[ids].shape[0] >= n


@pytest.mark.skipif(shutil.which("pvpython") is None, reason="ParaView (pvpython) not installed")
def test_paraview_opens_the_sidecar(tmp_path):
    path = tmp_path / "run.h5"
    write_run(path, sizes=(3, 7))
    script = tmp_path / "open.py"
    script.write_text(textwrap.dedent("""
        import json, sys
        from paraview.simple import Xdmf3ReaderS
        from paraview import servermanager as sm
        r = Xdmf3ReaderS(FileName=sys.argv[1])
        out = []
        for t in r.TimestepValues:
            r.UpdatePipeline(t)
            d = sm.Fetch(r)
            if d.IsA("vtkMultiBlockDataSet"):
                d = d.GetBlock(0)
            pd = d.GetPointData()
            out.append([t, d.GetNumberOfPoints(), d.GetNumberOfCells(),
                        sorted(pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays()))])
        print("RESULT" + json.dumps(out))
    """))
    proc = subprocess.run(["pvpython", str(script), str((tmp_path / "run.xdmf").resolve())],
                          capture_output=True, text=True, timeout=120)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")]
    assert line, proc.stdout[-2000:] + proc.stderr[-2000:]
    got = json.loads(line[0][len("RESULT"):])
    names = sorted(set(make_arrays(np.random.default_rng(0), 1)) - {"position"})
    assert [g[1:] for g in got] == [[3, 3, names], [7, 7, names]]
    assert got[0][0] == pytest.approx(0.0) and got[1][0] == pytest.approx(0.01)


def test_exception_leaves_only_an_incomplete_partial_file(tmp_path):
    path = tmp_path / "run.h5"
    rng = np.random.default_rng(1)
    arrays = make_arrays(rng, 4)
    with pytest.raises(RuntimeError, match="boom"):
        with io.ResultWriter(path, {"seed": 1}) as w:
            w.add_snapshot(0.0, 0, arrays)
            w.append_series("wall", {"time_s": 0.0, "force_N": np.ones(3)})
            raise RuntimeError("boom")
    partial = tmp_path / "run.h5.partial"
    assert not path.exists()
    assert not (tmp_path / "run.xdmf").exists()
    assert partial.exists()
    assert not io.is_complete(partial) and not io.is_complete(path)
    with h5py.File(partial, "r") as f:
        assert bool(f.attrs["complete"]) is False
    _, _, got = io.read_snapshot(partial)  # what was written can still be inspected
    np.testing.assert_array_equal(got["position"], arrays["position"])


def test_failed_rerun_keeps_the_previous_complete_file(tmp_path):
    path = tmp_path / "run.h5"
    write_run(path, sizes=(5,))
    before = io.read_snapshot(path)[2]["position"]
    with pytest.raises(ValueError):
        with io.ResultWriter(path, {"seed": 2}) as w:
            w.add_snapshot(0.0, 0, {"radius": np.ones(3)})  # no position: refused
    assert io.is_complete(path)
    np.testing.assert_array_equal(io.read_snapshot(path)[2]["position"], before)


def test_series_rows_are_visible_to_another_process_while_writing(tmp_path):
    path = tmp_path / "run.h5"
    partial = tmp_path / "run.h5.partial"
    reader = textwrap.dedent(f"""
        import sys, json
        sys.path.insert(0, {str(REPO)!r})
        from dem import io
        s = io.read_series({str(partial)!r}, "head")
        print(json.dumps({{k: v.tolist() for k, v in s.items()}}))
    """)
    with io.ResultWriter(path, {}) as w:
        for i in range(3):
            n = w.append_series("head", {"time_s": 0.1 * i, "step": np.int64(10 * i),
                                         "force_N": np.array([0.0, 0.0, -i]),
                                         "torque_N_m": np.array([i, 0.0, 0.0])})
        assert n == 3
        w.append_series("other", {"x": 1.0})
        out = subprocess.run([sys.executable, "-c", reader], capture_output=True, text=True,
                             timeout=60, check=True)
        seen = json.loads(out.stdout)
        assert seen["time_s"] == [0.0, 0.1, 0.2]
        assert seen["force_N"] == [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -2.0]]
        # the writer's own process can read too
        assert io.read_series(partial, "head")["step"].tolist() == [0, 10, 20]
        with pytest.raises(ValueError, match="columns differ"):
            w.append_series("head", {"time_s": 0.3})
        with pytest.raises(ValueError, match="shape"):
            w.append_series("head", {"time_s": 0.3, "step": np.int64(1), "force_N": np.zeros(2),
                                     "torque_N_m": np.zeros(3)})
        with pytest.raises(TypeError, match="column type"):
            w.append_series("head", {"time_s": 0.3, "step": 1.5, "force_N": np.zeros(3),
                                     "torque_N_m": np.zeros(3)})
    s = io.read_series(path, "head")
    assert s["time_s"].shape == (3,) and s["force_N"].shape == (3, 3)
    assert s["step"].dtype == np.int64
    assert sorted(io.list_series(path)) == ["head", "other"]
    with pytest.raises(KeyError):
        io.read_series(path, "missing")


def test_metadata_round_trip(tmp_path):
    path = tmp_path / "run.h5"
    spec = {"experiment": "pressing", "speed_mm_s": 1.5, "materials": [{"name": "peat"}],
            "flags": None}
    with io.ResultWriter(path, {"spec": spec, "seed": 12345, "threads": 4,
                                "note": "plain string", "box_m": np.array([0.1, 0.2])}) as w:
        w.update_metadata({"wall_time_s": 3.25})
    meta = io.read_metadata(path)
    assert meta["spec"] == spec
    assert meta["seed"] == 12345 and meta["threads"] == 4
    assert meta["note"] == "plain string" and meta["wall_time_s"] == 3.25
    np.testing.assert_array_equal(meta["box_m"], [0.1, 0.2])
    assert set(meta["versions"]) >= {"numpy", "numba", "h5py", "python"}
    assert meta["versions"]["numpy"] == np.__version__
    with pytest.raises(ValueError, match="reserved"):
        io.ResultWriter(tmp_path / "x.h5", {"complete": True})


def test_set_group_round_trip(tmp_path):
    path = tmp_path / "run.h5"
    with io.ResultWriter(path, {}) as w:
        w.set_group("results", {"angle_of_repose_deg": 1.0})
        w.set_group("results", {  # replaces the first one
            "angle_of_repose_deg": 34.5, "fit": {"slope": np.array([0.1, 0.2]), "method": "lsq"},
            "profile_m": np.linspace(0, 1, 5), "labels": ["a", "b"], "counts": np.arange(4)})
        with pytest.raises(ValueError, match="reserved"):
            w.set_group("snapshots", {})
    g = io.read_group(path, "results")
    assert g["angle_of_repose_deg"] == 34.5
    assert g["fit"]["method"] == "lsq"
    np.testing.assert_array_equal(g["fit"]["slope"], [0.1, 0.2])
    np.testing.assert_array_equal(g["profile_m"], np.linspace(0, 1, 5))
    assert list(g["labels"]) == ["a", "b"]
    assert g["counts"].dtype == np.arange(4).dtype


def test_snapshot_validation(tmp_path):
    with io.ResultWriter(tmp_path / "run.h5", {}) as w:
        with pytest.raises(ValueError, match="position"):
            w.add_snapshot(0.0, 0, {"radius": np.ones(2)})
        with pytest.raises(ValueError, match="rows"):
            w.add_snapshot(0.0, 0, {"position": np.zeros((2, 3)), "radius": np.ones(3)})
        with pytest.raises(ValueError, match="shape"):
            w.add_snapshot(0.0, 0, {"position": np.zeros((2, 3)), "q": np.zeros((2, 4))})
        with pytest.raises(TypeError):
            w.add_snapshot(0.0, 0, {"position": np.zeros((2, 3)), "s": np.array(["a", "b"])})
        assert w.n_snapshots == 0


def _bits(a):
    return a.dtype.str, a.shape, a.tobytes()


def checkpoint_state(rng):
    special = np.array([0.0, -0.0, np.inf, -np.inf, 5e-324, np.nextafter(1.0, 2.0), 0.1 + 0.2])
    nan_payload = np.array([0x7FF8_0000_0000_1234], dtype=np.uint64).view(np.float64)
    return {
        "position": rng.normal(size=(50, 3)),
        "quaternion": rng.normal(size=(50, 4)),
        "special": np.concatenate([special, nan_payload]),
        "material": rng.integers(0, 4, 50).astype(np.int32),
        "ids": np.arange(50, dtype=np.int64),
        "active": rng.random(50) < 0.5,
        "small": rng.normal(size=7).astype(np.float32),
        "big_endian": rng.normal(size=5).astype(">f8"),
        "contacts/pairs": rng.integers(0, 50, (20, 2)).astype(np.int32),
        "contacts/history": rng.normal(size=(20, 2, 3)),
        "empty": np.zeros((0, 3)),
        "zero_d": np.array(3.5),
    }


def test_checkpoint_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(3)
    state = checkpoint_state(rng)
    scalars = {"time_s": 0.1 + 0.2, "step": 123456789012, "seed": 7, "converged": True,
               "name": "settle-ü", "dt_s": np.float32(1e-6), "count": np.int64(-5)}
    path = io.write_checkpoint(tmp_path / "ck.h5", state, scalars)
    got_state, got_scalars = io.read_checkpoint(path)
    assert set(got_state) == set(state)
    for name, a in state.items():
        assert _bits(got_state[name]) == _bits(a), name
    assert got_scalars == scalars
    for key, value in scalars.items():
        assert type(got_scalars[key]) is type(value), key
    assert [p.name for p in tmp_path.iterdir()] == ["ck.h5"]  # no temporary left behind


def test_checkpoint_overwrite_is_atomic(tmp_path):
    path = tmp_path / "ck.h5"
    io.write_checkpoint(path, {"x": np.arange(3.0)}, {"step": 1})
    with pytest.raises(TypeError):
        io.write_checkpoint(path, {"x": np.arange(3.0) + 1, "bad": np.array(["s"])}, {"step": 2})
    state, scalars = io.read_checkpoint(path)  # the old checkpoint is intact
    np.testing.assert_array_equal(state["x"], np.arange(3.0))
    assert scalars == {"step": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["ck.h5"]
    with pytest.raises(ValueError, match="checkpoint"):
        io.read_checkpoint(_make_result(tmp_path))


def _make_result(tmp_path):
    p = tmp_path / "res.h5"
    write_run(p, sizes=(2,))
    return p


def _chaotic_steps(state, n):
    """Chirikov standard map at K = 2 (chaotic): sensitive to every bit of its state."""
    x, p, k = state["x"].copy(), state["p"].copy(), state["k"].copy()
    for _ in range(n):
        p = np.mod(p + 2.0 * np.sin(x), 2 * np.pi)
        x = np.mod(x + p, 2 * np.pi)
        k += (x > np.pi).astype(np.int64)
    return {"x": x, "p": p, "k": k}


def test_run_continued_from_checkpoint_equals_uninterrupted_run(tmp_path):
    rng = np.random.default_rng(5)
    s0 = {"x": rng.uniform(0, 6, 64), "p": rng.uniform(0, 6, 64), "k": np.zeros(64, np.int64)}
    straight = _chaotic_steps(s0, 400)
    half = _chaotic_steps(s0, 200)
    io.write_checkpoint(tmp_path / "ck.h5", half, {"step": 200})
    resumed_state, sc = io.read_checkpoint(tmp_path / "ck.h5")
    resumed = _chaotic_steps(resumed_state, 400 - sc["step"])
    for name in straight:
        assert _bits(resumed[name]) == _bits(straight[name])
    # the check can fail: a one-ulp change to the checkpoint shows up at the end
    nudged = dict(half, x=half["x"].copy())
    nudged["x"][0] = np.nextafter(nudged["x"][0], np.inf)
    assert _bits(_chaotic_steps(nudged, 200)["x"]) != _bits(straight["x"])


def test_mark_incomplete_flips_a_result_and_leaves_checkpoints_and_other_files(tmp_path):
    result = tmp_path / "run.h5"
    with io.ResultWriter(result, {"kind": "t"}) as w:
        w.add_snapshot(0.0, 0, {"position": np.zeros((2, 3)), "radius": np.ones(2)})
    checkpoint = io.write_checkpoint(tmp_path / "ck.h5", {"x": np.arange(3)})
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["complete"] = True
    (tmp_path / "notes.h5").write_text("not HDF5")
    assert io.mark_incomplete(result) and not io.is_complete(result)
    assert not io.mark_incomplete(result)  # already incomplete
    assert io.read_snapshot(result, -1)[2]["radius"].tolist() == [1.0, 1.0]
    assert not io.mark_incomplete(checkpoint) and io.read_checkpoint(checkpoint)[0]["x"].tolist() == [0, 1, 2]
    assert not io.mark_incomplete(tmp_path / "other.h5") and io.is_complete(tmp_path / "other.h5")
    assert not io.mark_incomplete(tmp_path / "notes.h5") and not io.mark_incomplete(tmp_path / "none.h5")


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_xdmf_sidecar_is_created_as_the_h5_file_is(tmp_path, umask):
    """Issue 32: the .xdmf was 0600 (mkstemp); it takes 0666 less the umask, as the .h5 does."""
    old = os.umask(umask)
    try:
        path = tmp_path / "run.h5"
        write_run(path, sizes=(4,))
        again = io.write_xdmf(path, tmp_path / "again.xdmf")
    finally:
        os.umask(old)
    mode = lambda p: p.stat().st_mode & 0o777
    assert mode(path) == 0o666 & ~umask
    assert mode(tmp_path / "run.xdmf") == mode(path) and mode(again) == mode(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.xdmf", "run.h5", "run.xdmf"]
