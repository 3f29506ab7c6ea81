"""The runner: cache hits, resume after an interruption, parallel = serial, output files that recompute."""

from __future__ import annotations

import csv
import math
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest

from benchmark import metrics, outputs
from benchmark.demo import SyntheticClip
from benchmark.runner import NATIVE, BenchmarkConfig, evaluated_size, parse_resolutions, run_benchmark
from flycamd import trackers
from flycamd.core import Box, GroundTruthFrame, TrackResult
from flycamd.errors import FlycamError
from flycamd.synthetic import SyntheticScene

ISSUE_COLUMNS = (
    "clip,res,tracker,protocol,run,t_iou,t_dist,n_frames,n_objects,n_match,tp,fp,fn,tn,sotp,sota,recall,"
    "precision,fpf,sodp,completeness,mt,pt,ml,fm,frag,fps,tr,auc,p20,np20,lt_pr,lt_re,lt_f"
    ",coverage,mt_cov,pt_cov,ml_cov"  # CLEAR-MOT's coverage, after the study's columns (issue 10)
    ",absence"  # absence honesty (issue 8)
)

COUNTS = {"updates": 0, "frames_calls": 0}
INTERRUPT = {"armed": False}


class CountingKCF:
    """KCF that counts its updates."""

    def __init__(self) -> None:
        self._kcf = trackers.create("kcf")

    def init(self, frame: np.ndarray, box: Box) -> None:
        self._kcf.init(frame, box)

    def update(self, frame: np.ndarray) -> TrackResult:
        COUNTS["updates"] += 1
        return self._kcf.update(frame)


class InterruptingCSRT(CountingKCF):
    """Counts like CountingKCF but hits Ctrl-C on its 10th update while armed."""

    def __init__(self) -> None:
        self._kcf = trackers.create("csrt")
        self._n = 0

    def update(self, frame: np.ndarray) -> TrackResult:
        self._n += 1
        if INTERRUPT["armed"] and self._n == 10:
            raise KeyboardInterrupt
        return super().update(frame)


class CountingClip(SyntheticClip):
    """A synthetic clip that counts how often its frames are decoded."""

    def frames(self):
        COUNTS["frames_calls"] += 1
        return super().frames()


@pytest.fixture()
def plugins():
    """Register the test trackers for the duration of a test."""
    trackers.specs()
    trackers.register(trackers.TrackerSpec("test-counting", CountingKCF, "KCF counting its updates"))
    trackers.register(trackers.TrackerSpec("test-interrupting", InterruptingCSRT, "CSRT with a Ctrl-C"))
    COUNTS.update(updates=0, frames_calls=0)
    INTERRUPT["armed"] = False
    yield
    for name in ("test-counting", "test-interrupting"):
        trackers._REGISTRY.pop(name, None)


def _clip(n: int = 60, seed: int = 5, cls: type = SyntheticClip) -> SyntheticClip:
    return cls(SyntheticScene(320, 180, n, seed=seed), name=f"syn{seed}")


def test_resolutions_parse_and_keep_the_aspect_ratio():
    assert parse_resolutions("native, 1280,640,native") == [NATIVE, 1280, 640]
    for bad in ("abc", "12", "640,-1", ""):
        with pytest.raises(FlycamError, match="--res"):
            parse_resolutions(bad)
    assert evaluated_size(1280, 720, 640) == (640, 360)
    assert evaluated_size(480, 640, 320) == (320, 427)
    assert evaluated_size(352, 288, NATIVE) == (352, 288)


def test_second_run_comes_from_cache_without_decoding_or_updating(plugins, tmp_path):
    clip = _clip(cls=CountingClip)
    config = BenchmarkConfig(trackers=["test-counting"], out_dir=tmp_path, jobs=1)
    first = run_benchmark([clip], config)
    assert (first.n_computed, first.n_cached) == (1, 0)
    assert COUNTS == {"updates": 59, "frames_calls": 1}  # 60 frames, init on frame 1, one decode
    assert not list((tmp_path / ".frames").glob("*.npy"))  # frame files removed when done
    second = run_benchmark([clip], config)
    assert (second.n_computed, second.n_cached) == (0, 1)
    assert COUNTS == {"updates": 59, "frames_calls": 1}
    assert second.records == first.records
    # Thresholds only change the scoring: the same cached trajectory, scored afresh.
    third = run_benchmark([clip], BenchmarkConfig(trackers=["test-counting"], out_dir=tmp_path, t_dist=0.2))
    assert third.n_cached == 1 and COUNTS["updates"] == 59
    assert third.records[0]["trajectory"] == first.records[0]["trajectory"]
    assert third.records[0]["t_dist"] == 0.2
    assert not (tmp_path / ".frames").exists()  # the frame store folder is gone after the run


