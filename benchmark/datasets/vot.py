"""VOT layout: a folder with `groundtruth.txt` and the frames (in `color/` in newer VOT releases, else in
the folder itself, else in `img/`).

Each row is a region in 0-based pixels (the VOT toolkit's convention): a rectangle `x,y,w,h`, a polygon
`x1,y1,x2,y2,...` (>= 3 points; its axis-aligned bounding box is used), or a VOT2020 mask
`mX,Y,W,H,RLE...` (run lengths over a W x H patch at X,Y, starting with background; the bounding box
of its pixels is used). A row of NaN (VOT long-term) or an empty mask means the target is absent.
Per-frame attribute tags (occlusion.tag ...) are ignored: the target stays annotated in those frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flycamd.errors import DataError

from .clip import (
    DEFAULT_IMAGE_FPS,
    Clip,
    check_row_count,
    gt_frame,
    has_images,
    image_size,
    list_images,
    parse_float,
    parse_int,
    read_rows,
)

GT_NAME = "groundtruth.txt"
_ROW_FORMS = "x,y,w,h or a polygon x1,y1,...,xn,yn (n >= 3) or a mask mX,Y,W,H,RLE..."


def is_layout(folder: Path) -> bool:
    """True for a folder with groundtruth.txt (checked last: GOT-10k and LaSOT have one too)."""
    return (folder / GT_NAME).is_file()


def image_folder(folder: Path) -> Path:
    """Where the frames are: color/, the folder itself, or img/."""
    for candidate in (folder / "color", folder, folder / "img"):
        if has_images(candidate):
            return candidate
    raise DataError(f"{folder}: VOT layout: no images in color/, in the folder or in img/")


def region_to_xywh(fields: list[str], where: str) -> list[float]:
    """A VOT region row as an x, y, w, h list (NaN for none)."""
    if fields[0].lower().startswith("m"):
        return _mask_box([fields[0][1:], *fields[1:]], where)
    values = [parse_float(text, where, f"field {i + 1}") for i, text in enumerate(fields)]
    if len(values) == 4:
        return values
    if len(values) >= 6 and len(values) % 2 == 0:
        if any(np.isnan(values)):
            return [float("nan")] * 4
        xs, ys = values[0::2], values[1::2]
        return [min(xs), min(ys), max(xs) - min(xs), max(ys) - min(ys)]
    raise DataError(f"{where}: expected {_ROW_FORMS}, got {len(values)} fields")


def _mask_box(fields: list[str], where: str) -> list[float]:
    """Bounding box of a VOT2020 RLE mask, from the runs alone (no W x H array: a corrupt size cannot
    exhaust memory)."""
    if len(fields) < 4:
        raise DataError(f"{where}: mask row needs X,Y,W,H then run lengths")
    x0, y0, w, h = (parse_int(text, where, name) for text, name in zip(fields[:4], "XYWH", strict=True))
    runs = [parse_int(text, where, "run length") for text in fields[4:]]
    if w <= 0 or h <= 0 or any(r < 0 for r in runs) or sum(runs) > w * h:
        raise DataError(f"{where}: mask runs do not fit a {w}x{h} patch (or a size/run is negative)")
    rows: list[int] = []
    cols: list[int] = []
    position = 0
    for i, run in enumerate(runs):
        if i % 2 == 1 and run > 0:  # runs alternate background, foreground, ...
            first, last = position, position + run - 1
            rows += [first // w, last // w]
            cols += [first % w, last % w] if first // w == last // w else [0, w - 1]
        position += run
    if not rows:
        return [float("nan")] * 4
    return [float(x0 + min(cols)), float(y0 + min(rows)), float(max(cols) - min(cols) + 1),
            float(max(rows) - min(rows) + 1)]


def read(path: Path, folder: Path) -> Clip:
    """Read a VOT sequence folder."""
    frames_dir = image_folder(folder)
    images = list_images(frames_dir)
    width, height = image_size(images)
    gt_path = folder / GT_NAME
    rows = read_rows(gt_path, r"[,\s]+")
    check_row_count(gt_path, len(rows), frames_dir, len(images))
    gt = []
    for line_no, fields in rows:
        where = f"{gt_path}:{line_no}"
        gt.append(gt_frame(region_to_xywh(fields, where), width, height, where))
    return Clip(name=folder.name, path=path, fmt="vot", ground_truth=gt, width=width, height=height,
                fps=DEFAULT_IMAGE_FPS, images=images, gt_files=(gt_path,))
