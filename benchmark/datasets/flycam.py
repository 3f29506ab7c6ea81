"""FlyCam CSV ground truth (and the raw detector CSV) beside a video file of the same name.

FlyCam CSV (fmt 'flycam-csv'): header `frame;x1;y1;w;h` (';' or ',' separated), optional extra columns
`source`, `visibility`, `flag` (written by the annotation tool; any order after the box columns),
frames 1-based, x1/y1/w/h relative to the frame width/height. A frame with no row has no object. When
a `visibility` column is present it decides (visible/occluded/absent; empty = visible if the row has a
box, else absent) and occluded/absent rows may leave the box empty. A headerless file of 5-field rows is
read the same way.

Detector CSV (fmt 'flycam-detections'): `clip,frame,class_id,conf,x1,y1,w,h` (header optional),
relative coordinates; the ground truth of a frame is its most confident class-0 row (first one on a
tie); frames without a class-0 row have no object. If the file holds several clips, only the rows
whose `clip` equals the video's file stem are used.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

from flycamd.core import GroundTruthFrame
from flycamd.errors import DataError
from flycamd.gt_formats import DetectionRow, read_flycam_csv

from .clip import VIDEO_SUFFIXES, Clip, gt_frame, probe_video

logger = logging.getLogger(__name__)



def find_pair(path: Path) -> tuple[Path, Path] | None:
    """(video, csv) when `path` is a video with a same-named .csv beside it, or such a .csv."""
    if path.suffix.lower() == ".csv":
        for candidate in sorted(path.parent.glob(f"{glob_escape(path.stem)}.*")):
            if candidate.suffix.lower() in VIDEO_SUFFIXES and candidate.is_file():
                return candidate, path
        return None
    if path.suffix.lower() in VIDEO_SUFFIXES:
        for candidate in (path.with_suffix(".csv"), path.with_suffix(".CSV")):
            if candidate.is_file():
                return path, candidate
    return None


def glob_escape(text: str) -> str:
    """Escape glob metacharacters in a file stem."""
    return "".join(f"[{c}]" if c in "*?[" else c for c in text)


def read(path: Path, video: Path, csv_path: Path) -> Clip:
    """Read a FlyCam CSV or detector CSV clip (the format is told by the header or the row width)."""
    info = probe_video(video)
    table = read_flycam_csv(csv_path, info.width, info.height, info.n_frames, media=video)
    if table.kind == "flycam-csv":
        gt = [GroundTruthFrame.absent()] * info.n_frames
        for row in table.rows:
            gt[row.frame - 1] = gt_frame(row.box, info.width, info.height, row.where, row.visibility)
    else:
        gt = _detection_ground_truth(csv_path, table.rows, info.n_frames, info.width, info.height, video)
    return Clip(name=video.stem, path=path, fmt=table.kind, ground_truth=gt, width=info.width,
                height=info.height, fps=info.fps, video=video, gt_files=(csv_path,))


def _detection_ground_truth(path: Path, rows: Sequence[DetectionRow], n_frames: int, width: int, height: int,
                            video: Path) -> list[GroundTruthFrame]:
    clip_names = {row.clip for row in rows}
    wanted = video.stem if len(clip_names) > 1 else None
    if wanted is not None and wanted not in clip_names:
        raise DataError(f"{path}: rows for several clips ({', '.join(sorted(clip_names))}) and none for "
                        f"{wanted!r} (the video's name)")
    best: dict[int, DetectionRow] = {}
    for row in rows:
        if wanted is not None and row.clip != wanted:
            continue
        if row.class_id == 0 and (row.frame not in best or row.conf > best[row.frame].conf):
            best[row.frame] = row
    gt = [GroundTruthFrame.absent()] * n_frames
    for frame, row in best.items():
        gt[frame - 1] = gt_frame(row.box, width, height, row.where)
    logger.debug("%s: ground truth from the best class-0 detection in %d of %d frames",
                 path, len(best), n_frames)
    return gt
