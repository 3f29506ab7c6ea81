"""One run of the benchmark, as a worker executes it: replay, score, cache, optionally the video."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmark.cache import write_json_atomic
from benchmark.frames import FrameSequence
from benchmark.plan import BenchmarkConfig, Job, scale_ground_truth
from benchmark.replay import Protocol
from benchmark.scoring import frame_classes, score, trajectory_from_rows, trajectory_rows
from flycamd import trackers

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one job (picklable)."""

    job: Job
    spec: trackers.TrackerSpec
    protocol: Protocol
    frames_file: str | None
    cache_file: str
    t_iou: float
    t_dist: float
    video_file: str | None = None
    cached: dict[str, Any] | None = None  # set when only the video is missing


def run_task(task: RunTask) -> dict[str, Any]:
    """Run (or, for a cached run, only render the video of) one job; the record is cached atomically."""
    job = task.job
    size, native = (job.width, job.height), (job.clip.width, job.clip.height)
    gt = scale_ground_truth(job.clip.ground_truth, native, size)
    frames = FrameSequence(task.frames_file) if task.frames_file else None
    if task.cached is not None:
        record = task.cached
        trajectory = trajectory_from_rows(record["trajectory"])
    else:
        params = dict(job.params)
        spec = task.spec

        def make_tracker() -> trackers.Tracker:
            return spec.factory(**{**spec.defaults, **params})

        assert frames is not None
        start = time.perf_counter()
        trajectory = task.protocol.run(make_tracker, frames, gt, label=job.label, fps=job.clip.fps,
                                       tracker_name=job.tracker)
        wall_s = time.perf_counter() - start
        values, curves = score(trajectory, gt, size, native, task.t_iou, task.t_dist)
        record = {
            "key": job.key, "clip": job.clip.name, "res": job.width, "height": job.height,
            "native_width": native[0], "native_height": native[1], "tracker": job.tracker,
            "params": dict(job.params), "protocol": task.protocol.name,
            "protocol_params": task.protocol.params(), "run": job.run,
            "t_iou": task.t_iou, "t_dist": task.t_dist, "metrics": values, "curves": curves,
            "errors": trajectory.errors, "failures": trajectory.failures,
            "init_frames": [i + 1 for i in sorted(trajectory.init_boxes)], "wall_s": wall_s,
            "trajectory": trajectory_rows(trajectory, *size),
        }
        write_json_atomic(Path(task.cache_file), record)
    if task.video_file and frames is not None:
        from benchmark.videos import write_overlay_video

        classes = frame_classes(trajectory, gt, size, task.t_dist)
        write_overlay_video(Path(task.video_file), frames, gt, trajectory, classes, job.clip.fps,
                            title=f"{job.clip.name} {job.tracker} {job.width}px {task.protocol.name}")
    return record


def video_path(config: BenchmarkConfig, job: Job) -> Path:
    """The overlay video of a run."""
    return config.out_dir / "videos" / f"{job.stem}.mp4"
