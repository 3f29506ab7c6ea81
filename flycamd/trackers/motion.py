"""Motion-compensated search: a wrapper that lets any tracker follow a target faster than its search
window.

A Siamese tracker (NanoTrack, VitTrack) looks for the target in a window around its last box and
penalises distance from the window's centre (a cosine window); a correlation filter (CSRT, KCF) has a
window too. A target that moves a large part of its own size between two updates (a wakeboarder
crossing the frame, or any fast target once the tracker drops frames on a slow computer) lands at the
window's edge, where the penalty lets the background win.

`SearchShift` predicts the target's motion per update from the tracker's own boxes (an exponentially
smoothed velocity, capped at `cap` box sides per update) and, while the prediction is at least
`threshold` times the box's longer side, hands the tracker the frame translated by the accumulated
prediction: the target then appears near where the tracker last saw it, at the window's centre. The
tracker's boxes are translated back, so callers see frame coordinates only. Until the first shift the
frame passes unchanged, so a target that never moves that fast is tracked exactly as without the
wrapper; after it the accumulated offset stays (it grows no more while the target is slow) until the
next `init`, which starts the target at rest. The translation is by whole pixels (exact; the frame's
edge is replicated).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from flycamd.core import Box, TrackResult

SMOOTHING = 0.5  # weight of the newest displacement in the velocity estimate
CAP = 1.0  # the prediction is at most this many box sides per update


class SearchShift:
    """`init` / `update` of the wrapped tracker, on frames translated by the target's predicted motion."""

    def __init__(self, inner: Any, threshold: float, smoothing: float = SMOOTHING, cap: float = CAP) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", type(inner).__name__)
        self.threshold, self.smoothing, self.cap = threshold, smoothing, cap
        self.offset = (0, 0)  # the tracker sees frame pixel (x, y) at (x - ox, y - oy)
        self.velocity = (0.0, 0.0)  # px per update, frame coordinates
        self._centre: tuple[float, float] | None = None
        self._side = 0.0

    def init(self, frame: np.ndarray, box: Box) -> None:
        """Initialise the wrapped tracker on the frame as it is; the target starts at rest."""
        self.inner.init(frame, box)
        self.offset, self.velocity = (0, 0), (0.0, 0.0)
        self._centre, self._side = box.centre(), max(box.w, box.h)

    def prediction(self) -> tuple[int, int]:
        """The whole-pixel shift for the next update: the capped velocity when fast enough, else none."""
        vx, vy = self.velocity
        speed = math.hypot(vx, vy)
        if self._side <= 0 or speed < self.threshold * self._side:
            return 0, 0
        scale = min(1.0, self.cap * self._side / speed)
        return int(round(vx * scale)), int(round(vy * scale))

    def update(self, frame: np.ndarray) -> TrackResult:
        """One update of the wrapped tracker on the frame shifted by the prediction; boxes in frame pixels."""
        start = time.perf_counter()
        dx, dy = self.prediction()
        ox, oy = self.offset[0] + dx, self.offset[1] + dy
        self.offset = (ox, oy)
        view = frame if (ox, oy) == (0, 0) else translated(frame, ox, oy)
        shift_s = time.perf_counter() - start
        result = self.inner.update(view)
        box = result.box
        if box is not None:
            box = Box(box.x + ox, box.y + oy, box.w, box.h)
            centre = box.centre()
            if self._centre is not None:
                a = self.smoothing
                self.velocity = ((1 - a) * self.velocity[0] + a * (centre[0] - self._centre[0]),
                                 (1 - a) * self.velocity[1] + a * (centre[1] - self._centre[1]))
            self._centre, self._side = centre, max(box.w, box.h)
        return TrackResult(box, result.ok, result.confidence, result.seconds + shift_s)


def translated(frame: np.ndarray, ox: int, oy: int) -> np.ndarray:
    """The frame whose pixel (u, v) is `frame`'s (u + ox, v + oy); beyond the edge, the edge repeated."""
    import cv2

    height, width = frame.shape[:2]
    m = np.float32([[1, 0, -ox], [0, 1, -oy]])
    return cv2.warpAffine(frame, m, (width, height), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
