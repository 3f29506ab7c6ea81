"""Ground-truth text formats: the one reader and the one writer of each, converted at this edge.

Used by the benchmark's clip readers (`benchmark.datasets`), the annotation tool's import and export
(`benchmark.annotate.formats`) and the test rigs inside flycamd (`flycamd.sim.demo`,
`flycamd.daemon.bench`), so that every part reads a format the same way. It lives in flycamd because
the daemon's side never imports benchmark code; it is pure text parsing (no images, no OpenCV).

Every reader returns rows with a `where` ("FILE:LINE") and boxes as `Box` in 0-based pixels of the
clip, *not* clipped to the frame (clipping, and what a zero-area box means, is the caller's choice).
Bad input raises `DataError` with one line naming the file, the line and the problem. Conventions, each
checked against the dataset's own code (docs/datasets.md):

- OTB / UAV123 / LaSOT / DTB70 `x,y,w,h`: 1-based pixels (MATLAB toolkits): x-1, y-1; w, h as written.
  `NaN,NaN,NaN,NaN` = no box. Comma, semicolon, tab or space separated.
- TLD `x1,y1,x2,y2`: 1-based *inclusive* pixel corners (OpenTLD `bb_width.m`: x2 - x1 + 1):
  x = x1 - 1, w = x2 - x1 + 1.
- MOT challenge `frame,id,bb_left,bb_top,w,h[,conf,class,visibility]`: 1-based frames and pixels.
- FlyCam CSV `frame;x1;y1;w;h[;source;visibility;flag]`: 1-based frames, coordinates relative to the
  frame size; and the raw detector CSV `clip,frame,class_id,conf,x1,y1,w,h` (relative).
"""

from __future__ import annotations

import csv
import io
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from flycamd import fileio
from flycamd.core import Box, Visibility
from flycamd.errors import DataError

logger = logging.getLogger(__name__)

FLYCAM_BOX_COLUMNS = ("x1", "y1", "w", "h")
FLYCAM_COLUMNS = ("frame", *FLYCAM_BOX_COLUMNS)
FLYCAM_OPTIONAL_COLUMNS = ("source", "visibility", "flag")
DETECTION_COLUMNS = ("clip", "frame", "class_id", "conf", *FLYCAM_BOX_COLUMNS)
SOURCES = ("detector", "tracker", "human", "interpolated")
FLAG_SEPARATOR = "|"
RELATIVE_LIMIT = 2.0  # |relative coordinate| above this is not relative (pixels, most likely)
MOT_COLUMNS = "frame,id,bb_left,bb_top,w,h[,conf,class,visibility]"


# --- text and numbers -------------------------------------------------------------------------------


