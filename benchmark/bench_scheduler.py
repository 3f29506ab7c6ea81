"""Benchmark of the executors: the same sweep with `--jobs 2` and on a 2-worker Dask LocalCluster.

    python -m benchmark.bench_scheduler [CLIP_OR_SUITE ...] [--trackers kcf,csrt,mosse] [--workers 2]

Without clips it uses synthetic clips (no files needed). Each sweep starts from an empty output folder
(nothing cached), and the command prints the wall time of each, their ratio, whether the results are
identical, and the scheduling overhead per job: the cluster's wall time beyond the pool's, per job, and
the round trip of an empty task on the cluster.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmark.runner import BenchmarkConfig, run_benchmark

logger = logging.getLogger(__name__)


def _noop(i: int) -> int:
    return i


def _untimed(record: dict[str, Any]) -> list[list[Any]]:
    return [row[:7] + row[8:] for row in record["trajectory"]]


def task_round_trip_s(address: str, n: int = 200) -> float:
    """Mean seconds per empty task submitted to the cluster at `address` and gathered (n tasks)."""
    import distributed

    with distributed.Client(address) as client:
        client.gather(client.map(_noop, range(10), pure=False))  # warm up
        start = time.perf_counter()
        client.gather(client.map(_noop, range(n), pure=False))
        return (time.perf_counter() - start) / n


def main(argv: list[str] | None = None) -> int:
    """Run both sweeps and print the comparison."""
    parser = argparse.ArgumentParser(prog="python -m benchmark.bench_scheduler", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("inputs", nargs="*", help="clips, suite files or folders (default: synthetic)")
    parser.add_argument("--trackers", default="kcf,csrt,mosse")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--clips", type=int, default=4, help="synthetic clips when no inputs (default 4)")
    parser.add_argument("--repeat", type=int, default=2,
                        help="sweeps of each kind, alternating; the fastest of each is reported (default 2)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    import distributed

    logging.getLogger("distributed").setLevel(logging.ERROR)

    if args.inputs:
        from benchmark.datasets import resolve_inputs

        clips = resolve_inputs(args.inputs)
    else:
        from benchmark.demo import SyntheticClip
        from flycamd.synthetic import SyntheticScene

        clips = [SyntheticClip(SyntheticScene(640, 360, 150, seed=s), name=f"syn{s}")
                 for s in range(args.clips)]
    names = [n.strip() for n in args.trackers.split(",") if n.strip()]
    n_frames = sum(c.n_frames for c in clips)
    for clip in clips:
        clip.content_hash()  # computed once, outside both timings
    pools, dasks, startups, trips = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="flycamd-bench-scheduler-") as tmp:
        for k in range(args.repeat):
            pools.append(run_benchmark(clips, BenchmarkConfig(trackers=names, out_dir=Path(tmp) / f"pool{k}",
                                                              jobs=args.workers)))
            start = time.perf_counter()
            with distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                          dashboard_address=None, silence_logs=logging.ERROR) as cluster:
                startups.append(time.perf_counter() - start)
                config = BenchmarkConfig(trackers=names, out_dir=Path(tmp) / f"dask{k}",
                                         scheduler=cluster.scheduler_address)
                dasks.append(run_benchmark(clips, config))
                trips.append(task_round_trip_s(cluster.scheduler_address))
    pool = min(pools, key=lambda r: r.wall_s)
    dask = min(dasks, key=lambda r: r.wall_s)
    startup_s, round_trip_s = min(startups), min(trips)
    n_jobs = len(pool.jobs)
    same = all([_untimed(a) for a in pool.records] == [_untimed(b) for b in r.records] for r in pools + dasks)
    print(f"sweep: {len(clips)} clip(s), {n_frames} frames, trackers {','.join(names)}: {n_jobs} jobs, "
          f"nothing cached; fastest of {args.repeat} sweeps of each, alternating")
    print(f"--jobs {args.workers}:                {pool.wall_s:7.2f} s")
    print(f"LocalCluster {args.workers} workers: {dask.wall_s:7.2f} s ratio {dask.wall_s / pool.wall_s:.3f}; "
          f"with its start-up ({startup_s:.2f} s) {dask.wall_s + startup_s:.2f} s, ratio "
          f"{(dask.wall_s + startup_s) / pool.wall_s:.3f} (the pool's time includes starting its workers)")
    print(f"scheduling overhead per job: {(dask.wall_s - pool.wall_s) / n_jobs * 1000:+.1f} ms (cluster wall "
          f"time beyond the pool's, per job); empty-task round trip {round_trip_s * 1000:.2f} ms")
    print(f"identical trajectories: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
