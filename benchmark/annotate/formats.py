"""Annotation data type and its file formats: FlyCam CSV (with source/visibility/flag), OTB, MOT, CVAT video.

All readers and writers convert at this edge only: in memory every box is a `Box` in pixels of the clip.

Rounding (what survives a round trip):
- FlyCam CSV: relative coordinates with 6 decimals, so a box survives within 0.5e-6 x frame size.
- OTB `groundtruth_rect.txt`: 1-based pixels (x+1, y+1, as OTB) with 2 decimals (+-0.005 px);
  no box = `NaN,NaN,NaN,NaN`; source and flags are not representable, occluded reads back as visible.
- MOT `gt.txt`: 1-based pixels (bb_left = x+1) with 2 decimals; absent frames have no row;
  visibility ratio column 1 = visible, 0 = occluded; source and flags are lost.
- CVAT for video 1.1 XML: pixels with 2 decimals (as CVAT itself writes); every frame is a keyframe;
  `outside` = absent, `occluded` = occluded, source and flag kept as box attributes: lossless.
"""

from __future__ import annotations

import enum
import logging
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

from flycamd import fileio, gt_formats
from flycamd.core import Box, GroundTruthFrame, Visibility
from flycamd.errors import DataError

logger = logging.getLogger(__name__)

parse_float, parse_int = gt_formats.parse_float, gt_formats.parse_int

CSV_COLUMNS = (*gt_formats.FLYCAM_COLUMNS, *gt_formats.FLYCAM_OPTIONAL_COLUMNS)
FLAG_SEPARATOR = gt_formats.FLAG_SEPARATOR


class Source(enum.StrEnum):
    """Who made a frame's annotation."""

    DETECTOR = "detector"
    TRACKER = "tracker"
    HUMAN = "human"
    INTERPOLATED = "interpolated"


@dataclass(frozen=True, slots=True)
class AnnotatedFrame:
    """One frame of an annotation: box (pixels) or None, visibility, who made it, review flags."""

    box: Box | None
    visibility: Visibility = Visibility.VISIBLE
    source: Source = Source.DETECTOR
    flags: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.visibility is Visibility.VISIBLE and (self.box is None or self.box.area <= 0):
            raise ValueError("a visible frame needs a box of positive area")
        if self.visibility is Visibility.ABSENT and self.box is not None:
            object.__setattr__(self, "box", None)
        for flag in self.flags:
            if not flag or FLAG_SEPARATOR in flag or ";" in flag or "," in flag:
                raise ValueError(f"bad flag name {flag!r}")
        object.__setattr__(self, "flags", tuple(sorted(set(self.flags))))

    @classmethod
    def absent(cls, source: Source = Source.DETECTOR, flags: Iterable[str] = ()) -> AnnotatedFrame:
        """A frame without the object."""
        return cls(None, Visibility.ABSENT, source, tuple(flags))

    def to_ground_truth(self) -> GroundTruthFrame:
        """The frame as benchmark ground truth."""
        return GroundTruthFrame(self.box, self.visibility)


@dataclass
class Annotation:
    """A clip's annotation: one `AnnotatedFrame` per frame (index 0 = frame 1) for a width x height clip."""

    name: str
    width: int
    height: int
    frames: list[AnnotatedFrame] = field(default_factory=list)
    label: str = "person"

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return len(self.frames)

    def ground_truth(self) -> list[GroundTruthFrame]:
        """Per-frame ground truth, as the benchmark's readers give it."""
        return [f.to_ground_truth() for f in self.frames]

    def with_frame(self, frame_index: int, frame: AnnotatedFrame) -> Annotation:
        """A copy with 1-based frame `frame_index` replaced."""
        frames = list(self.frames)
        frames[frame_index - 1] = frame
        return replace(self, frames=frames)


# --- helpers ------------------------------------------------------------------------------------
# The text formats are parsed and written by flycamd.gt_formats (the one reader and writer of each,
# shared with the benchmark's clip readers); this module turns their rows into AnnotatedFrames.


def _read_lines(path: Path) -> list[str]:
    return gt_formats.read_text(path).splitlines()