def test_interrupted_benchmark_resumes_from_finished_runs(plugins, tmp_path):
    clip = _clip(cls=CountingClip)
    names = ["test-counting", "kcf", "test-interrupting"]
    config = BenchmarkConfig(trackers=names, out_dir=tmp_path, resolutions=[NATIVE, 160], jobs=1)
    INTERRUPT["armed"] = True
    with pytest.raises(KeyboardInterrupt):
        run_benchmark([clip], config)
    # Native runs of test-counting and kcf finished before the interrupt: cached.
    assert len(list((tmp_path / "cache").glob("*.json"))) == 2
    counted = COUNTS["updates"]
    INTERRUPT["armed"] = False
    result = run_benchmark([clip], config)
    assert (result.n_cached, result.n_computed) == (2, 4)
    # test-counting ran once more (at 160 px) and test-interrupting twice: 3 x 59 updates.
    assert COUNTS["updates"] == counted + 3 * 59
    assert [(r["tracker"], r["res"]) for r in result.records] == [
        ("test-counting", 320), ("kcf", 320), ("test-interrupting", 320),
        ("test-counting", 160), ("kcf", 160), ("test-interrupting", 160)]


def test_widths_above_native_are_skipped_unless_upscale(tmp_path):
    clip = _clip(20)
    config = BenchmarkConfig(trackers=["mosse"], out_dir=tmp_path, resolutions=[640, 160])
    assert [r["res"] for r in run_benchmark([clip], config).records] == [160]
    config.upscale = True
    records = run_benchmark([clip], config).records
    assert [(r["res"], r["height"]) for r in records] == [(640, 360), (160, 90)]


def _strip_timing(record: dict) -> dict:
    out = {k: v for k, v in record.items() if k not in ("wall_s", "trajectory")}
    out["metrics"] = {k: v for k, v in record["metrics"].items() if k != "fps"}
    out["trajectory"] = [row[:7] + row[8:] for row in record["trajectory"]]  # drop seconds
    return out


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_two_parallel_jobs_give_the_same_results_as_one(tmp_path):
    clips = [_clip(50, seed=5), _clip(50, seed=6)]
    common = {"trackers": ["csrt", "kcf"], "resolutions": [NATIVE, 160]}
    serial = run_benchmark(clips, BenchmarkConfig(out_dir=tmp_path / "j1", jobs=1, **common))
    parallel = run_benchmark(clips, BenchmarkConfig(out_dir=tmp_path / "j2", jobs=2, **common))
    assert serial.n_computed == parallel.n_computed == 8
    assert [r["key"] for r in serial.records] == [r["key"] for r in parallel.records]
    for a, b in zip(serial.records, parallel.records, strict=True):
        assert _same(_strip_timing(a), _strip_timing(b)), (a["clip"], a["res"], a["tracker"])


def _float(cell: str) -> float:
    return math.nan if cell == "" else float(cell)


def test_results_csv_and_trajectories_recompute_the_metrics(tmp_path):
    clip = _clip(60, seed=7)
    config = BenchmarkConfig(trackers=["kcf", "mosse"], out_dir=tmp_path, resolutions=[NATIVE, 200])
    result = run_benchmark([clip], config)
    rows = outputs.write_results(tmp_path, result, outputs.metadata(config, result, [clip]))
    outputs.write_trajectories(tmp_path, result)
    text = (tmp_path / "results.csv").read_text()
    assert text.splitlines()[0] == ISSUE_COLUMNS
    repo = Path(__file__).resolve().parent.parent
    for doc in ("README.md", "docs/benchmark.md"):  # the documented column order is the written one
        documented = re.search(r"`(clip,res,[a-z_,.]+)`", (repo / doc).read_text().replace("\n  ", ""))
        assert documented is not None and documented.group(1).endswith(ISSUE_COLUMNS[-30:]), doc
    table = list(csv.DictReader(text.splitlines()))
    assert len(table) == len(rows) == 4
    for row in table:
        path = tmp_path / "trajectories" / f"{row['clip']}__{row['res']}__{row['tracker']}__onepass__1.csv"
        traj = list(csv.DictReader(path.read_text().splitlines()))
        assert len(traj) == clip.n_frames and [int(r["frame"]) for r in traj] == list(range(1, 61))
        width, height = int(traj[0]["width"]), int(traj[0]["height"])
        assert width == int(row["res"]) and height == round(180 * width / 320)
        gt, hyp = [], []
        for r, g in zip(traj, clip.ground_truth, strict=True):
            if r["ok"] == "":
                continue
            box = None if r["x"] == "" else Box(*(float(r[k]) for k in "xywh"))
            conf = None if r["confidence"] == "" else float(r["confidence"])
            hyp.append(TrackResult(box, r["ok"] == "1", conf, float(r["seconds"])))
            gbox = None if g.box is None else Box(g.box.x * width / 320, g.box.y * height / 180,
                                                  g.box.w * width / 320, g.box.h * height / 180)
            gt.append(GroundTruthFrame(gbox, g.visibility))
        assert len(hyp) == int(row["n_frames"]) == 59
        again = metrics.evaluate(gt, hyp, width=width, height=height, native_width=320, native_height=180,
                                 t_iou=float(row["t_iou"]), t_dist=float(row["t_dist"]))
        for name in metrics.METRIC_COLUMNS:
            expected, got = _float(row[name]), float(again[name])
            same = (math.isnan(expected) and math.isnan(got)) or got == pytest.approx(expected, rel=1e-12)
            assert same, name
    meta = (tmp_path / "results.json").read_text()
    for needle in ('"opencv"', '"onnxruntime"', '"t_iou": 0.4', '"onepass"', '"sota"'):
        assert needle in meta


