"""The benchmark on Dask: the same results and cache as a local run, failures and dead workers handled."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest

from benchmark.demo import SyntheticClip
from benchmark.runner import NATIVE, BenchmarkConfig, run_benchmark
from flycamd import trackers
from flycamd.core import Box, TrackResult
from flycamd.errors import FlycamError
from flycamd.synthetic import SyntheticScene

distributed = pytest.importorskip("distributed", reason="dask[distributed] not installed (.[dev] extra)")


class BrokenTracker:
    """A tracker whose construction raises outside the process that planned it: its run fails as a whole.

    (The planning process builds every tracker once to check its parameters, so it must not raise there.)
    """

    def __init__(self, planner_pid: int = 0) -> None:
        if os.getpid() != planner_pid:
            raise RuntimeError("broken on purpose")


class DyingOnceKCF:
    """KCF whose first construction in a worker kills that process (a lost worker); later ones track."""

    def __init__(self, marker: str = "", planner_pid: int = 0) -> None:
        if os.getpid() != planner_pid and marker and not os.path.exists(marker):
            Path(marker).write_text(str(os.getpid()))
            os._exit(17)
        self._kcf = trackers.create("kcf")

    def init(self, frame: np.ndarray, box: Box) -> None:
        self._kcf.init(frame, box)

    def update(self, frame: np.ndarray) -> TrackResult:
        return self._kcf.update(frame)


@pytest.fixture(scope="module")
def cluster():
    """A 2-worker LocalCluster shared by the tests, reached by its tcp:// address like a remote one."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as local:
        yield local.scheduler_address


@pytest.fixture()
def plugins():
    """The test trackers, registered here and (by pickling their specs) on the workers."""
    trackers.specs()
    trackers.register(trackers.TrackerSpec("test-broken", BrokenTracker, "raises when made"))
    trackers.register(trackers.TrackerSpec("test-dying", DyingOnceKCF, "kills its worker once"))
    yield
    for name in ("test-broken", "test-dying"):
        trackers._REGISTRY.pop(name, None)


def _clips() -> list[SyntheticClip]:
    return [SyntheticClip(SyntheticScene(320, 180, n, seed=seed), name=f"syn{seed}")
            for n, seed in ((50, 5), (40, 6))]


def _without_timing(record: dict) -> dict:
    out = {k: v for k, v in record.items() if k != "wall_s"}
    out["metrics"] = {k: v for k, v in record["metrics"].items() if k != "fps"}
    out["trajectory"] = [row[:7] + row[8:] for row in record["trajectory"]]  # drop seconds
    return out


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_cluster_run_equals_local_run_and_shares_its_cache(cluster, tmp_path):
    common = {"trackers": ["csrt", "kcf"], "resolutions": [NATIVE, 160]}
    local = run_benchmark(_clips(), BenchmarkConfig(out_dir=tmp_path / "local", jobs=1, **common))
    remote = run_benchmark(_clips(), BenchmarkConfig(out_dir=tmp_path / "dask", scheduler=cluster, **common))
    assert local.n_computed == remote.n_computed == 8 and not remote.failures
    assert [r["key"] for r in local.records] == [r["key"] for r in remote.records]
    for a, b in zip(local.records, remote.records, strict=True):
        assert _same(_without_timing(a), _without_timing(b)), (a["clip"], a["res"], a["tracker"])
    assert not (tmp_path / "dask" / ".frames").exists()
    # A sweep begun on the cluster resumes locally: a wider local sweep takes the cluster's 8 runs.
    wider = {**common, "trackers": ["csrt", "kcf", "mosse"]}
    resumed = run_benchmark(_clips(), BenchmarkConfig(out_dir=tmp_path / "dask", jobs=1, **wider))
    assert (resumed.n_cached, resumed.n_computed) == (8, 4)
    # ... and vice versa: the cluster takes every run from the local cache.
    again = run_benchmark(_clips(), BenchmarkConfig(out_dir=tmp_path / "dask", scheduler=cluster, **wider))
    assert (again.n_cached, again.n_computed) == (12, 0)


