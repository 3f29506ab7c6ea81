"""TLD layout: a folder with one video file and `gt.txt`.

Rows are `x1,y1,x2,y2` corners (left, top, right, bottom), float, 1-based pixels (MATLAB), and the
corners are *inclusive* pixels, as the TLD authors' own code reads them (OpenTLD `bb_width.m`:
`bb(3,:) - bb(1,:) + 1`; `bb_overlap.cpp` likewise adds 1): the box covers pixels x1..x2, so it is
`x = x1 - 1` (0-based), `w = x2 - x1 + 1`, and the same for y and h. `NaN,NaN,NaN,NaN` means the target
is absent. There is one row per decoded frame (frames counted by decoding).
"""

from __future__ import annotations

from pathlib import Path

from flycamd.errors import DataError
from flycamd.gt_formats import read_tld

from .clip import VIDEO_SUFFIXES, Clip, check_row_count, gt_frame, video_for_rows

GT_NAME = "gt.txt"


def videos_in(folder: Path) -> list[Path]:
    """Video files directly in `folder`, sorted."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file())


def is_layout(folder: Path) -> bool:
    """True for a folder with gt.txt (the reader then needs exactly one video beside it)."""
    return (folder / GT_NAME).is_file()


def read(path: Path, folder: Path) -> Clip:
    """Read a TLD sequence folder."""
    videos = videos_in(folder)
    if len(videos) != 1:
        names = ", ".join(v.name for v in videos)
        raise DataError(f"{folder}: TLD layout needs exactly one video beside gt.txt, "
                        f"found {len(videos)} ({names})")
    video = videos[0]
    info, counted = video_for_rows(video)
    gt_path = folder / GT_NAME
    rows = read_tld(gt_path)
    if counted:
        check_row_count(gt_path, len(rows), video, info.n_frames)
    gt = [gt_frame(row.box, info.width, info.height, row.where) for row in rows]
    return Clip(name=folder.name, path=path, fmt="tld", ground_truth=gt, width=info.width, height=info.height,
                fps=info.fps, video=video, gt_files=(gt_path,), count_from_gt=None if counted else gt_path)