def _make_frame(box: Box | None, visibility: Visibility, source: Source, flags: tuple[str, ...],
                where: str) -> AnnotatedFrame:
    try:
        return AnnotatedFrame(box, visibility, source, flags)
    except ValueError as exc:
        raise DataError(f"{where}: {exc}") from None


def _fill(n_frames: int, given: dict[int, AnnotatedFrame], default: AnnotatedFrame) -> list[AnnotatedFrame]:
    return [given.get(i, default) for i in range(1, n_frames + 1)]


# --- FlyCam CSV ---------------------------------------------------------------------------------


def write_flycam_csv(annotation: Annotation, path: Path) -> None:
    """Write the FlyCam CSV `frame;x1;y1;w;h;source;visibility;flag`, one row per frame (atomic)."""
    rows = [(f.box, f.visibility, f.source.value, f.flags) for f in annotation.frames]
    gt_formats.write_flycam_csv(rows, annotation.width, annotation.height, Path(path))


def read_flycam_csv(path: Path, width: int, height: int, n_frames: int | None = None,
                    name: str | None = None) -> Annotation:
    """Read a FlyCam CSV (the seed format `frame;x1;y1;w;h`, optionally with source/visibility/flag).

    Frames without a row are absent (source human); `n_frames` defaults to the file's highest frame.
    """
    path = Path(path)
    table = gt_formats.read_flycam_csv(path, width, height, n_frames)
    if table.kind != "flycam-csv":
        raise DataError(f"{path}: a detector CSV (clip,frame,class_id,...), not FlyCam ground truth "
                        "(frame;x1;y1;w;h)")
    given = {row.frame: _make_frame(row.box, row.visibility, Source(row.source or Source.HUMAN),
                                    row.flags, row.where) for row in table.rows}
    total = n_frames if n_frames is not None else max(given, default=0)
    frames = _fill(total, given, AnnotatedFrame.absent(Source.HUMAN))
    return Annotation(name or path.stem, width, height, frames)


# --- OTB ----------------------------------------------------------------------------------------


def write_otb(annotation: Annotation, path: Path) -> None:
    """Write OTB `groundtruth_rect.txt`: `x,y,w,h` 1-based pixels per frame, NaN x 4 without a box."""
    gt_formats.write_otb([f.box for f in annotation.frames], Path(path))


def read_otb(path: Path, width: int, height: int, name: str | None = None) -> Annotation:
    """Read an OTB/UAV123 `groundtruth_rect.txt` (1-based, `,`/tab/space separated); NaN/0-size = absent."""
    path = Path(path)
    frames = []
    for row in gt_formats.read_otb(path):
        if row.box is None or row.box.area <= 0:
            frames.append(AnnotatedFrame.absent(Source.HUMAN))
        else:
            frames.append(_make_frame(row.box, Visibility.VISIBLE, Source.HUMAN, (), row.where))
    return Annotation(name or path.parent.name, width, height, frames)


# --- MOT ----------------------------------------------------------------------------------------


def write_mot(annotation: Annotation, path: Path, track_id: int = 1, class_id: int = 1) -> None:
    """Write MOT-challenge ground truth `frame,id,x,y,w,h,1,class,visibility` (no row when absent)."""
    gt_formats.write_mot([(f.box, f.visibility) for f in annotation.frames], Path(path), track_id, class_id)


def read_mot(path: Path, width: int, height: int, n_frames: int, track_id: int | None = None,
             name: str | None = None) -> Annotation:
    """Read one object of a MOT `gt.txt` (the only id, or `track_id`); visibility ratio 0 = occluded."""
    path = Path(path)
    rows = gt_formats.read_mot(path, n_frames)
    ids = sorted({row.object_id for row in rows})
    if track_id is None:
        if len(ids) > 1:
            raise DataError(f"{path}: several object ids ({', '.join(map(str, ids))}); choose one")
        track_id = ids[0] if ids else 1
    given: dict[int, AnnotatedFrame] = {}
    for row in rows:
        if row.object_id != track_id:
            continue
        if row.frame in given:
            raise DataError(f"{row.where}: frame {row.frame} appears twice for id {track_id}")
        visibility = Visibility.VISIBLE if row.visibility > 0 else Visibility.OCCLUDED
        given[row.frame] = _make_frame(row.box, visibility, Source.HUMAN, (), row.where)
    frames = _fill(n_frames, given, AnnotatedFrame.absent(Source.HUMAN))
    return Annotation(name or path.stem, width, height, frames)


