"""Absence honesty: how often the policy shows no box while the object is not visible (pure function).

absence honesty = frames without a visible object whose result has no box / frames without a visible
object (NaN when there are none). Its companion, coverage (visible frames with IoU >= T_iou / visible
frames), is `coverage` in `benchmark.metrics`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

from flycamd.core import GroundTruthFrame, TrackResult

logger = logging.getLogger(__name__)


def absence_honesty(gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult]) -> float:
    """Fraction of the frames without a visible object whose result has no box (NaN if there are none)."""
    absent = [h for g, h in zip(gt, hyp, strict=True) if not g.has_object]
    if not absent:
        return math.nan
    return sum(1 for h in absent if not h.has_hypothesis) / len(absent)
