"""The `Clip` type (frames + per-frame ground truth) and the helpers the format readers share.

Readers convert their format's boxes to `Box` in native pixels (0-based, top-left origin) here, at the
edge, with `gt_frame`: boxes partly outside the frame are clipped, a box entirely outside the frame (or
of zero area) means the object is not in the frame.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import logging
import math
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmark.datasets import facts
from flycamd.core import Box, GroundTruthFrame, Visibility
from flycamd.errors import DataError
from flycamd.gt_formats import (  # noqa: F401  (the readers' shared text helpers, re-exported here)
    check_frame_number,
    parse_float,
    parse_int,
    parse_numbers,
    read_rows,
)

logger = logging.getLogger(__name__)

VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mpg", ".mpeg", ".mov", ".mkv", ".m4v", ".webm"})
IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"})
DEFAULT_IMAGE_FPS = 30.0
_HASH_CHUNK = 1 << 20


@dataclass(eq=False)
class Clip:
    """One annotated clip: its frames (a video file or sorted images) and one ground truth per frame."""

    name: str
    path: Path
    fmt: str
    ground_truth: list[GroundTruthFrame]
    width: int
    height: int
    fps: float
    tags: dict[str, str] = field(default_factory=dict)
    video: Path | None = None  # the video file, for video clips
    images: tuple[Path, ...] = ()  # the frame images in order, for image-folder clips
    gt_files: tuple[Path, ...] = ()  # the annotation files (part of the content hash)
    hash_salt: str = ""  # what else selects the ground truth (e.g. the MOT object id)
    object_id: int | None = None  # the MOT object followed: reopening the clip needs it
    # The ground-truth file that claims one row per frame of `video`, while the video's frames have not
    # been counted yet: decoding then checks the claim (`check_row_count`'s error) instead of opening.
    count_from_gt: Path | None = None
    _content_hash: str | None = field(default=None, init=False, repr=False)

    @property
    def n_frames(self) -> int:
        """Number of frames (== number of decoded frames == len(ground_truth))."""
        return len(self.ground_truth)

    def frames(self, out: np.ndarray | None = None) -> Iterator[np.ndarray]:
        """Decode all frames in order as BGR uint8 arrays of height x width x 3.

        With `out` (one height x width x 3 uint8 frame), video frames are decoded into it and it is what
        is yielded, overwritten by the next frame: no allocation per frame.
        """
        if self.video is not None:
            on_mismatch = None
            if self.count_from_gt is not None:
                gt_path, video = self.count_from_gt, self.video

                def on_mismatch(decoded: int, expected: int) -> None:
                    check_row_count(gt_path, expected, video, decoded)

            yield from _video_frames(self.video, self.n_frames, self.width, self.height, out, on_mismatch)
            return
        for path in self.images:
            yield read_image(path, (self.width, self.height))

    def count_verified(self) -> None:
        """The frames were decoded and their number matched: remember it (no counting when next opened)."""
        if self.count_from_gt is not None and self.video is not None:
            info = [self.n_frames, self.width, self.height, self.fps]
            facts.fact("video", self.video, lambda: info)
            self.count_from_gt = None

    def content_hash(self) -> str:
        """sha256 (hex) over the frame files, the annotation files and the ground-truth selection."""
        if self._content_hash is None:
            digest = hashlib.sha256()
            digest.update(f"{self.fmt}\0{self.hash_salt}\0".encode())
            media = (self.video,) if self.video is not None else self.images
            for path in (*media, *self.gt_files):
                digest.update(f"{path.name}\0{path.stat().st_size}\0{file_sha256(path)}\0".encode())
            self._content_hash = digest.hexdigest()
        return self._content_hash


# --- frames -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VideoInfo:
    """What decoding a video once tells: frame count (decoded, not from metadata), size, container fps."""

    n_frames: int
    width: int
    height: int
    fps: float


def file_sha256(path: Path) -> str:
    """sha256 (hex) of a file's bytes (remembered across runs while the file is unchanged)."""
    def compute() -> str:
        digest = hashlib.sha256()
        with path.open("rb") as fh:
            while chunk := fh.read(_HASH_CHUNK):
                digest.update(chunk)
        return digest.hexdigest()

    return facts.fact("sha256", path, compute)