# --- CVAT for video 1.1 -------------------------------------------------------------------------


def write_cvat(annotation: Annotation, path: Path) -> None:
    """Write CVAT "for video 1.1" XML: one track, a keyframe box per frame, source/flag as attributes."""
    root = ET.Element("annotations")
    ET.SubElement(root, "version").text = "1.1"
    task = ET.SubElement(ET.SubElement(root, "meta"), "task")
    ET.SubElement(task, "name").text = annotation.name
    ET.SubElement(task, "size").text = str(annotation.n_frames)
    ET.SubElement(task, "mode").text = "interpolation"
    ET.SubElement(task, "start_frame").text = "0"
    ET.SubElement(task, "stop_frame").text = str(max(0, annotation.n_frames - 1))
    label = ET.SubElement(ET.SubElement(task, "labels"), "label")
    ET.SubElement(label, "name").text = annotation.label
    original = ET.SubElement(task, "original_size")
    ET.SubElement(original, "width").text = str(annotation.width)
    ET.SubElement(original, "height").text = str(annotation.height)
    track = ET.SubElement(root, "track", id="0", label=annotation.label, source="flycamd")
    last_box = next((f.box for f in annotation.frames if f.box is not None), Box(0, 0, 0, 0))
    for i, frame in enumerate(annotation.frames):
        box = frame.box or last_box
        last_box = box
        x1, y1, x2, y2 = box.corners()
        el = ET.SubElement(track, "box", frame=str(i), keyframe="1",
                           outside="1" if frame.visibility is Visibility.ABSENT else "0",
                           occluded="1" if frame.visibility is Visibility.OCCLUDED else "0",
                           xtl=f"{x1:.2f}", ytl=f"{y1:.2f}", xbr=f"{x2:.2f}", ybr=f"{y2:.2f}", z_order="0")
        ET.SubElement(el, "attribute", name="source").text = frame.source.value
        ET.SubElement(el, "attribute", name="flag").text = FLAG_SEPARATOR.join(frame.flags)
    ET.indent(root)
    xml = ET.tostring(root, encoding="unicode")
    fileio.write_atomic(path, '<?xml version="1.0" encoding="utf-8"?>\n' + xml + "\n")