def read_text(path: Path) -> str:
    """The file's text (UTF-8, BOM allowed); DataError for a missing, unreadable or non-text file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: missing file")
    try:
        return path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read as text: {exc}") from exc


def read_rows(path: Path, pattern: str = r"[,;\s]+") -> list[tuple[int, list[str]]]:
    """Non-blank lines of a text file as (1-based line number, fields split on `pattern`); separators at
    the start or end of a line are ignored."""
    rows = []
    for line_no, line in enumerate(read_text(path).splitlines(), start=1):
        if line.strip():
            rows.append((line_no, re.split(pattern, line.strip(" \t,;"))))
    return rows


def parse_float(text: str, where: str, what: str) -> float:
    """A finite number or NaN; anything else is a DataError naming `where` (FILE:LINE) and `what`."""
    try:
        value = float(text)
    except ValueError:
        raise DataError(f"{where}: {what} {text!r} is not a number") from None
    if math.isinf(value):
        raise DataError(f"{where}: {what} {text!r} is not finite")
    return value


def parse_int(text: str, where: str, what: str) -> int:
    """An integer field (e.g. a frame number or a class id)."""
    try:
        return int(text)
    except ValueError:
        raise DataError(f"{where}: {what} {text!r} is not an integer") from None


def parse_numbers(fields: Sequence[str], where: str, counts: Sequence[int], names: str) -> list[float]:
    """Parse a row of numbers whose length must be one of `counts`; `names` describes the expected row."""
    if len(fields) not in counts:
        raise DataError(f"{where}: expected {names}, got {len(fields)} fields")
    return [parse_float(text, where, f"field {i + 1}") for i, text in enumerate(fields)]


def box_or_none(x: float, y: float, w: float, h: float, where: str) -> Box | None:
    """A box from numbers: None when all are NaN; DataError for a partial NaN or a negative size."""
    n_nan = sum(math.isnan(v) for v in (x, y, w, h))
    if n_nan == 4:
        return None
    if n_nan:
        raise DataError(f"{where}: box mixes numbers and NaN")
    if w < 0 or h < 0:
        raise DataError(f"{where}: negative box size (w={w:g}, h={h:g})")
    return Box(x, y, w, h)


def check_frame_number(frame: int, n_frames: int | None, where: str, media: object = "the clip") -> None:
    """A 1-based frame number must lie within the decoded frames (`n_frames`, when known)."""
    if frame < 1:
        raise DataError(f"{where}: frame {frame} < 1 (frames are 1-based)")
    if n_frames is not None and frame > n_frames:
        raise DataError(f"{where}: frame {frame} is past the end of {media} ({n_frames} frames; "
                        "ground truth longer than the video)")


def _number(value: float) -> str:
    """Two decimals, without trailing zeros (pixels written by the writers)."""
    return f"{value:.2f}"


# --- OTB / UAV123 / LaSOT x,y,w,h (1-based) ------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BoxRow:
    """One row of a one-row-per-frame format: where it is, and its box (None for NaN)."""

    where: str
    box: Box | None


def read_otb(path: Path) -> list[BoxRow]:
    """`groundtruth_rect.txt` rows `x,y,w,h`, 1-based pixels: boxes at (x - 1, y - 1, w, h)."""
    out = []
    for line_no, fields in read_rows(path):
        where = f"{path}:{line_no}"
        x, y, w, h = parse_numbers(fields, where, (4,), "x,y,w,h")
        out.append(BoxRow(where, box_or_none(x - 1, y - 1, w, h, where)))
    return out


def write_otb(boxes: Sequence[Box | None], path: Path) -> None:
    """Write `x,y,w,h` 1-based pixels (2 decimals) per frame, `NaN,NaN,NaN,NaN` without a box (atomic)."""
    lines = ["NaN,NaN,NaN,NaN" if b is None else ",".join(_number(v) for v in (b.x + 1, b.y + 1, b.w, b.h))
             for b in boxes]
    fileio.write_atomic(Path(path), "\n".join(lines) + "\n")


# --- TLD x1,y1,x2,y2 (1-based inclusive corners) ----------------------------------------------------


def read_tld(path: Path) -> list[BoxRow]:
    """`gt.txt` rows `x1,y1,x2,y2`: inclusive 1-based corners, so x = x1 - 1, w = x2 - x1 + 1."""
    out = []
    for line_no, fields in read_rows(path):
        where = f"{path}:{line_no}"
        x1, y1, x2, y2 = parse_numbers(fields, where, (4,), "x1,y1,x2,y2")
        if x2 < x1 or y2 < y1:
            raise DataError(f"{where}: negative box size (x2 < x1 or y2 < y1)")
        out.append(BoxRow(where, box_or_none(x1 - 1, y1 - 1, x2 - x1 + 1, y2 - y1 + 1, where)))
    return out


# --- MOT challenge ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MotRow:
    """One MOT ground-truth row: 1-based frame, object id, box (0-based pixels), conf flag, visibility."""

    where: str
    frame: int
    object_id: int
    box: Box
    conf: float
    visibility: float


def read_mot(path: Path, n_frames: int | None = None, media: object = "the clip") -> list[MotRow]:
    """`gt.txt` rows `frame,id,bb_left,bb_top,w,h[,conf,class,visibility]` (MOT16/17/20; MOT15 rows
    have world x,y,z instead of class and visibility): bb_left - 1, bb_top - 1."""
    out = []
    for line_no, fields in read_rows(path, r"\s*,\s*|\s+"):
        where = f"{path}:{line_no}"
        if len(fields) < 6:
            raise DataError(f"{where}: expected {MOT_COLUMNS}, got {len(fields)} fields")
        frame = parse_int(fields[0], where, "frame")
        check_frame_number(frame, n_frames, where, media)
        object_id = parse_int(fields[1], where, "id")
        x, y, w, h = (parse_float(t, where, n) for t, n in zip(fields[2:6], ("bb_left", "bb_top", "w", "h"),
                                                              strict=True))
        box = box_or_none(x - 1, y - 1, w, h, where)
        if box is None:
            raise DataError(f"{where}: NaN box (a MOT row without the object is left out instead)")
        conf = parse_float(fields[6], where, "conf") if len(fields) > 6 else 1.0
        visibility = parse_float(fields[8], where, "visibility") if len(fields) == 9 else 1.0
        out.append(MotRow(where, frame, object_id, box, conf, visibility))
    return out


def write_mot(frames: Sequence[tuple[Box | None, Visibility]], path: Path, track_id: int = 1,
              class_id: int = 1) -> None:
    """Write `frame,id,x,y,w,h,1,class,visibility` 1-based (visibility 1 visible, 0 occluded; no row
    without a box), atomically."""
    lines = []
    for i, (b, visibility) in enumerate(frames, start=1):
        if b is None:
            continue
        vis = "1.0" if visibility is Visibility.VISIBLE else "0.0"
        lines.append(f"{i},{track_id},{_number(b.x + 1)},{_number(b.y + 1)},{_number(b.w)},{_number(b.h)},"
                     f"1,{class_id},{vis}")
    fileio.write_atomic(Path(path), "\n".join(lines) + ("\n" if lines else ""))


# --- FlyCam CSV and the detector CSV ----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FlycamRow:
    """One FlyCam CSV row: 1-based frame, box in pixels (or None), visibility, source, flags."""

    where: str
    frame: int
    box: Box | None
    visibility: Visibility
    source: str = ""
    flags: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class DetectionRow:
    """One detector CSV row: clip name, 1-based frame, class id, confidence, box in pixels."""

    where: str
    clip: str
    frame: int
    class_id: int
    conf: float
    box: Box


@dataclass(frozen=True)
class FlycamCsv:
    """A FlyCam CSV file: its kind ('flycam-csv' or 'flycam-detections') and its rows."""

    kind: str
    rows: tuple[FlycamRow, ...] | tuple[DetectionRow, ...]


def _csv_rows(path: Path) -> list[tuple[int, list[str]]]:
    lines = read_text(path).splitlines()
    first = next((line for line in lines if line.strip()), "")
    delimiter = ";" if ";" in first else ","
    rows = []
    for line_no, line in enumerate(lines, start=1):
        if line.strip():
            try:
                fields = next(csv.reader([line], delimiter=delimiter, strict=True))
            except csv.Error as exc:
                raise DataError(f"{path}:{line_no}: not a CSV row: {exc}") from None
            rows.append((line_no, [field.strip() for field in fields]))
    return rows


def _column_index(path: Path, line_no: int, columns: list[str], required: tuple[str, ...],
                  optional: tuple[str, ...]) -> dict[str, int]:
    index = {}
    for i, name in enumerate(columns):
        if name not in required and name not in optional:
            raise DataError(f"{path}:{line_no}: unknown column {name!r}; expected {';'.join(required)} "
                            f"and optionally {', '.join(optional) or 'nothing else'}")
        if name in index:
            raise DataError(f"{path}:{line_no}: column {name!r} appears twice")
        index[name] = i
    missing = [name for name in required if name not in index]
    if missing:
        raise DataError(f"{path}:{line_no}: missing column(s) {', '.join(missing)}; "
                        f"expected {';'.join(required)}")
    return index


def _relative_box(fields: list[str], index: dict[str, int], where: str, width: int,
                  height: int) -> Box | None:
    texts = [fields[index[name]] for name in FLYCAM_BOX_COLUMNS]
    if all(text == "" for text in texts):
        return None
    values = []
    for name, text in zip(FLYCAM_BOX_COLUMNS, texts, strict=True):
        if text == "":
            raise DataError(f"{where}: empty {name} (a row needs all of x1, y1, w, h or none)")
        value = parse_float(text, where, name)
        if abs(value) > RELATIVE_LIMIT:
            raise DataError(f"{where}: {name}={text} is outside -{RELATIVE_LIMIT:g}..{RELATIVE_LIMIT:g}: "
                            "coordinates must be relative to the frame size (0..1), not pixels")
        values.append(value)
    rx, ry, rw, rh = values
    return box_or_none(rx * width, ry * height, rw * width, rh * height, where)


def _frame_of(fields: list[str], index: dict[str, int], where: str, n_frames: int | None,
              media: object) -> int:
    frame = parse_int(fields[index["frame"]], where, "frame")
    check_frame_number(frame, n_frames, where, media)
    return frame


def _flycam_row(fields: list[str], index: dict[str, int], where: str, width: int, height: int,
                frame: int) -> FlycamRow:
    box = _relative_box(fields, index, where, width, height)
    text = fields[index["visibility"]].lower() if "visibility" in index else ""
    try:
        visibility = Visibility(text) if text else (Visibility.VISIBLE if box else Visibility.ABSENT)
    except ValueError:
        choices = ", ".join(v.value for v in Visibility)
        raise DataError(f"{where}: visibility {text!r} is not one of {choices}") from None
    if visibility is Visibility.VISIBLE and box is None:
        raise DataError(f"{where}: a visible row needs x1, y1, w, h")
    source = fields[index["source"]].lower() if "source" in index else ""
    if source and source not in SOURCES:
        raise DataError(f"{where}: source {source!r} is not one of {', '.join(SOURCES)}")
    flag_text = fields[index["flag"]] if "flag" in index else ""
    flags = tuple(f for f in flag_text.split(FLAG_SEPARATOR) if f)
    if any(not re.fullmatch(r"[^;,|\s]+", f) for f in flags):
        raise DataError(f"{where}: bad flag in {flag_text!r} (names without ';', ',', '|' or spaces)")
    return FlycamRow(where, frame, box, visibility, source, flags)


def read_flycam_csv(path: Path, width: int, height: int, n_frames: int | None = None,
                    media: object = "the clip") -> FlycamCsv:
    """Read a FlyCam CSV or a detector CSV (told apart by the header, or by the width of a headerless row).

    FlyCam CSV: header `frame;x1;y1;w;h` (';' or ','), optional `source`, `visibility`, `flag` columns in
    any order after it, frames 1-based, coordinates relative to width x height; a frame may appear once.
    An empty visibility means visible when the row has a box, else absent. Detector CSV:
    `clip,frame,class_id,conf,x1,y1,w,h`, relative. Frames past `n_frames` are errors.
    """
    path = Path(path)
    rows = _csv_rows(path)
    if not rows:
        raise DataError(f"{path}: empty file (expected header frame;x1;y1;w;h)")
    line_no, first = rows[0]
    header = [name.strip().lower() for name in first]
    if header[:1] == ["frame"]:
        kind, columns, rows = "flycam-csv", header, rows[1:]
    elif header[:1] == ["clip"]:
        kind, columns, rows = "flycam-detections", header, rows[1:]
    elif len(first) == len(FLYCAM_COLUMNS):
        kind, columns = "flycam-csv", list(FLYCAM_COLUMNS)
    elif len(first) == len(DETECTION_COLUMNS):
        kind, columns = "flycam-detections", list(DETECTION_COLUMNS)
    else:
        raise DataError(f"{path}:{line_no}: expected header frame;x1;y1;w;h (FlyCam CSV) or "
                        f"clip,frame,class_id,conf,x1,y1,w,h (detector CSV), got {';'.join(first)!r}")
    required, optional = ((FLYCAM_COLUMNS, FLYCAM_OPTIONAL_COLUMNS) if kind == "flycam-csv"
                          else (DETECTION_COLUMNS, ()))
    index = _column_index(path, line_no, columns, required, optional)
    out: list = []
    seen: dict[int, int] = {}
    for line_no, fields in rows:
        where = f"{path}:{line_no}"
        if len(fields) != len(columns):
            raise DataError(f"{where}: {len(fields)} fields, expected {len(columns)} ({';'.join(columns)})")
        frame = _frame_of(fields, index, where, n_frames, media)
        if kind == "flycam-csv":
            if frame in seen:
                raise DataError(f"{where}: frame {frame} already given on line {seen[frame]}")
            seen[frame] = line_no
            out.append(_flycam_row(fields, index, where, width, height, frame))
            continue
        class_id = parse_int(fields[index["class_id"]], where, "class_id")
        conf = parse_float(fields[index["conf"]], where, "conf")
        box = _relative_box(fields, index, where, width, height)
        if box is None:
            raise DataError(f"{where}: a detection row needs x1, y1, w, h")
        out.append(DetectionRow(where, fields[index["clip"]], frame, class_id, conf, box))
    return FlycamCsv(kind, tuple(out))


def flycam_csv_text(rows: Sequence[tuple[Box | None, Visibility, str, tuple[str, ...]]], width: int,
                    height: int) -> str:
    """FlyCam CSV text `frame;x1;y1;w;h;source;visibility;flag`, one row per frame (6 decimals)."""
    buf = io.StringIO()
    buf.write(";".join((*FLYCAM_COLUMNS, *FLYCAM_OPTIONAL_COLUMNS)) + "\n")
    for i, (box, visibility, source, flags) in enumerate(rows, start=1):
        coords = ["", "", "", ""] if box is None else [f"{v:.6f}" for v in box.to_relative(width, height)]
        buf.write(";".join([str(i), *coords, source, visibility.value, FLAG_SEPARATOR.join(flags)]) + "\n")
    return buf.getvalue()


def write_flycam_csv(rows: Sequence[tuple[Box | None, Visibility, str, tuple[str, ...]]], width: int,
                     height: int, path: Path) -> None:
    """Write a FlyCam CSV (rows of box, visibility, source, flags; frame i + 1 for row i), atomically."""
    fileio.write_atomic(Path(path), flycam_csv_text(rows, width, height))
