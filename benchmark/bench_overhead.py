"""What the whole `flycamd benchmark` command costs beyond decoding the clips and the trackers' updates.

    python -m benchmark.bench_overhead CLIP_OR_SUITE ... [--trackers kcf] [--jobs 1] [--res native]

Runs, in this order and each in a fresh process: the command on an empty output folder with file facts
(frame counts, hashes) not yet known, the same on a new empty folder with the facts known, and the
cached re-run of the second. Against the decoding time of the clips (measured here, decoding every
frame once, as the command must) and the trackers' own update time (the `seconds` column of the
trajectories), it prints the cost per replayed frame of everything else, and the command's own
breakdown line.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _command(inputs: list[str], out: Path, args: argparse.Namespace) -> list[str]:
    # Absolute paths: the commands run in a neutral folder (see _run).
    paths = [os.path.abspath(p) for p in inputs]
    return [sys.executable, "-m", "flycamd", "benchmark", *paths, "--trackers", args.trackers, "--jobs",
            str(args.jobs), "--res", args.res, "--out", str(out.resolve()), "--no-progress"]


def _run(cmd: list[str], env: dict[str, str]) -> tuple[float, str]:
    start = time.perf_counter()
    # Not in the caller's folder: `python -m` puts the working directory first on sys.path, so a
    # baseline timed from inside a checkout would import that checkout instead of its own tree.
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"benchmark failed ({proc.returncode}): {proc.stderr.strip()}")
    return wall, proc.stdout


def _updates(out: Path) -> tuple[float, int]:
    """(seconds inside the trackers' update calls, frames replayed) over every trajectory file."""
    seconds, frames = 0.0, 0
    for path in (out / "trajectories").glob("*.csv"):
        with path.open(newline="") as fh:
            for row in csv.DictReader(fh):
                frames += 1
                if row["seconds"]:
                    seconds += float(row["seconds"])
    return seconds, frames


def _decode_s(inputs: list[str]) -> tuple[float, int]:
    """Seconds to decode every frame of the clips once, and the number of frames."""
    from benchmark.datasets import resolve_inputs

    clips = resolve_inputs(inputs)
    start = time.perf_counter()
    n = sum(1 for clip in clips for _ in clip.frames())
    return time.perf_counter() - start, n


def _line(text: str, prefix: str) -> str:
    return next((line for line in text.splitlines() if line.startswith(prefix)), "")


def _reruns(args: argparse.Namespace) -> int:
    """The cached re-run alone, N times, alternating with the baseline's (same runs, own output folders)."""
    trees = [("this tree", {**os.environ})]
    if args.baseline:
        trees.append(("baseline", {**os.environ, "PYTHONPATH": os.path.abspath(args.baseline)}))
    with tempfile.TemporaryDirectory(prefix="flycamd-bench-rerun-") as tmp:
        # One output folder per tree (outputs that differ between trees would be redrawn every time),
        # the runs computed once: the first tree's cache is copied into the others'.
        cmds = [_command(args.inputs, Path(tmp) / f"out{i}", args) for i in range(len(trees))]
        for i, (_, env) in enumerate(trees):
            if i:
                shutil.copytree(Path(tmp) / "out0" / "cache", Path(tmp) / f"out{i}" / "cache")
            _run(cmds[i], env)  # fills the cache (the first), the facts, outputs and plots
        times: dict[str, list[float]] = {name: [] for name, _ in trees}
        for _ in range(args.rerun):
            for (name, env), cmd in zip(trees, cmds, strict=True):
                times[name].append(_run(cmd, env)[0])
    for name, values in times.items():
        values.sort()
        print(f"cached re-run, {name:9s}: min {values[0]:.3f} s, median {values[len(values) // 2]:.3f} s, "
              f"max {values[-1]:.3f} s ({len(values)} runs)")
    if args.baseline:
        ratios = sorted(a / b for a, b in zip(times["this tree"], times["baseline"], strict=True))
        print(f"this tree / baseline, run by run: {ratios[0]:.2f}-{ratios[-1]:.2f} "
              f"(median {ratios[len(ratios) // 2]:.2f})")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Measure and print."""
    parser = argparse.ArgumentParser(prog="python -m benchmark.bench_overhead", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("inputs", nargs="+")
    parser.add_argument("--trackers", default="kcf")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--res", default="native")
    parser.add_argument("--rerun", type=int, metavar="N",
                        help="only the cached re-run: fill the cache once, then time N re-runs (alternating "
                             "with the baseline's when --baseline is given) and print min / median / max")
    parser.add_argument("--baseline", metavar="SRC",
                        help="also time the same commands with this source tree first on PYTHONPATH (e.g. an "
                             "older checkout: git archive COMMIT | tar -x -C SRC), before this tree")
    args = parser.parse_args(argv)
    if args.rerun:
        return _reruns(args)
    if args.baseline:
        with tempfile.TemporaryDirectory(prefix="flycamd-bench-overhead-base-") as tmp:
            # Its own empty facts, like this tree's first run: both count frames they never saw.
            base_env = {**os.environ, "PYTHONPATH": os.path.abspath(args.baseline),
                        "FLYCAMD_CACHE_DIR": str(Path(tmp) / "facts")}
            base_first, _ = _run(_command(args.inputs, Path(tmp) / "warm", args), base_env)
            base_cached, _ = _run(_command(args.inputs, Path(tmp) / "warm", args), base_env)
            base_updates, base_frames = _updates(Path(tmp) / "warm")
    with tempfile.TemporaryDirectory(prefix="flycamd-bench-overhead-") as tmp:
        env = {**os.environ, "FLYCAMD_CACHE_DIR": str(Path(tmp) / "facts")}
        cold_s, _ = _run(_command(args.inputs, Path(tmp) / "cold", args), env)
        warm_s, warm_out = _run(_command(args.inputs, Path(tmp) / "warm", args), env)
        cached_s, _ = _run(_command(args.inputs, Path(tmp) / "warm", args), env)
        updates_s, frames = _updates(Path(tmp) / "warm")
        decode_s, n_decoded = _decode_s(args.inputs)
    n_res = len(args.res.split(","))
    print(f"{n_decoded} frames decoded in {decode_s:.2f} s ({decode_s / n_decoded * 1000:.2f} ms/frame); "
          f"{frames} frames replayed ({args.trackers} at {args.res}, --jobs {args.jobs}), "
          f"{updates_s:.2f} s inside update()")
    # Charged one decoding each: a second decode to count frames (a reader that still counts when it
    # opens a video it never saw, e.g. a FlyCam CSV clip) is part of the rest.
    runs = (("first run, facts unknown", cold_s, 1), ("first run, facts known", warm_s, 1))
    for name, wall, decodes in runs:
        rest = wall - decodes * decode_s - updates_s
        print(f"{name:26s}: {wall:6.2f} s = {decodes} x decoding + updates + {rest:5.2f} s "
              f"({rest / frames * 1000:.2f} ms per replayed frame)")
    print(f"{'cached re-run':26s}: {cached_s:6.2f} s")
    if args.baseline:
        rest = base_first - 2 * decode_s - base_updates  # the baseline decodes to count frames, then again
        print(f"baseline {args.baseline}: first run {base_first:.2f} s = 2 x decoding + updates "
              f"({base_updates:.2f} s) + {rest:.2f} s ({rest / base_frames * 1000:.2f} ms/replayed frame); "
              f"cached re-run {base_cached:.2f} s")
        print(f"this tree / baseline: first run (facts unknown) {cold_s / base_first:.3f}, "
              f"cached re-run {cached_s / base_cached:.3f}")
    print(f"breakdown printed by the command (facts known): {_line(warm_out, 'time:')}")
    if n_res > 1:
        print("(several --res: decoding is counted once per clip; resizing is part of the rest)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