def test_a_run_that_raises_is_reported_and_the_others_finish(cluster, plugins, tmp_path):
    config = BenchmarkConfig(trackers=["kcf", "test-broken"], out_dir=tmp_path, scheduler=cluster,
                             tracker_params={"test-broken": {"planner_pid": os.getpid()}})
    seen = []
    result = run_benchmark(_clips(), config, progress=lambda *call: seen.append(call))
    assert [(r["clip"], r["tracker"]) for r in result.records] == [("syn5", "kcf"), ("syn6", "kcf")]
    # The progress bar counts every run, failed ones marked, up to 4 of 4.
    assert [s[:2] for s in seen] == [(0, 4), (1, 4), (2, 4), (3, 4), (4, 4)]
    assert sum("FAILED" in label for _, _, label in seen) == 2
    assert [(job.clip.name, job.tracker) for job, _ in result.failures] == [
        ("syn5", "test-broken"), ("syn6", "test-broken")]
    assert all("RuntimeError: broken on purpose" in reason for _, reason in result.failures)


@pytest.mark.parametrize("where", ["dask", "pool"])
def test_a_lost_workers_run_is_retried(where, cluster, plugins, tmp_path):
    marker = tmp_path / "died"
    params = {"test-dying": {"marker": str(marker), "planner_pid": os.getpid()}}
    config = BenchmarkConfig(trackers=["test-dying", "kcf"], out_dir=tmp_path / "out", tracker_params=params,
                             **({"scheduler": cluster} if where == "dask" else {"jobs": 2}))
    result = run_benchmark(_clips()[:1], config)
    assert marker.exists()  # a worker really died
    assert not result.failures and [r["tracker"] for r in result.records] == ["test-dying", "kcf"]
    reference = run_benchmark(_clips()[:1], BenchmarkConfig(trackers=["kcf"], out_dir=tmp_path / "ref"))
    untimed = [[row[:7] for row in r["trajectory"]] for r in (*result.records, *reference.records)]
    assert untimed[0] == untimed[1] == untimed[2]  # the retried run tracked like plain KCF


def test_bad_scheduler_specs_give_one_line():
    from benchmark.dask_executor import parse_scheduler

    assert parse_scheduler("local:3") == ("local", 3)
    assert parse_scheduler("tcp://10.0.0.5:8786") == ("address", "tcp://10.0.0.5:8786")
    for bad in ("local:0", "local", "10.0.0.5:8786", "tcp://host"):
        with pytest.raises(FlycamError, match="--scheduler"):
            parse_scheduler(bad)


def test_cli_scheduler_local_gives_the_local_results(tmp_path):
    import subprocess
    import sys

    def bench(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "flycamd", "benchmark", "--demo", "--trackers", "mosse",
                               "--no-progress", *extra], capture_output=True, text=True, timeout=300)

    local = bench("--jobs", "1", "--out", str(tmp_path / "local"))
    dask = bench("--scheduler", "local:1", "--out", str(tmp_path / "dask"))
    assert local.returncode == 0 and dask.returncode == 0, dask.stderr
    assert "with scheduler local:1" in dask.stdout.splitlines()[-1]
    records = {}
    for where in ("local", "dask"):
        (path,) = (tmp_path / where / "cache").glob("*.json")  # the same key, one run
        rows = json.loads(path.read_text())["trajectory"]
        records[where] = (path.name, [row[:7] + row[8:] for row in rows])
    assert records["local"] == records["dask"]
    bad = bench("--scheduler", "dask://nowhere", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "--scheduler 'dask://nowhere': expected local:N" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    gone = bench("--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "gone"))
    assert gone.returncode == 2 and f"--scheduler tcp://127.0.0.1:{port}: cannot reach" in gone.stderr
    assert len(gone.stderr.strip().splitlines()) == 1


def test_a_worker_decodes_the_frames_it_lacks(tmp_path):
    from benchmark.plan import clip_infos, plan
    from benchmark.replay import OnePass
    from benchmark.tasks import RunTask, run_task
    from flycamd.errors import DataError

    clip = _clips()[1]
    config = BenchmarkConfig(trackers=["kcf"], out_dir=tmp_path)
    (job,) = plan(clip_infos([clip]), config)
    frames = tmp_path / "frames.npy"

    def task(source):
        return RunTask(job, trackers.get_spec("kcf"), OnePass(), str(frames), str(tmp_path / "run.json"),
                       0.1, source=source)

    with pytest.raises(DataError, match="frames.npy is missing"):
        run_task(task(None))
    record = run_task(task(clip))  # decodes first, as a worker that lacks the file does
    assert record["decode_s"] > 0 and frames.exists()
    assert np.array_equal(np.load(frames)[7], list(clip.frames())[7])
    local = run_benchmark([clip], config)
    assert [row[:7] for row in record["trajectory"]] == [row[:7] for row in local.records[0]["trajectory"]]