def probe_video(path: Path) -> VideoInfo:
    """Count a video's frames by decoding them (CAP_PROP_FRAME_COUNT under-reports on some files).

    The count is remembered across runs while the file's size and mtime are unchanged.
    """
    stat = path.stat()
    values = facts.fact("video", path, lambda: list(vars(_probe_video(str(path.resolve()), stat.st_size,
                                                                      stat.st_mtime_ns)).values()))
    return VideoInfo(int(values[0]), int(values[1]), int(values[2]), float(values[3]))


_DEFER_COUNT = [False]


@contextlib.contextmanager
def deferred_counting() -> Iterator[None]:
    """Within it, readers whose ground truth has one row per frame do not decode a video to count its
    frames when the count is not remembered: the clip's one decode (into the frame store) checks it."""
    before = _DEFER_COUNT[0]
    _DEFER_COUNT[0] = True
    try:
        yield
    finally:
        _DEFER_COUNT[0] = before


def video_for_rows(path: Path) -> tuple[VideoInfo, bool]:
    """(info, counted) for a video whose ground truth claims one row per frame.

    The remembered or decoded count (`counted` True), or, inside `deferred_counting()` when the count is
    not remembered, only the size and fps from the first frame (`counted` False, n_frames 0): the
    caller then takes the row count and sets the clip's `count_from_gt`, and decoding checks it.
    """
    if not _DEFER_COUNT[0]:
        return probe_video(path), True
    known = facts.known("video", path)
    if known is not None:
        return VideoInfo(int(known[0]), int(known[1]), int(known[2]), float(known[3])), True
    import cv2  # not on a fully cached run

    cap = cv2.VideoCapture(str(path.resolve()))
    try:
        ok, frame = cap.read() if cap.isOpened() else (False, None)
        if not ok or frame is None:
            raise DataError(f"{path}: cannot decode video (no frame could be read)")
        fps = cap.get(cv2.CAP_PROP_FPS)
    finally:
        cap.release()
    fps = fps if math.isfinite(fps) and fps > 0 else DEFAULT_IMAGE_FPS
    return VideoInfo(0, frame.shape[1], frame.shape[0], float(fps)), False


@functools.lru_cache(maxsize=256)
def _probe_video(path: str, size: int, mtime_ns: int) -> VideoInfo:
    import cv2

    cap = cv2.VideoCapture(path)
    try:
        ok, frame = cap.read() if cap.isOpened() else (False, None)
        if not ok or frame is None:
            raise DataError(f"{path}: cannot decode video (no frame could be read)")
        n_frames = 1
        while cap.grab():
            n_frames += 1
        fps = cap.get(cv2.CAP_PROP_FPS)
    finally:
        cap.release()
    fps = fps if math.isfinite(fps) and fps > 0 else DEFAULT_IMAGE_FPS
    return VideoInfo(n_frames, frame.shape[1], frame.shape[0], float(fps))


def _video_frames(path: Path, expected: int, width: int, height: int, out: np.ndarray | None = None,
                  on_mismatch: Callable[[int, int], None] | None = None) -> Iterator[np.ndarray]:
    """Frames in order; `on_mismatch(decoded, expected)` raises when the count differs (default: the
    count taken when the clip was opened)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    n_frames = 0
    try:
        while True:
            ok, frame = cap.read(out) if out is not None else cap.read()
            if not ok:
                break
            n_frames += 1
            if n_frames > expected:
                if on_mismatch is not None:
                    while cap.grab():  # the whole count, for the message
                        n_frames += 1
                    on_mismatch(n_frames, expected)
                raise DataError(f"{path}: decoded more than the {expected} frames counted when it was opened")
            if frame.shape[:2] != (height, width):
                raise DataError(f"{path}: frame {n_frames} is {frame.shape[1]}x{frame.shape[0]}, "
                                f"expected {width}x{height}")
            yield frame
    finally:
        cap.release()
    if n_frames != expected and on_mismatch is not None:
        on_mismatch(n_frames, expected)
    if n_frames != expected:
        raise DataError(f"{path}: decoded {n_frames} frames, expected {expected} "
                        "(counted when it was opened)")


def read_image(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """Read one frame image as BGR uint8; `size` (width, height) is checked when given."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{path}: cannot read image")
    if size is not None and (image.shape[1], image.shape[0]) != size:
        raise DataError(f"{path}: image is {image.shape[1]}x{image.shape[0]}, expected {size[0]}x{size[1]} "
                        "like the first frame")
    return image


