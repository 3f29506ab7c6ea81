"""Running the benchmark: plan, take finished runs from the cache, decode once, execute the rest.

The pieces live in their own modules: `plan` (resolutions, configuration, jobs, cache keys), `frames`
(the frame store), `cache` (finished runs), `scoring`, `tasks` (one run) and `executor` (where runs
execute). When every run is cached nothing is decoded.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from benchmark.cache import cache_path, load_cached, write_json_atomic
from benchmark.executor import run_parallel, run_serial
from benchmark.frames import FrameSequence, decode_clip, frames_path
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
from benchmark.scoring import frame_classes, score, trajectory_from_rows, trajectory_rows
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
    """Records of every run in plan order, and how they were obtained."""

    jobs: list[Job]
    records: list[dict[str, Any]]
    n_cached: int
    n_computed: int
    wall_s: float


ProgressFn = Callable[[int, int, str], None]  # (done, total, label)


def run_benchmark(clips: Sequence[Any], config: BenchmarkConfig,
                  progress: ProgressFn | None = None) -> BenchmarkResult:
    """Plan, take finished runs from the cache, decode what is needed once, run the rest in parallel."""
    start = time.perf_counter()
    infos = clip_infos(clips)
    jobs = plan(infos, config)
    records: dict[str, dict[str, Any]] = {}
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
        frames_file = frames_path(config, job.clip, job.width, job.height)
        tasks_by_clip.setdefault(job.clip.index, []).append(RunTask(
            job, specs[job.tracker], config.protocol, str(frames_file), str(cache_path(config, job.key)),
            config.t_iou, config.t_dist, str(vfile) if needs_video else None, cached))
    n_cached = sum(1 for job in jobs if job.key in records)
    n_computed = sum(1 for tasks in tasks_by_clip.values() for t in tasks if t.cached is None)
    done = [len(jobs) - sum(len(t) for t in tasks_by_clip.values())]

    def finished(task: RunTask, record: dict[str, Any]) -> None:
        records[task.job.key] = record
        done[0] += 1
        if progress:
            progress(done[0], len(jobs), task.job.label)

    if progress and jobs:
        progress(done[0], len(jobs), "cached" if done[0] else "starting")
    if tasks_by_clip:
        config.frames_dir.mkdir(parents=True, exist_ok=True)
        config.cache_dir.mkdir(parents=True, exist_ok=True)
        # Longest clips first (run time grows with the number of frames more than with their size), so
        # that a long job does not start last and leave the other cores idle.
        order = sorted(tasks_by_clip, key=lambda i: (-clips[i].n_frames, -clips[i].width * clips[i].height))
        runner = run_serial if config.jobs <= 1 else run_parallel
        runner([(clips[i], tasks_by_clip[i]) for i in order], config, finished)
    ordered = [records[job.key] for job in jobs]
    return BenchmarkResult(jobs, ordered, n_cached, n_computed, time.perf_counter() - start)
