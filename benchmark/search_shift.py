"""Motion-compensated search against the bare tracker: `python -m benchmark.search_shift CLIPS...`.

For each clip, the tracker runs from the ground truth's first box and updates on every `--step`-th
frame only (a computer `--step` times too slow for the clip: the target moves `--step` frames' worth
between two updates; in between the last box stands), once bare and once wrapped in
`flycamd.trackers.motion.SearchShift` at each `--threshold`. Printed per clip: coverage (visible
frames with IoU >= 0.4 / visible frames) of each, and the mean; a row is marked where the wrapper
changes coverage by more than 0.02. No detector, no policy: the wrapper alone.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from flycamd.core import GroundTruthFrame, TrackResult


def coverage(make_tracker: Any, frames: list, gt: list[GroundTruthFrame], step: int) -> float:
    """Coverage (`benchmark.daemon_check.score`) of a tracker started on frame 1's box and updated on
    every `step`-th frame after it; between updates its last box stands."""
    from benchmark.daemon_check import score

    first = gt[0].box
    if first is None:
        raise ValueError("the target is not visible on the clip's first frame")
    tracker = make_tracker()
    tracker.init(frames[0], first)
    box, results = first, []
    for k in range(1, len(frames)):
        if k % step == 0:
            result = tracker.update(frames[k])
            if result.box is not None:
                box = result.box
        results.append(TrackResult(box, True))
    return score(gt[1:], results, 0.4)[0]


def main(argv: list[str] | None = None) -> int:
    """Print the per-clip table; exit status 2 on bad input."""
    from benchmark.datasets import resolve_inputs
    from flycamd import trackers
    from flycamd.errors import FlycamError
    from flycamd.trackers.motion import SearchShift

    parser = argparse.ArgumentParser(prog="python -m benchmark.search_shift",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("clips", nargs="+", help="clip folders, files or suite .yaml files")
    parser.add_argument("--tracker", default="nano", help="tracker name (default nano)")
    parser.add_argument("--step", type=int, default=1, help="update on every STEP-th frame (default 1)")
    parser.add_argument("--threshold", type=float, action="append",
                        help="SearchShift threshold, box sides per update (repeatable; default 0.6)")
    args = parser.parse_args(argv)
    thresholds = args.threshold or [0.6]
    if args.step < 1:
        parser.error("--step must be >= 1")
    try:
        clips = resolve_inputs(args.clips)
        trackers.create(args.tracker)  # a missing model or unknown name: one line, before any clip
    except (FlycamError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.tracker}, update on every {args.step}. frame; coverage bare and with SearchShift")
    print("| clip | bare | " + " | ".join(f"shift {t:g}" for t in thresholds) + " |")
    print("|---|---:|" + "---:|" * len(thresholds))
    sums = [0.0] * (1 + len(thresholds))
    for clip in clips:
        frames, gt = list(clip.frames()), list(clip.ground_truth)
        row = [coverage(lambda: trackers.create(args.tracker), frames, gt, args.step)]
        for t in thresholds:
            wrapped = lambda t=t: SearchShift(trackers.create(args.tracker), t)  # noqa: E731
            row.append(coverage(wrapped, frames, gt, args.step))
        sums = [s + v for s, v in zip(sums, row, strict=True)]
        marks = ["" if abs(v - row[0]) <= 0.02 else (" >" if v > row[0] else " <") for v in row[1:]]
        cells = " | ".join(f"{v:.3f}{m}" for v, m in zip(row[1:], marks, strict=True))
        print(f"| {clip.name} | {row[0]:.3f} | {cells} |", flush=True)
    print("| **mean** | " + " | ".join(f"{s / len(clips):.4f}" for s in sums) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
