"""The OpenCV trackers, wrapped in the flycamd tracker protocol.

A new OpenCV object is built on every `init`: OpenCV tracker objects cannot be safely re-initialised
(some keep their model after `init`), so reuse must never be possible.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from flycamd.core import Box, TrackResult
from flycamd.errors import FlycamError
from flycamd.trackers import TrackerSpec, register, seed_random_state

NANO_BACKBONE = "nanotrack_v2/nanotrack_backbone_sim.onnx"
NANO_HEAD = "nanotrack_v2/nanotrack_head_sim.onnx"
VIT_NET = "vittrack/vitTracker.onnx"
DASIAM_MODEL = "dasiamrpn/dasiamrpn_model.onnx"
DASIAM_R1 = "dasiamrpn/dasiamrpn_kernel_r1.onnx"
DASIAM_CLS1 = "dasiamrpn/dasiamrpn_kernel_cls1.onnx"


class OpenCVTracker:
    """Adapter from an OpenCV tracker to `init(frame, box)` / `update(frame) -> TrackResult`.

    `make` builds a fresh OpenCV tracker object. When `score_threshold` is set and the tracker has a
    score, an update whose score is below it is reported as a failure.
    """

    def __init__(self, name: str, make: Callable[[], Any], has_score: bool = False,
                 score_threshold: float | None = None) -> None:
        self.name = name
        self._make = make
        self._has_score = has_score
        self._score_threshold = score_threshold
        self._cv: Any = None

    def init(self, frame: np.ndarray, box: Box) -> None:
        """Build a new OpenCV tracker, from a fixed random state, and initialise it on `box`."""
        seed_random_state()  # before the object is built: MIL copies theRNG() in its constructor
        self._cv = self._make()
        result = self._cv.init(frame, box.to_cv())
        if result is False:  # legacy trackers return a flag; the new API returns None
            raise FlycamError(f"tracker {self.name}: init failed on box {box}")

    def update(self, frame: np.ndarray) -> TrackResult:
        """One tracking step; time spent in OpenCV is reported in `seconds`."""
        if self._cv is None:
            raise RuntimeError(f"tracker {self.name}: update() before init()")
        start = time.perf_counter()
        ok, raw = self._cv.update(frame)
        score = float(self._cv.getTrackingScore()) if self._has_score else None
        seconds = time.perf_counter() - start
        ok = bool(ok)
        box = None
        x, y, w, h = (float(v) for v in raw)
        if all(math.isfinite(v) for v in (x, y, w, h)) and w > 0 and h > 0:
            box = Box(x, y, w, h)
        if ok and score is not None and self._score_threshold is not None and score < self._score_threshold:
            ok = False
        return TrackResult(box, ok and box is not None, score, seconds)


def _with_params(params_cls: Callable[[], Any], create: Callable[[Any], Any], name: str,
                 overrides: dict[str, Any]) -> Callable[[], Any]:
    """A maker that applies `overrides` to a fresh Params object; unknown names are errors."""
    template = params_cls()
    for key in overrides:
        if not hasattr(template, key):
            known = ", ".join(a for a in dir(template) if not a.startswith("_"))
            raise FlycamError(f"tracker {name}: unknown parameter {key!r}; known: {known}")

    def make() -> Any:
        params = params_cls()
        for key, value in overrides.items():
            setattr(params, key, value)
        return create(params)

    return make


def _no_params(name: str, create: Callable[[], Any], overrides: dict[str, Any]) -> Callable[[], Any]:
    if overrides:
        raise FlycamError(f"tracker {name}: takes no parameters, got {', '.join(overrides)}")
    return create


def _model(relpath: str) -> str:
    from flycamd.models import find_model_file

    return str(find_model_file(relpath))


def make_csrt(**params: Any) -> OpenCVTracker:
    """CSRT (discriminative correlation filter with channel and spatial reliability)."""
    import cv2  # when a tracker is built, not when the registry is listed

    return OpenCVTracker("csrt", _with_params(cv2.TrackerCSRT_Params, cv2.TrackerCSRT.create, "csrt", params))


def make_kcf(**params: Any) -> OpenCVTracker:
    """KCF (kernelized correlation filters)."""
    import cv2  # when a tracker is built, not when the registry is listed

    return OpenCVTracker("kcf", _with_params(cv2.TrackerKCF_Params, cv2.TrackerKCF.create, "kcf", params))


def make_mil(**params: Any) -> OpenCVTracker:
    """MIL (multiple instance learning)."""
    import cv2  # when a tracker is built, not when the registry is listed

    return OpenCVTracker("mil", _with_params(cv2.TrackerMIL_Params, cv2.TrackerMIL.create, "mil", params))


def make_boosting(**params: Any) -> OpenCVTracker:
    """Legacy online boosting tracker."""
    import cv2  # when a tracker is built, not when the registry is listed

    return OpenCVTracker("boosting", _no_params("boosting", cv2.legacy.TrackerBoosting.create, params))


def make_medianflow(**params: Any) -> OpenCVTracker:
    """Legacy Median Flow tracker."""
    import cv2  # when a tracker is built, not when the registry is listed

    return OpenCVTracker("medianflow", _no_params("medianflow", cv2.legacy.TrackerMedianFlow.create, params))


def make_tld(**params: Any) -> OpenCVTracker:
    """Legacy TLD (tracking, learning, detection) tracker."""
    import cv2  # when a tracker is built, not when the registry is listed

    return OpenCVTracker("tld", _no_params("tld", cv2.legacy.TrackerTLD.create, params))


def make_mosse(**params: Any) -> OpenCVTracker:
    """Legacy MOSSE correlation filter."""
    import cv2  # when a tracker is built, not when the registry is listed

    return OpenCVTracker("mosse", _no_params("mosse", cv2.legacy.TrackerMOSSE.create, params))


def make_nano(score_threshold: float | None = None, **params: Any) -> OpenCVTracker:
    """NanoTrack V2 (Siamese, ONNX); reports a score."""
    import cv2  # when a tracker is built, not when the registry is listed

    params = {"backbone": _model(NANO_BACKBONE), "neckhead": _model(NANO_HEAD), **params}
    make = _with_params(cv2.TrackerNano_Params, cv2.TrackerNano.create, "nano", params)
    return OpenCVTracker("nano", make, has_score=True, score_threshold=score_threshold)


def make_vit(score_threshold: float | None = None, **params: Any) -> OpenCVTracker:
    """VitTrack (transformer, ONNX); reports a score."""
    import cv2  # when a tracker is built, not when the registry is listed

    params = {"net": _model(VIT_NET), **params}
    make = _with_params(cv2.TrackerVit_Params, cv2.TrackerVit.create, "vit", params)
    return OpenCVTracker("vit", make, has_score=True, score_threshold=score_threshold)


def make_dasiamrpn(score_threshold: float | None = None, **params: Any) -> OpenCVTracker:
    """DaSiamRPN (Siamese region proposal, ONNX); reports a score."""
    import cv2  # when a tracker is built, not when the registry is listed

    params = {"model": _model(DASIAM_MODEL), "kernel_r1": _model(DASIAM_R1),
              "kernel_cls1": _model(DASIAM_CLS1), **params}
    make = _with_params(cv2.TrackerDaSiamRPN_Params, cv2.TrackerDaSiamRPN.create, "dasiamrpn", params)
    return OpenCVTracker("dasiamrpn", make, has_score=True, score_threshold=score_threshold)


for _spec in (
    TrackerSpec("csrt", make_csrt, "OpenCV CSRT"),
    TrackerSpec("kcf", make_kcf, "OpenCV KCF"),
    TrackerSpec("mil", make_mil, "OpenCV MIL"),
    TrackerSpec("boosting", make_boosting, "OpenCV legacy Boosting"),
    TrackerSpec("medianflow", make_medianflow, "OpenCV legacy MedianFlow"),
    TrackerSpec("tld", make_tld, "OpenCV legacy TLD"),
    TrackerSpec("mosse", make_mosse, "OpenCV legacy MOSSE"),
    TrackerSpec("nano", make_nano, "OpenCV NanoTrack V2 (ONNX)", True, (NANO_BACKBONE, NANO_HEAD)),
    TrackerSpec("vit", make_vit, "OpenCV VitTrack (ONNX)", True, (VIT_NET,)),
    TrackerSpec("dasiamrpn", make_dasiamrpn, "OpenCV DaSiamRPN (ONNX)", True,
                (DASIAM_MODEL, DASIAM_R1, DASIAM_CLS1)),
):
    register(_spec)
