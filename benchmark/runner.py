"""Running the benchmark: plan, take finished runs from the cache, decode once, execute the rest.

The pieces live in their own modules: `plan` (resolutions, configuration, jobs, cache keys), `frames`
(the frame store), `cache` (finished runs), `scoring`, `tasks` (one run) and `executor` (where runs
execute). When every run is cached nothing is decoded.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from benchmark.cache import cache_path, load_cached, write_json_atomic
from benchmark.executor import Sink, Work, run_parallel, run_serial
from benchmark.frames import FrameSequence, check_free_space, decode_clip, frames_bytes, frames_path
from benchmark.plan import (
    CACHE_VERSION,
    NATIVE,
    BenchmarkConfig,
    ClipInfo,
    Job,
    check_trackers,
    clip_infos,
    evaluated_size,
    parse_resolutions,
    plan,
    run_key,
    safe_name,
    scale_ground_truth,
    unique_names,
)
from benchmark.scoring import (
    frame_classes,
    score,
    score_run,
    trajectory_from_rows,
    trajectory_rows,
)
from benchmark.tasks import RunTask, run_task, video_path
from flycamd import trackers

logger = logging.getLogger(__name__)

__all__ = [
    "CACHE_VERSION", "NATIVE", "BenchmarkConfig", "BenchmarkResult", "ClipInfo", "FrameSequence", "Job",
    "ProgressFn", "RunTask", "cache_path", "check_trackers", "clip_infos", "decode_clip", "evaluated_size",
    "frame_classes", "frames_path", "load_cached", "parse_resolutions", "plan", "run_benchmark", "run_key",
    "run_task", "safe_name", "scale_ground_truth", "score", "trajectory_from_rows", "trajectory_rows",
    "unique_names", "video_path", "write_json_atomic",
]


@dataclass
class BenchmarkResult:
    """Records of every finished run in plan order, and how they were obtained.

    `jobs` and `records` hold the runs that finished; `failures` the (job, reason) of those that raised.
    `timings` has the seconds spent decoding and replaying (summed over workers) and scoring (wall).
    """

    jobs: list[Job]
    records: list[dict[str, Any]]
    n_cached: int
    n_computed: int
    wall_s: float
    failures: list[tuple[Job, str]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    long_term: list[Any] = field(default_factory=list)  # per record, its metrics.LongTermData (from scoring)


ProgressFn = Callable[[int, int, str], None]  # (done, total, label)


def _executor(config: BenchmarkConfig) -> Callable[[Work, BenchmarkConfig, Sink], None]:
    if config.scheduler:
        from benchmark.dask_executor import run_dask

        return run_dask
    return run_serial if config.jobs <= 1 else run_parallel


def _tasks(clips: Sequence[Any], jobs: Sequence[Job], config: BenchmarkConfig,
           records: dict[str, dict[str, Any]]) -> dict[int, list[RunTask]]:
    """Per clip index, the tasks of the jobs that need computing (cached records go into `records`)."""
    tasks_by_clip: dict[int, list[RunTask]] = {}
    specs = {name: trackers.get_spec(name) for name in config.trackers}
    for job in jobs:
        cached = load_cached(config, job)
        vfile = video_path(config, job) if config.videos else None
        needs_video = vfile is not None and not vfile.exists()
        if cached is not None:
            records[job.key] = cached
            if not needs_video:
                continue
        # Absolute paths: a worker of a cluster need not share this process's working directory.
        frames_file = os.path.abspath(frames_path(config, job.clip, job.width, job.height))
        cache_file = os.path.abspath(cache_path(config, job.key))
        video_file = os.path.abspath(vfile) if vfile is not None and needs_video else None
        tasks_by_clip.setdefault(job.clip.index, []).append(RunTask(
            job, specs[job.tracker], config.protocol, frames_file, cache_file, config.t_dist, video_file,
            cached, clips[job.clip.index]))
    return tasks_by_clip


def _check_space(clips: Sequence[Any], tasks_by_clip: dict[int, list[RunTask]], config: BenchmarkConfig,
                 n_at_once: int) -> None:
    """Fail before decoding anything when the frame store cannot hold the largest clips decoded at once."""
    needs = sorted((sum(frames_bytes(clips[i].n_frames, w, h) for w, h in
                        {(t.job.width, t.job.height) for t in tasks}) for i, tasks in tasks_by_clip.items()),
                   reverse=True)
    check_free_space(config.frames_dir, sum(needs[:n_at_once]), "the decoded frames")


def run_benchmark(clips: Sequence[Any], config: BenchmarkConfig, progress: ProgressFn | None = None,
                  on_compute: Callable[[], None] | None = None) -> BenchmarkResult:
    """Plan, take finished runs from the cache, decode what is needed once, run the rest, score all.

    `on_compute` is called once before anything is decoded or run, when there is something to compute.
    """
    start = time.perf_counter()
    infos = clip_infos(clips)
    jobs = plan(infos, config, check=False)
    records: dict[str, dict[str, Any]] = {}
    tasks_by_clip = _tasks(clips, jobs, config, records)
    # Building each tracker once checks its parameters; only for trackers with runs to compute.
    to_compute = {t.job.tracker for tasks in tasks_by_clip.values() for t in tasks if t.cached is None}
    check_trackers(sorted(to_compute), config.tracker_params)
    n_cached = sum(1 for job in jobs if job.key in records)
    n_computed = sum(1 for tasks in tasks_by_clip.values() for t in tasks if t.cached is None)
    done = [len(jobs) - sum(len(t) for t in tasks_by_clip.values())]
    failures: dict[str, str] = {}
    replay_s = [0.0]

    def finished(task: RunTask, record: dict[str, Any]) -> None:
        records[task.job.key] = record
        if task.cached is None:
            replay_s[0] += record.get("wall_s", 0.0)
        done[0] += 1
        if progress:
            progress(done[0], len(jobs), task.job.label)

    def failed(task: RunTask, reason: str) -> None:
        failures[task.job.key] = reason
        logger.error("%s (%s, %s): failed: %s", task.job.label, task.job.clip.path, task.job.tracker, reason)
        done[0] += 1
        if progress:
            progress(done[0], len(jobs), f"{task.job.label} FAILED")

    sink = Sink(finished, failed)
    if progress and jobs:
        progress(done[0], len(jobs), "cached" if done[0] else "starting")
    if tasks_by_clip:
        if on_compute is not None:
            on_compute()
        # Clips decoded at once: one serially, up to `jobs` on the pool, possibly all on a cluster.
        at_once = len(tasks_by_clip) if config.scheduler else 1 if config.jobs <= 1 else config.jobs
        _check_space(clips, tasks_by_clip, config, at_once)
        config.cache_dir.mkdir(parents=True, exist_ok=True)
        # Longest clips first (run time grows with the number of frames more than with their size), so
        # that a long job does not start last and leave the other cores idle.
        order = sorted(tasks_by_clip, key=lambda i: (-clips[i].n_frames, -clips[i].width * clips[i].height))
        try:
            _executor(config)([(clips[i], tasks_by_clip[i]) for i in order], config, sink)
        finally:
            if not config.keep_frames:
                with contextlib.suppress(OSError):  # only when empty: another benchmark may share it
                    config.frames_dir.rmdir()
    for i, tasks in tasks_by_clip.items():
        # A run replayed from a decode that checked the frame count: remember the count.
        if hasattr(clips[i], "count_verified") and any(
                t.cached is None and t.job.key in records and t.job.key not in failures for t in tasks):
            clips[i].count_verified()
    score_start = time.perf_counter()
    kept = [job for job in jobs if job.key in records and job.key not in failures]
    scored_runs = [score_run(records[job.key], job.clip.ground_truth, config.t_iou, config.t_dist)
                   for job in kept]
    scored = [record for record, _ in scored_runs]
    timings = {"decode_s": sink.decode_s[0],
               "replay_s": replay_s[0],
               "scoring_s": time.perf_counter() - score_start}
    return BenchmarkResult(kept, scored, n_cached, n_computed - len(failures), time.perf_counter() - start,
                           [(job, failures[job.key]) for job in jobs if job.key in failures], timings,
                           [long_term for _, long_term in scored_runs])