def read_cvat(path: Path, track_id: str | None = None, n_frames: int | None = None) -> Annotation:
    """Read one track of a CVAT "for video 1.1" XML.

    Frames between two keyframes are interpolated linearly (as CVAT does; source `interpolated`); after
    an `outside` keyframe the object stays absent until the next keyframe.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise DataError(f"{path}: missing file") from None
    except ET.ParseError as exc:
        raise DataError(f"{path}: not valid XML: {exc}") from None
    task = root.find("meta/task")
    if task is None:
        task = root.find("meta/job")
    width = parse_int(_xml_text(task, "original_size/width", path), str(path), "original_size/width")
    height = parse_int(_xml_text(task, "original_size/height", path), str(path), "original_size/height")
    size = parse_int(_xml_text(task, "size", path), str(path), "size")
    name = task.findtext("name") or path.stem
    tracks = root.findall("track")
    if track_id is not None:
        tracks = [t for t in tracks if t.get("id") == track_id]
    if len(tracks) != 1:
        raise DataError(f"{path}: expected exactly one <track>{' with id ' + track_id if track_id else ''}, "
                        f"found {len(tracks)}")
    keys = _cvat_keyframes(tracks[0], path, n_frames or size)
    frames = _cvat_expand(keys, n_frames or size)
    return Annotation(name, width, height, frames, label=tracks[0].get("label", "person"))


def _xml_text(task: ET.Element | None, key: str, path: Path) -> str:
    text = task.findtext(key) if task is not None else None
    if text is None:
        raise DataError(f"{path}: missing <meta><task><{key}>")
    return text


def _cvat_keyframes(track: ET.Element, path: Path, n_frames: int) -> dict[int, tuple[AnnotatedFrame, bool]]:
    keys: dict[int, tuple[AnnotatedFrame, bool]] = {}
    for el in track.findall("box"):
        where = f"{path}: <box frame={el.get('frame')!r}>"
        frame0 = parse_int(el.get("frame", ""), where, "frame")
        if not 0 <= frame0 < n_frames:
            raise DataError(f"{where}: frame outside 0..{n_frames - 1}")
        x1, y1, x2, y2 = (parse_float(el.get(k, ""), where, k) for k in ("xtl", "ytl", "xbr", "ybr"))
        attrs = {a.get("name"): (a.text or "") for a in el.findall("attribute")}
        try:
            source = Source(attrs.get("source") or Source.HUMAN.value)
        except ValueError:
            raise DataError(f"{where}: unknown source attribute {attrs.get('source')!r}") from None
        flags = tuple(f for f in attrs.get("flag", "").split(FLAG_SEPARATOR) if f)
        if el.get("outside") == "1":
            frame = _make_frame(None, Visibility.ABSENT, source, flags, where)
        else:
            visibility = Visibility.OCCLUDED if el.get("occluded") == "1" else Visibility.VISIBLE
            frame = _make_frame(Box.from_corners(x1, y1, x2, y2), visibility, source, flags, where)
        keys[frame0 + 1] = (frame, el.get("keyframe", "1") == "1")
    return keys


def _cvat_expand(keys: dict[int, tuple[AnnotatedFrame, bool]], n_frames: int) -> list[AnnotatedFrame]:
    frames = [AnnotatedFrame.absent(Source.HUMAN)] * n_frames
    ordered = sorted(keys)
    for k, start in enumerate(ordered):
        frame = keys[start][0]
        frames[start - 1] = frame
        end = ordered[k + 1] if k + 1 < len(ordered) else n_frames + 1
        nxt = keys[ordered[k + 1]][0] if k + 1 < len(ordered) else None
        for t in range(start + 1, end):
            if frame.box is None or frame.visibility is Visibility.ABSENT:
                frames[t - 1] = AnnotatedFrame.absent(Source.INTERPOLATED)
            elif nxt is None or nxt.box is None:
                frames[t - 1] = AnnotatedFrame(frame.box, frame.visibility, Source.INTERPOLATED)
            else:
                a = (t - start) / (end - start)
                frames[t - 1] = AnnotatedFrame(interpolate_box(frame.box, nxt.box, a), frame.visibility,
                                               Source.INTERPOLATED)
    return frames


def interpolate_box(a: Box, b: Box, weight_b: float) -> Box:
    """Linear blend of two boxes' coordinates: (1 - weight_b) * a + weight_b * b."""
    wa = 1.0 - weight_b
    return Box(wa * a.x + weight_b * b.x, wa * a.y + weight_b * b.y, wa * a.w + weight_b * b.w,
               wa * a.h + weight_b * b.h)


# --- by name ------------------------------------------------------------------------------------

EXPORT_FORMATS = ("flycam", "otb", "mot", "cvat")


def export(annotation: Annotation, fmt: str, path: Path) -> None:
    """Write `annotation` in one of EXPORT_FORMATS."""
    writers = {"flycam": write_flycam_csv, "otb": write_otb, "mot": write_mot, "cvat": write_cvat}
    if fmt not in writers:
        raise DataError(f"unknown export format {fmt!r}; expected one of {', '.join(EXPORT_FORMATS)}")
    writers[fmt](annotation, path)


def import_file(path: Path, fmt: str, width: int, height: int, n_frames: int) -> Annotation:
    """Read an annotation in one of EXPORT_FORMATS for a width x height clip of n_frames frames."""
    if fmt == "flycam":
        return read_flycam_csv(path, width, height, n_frames)
    if fmt == "otb":
        ann = read_otb(path, width, height)
    elif fmt == "mot":
        ann = read_mot(path, width, height, n_frames)
    elif fmt == "cvat":
        ann = read_cvat(path, n_frames=n_frames)
    else:
        raise DataError(f"unknown import format {fmt!r}; expected one of {', '.join(EXPORT_FORMATS)}")
    if ann.n_frames != n_frames:
        raise DataError(f"{path}: {ann.n_frames} frames, but the clip has {n_frames}")
    return ann
