"""Executors that fan a job's DEM runs out, and the runner-call contract."""
import pytest

import dibble_testkit as kit
from worker.executors import (DaskExecutor, InlineExecutor, ProcessExecutor,
                              make_executor)
from worker.tasks import (RunnerUnavailable, atomic_path, call_runner, register_runner,
                          resolve_runner, unregister_runner)


@pytest.mark.parametrize("url, cls", [(None, ProcessExecutor), ("local", ProcessExecutor),
                                      ("inline", InlineExecutor),
                                      ("dask://10.0.0.1:8786", DaskExecutor)])
def test_make_executor(url, cls):
    executor = make_executor(url, max_workers=2)
    assert isinstance(executor, cls)
    if cls is DaskExecutor:
        assert executor.address == "tcp://10.0.0.1:8786"  # not connected yet


@pytest.mark.parametrize("url", ["dask://nohost", "dask://:80", "spark://x:1", "threads"])
def test_bad_executor_names(url):
    with pytest.raises(ValueError, match="executor"):
        make_executor(url)


def test_inline_executor_delivers_errors_through_result():
    ex = InlineExecutor()
    assert ex.map(kit.square, [1, 2]) == [1, 4]
    future = ex.submit(int, "x")
    with pytest.raises(ValueError):
        future.result()


def test_process_executor_runs_in_other_processes():
    with ProcessExecutor(max_workers=2) as ex:
        assert ex.map(kit.square, [1.0, 2.0, 3.0]) == [1.0, 4.0, 9.0]
        futures = [ex.submit(kit.square, x) for x in range(4)]
        assert sorted(f.result() for f in ex.as_completed(futures)) == [0, 1, 4, 9]


def test_campaign_protocol():
    pytest.importorskip("dem.calibration.campaign")
    specs = [{"run_id": f"pb-{i}", "factors": {"G": float(i)}, "seed": i} for i in range(3)]
    results = {r["run_id"]: r for r in InlineExecutor().run(specs, kit.response)}
    assert results["pb-2"]["value"] == pytest.approx(32.002) and results["pb-2"]["error"] is None


def test_dask_executor_on_a_local_cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        with make_executor("dask://" + cluster.scheduler_address.removeprefix("tcp://")) as ex:
            assert ex.map(kit.square, [2.0, 3.0]) == [4.0, 9.0]


def test_call_runner_passes_only_the_extras_a_runner_accepts(tmp_path):
    seen = {}

    def plain(spec, job_dir, progress, should_stop):
        return {"ok": True}

    def wants_checkpoint(spec, job_dir, progress, should_stop, checkpoint_dir):
        seen["checkpoint_dir"] = checkpoint_dir
        return {}

    def wants_all(spec, job_dir, progress, should_stop, **extras):
        seen.update(extras)
        return {}

    extras = dict(checkpoint_dir=tmp_path / "ck", executor="EX")
    args = ({}, tmp_path, lambda f, s: None, lambda: False)
    assert call_runner(plain, *args, **extras) == {"ok": True}
    call_runner(wants_checkpoint, *args, **extras)
    assert seen == {"checkpoint_dir": tmp_path / "ck"}
    call_runner(wants_all, *args, **extras)
    assert seen["executor"] == "EX"


def test_registry_lazy_paths_and_unavailable_kinds():
    register_runner("tmp-kind", "dibble_testkit:square")
    try:
        assert resolve_runner("tmp-kind") is kit.square
    finally:
        unregister_runner("tmp-kind")
    with pytest.raises(RunnerUnavailable, match="kind tmp-kind is not available"):
        resolve_runner("tmp-kind")
    with pytest.raises(RunnerUnavailable, match="kind ghost is not available in this"):
        resolve_runner("ghost")


def test_atomic_path_leaves_nothing_half_written(tmp_path):
    target = tmp_path / "run.h5"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert list(tmp_path.iterdir()) == []
    with atomic_path(target) as tmp:
        assert tmp.name.endswith(".partial") and tmp.parent == tmp_path
        tmp.write_text("whole")
    assert target.read_text() == "whole" and list(tmp_path.iterdir()) == [target]
