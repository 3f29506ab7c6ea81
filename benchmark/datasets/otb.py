"""OTB / UAV123 layout: a folder with `img/` frames and `groundtruth_rect.txt`.

Rows are `x,y,w,h` (comma, tab or space separated) in 1-based pixels (the OTB MATLAB toolkit's
convention): x, y become x-1, y-1 here; w, h are kept. A row of NaN means the target is absent. There
must be one row per image: OTB sequences whose annotation starts later than the first image (David)
are rejected with both counts rather than guessed. Image folders have no frame rate; 30 fps is assumed,
10 fps when a parent folder's name says `10fps` (UAV123@10fps).
"""

from __future__ import annotations

from pathlib import Path

from flycamd.gt_formats import read_otb

from .clip import DEFAULT_IMAGE_FPS, Clip, check_row_count, gt_frame, image_size, list_images

GT_NAME = "groundtruth_rect.txt"
IMAGE_DIR = "img"


def is_layout(folder: Path) -> bool:
    """True for a folder with groundtruth_rect.txt (the reader then needs img/)."""
    return (folder / GT_NAME).is_file()


def image_folder_fps(folder: Path) -> float:
    """30 fps, or 10 fps for UAV123@10fps (a parent folder's name contains '10fps')."""
    if any("10fps" in part.lower() for part in folder.resolve().parts):
        return 10.0
    return DEFAULT_IMAGE_FPS


def read(path: Path, folder: Path) -> Clip:
    """Read an OTB / UAV123 sequence folder."""
    images = list_images(folder / IMAGE_DIR)
    width, height = image_size(images)
    gt_path = folder / GT_NAME
    rows = read_otb(gt_path)
    check_row_count(gt_path, len(rows), folder / IMAGE_DIR, len(images))
    gt = [gt_frame(row.box, width, height, row.where) for row in rows]
    return Clip(name=folder.name, path=path, fmt="otb", ground_truth=gt, width=width, height=height,
                fps=image_folder_fps(folder), images=images, gt_files=(gt_path,))