def _natural_key(path: Path) -> tuple:
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name))


def list_images(folder: Path) -> tuple[Path, ...]:
    """The image files directly in `folder`, in natural order (0002.jpg before 0010.jpg); error if none."""
    if not folder.is_dir():
        raise DataError(f"{folder}: missing image folder")
    images = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
                    key=_natural_key)
    if not images:
        raise DataError(f"{folder}: no image files ({', '.join(sorted(IMAGE_SUFFIXES))}) in this folder")
    return tuple(images)


def has_images(folder: Path) -> bool:
    """True if `folder` is a folder with at least one image file directly in it."""
    return folder.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in folder.iterdir())


def image_size(images: Sequence[Path]) -> tuple[int, int]:
    """(width, height) of the first image (remembered across runs while the file is unchanged)."""
    def compute() -> list[int]:
        first = read_image(images[0])
        return [first.shape[1], first.shape[0]]

    width, height = facts.fact("image_size", images[0], compute)
    return int(width), int(height)


# --- annotation text ----------------------------------------------------------------------------


def read_flags(path: Path, allowed: range, n_expected: int) -> list[int]:
    """Per-frame integer labels (one per line, or comma/space separated on one line), checked against
    `allowed` and the number of ground-truth rows."""
    values = []
    for line_no, fields in read_rows(path):
        for text in fields:
            value = parse_int(text, f"{path}:{line_no}", "label")
            if value not in allowed:
                raise DataError(f"{path}:{line_no}: label {value} not in {allowed.start}..{allowed.stop - 1}")
            values.append(value)
    if len(values) != n_expected:
        raise DataError(f"{path}: {len(values)} labels, expected one per ground-truth row ({n_expected})")
    return values


# --- boxes and frame counts ---------------------------------------------------------------------


def gt_frame(values: Sequence[float] | Box | None, width: int, height: int, where: str,
             visibility: Visibility = Visibility.VISIBLE) -> GroundTruthFrame:
    """Ground truth from an x, y, w, h box in 0-based native pixels (or None / all-NaN for no box).

    The box is clipped to the frame. No usable box (none, NaN, zero area, entirely outside the frame)
    makes a visible frame absent; an occluded frame stays occluded without a box.
    """
    if visibility is Visibility.ABSENT:
        return GroundTruthFrame.absent()
    box = None
    if isinstance(values, Box):
        values = (values.x, values.y, values.w, values.h)
    if values is not None:
        n_nan = sum(math.isnan(v) for v in values)
        if 0 < n_nan < len(values):
            raise DataError(f"{where}: box mixes numbers and NaN")
        if n_nan == 0:
            x, y, w, h = values
            if w < 0 or h < 0:
                raise DataError(f"{where}: negative box size (w={w:g}, h={h:g})")
            box = Box(x, y, w, h).clipped(width, height)
    if box is None:
        occluded = visibility is Visibility.OCCLUDED
        return GroundTruthFrame(None, Visibility.OCCLUDED) if occluded else GroundTruthFrame.absent()
    return GroundTruthFrame(box, visibility)


def check_row_count(gt_path: Path, n_rows: int, media: Path, n_frames: int) -> None:
    """One ground-truth row per frame: more rows than frames or fewer are both errors."""
    if n_rows > n_frames:
        raise DataError(f"{gt_path}: {n_rows} ground-truth rows but {media} has only {n_frames} frames "
                        "(ground truth longer than the video)")
    if n_rows < n_frames:
        raise DataError(f"{gt_path}: {n_rows} ground-truth rows but {media} has {n_frames} frames; "
                        "expected one row per frame (trim the frames to the annotated span)")
