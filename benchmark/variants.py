"""Mirrored, time-reversed and thinned copies of annotated clips: new clips from the same footage.

A policy tuned on a few clips may fit their particulars: which side a walker leaves by, whether the
target is hidden late in the clip or just after its first frame. A copy mirrored left to right, or
played backwards, keeps the footage's look and difficulty and changes those (a walker who left at the
bottom now comes in there; an occlusion at the end now comes 0.2 s after the selection), so it shows
whether a result holds beyond the clips it was measured on. A copy of every third frame at a third of
the frame rate (`third`) is the same scene filmed by a slower camera (10 fps from 30): the same motion
in a third of the frames, so three times the motion between frames, and a third of the frames to
find, confirm or lose the target in:

    python -m benchmark.variants ../shared/data --out runs/variants
    flycamd benchmark runs/variants/reverse.yaml --protocol pipeline --out runs/reverse-pipeline
    flycamd benchmark runs/variants/reverse.yaml --trackers csrt,nano,vit --out runs/reverse-bare

Each copy is written in the OTB layout (`img/0001.jpg`..., JPEG quality 95, and `groundtruth_rect.txt`
with 1-based x, y and a NaN row where the target is not visible), with one suite file per kind
(`mirror.yaml`, `reverse.yaml`, `third.yaml`) that keeps every clip's frame rate (a third of it for
`third`) and tags. A copy is written into a
`.partial` folder and renamed when complete; a complete copy is not written again.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from flycamd.core import Box, GroundTruthFrame

KINDS = ("mirror", "reverse", "third")
DEFAULT_KINDS = ("mirror", "reverse")
STEP = 3  # `third` keeps frames 1, 1 + STEP, 1 + 2 STEP, ... at fps / STEP
JPEG_QUALITY = 95


def frame_step(kind: str) -> int:
    """Every how many frames of the clip the `kind` copy keeps one (its fps divides by the same)."""
    return STEP if kind == "third" else 1


def mirrored(box: Box, width: int) -> Box:
    """`box` in a frame of `width` pixels mirrored left to right."""
    return Box(width - box.x - box.w, box.y, box.w, box.h)


def otb_row(gt: GroundTruthFrame) -> str:
    """One `groundtruth_rect.txt` row: 1-based x, y (the OTB reader's convention), or NaN when absent."""
    if not gt.has_object:
        return "NaN,NaN,NaN,NaN"
    b = gt.box
    return ",".join(f"{v:.4f}" for v in (b.x + 1, b.y + 1, b.w, b.h))


def variant(kind: str, clip) -> Iterator[tuple[int, np.ndarray, GroundTruthFrame]]:  # noqa: ANN001
    """(1-based frame number in the copy, frame, its ground truth), in the clip's decoding order."""
    import cv2

    n = clip.n_frames
    for i, (frame, gt) in enumerate(zip(clip.frames(), clip.ground_truth, strict=True)):
        if kind == "mirror":
            box = mirrored(gt.box, clip.width) if gt.box is not None else None
            yield i + 1, cv2.flip(frame, 1), GroundTruthFrame(box, gt.visibility)
        elif kind == "reverse":
            yield n - i, frame, gt
        elif kind == "third":
            if i % STEP == 0:
                yield i // STEP + 1, frame, gt
        else:
            raise ValueError(f"unknown variant {kind!r}; choose from {', '.join(KINDS)}")


def n_frames(kind: str, n: int) -> int:
    """Frames in the `kind` copy of an `n`-frame clip."""
    return -(-n // frame_step(kind))


def write_copy(kind: str, clip, folder: Path) -> bool:  # noqa: ANN001
    """Write `clip`'s `kind` copy as `folder`; False if a complete copy is already there."""
    import cv2

    if folder.is_dir():
        return False
    partial = folder.with_name(folder.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)  # an interrupted earlier copy
    (partial / "img").mkdir(parents=True)
    rows: list[str] = [""] * n_frames(kind, clip.n_frames)
    digits = max(4, len(str(len(rows))))  # names that sort in frame order
    for number, frame, gt in variant(kind, clip):
        path = partial / "img" / f"{number:0{digits}d}.jpg"
        if not cv2.imwrite(str(path), frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
            raise OSError(f"{path}: could not write the frame")
        rows[number - 1] = otb_row(gt)
    (partial / "groundtruth_rect.txt").write_text("\n".join(rows) + "\n")
    os.replace(partial, folder)
    return True


def suite_text(kind: str, clips: list) -> str:
    """The suite file of the `kind` copies, which sit in the folder `kind` beside it."""
    import yaml

    entries = [{"path": f"{kind}/{clip.name}", "fps": float(clip.fps) / frame_step(kind),
                "tags": {**clip.tags, "variant": kind}} for clip in clips]
    doc = {"description": f"{kind} copies of {len(clips)} clip(s) (python -m benchmark.variants)",
           "clips": entries}
    return yaml.safe_dump(doc, sort_keys=False)


def main(argv: list[str] | None = None) -> int:
    """Write the copies and their suite files."""
    from benchmark.datasets import resolve_inputs
    from flycamd.errors import FlycamError
    from flycamd.fileio import write_atomic

    parser = argparse.ArgumentParser(prog="python -m benchmark.variants", description=__doc__.split("\n")[0])
    parser.add_argument("inputs", nargs="+", help="clips, suite files or folders of clips")
    parser.add_argument("--out", required=True, type=Path, help="folder for the copies and suite files")
    parser.add_argument("--kinds", default=",".join(DEFAULT_KINDS),
                        help=f"comma-separated, of {', '.join(KINDS)} (default: {','.join(DEFAULT_KINDS)})")
    args = parser.parse_args(argv)
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        parser.error(f"--kinds: unknown kind(s) {', '.join(bad) or '(none)'}; choose from {', '.join(KINDS)}")
    try:
        clips = resolve_inputs(args.inputs)
        for kind in kinds:
            for clip in clips:
                wrote = write_copy(kind, clip, args.out / kind / clip.name)
                print(f"{kind} {clip.name}: {'written' if wrote else 'kept (already complete)'}",
                      file=sys.stderr, flush=True)
            write_atomic(args.out / f"{kind}.yaml", suite_text(kind, clips))
            print(args.out / f"{kind}.yaml")
    except (FlycamError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
