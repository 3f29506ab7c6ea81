"""LaSOT layout: a folder with `img/`, `groundtruth.txt`, `full_occlusion.txt`, `out_of_view.txt`.

Rows are `x,y,w,h` in 1-based pixels (LaSOT's toolkit is the OTB MATLAB toolkit): x, y become x-1, y-1.
The flag files hold one 0/1 per frame (comma separated on one line, or one per line). Visibility:
out_of_view == 1 -> absent; otherwise full_occlusion == 1 -> occluded; otherwise visible. Either flag
file may be missing (then it says nothing).
"""

from __future__ import annotations

from pathlib import Path

from flycamd.core import Visibility
from flycamd.gt_formats import read_otb

from .clip import Clip, check_row_count, gt_frame, image_size, list_images, read_flags
from .otb import image_folder_fps

GT_NAME = "groundtruth.txt"
OCCLUSION_NAME = "full_occlusion.txt"
OUT_OF_VIEW_NAME = "out_of_view.txt"
IMAGE_DIR = "img"


def is_layout(folder: Path) -> bool:
    """True for a folder with groundtruth.txt and full_occlusion.txt or out_of_view.txt."""
    flags = (folder / OCCLUSION_NAME, folder / OUT_OF_VIEW_NAME)
    return (folder / GT_NAME).is_file() and any(p.is_file() for p in flags)


def read(path: Path, folder: Path) -> Clip:
    """Read a LaSOT sequence folder."""
    images = list_images(folder / IMAGE_DIR)
    width, height = image_size(images)
    gt_path = folder / GT_NAME
    rows = read_otb(gt_path)  # LaSOT's toolkit is OTB's: the same x,y,w,h 1-based rows
    check_row_count(gt_path, len(rows), folder / IMAGE_DIR, len(images))
    flag_files = [p for p in (folder / OCCLUSION_NAME, folder / OUT_OF_VIEW_NAME) if p.is_file()]
    occluded = _flags(folder / OCCLUSION_NAME, len(rows))
    out_of_view = _flags(folder / OUT_OF_VIEW_NAME, len(rows))
    gt = []
    for i, row in enumerate(rows):
        visibility = Visibility.VISIBLE
        if out_of_view is not None and out_of_view[i] == 1:
            visibility = Visibility.ABSENT
        elif occluded is not None and occluded[i] == 1:
            visibility = Visibility.OCCLUDED
        gt.append(gt_frame(row.box, width, height, row.where, visibility))
    return Clip(name=folder.name, path=path, fmt="lasot", ground_truth=gt, width=width, height=height,
                fps=image_folder_fps(folder), images=images, gt_files=(gt_path, *flag_files))


def _flags(path: Path, n_rows: int) -> list[int] | None:
    return read_flags(path, range(2), n_rows) if path.is_file() else None
