"""The annotate workflow: detections -> target track -> flags -> gap filling -> Annotation."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from benchmark.datasets import Clip, detect_layout, open_clip
from benchmark.datasets.clip import VIDEO_SUFFIXES, has_images, image_size, list_images, probe_video
from flycamd.core import Box, Detection, GroundTruthFrame, Visibility
from flycamd.errors import DataError
from flycamd.trackers import Tracker

from . import flags as fl
from .appearance import detection_features, histogram
from .formats import AnnotatedFrame, Annotation, Source
from .gapfill import fill_gaps, frames_needed, verify_track
from .track import BoxStyle, Coaster, TrackParams, extract_track, matching_detection

logger = logging.getLogger(__name__)


def open_any(path: str | Path) -> Clip:
    """A clip by path: any layout `open_clip` knows, or a bare video file / image folder (no ground truth).

    A path in a known layout whose ground truth is malformed is an error (the reader's one line), not a
    clip without ground truth: `--init-from-gt` and `--compare` need it.
    """
    path = Path(path)
    if detect_layout(path) is not None:
        return open_clip(path)
    try:
        return open_clip(path)
    except DataError:
        if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
            info = probe_video(path)
            return Clip(name=path.stem, path=path, fmt="video", ground_truth=[GroundTruthFrame.absent()]
                        * info.n_frames, width=info.width, height=info.height, fps=info.fps, video=path)
        if path.is_dir() and has_images(path):
            images = list_images(path)
            width, height = image_size(images)
            return Clip(name=path.name, path=path, fmt="images", ground_truth=[GroundTruthFrame.absent()]
                        * len(images), width=width, height=height, fps=30.0, images=images)
        raise


def resize_frame(frame: np.ndarray, res_width: int | None) -> np.ndarray:
    """`frame` scaled to `res_width` pixels wide (kept as is when None or not smaller)."""
    if res_width is None or res_width >= frame.shape[1]:
        return frame
    height = max(1, round(frame.shape[0] * res_width / frame.shape[1]))
    return cv2.resize(frame, (res_width, height), interpolation=cv2.INTER_AREA)


@dataclass(frozen=True)
class AnnotateParams:
    """Everything after the detection pass."""

    track: TrackParams = field(default_factory=TrackParams)
    flags: fl.FlagParams = field(default_factory=fl.FlagParams)
    tracker: str = "csrt"
    max_gap_frames: int = 60
    agree_iou: float = 0.5
    verify: bool = True
    calibrate: bool = False
    appearance: bool = True
    coast: bool = True
    appearance_min_px: float = 16.0
    verify_tracker: str = "kcf"
    verify_iou: float = 0.3


def collect_frames(frames: Iterator[np.ndarray], wanted: set[int],
                   res_width: int | None) -> dict[int, np.ndarray]:
    """{0-based index: frame resized to res_width} for the wanted frames of a frame iterator."""
    out = {}
    last = max(wanted, default=-1)
    for t, frame in enumerate(frames):
        if t > last:
            break
        if t in wanted:
            out[t] = resize_frame(frame, res_width)
    return out


def make_coaster(images: Mapping[int, np.ndarray], make_tracker: Callable[[], Tracker],
                 scale: float) -> Coaster:
    """A `track.Coaster` running fresh trackers on `images` (0-based index -> frame scaled by `scale`)."""

    def coast(frame: int, box: Box) -> Callable[[int], Box | None] | None:
        if frame not in images:
            return None
        tracker = make_tracker()
        tracker.init(images[frame], box.scaled(scale))

        def step(t: int) -> Box | None:
            if t not in images:
                return None
            result = tracker.update(images[t])
            return result.box.scaled(1.0 / scale) if result.has_hypothesis else None

        return step

    return coast


def _features(frames: Iterator[np.ndarray], detections: Sequence[Sequence[Detection]], start: Box | None,
              init_frame: int, scale: float, res_width: int | None,
              target_class: int | None) -> tuple[list[list[np.ndarray | None]], np.ndarray | None]:
    """Colour histograms of the detections (and of the start box) from one pass over the frames."""
    init_feature = None

    def resized() -> Iterator[np.ndarray]:
        nonlocal init_feature
        for t, frame in enumerate(frames):
            small = resize_frame(frame, res_width)
            if start is not None and t == init_frame - 1:
                init_feature = histogram(small, start.scaled(scale))
            yield small

    features = detection_features(resized(), detections, scale, target_class)
    return features, init_feature


def build_annotation(clip_name: str, width: int, height: int, detections: Sequence[Sequence[Detection]],
                     params: AnnotateParams, frames: Callable[[], Iterator[np.ndarray]] | None,
                     make_tracker: Callable[[], Tracker] | None, init_box: Box | None = None,
                     init_frame: int = 1, res_width: int | None = None, label: str = "person",
                     make_verifier: Callable[[], Tracker] | None = None) -> Annotation:
    """Extract the target track from `detections` (pixels of width x height), flag it, fill its gaps.

    `frames` re-opens the clip's frames (for the gap filler and the check; None = neither);
    `make_tracker` makes the gap filler's trackers, `make_verifier` the check's (default: make_tracker).
    """
    style, start = BoxStyle(), init_box
    if init_box is not None and params.calibrate:
        det = matching_detection(detections[init_frame - 1], init_box, params.track.target_class)
        if det is not None:
            style, start = BoxStyle.learn(det.box, init_box), det.box
            logger.info("box style from the init box: %s", style)
    scale = 1.0 if res_width is None or res_width >= width else res_width / width
    features, init_feature = None, None
    # too few pixels for colour statistics on a tiny target (wakeboard7: 6x7 px): motion and size only
    big_enough = start is None or min(start.w, start.h) * scale >= params.appearance_min_px
    if frames is not None and params.appearance and big_enough:
        features, init_feature = _features(frames(), detections, start, init_frame, scale, res_width,
                                           params.track.target_class)
    points = extract_track(detections, params.track, start, init_frame, features, init_feature)
    if frames is not None and make_tracker is not None and params.coast:
        # second pass: a tracker carries the track through the gaps the first pass found
        need = frames_needed([pt.box for pt in points], params.max_gap_frames)
        images = collect_frames(frames(), need, res_width)
        points = extract_track(detections, params.track, start, init_frame, features, init_feature,
                               make_coaster(images, make_tracker, scale))
    boxes: list[Box | None] = [init_box if pt.is_start and init_box is not None
                               else style.apply(pt.box).clipped(width, height) if pt.box is not None else None
                               for pt in points]
    flags = fl.point_flags(points, params.flags)
    sources = [Source.HUMAN if pt.is_start and init_box is not None else Source.DETECTOR for pt in points]
    if frames is not None and make_tracker is not None and any(b is None for b in boxes):
        need = frames_needed(boxes, params.max_gap_frames)
        images = collect_frames(frames(), need, res_width)
        small = [b.scaled(scale) if b is not None else None for b in boxes]
        filled = fill_gaps(small, images, make_tracker, params.max_gap_frames, params.agree_iou)
        for t, res in filled.items():
            flags[t].discard(fl.GAP)
            flags[t].update(res.flags)
            if res.box is not None:
                boxes[t] = res.box.scaled(1.0 / scale).clipped(width, height)
                sources[t] = Source.TRACKER
            if boxes[t] is None:
                flags[t].add(fl.GAP)
    make_verifier = make_verifier or make_tracker
    if frames is not None and make_verifier is not None and params.verify:
        small = [b.scaled(scale) if b is not None else None for b in boxes]
        check = [s is not Source.HUMAN for s in sources]
        resized = (resize_frame(f, res_width) for f in frames())
        for t in verify_track(small, resized, make_verifier, check, params.verify_iou):
            flags[t].add(fl.VERIFY)
    for t, jf in enumerate(fl.jump_flags(boxes, params.flags)):
        flags[t].update(jf)
    out = []
    for box, source, f in zip(boxes, sources, flags, strict=True):
        if box is None or box.area <= 0:
            out.append(AnnotatedFrame.absent(source, f | {fl.GAP}))
        else:
            out.append(AnnotatedFrame(box, Visibility.VISIBLE, source, tuple(f)))
    return Annotation(clip_name, width, height, out, label=label)
