"""Executing runs: in this process, or on a local pool of spawned single-threaded workers.

Independent jobs run in `jobs` spawned processes (OpenCV is not fork-safe once it has threads). Every
worker, and the main process when `jobs` is 1, calls `cv2.setNumThreads(1)`, so N jobs are N
single-threaded trackers and the speed-up of `--jobs` measures parallelism honestly. A clip's frame files
are deleted when its last job is done (unless `keep_frames`).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2

from benchmark.frames import decode_clip, frames_file_ok
from benchmark.plan import BenchmarkConfig
from benchmark.tasks import RunTask, run_task

logger = logging.getLogger(__name__)

FinishedFn = Callable[[RunTask, dict[str, Any]], None]


def _quiet_opencv() -> None:
    """Only errors from OpenCV's own logger (the DNN trackers warn on every init otherwise)."""
    with contextlib.suppress(AttributeError):
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


def _init_worker() -> None:
    """Worker set-up: single-threaded OpenCV; Ctrl-C is handled by the main process only."""
    cv2.setNumThreads(1)
    _quiet_opencv()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def decode_targets(config: BenchmarkConfig, tasks: Sequence[RunTask]) -> list[tuple[int, int, str]]:
    """(width, height, path) of the frame files these tasks need that do not exist yet."""
    targets: dict[str, tuple[int, int, str]] = {}
    for task in tasks:
        job, path = task.job, task.frames_file
        assert path is not None
        if path not in targets and not frames_file_ok(Path(path), len(job.clip.ground_truth),
                                                       job.width, job.height):
            targets[path] = (job.width, job.height, path)
    return list(targets.values())


def remove_frames(config: BenchmarkConfig, tasks: Sequence[RunTask]) -> None:
    """Delete the frame files of these tasks (unless keep_frames)."""
    if config.keep_frames:
        return
    for path in {t.frames_file for t in tasks if t.frames_file}:
        with contextlib.suppress(OSError):
            os.unlink(path)


def run_serial(work: Sequence[tuple[Any, list[RunTask]]], config: BenchmarkConfig,
                finished: Callable[[RunTask, dict[str, Any]], None]) -> None:
    """Everything in this process, single-threaded OpenCV (restored afterwards)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    _quiet_opencv()
    try:
        for clip, tasks in work:
            targets = decode_targets(config, tasks)
            if targets:
                decode_clip(clip, targets)
            for task in tasks:
                finished(task, run_task(task))
            remove_frames(config, tasks)
    finally:
        cv2.setNumThreads(threads)


def run_parallel(work: Sequence[tuple[Any, list[RunTask]]], config: BenchmarkConfig,
                  finished: Callable[[RunTask, dict[str, Any]], None]) -> None:
    """Decode and run tasks on `config.jobs` spawned processes, at most one task per worker at a time.

    `work` comes longest clip first. A free worker takes a ready run of a decoded clip, or decodes the
    next clip when that clip is longer than every ready run (longest-first, so that a long run does not
    start last), or when no run is ready. Clips are decoded just in time, which also bounds the disk used.
    """
    pool = cf.ProcessPoolExecutor(max_workers=config.jobs, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=_init_worker)
    pending: dict[cf.Future, tuple[str, int, RunTask | None]] = {}
    remaining = {i: len(tasks) for i, (_, tasks) in enumerate(work)}
    to_decode = list(range(len(work)))  # indices into work, longest clip first
    ready: list[tuple[int, RunTask]] = []  # runs whose frames exist, longest clip first

    def submit_next() -> bool:
        next_clip = to_decode[0] if to_decode else None
        if ready and (next_clip is None or work[next_clip][0].n_frames <= work[ready[0][0]][0].n_frames):
            i, task = ready.pop(0)
            pending[pool.submit(run_task, task)] = ("run", i, task)
            return True
        if next_clip is None:
            return False
        to_decode.pop(0)
        clip, tasks = work[next_clip]
        targets = decode_targets(config, tasks)
        if not targets:
            _make_ready(next_clip)
            return submit_next()
        pending[pool.submit(decode_clip, clip, targets)] = ("decode", next_clip, None)
        return True

    def _make_ready(i: int) -> None:
        ready.extend((i, t) for t in work[i][1])
        ready.sort(key=lambda item: -work[item[0]][0].n_frames)

    try:
        while len(pending) < config.jobs and submit_next():
            pass
        while pending:
            done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                kind, i, task = pending.pop(fut)
                result = fut.result()  # re-raises a worker's error here
                if kind == "decode":
                    _make_ready(i)
                else:
                    assert task is not None
                    finished(task, result)
                    remaining[i] -= 1
                    if remaining[i] == 0:
                        remove_frames(config, work[i][1])
            while len(pending) < config.jobs and submit_next():
                pass
    except BaseException:
        for fut in pending:
            fut.cancel()
        # Stop the workers now rather than after their current job; finished runs are already cached.
        for proc in list(getattr(pool, "_processes", {}).values()):
            with contextlib.suppress(Exception):
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