def test_outputs_follow_the_umask_and_leave_no_frame_store(tmp_path):
    from benchmark.cli import write_outputs

    clip = _clip(20)
    config = BenchmarkConfig(trackers=["mosse"], out_dir=tmp_path / "out")
    old = os.umask(0o027)
    try:
        result = run_benchmark([clip], config)
        write_outputs(config, result, [clip])
    finally:
        os.umask(old)
    for name in ("results.csv", "results.json", "summary_tracker.md", "metrics.png"):
        assert stat.S_IMODE((tmp_path / "out" / name).stat().st_mode) == 0o640, name
    cache_files = list((tmp_path / "out" / "cache").glob("*.json"))
    assert len(cache_files) == 1 and stat.S_IMODE(cache_files[0].stat().st_mode) == 0o640
    assert not (tmp_path / "out" / ".frames").exists()


def test_free_space_is_checked_before_anything_is_decoded(plugins, tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    from flycamd.errors import DataError

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**12, 10**12 - 10**5, 10**5))
    clip = _clip(cls=CountingClip)
    need = 60 * 320 * 180 * 3 + 128
    with pytest.raises(DataError, match=r"\.frames: not enough free space .* needs 0\.01 GB, 0\.00 GB free"):
        run_benchmark([clip], BenchmarkConfig(trackers=["test-counting"], out_dir=tmp_path))
    assert COUNTS["frames_calls"] == 0
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**12, 0, int(need * 1.02)))
    result = run_benchmark([clip], BenchmarkConfig(trackers=["test-counting"], out_dir=tmp_path))
    assert result.n_computed == 1 and COUNTS["frames_calls"] == 1


def test_every_tracker_runs_on_read_only_frame_views(tmp_path):
    from benchmark.frames import FrameSequence, decode_clip

    clip = _clip(15)
    path = tmp_path / "f.npy"
    decode_clip(clip, [(clip.width, clip.height, str(path))])
    frames = FrameSequence(path)
    assert not frames[3].flags.writeable and np.shares_memory(frames[3], frames._frames)
    assert np.array_equal(frames[3], list(clip.frames())[3])
    names = [name for name in trackers.specs() if trackers.usable(name)]
    assert {"csrt", "kcf", "mil", "mosse"} <= set(names)
    result = run_benchmark([clip], BenchmarkConfig(trackers=names, out_dir=tmp_path / "out"))
    assert not result.failures
    for record in result.records:
        assert record["errors"] == [], (record["tracker"], record["errors"])


def test_a_policy_code_change_recomputes_cached_realtime_runs(tmp_path, monkeypatch):
    from benchmark import pipeline

    clip = _clip(40, seed=3)
    config = BenchmarkConfig(trackers=["mosse"], out_dir=tmp_path, protocol=pipeline.Realtime(
        costs=pipeline.parse_costs("tracker=5ms")))
    assert run_benchmark([clip], config).n_computed == 1
    assert run_benchmark([clip], config).n_cached == 1  # same code, same inputs: from the cache
    monkeypatch.setattr(pipeline, "policy_code_hash", lambda: "after an edit")
    again = run_benchmark([clip], config)
    assert (again.n_computed, again.n_cached) == (1, 0)  # not the stale trajectory of the old code
