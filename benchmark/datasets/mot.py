"""MOT challenge layout: a folder with `img1/` frames and `gt/gt.txt` (or `gt.txt`), optional `seqinfo.ini`.

Rows are `frame,id,bb_left,bb_top,w,h[,conf,class,visibility]` (MOT16/17/20; MOT15 rows have world
x,y,z instead of class and visibility), frames and pixels 1-based: bb_left, bb_top become x-1, y-1.
One object is followed: the given object id, else the id present in the most frames among the
entries to be considered (conf flag != 0; smallest id on a tie), which is logged. Frames without a row
for that id are absent; visibility == 0 -> occluded. fps comes from seqinfo.ini's frameRate (else 30).
"""

from __future__ import annotations

import configparser
import logging
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from flycamd.core import GroundTruthFrame, Visibility
from flycamd.errors import DataError
from flycamd.gt_formats import MotRow, read_mot

from .clip import DEFAULT_IMAGE_FPS, Clip, gt_frame, image_size, list_images

logger = logging.getLogger(__name__)

IMAGE_DIR = "img1"
GT_PATHS = ("gt/gt.txt", "gt.txt")


def gt_path(folder: Path) -> Path | None:
    """The ground-truth file of a MOT sequence folder, if any."""
    return next((folder / rel for rel in GT_PATHS if (folder / rel).is_file()), None)


def is_layout(folder: Path) -> bool:
    """True for a folder with img1/ and gt/gt.txt (or gt.txt)."""
    return (folder / IMAGE_DIR).is_dir() and gt_path(folder) is not None


def _fps(folder: Path) -> float:
    ini = folder / "seqinfo.ini"
    if not ini.is_file():
        return DEFAULT_IMAGE_FPS
    parser = configparser.ConfigParser()
    try:
        parser.read(ini, encoding="utf-8")
        rate = parser.getfloat("Sequence", "frameRate", fallback=DEFAULT_IMAGE_FPS)
    except (configparser.Error, ValueError) as exc:
        raise DataError(f"{ini}: cannot read [Sequence] frameRate: {exc}".splitlines()[0]) from exc
    if not rate > 0:
        raise DataError(f"{ini}: frameRate must be > 0, got {rate}")
    return rate


def choose_object(rows: Sequence[MotRow], path: Path) -> int:
    """The id present in the most frames among considered entries (conf != 0); smallest id on a tie."""
    counts = Counter(row.object_id for row in rows if row.conf != 0)
    if not counts:
        raise DataError(f"{path}: no ground-truth rows to be considered (all have conf flag 0)")
    return min(counts, key=lambda object_id: (-counts[object_id], object_id))


def read(path: Path, folder: Path, object_id: int | None) -> Clip:
    """Read a MOT sequence folder, following one object."""
    images = list_images(folder / IMAGE_DIR)
    width, height = image_size(images)
    gt_file = gt_path(folder)
    if gt_file is None:
        raise DataError(f"{folder}: missing file gt/gt.txt")
    rows = read_mot(gt_file, len(images), folder / IMAGE_DIR)
    if object_id is None:
        object_id = choose_object(rows, gt_file)
        n_present = len({row.frame for row in rows if row.object_id == object_id})
        logger.info("%s: following MOT object id %d (present in %d of %d frames; "
                    "set object_id to choose another)", folder.name, object_id, n_present, len(images))
    elif not any(row.object_id == object_id for row in rows):
        raise DataError(f"{gt_file}: object id {object_id} not found")
    gt = [GroundTruthFrame.absent()] * len(images)
    seen: dict[int, str] = {}
    for row in rows:
        if row.object_id != object_id:
            continue
        if row.frame in seen:
            raise DataError(f"{row.where}: object {row.object_id} already has a box in frame {row.frame} "
                            f"({seen[row.frame]})")
        seen[row.frame] = row.where
        visibility = Visibility.OCCLUDED if row.visibility == 0 else Visibility.VISIBLE
        gt[row.frame - 1] = gt_frame(row.box, width, height, row.where, visibility)
    return Clip(name=folder.name, path=path, fmt="mot", ground_truth=gt, width=width, height=height,
                fps=_fps(folder), images=images, gt_files=(gt_file,), hash_salt=f"object_id={object_id}",
                object_id=object_id)
