"""Executing runs: in this process, or on a local pool of spawned single-threaded workers.

An executor gets the work clip by clip (longest first) and reports each run through `Sink.finished`
or `Sink.failed`: a run that raises is reported with its clip and tracker and the others go on.
`benchmark.dask_executor` runs the same tasks on a Dask cluster.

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmark.frames import decode_clip, frames_file_ok
from benchmark.plan import BenchmarkConfig
from benchmark.tasks import RunTask, run_task

logger = logging.getLogger(__name__)

Work = Sequence[tuple[Any, list[RunTask]]]  # (clip reader, its tasks), longest clip first
MAX_TRIES = 3  # a run whose worker process died is retried this many times in all


@dataclass
class Sink:
    """Where an executor reports: finished records, failures, and decoding time."""

    finished: Callable[[RunTask, dict[str, Any]], None]
    failed: Callable[[RunTask, str], None]
    decode_s: list[float] = field(default_factory=lambda: [0.0])

    def decoded(self, seconds: float) -> None:
        """Count the seconds a worker spent decoding."""
        self.decode_s[0] += seconds


def describe_error(exc: BaseException) -> str:
    """One line for a run that raised: exception type and message."""
    return f"{type(exc).__name__}: {exc}".strip()


def quiet_opencv() -> None:
    """Only errors from OpenCV's own logger (the DNN trackers warn on every init otherwise)."""
    import cv2

    with contextlib.suppress(AttributeError):
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


def init_worker() -> None:
    """Worker set-up: single-threaded OpenCV; Ctrl-C is handled by the main process only."""
    import cv2

    cv2.setNumThreads(1)
    quiet_opencv()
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


def _report(sink: Sink, task: RunTask, record: dict[str, Any]) -> None:
    sink.decoded(record.pop("decode_s", 0.0))
    sink.finished(task, record)


def run_serial(work: Work, config: BenchmarkConfig, sink: Sink) -> None:
    """Everything in this process, single-threaded OpenCV (restored afterwards)."""
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    quiet_opencv()
    try:
        for clip, tasks in work:
            try:
                targets = decode_targets(config, tasks)
                if targets:
                    sink.decoded(decode_clip(clip, targets))
            except Exception as exc:  # a clip that cannot be decoded fails its runs, not the benchmark
                for task in tasks:
                    sink.failed(task, describe_error(exc))
                continue
            for task in tasks:
                try:
                    record = run_task(task)
                except Exception as exc:
                    sink.failed(task, describe_error(exc))
                else:
                    _report(sink, task, record)
            remove_frames(config, tasks)
    finally:
        cv2.setNumThreads(threads)


def _new_pool(jobs: int) -> cf.ProcessPoolExecutor:
    return cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=init_worker)


def _stop_pool(pool: cf.ProcessPoolExecutor) -> None:
    """Stop the workers now rather than after their current job; finished runs are already cached."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def run_parallel(work: Work, config: BenchmarkConfig, sink: Sink) -> None:
    """Decode and run tasks on `config.jobs` spawned processes, at most one task per worker at a time.

    `work` comes longest clip first. A free worker takes a ready run of a decoded clip, or decodes the
    next clip when that clip is longer than every ready run (longest-first, so that a long run does not
    start last), or when no run is ready. Clips are decoded just in time, which also bounds the disk used.
    When a worker process dies, the pool is replaced and the runs it held are resubmitted (MAX_TRIES).
    """
    pool = _new_pool(config.jobs)
    pending: dict[cf.Future, tuple[str, int, RunTask | None]] = {}
    remaining = {i: len(tasks) for i, (_, tasks) in enumerate(work)}
    to_decode = list(range(len(work)))  # indices into work, longest clip first
    ready: list[tuple[int, RunTask]] = []  # runs whose frames exist, longest clip first
    tries: dict[int, int] = {}  # id(task) -> submissions so far

    def make_ready(i: int) -> None:
        ready.extend((i, t) for t in work[i][1])
        ready.sort(key=lambda item: -work[item[0]][0].n_frames)

    def submit_next() -> bool:
        next_clip = to_decode[0] if to_decode else None
        if ready and (next_clip is None or work[next_clip][0].n_frames <= work[ready[0][0]][0].n_frames):
            i, task = ready.pop(0)
            tries[id(task)] = tries.get(id(task), 0) + 1
            pending[pool.submit(run_task, task)] = ("run", i, task)
            return True
        if next_clip is None:
            return False
        to_decode.pop(0)
        clip, tasks = work[next_clip]
        targets = decode_targets(config, tasks)
        if not targets:
            make_ready(next_clip)
            return submit_next()
        pending[pool.submit(decode_clip, clip, targets)] = ("decode", next_clip, None)
        return True

    def one_done(i: int) -> None:
        remaining[i] -= 1
        if remaining[i] == 0:
            remove_frames(config, work[i][1])

    def handle(fut: cf.Future, kind: str, i: int, task: RunTask | None) -> None:
        try:
            result = fut.result()
        except cf.process.BrokenProcessPool:
            raise
        except Exception as exc:
            if kind == "decode":
                for t in work[i][1]:
                    sink.failed(t, describe_error(exc))
                    one_done(i)
            else:
                assert task is not None
                sink.failed(task, describe_error(exc))
                one_done(i)
            return
        if kind == "decode":
            sink.decoded(result)
            make_ready(i)
        else:
            assert task is not None
            _report(sink, task, result)
            one_done(i)

    def fill() -> None:
        while len(pending) < config.jobs and submit_next():
            pass

    try:
        fill()
        while pending:
            done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                info = pending.pop(fut)
                try:
                    handle(fut, *info)
                except cf.process.BrokenProcessPool:
                    pending[fut] = info
                    pool = _recover(pool, pending, work, ready, to_decode, tries, sink, one_done, config.jobs)
                    break
            fill()
    except BaseException:
        for fut in pending:
            fut.cancel()
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _recover(pool: cf.ProcessPoolExecutor, pending: dict[cf.Future, tuple[str, int, RunTask | None]],
             work: Work, ready: list[tuple[int, RunTask]], to_decode: list[int], tries: dict[int, int],
             sink: Sink, one_done: Callable[[int], None], jobs: int) -> cf.ProcessPoolExecutor:
    """A worker died: a fresh pool; the runs and decodes that were in flight go back in the queues."""
    logger.warning("a worker process died; restarting the pool and retrying its runs")
    _stop_pool(pool)
    for kind, i, task in pending.values():
        if kind == "decode":
            to_decode.insert(0, i)
        else:
            assert task is not None
            if tries.get(id(task), 0) >= MAX_TRIES:
                sink.failed(task, f"worker process died {MAX_TRIES} times running it")
                one_done(i)
            else:
                ready.insert(0, (i, task))
    pending.clear()
    return _new_pool(jobs)
