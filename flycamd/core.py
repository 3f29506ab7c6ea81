"""Core data types shared by the daemon, the benchmark and the annotation tool.

One `Box` (pixels, x/y/w/h, float) is used everywhere; other box conventions (corners, relative 0..1,
OpenCV integer tuples) are converted at the edges with the constructors and methods here.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Box:
    """An axis-aligned box in pixels: top-left corner (x, y), width w and height h."""

    x: float
    y: float
    w: float
    h: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "w", "h"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"Box.{name} must be a finite number, got {value!r}")
        if self.w < 0 or self.h < 0:
            raise ValueError(f"Box size must be >= 0, got w={self.w}, h={self.h}")
        # Normalise to plain floats so equality and hashing do not depend on numpy scalar types.
        for name in ("x", "y", "w", "h"):
            object.__setattr__(self, name, float(getattr(self, name)))

    # --- constructors ---------------------------------------------------------------------------
    @classmethod
    def from_corners(cls, x1: float, y1: float, x2: float, y2: float) -> Box:
        """Box from top-left (x1, y1) and bottom-right (x2, y2) corners."""
        return cls(x1, y1, x2 - x1, y2 - y1)

    @classmethod
    def from_centre(cls, cx: float, cy: float, w: float, h: float) -> Box:
        """Box of size w x h centred on (cx, cy)."""
        return cls(cx - w / 2.0, cy - h / 2.0, w, h)

    @classmethod
    def from_relative(cls, rx: float, ry: float, rw: float, rh: float, width: int, height: int) -> Box:
        """Box from coordinates relative to the frame size (0..1)."""
        return cls(rx * width, ry * height, rw * width, rh * height)

    # --- conversions ----------------------------------------------------------------------------
    def corners(self) -> tuple[float, float, float, float]:
        """(x1, y1, x2, y2)."""
        return self.x, self.y, self.x + self.w, self.y + self.h

    def centre(self) -> tuple[float, float]:
        """(cx, cy)."""
        return self.x + self.w / 2.0, self.y + self.h / 2.0

    def to_relative(self, width: int, height: int) -> tuple[float, float, float, float]:
        """(x, y, w, h) relative to a frame of width x height."""
        return self.x / width, self.y / height, self.w / width, self.h / height

    def to_cv(self) -> tuple[int, int, int, int]:
        """Integer (x, y, w, h) as OpenCV trackers take it; at least 1x1."""
        return (
            int(round(self.x)),
            int(round(self.y)),
            max(1, int(round(self.w))),
            max(1, int(round(self.h))),
        )

    @property
    def area(self) -> float:
        """w * h."""
        return self.w * self.h

    # --- geometry -------------------------------------------------------------------------------
    def scaled(self, sx: float, sy: float | None = None) -> Box:
        """Box with all coordinates multiplied (x and w by sx, y and h by sy)."""
        sy = sx if sy is None else sy
        return Box(self.x * sx, self.y * sy, self.w * sx, self.h * sy)

    def rescaled(self, from_size: tuple[int, int], to_size: tuple[int, int]) -> Box:
        """Box in a frame of `from_size` (width, height) mapped to a frame of `to_size`."""
        return self.scaled(to_size[0] / from_size[0], to_size[1] / from_size[1])

    def clipped(self, width: int, height: int) -> Box | None:
        """The part of the box inside a width x height frame, or None if nothing is inside."""
        x1, y1, x2, y2 = self.corners()
        x1, y1 = max(0.0, x1), max(0.0, y1)
        x2, y2 = min(float(width), x2), min(float(height), y2)
        if x2 <= x1 or y2 <= y1:
            return None
        return Box.from_corners(x1, y1, x2, y2)

    def intersection(self, other: Box) -> float:
        """Area of overlap with another box."""
        ax1, ay1, ax2, ay2 = self.corners()
        bx1, by1, bx2, by2 = other.corners()
        iw = min(ax2, bx2) - max(ax1, bx1)
        ih = min(ay2, by2) - max(ay1, by1)
        return iw * ih if iw > 0 and ih > 0 else 0.0

    def iou(self, other: Box) -> float:
        """Intersection over union; 0 when both are empty."""
        inter = self.intersection(other)
        union = self.area + other.area - inter
        return inter / union if union > 0 else 0.0

    def centre_distance(self, other: Box) -> float:
        """Euclidean distance between the two centres, in pixels."""
        (ax, ay), (bx, by) = self.centre(), other.centre()
        return math.hypot(ax - bx, ay - by)


class Visibility(enum.StrEnum):
    """Ground-truth visibility of the target in one frame."""

    VISIBLE = "visible"
    OCCLUDED = "occluded"
    ABSENT = "absent"


@dataclass(frozen=True, slots=True)
class GroundTruthFrame:
    """Ground truth for one frame: a box (or None) and a visibility state.

    Occluded and absent frames count as "no object" for the metrics.
    """

    box: Box | None
    visibility: Visibility = Visibility.VISIBLE

    def __post_init__(self) -> None:
        if self.visibility is Visibility.VISIBLE and (self.box is None or self.box.area <= 0):
            raise ValueError("a visible ground-truth frame needs a box of positive area")

    @property
    def has_object(self) -> bool:
        """True iff the object is visible (and so must be tracked) in this frame."""
        return self.visibility is Visibility.VISIBLE

    @classmethod
    def absent(cls) -> GroundTruthFrame:
        """A frame without the object."""
        return cls(None, Visibility.ABSENT)


@dataclass(frozen=True, slots=True)
class TrackResult:
    """One tracker update: box (or None), the tracker's own success flag, optional score, time taken."""

    box: Box | None
    ok: bool
    confidence: float | None = None
    seconds: float = 0.0

    @property
    def has_hypothesis(self) -> bool:
        """True iff the tracker reported success with a box of positive area."""
        return self.ok and self.box is not None and self.box.area > 0

    @classmethod
    def failure(cls, seconds: float = 0.0, confidence: float | None = None) -> TrackResult:
        """A result with no box and ok=False."""
        return cls(None, False, confidence, seconds)


@dataclass(frozen=True, slots=True)
class Detection:
    """One detector output: a box in pixels of the frame it was computed on, class and score."""

    box: Box
    class_id: int
    confidence: float
    class_name: str = ""


class TrackState(enum.StrEnum):
    """State of the daemon's tracker process."""

    SEARCHING = "searching"
    TRACKING = "tracking"
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class TrackRecord:
    """One record of the daemon's per-frame track stream (the input of the controller)."""

    frame_index: int  # 1-based index of the frame in the source
    capture_ts: float  # time.monotonic() at capture
    box: Box | None
    ok: bool
    confidence: float | None
    state: TrackState
    latency_s: float  # from capture to the end of the tracker update
    width: int  # size of the frame the box refers to
    height: int
    event: str = ""  # what the policy did on this frame (`init:select`, `verify:absent`, ...; "": nothing)
