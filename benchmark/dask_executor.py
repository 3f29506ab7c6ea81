"""Executing runs on Dask: `--scheduler local:N` (a LocalCluster) or `--scheduler tcp://HOST:PORT`.

The unit of work is the same as locally (one `RunTask`, run by `benchmark.tasks.run_task`), and so are
the frame store and the cache: each clip is decoded by one Dask task into `OUT/.frames/`, its runs are
submitted when that task is done, and every run writes its trajectory into `OUT/cache/` itself, so OUT
must be a folder every worker reads and writes (a shared folder on a real cluster). A worker that finds
a frame file missing decodes it. A run that raises is reported with its clip and tracker and the
others go on; Dask reschedules the runs of a worker that died (up to
`distributed.scheduler.allowed-failures` times).
dask and distributed are the optional `dask` extra, imported only here.
"""

from __future__ import annotations

import contextlib
import logging
import re
from typing import Any

from benchmark.executor import Sink, Work, decode_targets, describe_error, quiet_opencv, remove_frames
from benchmark.frames import decode_clip
from benchmark.plan import BenchmarkConfig
from benchmark.tasks import RunTask, run_task
from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)

_LOCAL = re.compile(r"local:(\d+)")
_TCP = re.compile(r"(tcp|tls)://[A-Za-z0-9.\-\[\]:]+:\d{1,5}")
INSTALL_HINT = "pip install 'flycamd[dask]'"


def parse_scheduler(text: str) -> tuple[str, Any]:
    """'local:N' -> ('local', N); 'tcp://HOST:PORT' -> ('address', text); FlycamError otherwise."""
    if match := _LOCAL.fullmatch(text):
        n = int(match.group(1))
        if n < 1:
            raise FlycamError(f"--scheduler {text}: need at least one worker, e.g. local:2")
        return "local", n
    if _TCP.fullmatch(text):
        return "address", text
    raise FlycamError(f"--scheduler {text!r}: expected local:N (N workers on this machine) or "
                      "tcp://HOST:PORT of a running dask scheduler, e.g. tcp://10.0.0.5:8786")


def _decode_on_worker(clip: Any, targets: list[tuple[int, int, str]]) -> float:
    init_worker_quiet()
    return decode_clip(clip, targets)


def _run_on_worker(task: RunTask, decoded: float | None = None) -> dict[str, Any]:
    """One run on a Dask worker (after its clip's decode task, whose result is `decoded`)."""
    init_worker_quiet()
    return run_task(task)


def init_worker_quiet() -> None:
    """Single-threaded OpenCV on the worker (Dask workers run tasks in a thread: no signal handlers)."""
    import cv2

    cv2.setNumThreads(1)
    quiet_opencv()


@contextlib.contextmanager
def connect(scheduler: str):
    """A distributed Client for the scheduler spec (a LocalCluster is started and closed here)."""
    try:
        import distributed
    except ImportError:
        raise FlycamError(f"--scheduler needs dask and distributed: {INSTALL_HINT}") from None
    kind, value = parse_scheduler(scheduler)
    if kind == "local":
        cluster = distributed.LocalCluster(n_workers=value, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=logging.WARNING)
        try:
            with distributed.Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    try:
        client = distributed.Client(value, timeout="5s")
    except (OSError, TimeoutError) as exc:
        raise FlycamError(f"--scheduler {value}: cannot reach the dask scheduler: {exc}") from None
    with client:
        yield client


def run_dask(work: Work, config: BenchmarkConfig, sink: Sink) -> None:
    """Decode every clip on the cluster, longest first; submit a clip's runs when its frames are ready.

    Runs are submitted without a data dependency on the decode task, so the scheduler spreads them over
    every worker rather than keeping them next to a decode result that is only a number.
    """
    import distributed

    assert config.scheduler is not None
    with connect(config.scheduler) as client:
        pending: dict[Any, tuple[str, int, RunTask | None]] = {}
        remaining = {i: len(tasks) for i, (_, tasks) in enumerate(work)}
        queue = distributed.as_completed()

        def submit_runs(i: int) -> None:
            clip, tasks = work[i]
            for task in tasks:
                fut = client.submit(_run_on_worker, task, pure=False, priority=clip.n_frames)
                pending[fut] = ("run", i, task)
                queue.add(fut)

        for i, (clip, tasks) in enumerate(work):
            targets = decode_targets(config, tasks)
            if not targets:
                submit_runs(i)
                continue
            fut = client.submit(_decode_on_worker, clip, targets, pure=False, priority=clip.n_frames + 10**9)
            pending[fut] = ("decode", i, None)
            queue.add(fut)
        try:
            for fut in queue:
                kind, i, task = pending.pop(fut)
                try:
                    result = fut.result()
                except Exception as exc:  # the run's or the decode's error, or KilledWorker
                    failed = work[i][1] if kind == "decode" else [task]
                    for t in failed:
                        assert t is not None
                        sink.failed(t, describe_error(exc))
                    remaining[i] -= len(failed)
                else:
                    if kind == "decode":
                        sink.decoded(result)
                        submit_runs(i)
                        continue
                    assert task is not None
                    sink.decoded(result.pop("decode_s", 0.0))
                    sink.finished(task, result)
                    remaining[i] -= 1
                if remaining[i] == 0:
                    remove_frames(config, work[i][1])
        except BaseException:
            client.cancel(list(pending))
            raise
