"""One run of the benchmark, as a worker executes it: frames (decoded if missing), replay, cache, video."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmark.cache import write_json_atomic
from benchmark.frames import FrameSequence, decode_clip, frames_file_ok
from benchmark.plan import BenchmarkConfig, Job, scale_ground_truth
from benchmark.replay import Protocol
from benchmark.scoring import frame_classes, trajectory_from_rows, trajectory_rows
from flycamd import trackers
from flycamd.errors import DataError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one job (picklable)."""

    job: Job
    spec: trackers.TrackerSpec
    protocol: Protocol
    frames_file: str | None
    cache_file: str
    t_dist: float
    video_file: str | None = None
    cached: dict[str, Any] | None = None  # set when only the video is missing
    source: Any = None  # the clip's reader, to decode the frames if a worker finds them missing


def ensure_frames(task: RunTask) -> float:
    """Decode the task's clip into the frame store if its frame file is missing; the seconds it took."""
    job = task.job
    if task.frames_file is None or frames_file_ok(Path(task.frames_file), len(job.clip.ground_truth),
                                                  job.width, job.height):
        return 0.0
    if task.source is None:
        raise DataError(f"{job.label}: frame file {task.frames_file} is missing and no clip reader was given")
    logger.info("%s: decoding the missing frame file %s", job.label, task.frames_file)
    return decode_clip(task.source, [(job.width, job.height, task.frames_file)])


def run_task(task: RunTask) -> dict[str, Any]:
    """Replay one job (or, for a cached run, only render its video); the trajectory is cached atomically.

    The record holds what the tracker did, not its scores: scoring runs in the main process every time.
    """
    job = task.job
    size, native = (job.width, job.height), (job.clip.width, job.clip.height)
    gt = scale_ground_truth(job.clip.ground_truth, native, size)
    decode_s = ensure_frames(task)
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
        record = {
            "key": job.key, "clip": job.clip.name, "res": job.width, "height": job.height,
            "native_width": native[0], "native_height": native[1], "tracker": job.tracker,
            "params": dict(job.params), "protocol": task.protocol.name,
            "protocol_params": task.protocol.params(), "run": job.run,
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
    return {**record, "decode_s": decode_s} if decode_s else record


def video_path(config: BenchmarkConfig, job: Job) -> Path:
    """The overlay video of a run."""
    return config.out_dir / "videos" / f"{job.stem}.mp4"
