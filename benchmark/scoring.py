"""Scoring a trajectory against ground truth, and trajectories to and from their stored rows."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from benchmark import metrics
from benchmark.replay import Trajectory
from flycamd.core import Box, GroundTruthFrame, TrackResult

logger = logging.getLogger(__name__)


def _fmt_number(value: float | None) -> float | None:
    return None if value is None else float(value)


def trajectory_rows(trajectory: Trajectory, width: int, height: int) -> list[list[Any]]:
    """Rows frame,x,y,w,h,ok,confidence,seconds,width,height for every frame (None = empty cell).

    Unscored frames have an empty `ok`; an initialisation frame carries the box the tracker was given.
    Pipeline trajectories add `state` and `event`.
    """
    rows = []
    for i, result in enumerate(trajectory.results):
        box = result.box if result is not None else trajectory.init_boxes.get(i)
        xywh = [box.x, box.y, box.w, box.h] if box is not None else [None] * 4
        if result is None:
            row = [i + 1, *xywh, None, None, None, width, height]
        else:
            row = [i + 1, *xywh, int(result.ok), _fmt_number(result.confidence), result.seconds, width,
                   height]
        if trajectory.states is not None and trajectory.events is not None:
            row += [trajectory.states[i], trajectory.events[i]]
        rows.append(row)
    return rows


def score(trajectory: Trajectory, ground_truth: Sequence[GroundTruthFrame], size: tuple[int, int],
          native: tuple[int, int], t_iou: float, t_dist: float) -> tuple[dict[str, float], dict[str, Any]]:
    """(metrics, curves) of a trajectory against ground truth already in pixels of `size`."""
    values, curves, _ = score_with_long_term(trajectory, ground_truth, size, native, t_iou, t_dist)
    return values, curves


def score_with_long_term(trajectory: Trajectory, ground_truth: Sequence[GroundTruthFrame],
                         size: tuple[int, int], native: tuple[int, int], t_iou: float, t_dist: float,
                         ) -> tuple[dict[str, float], dict[str, Any], metrics.LongTermData]:
    """`score`, and the run's long-term data for the summaries, from one pass over the frames."""
    gt, hyp = trajectory.scored(ground_truth)
    with metrics.reuse_frames():
        values = metrics.evaluate(gt, hyp, width=size[0], height=size[1], native_width=native[0],
                                  native_height=native[1], t_iou=t_iou, t_dist=t_dist)
        sx, sy = native[0] / size[0], native[1] / size[1]
        success = metrics.success_curve(gt, hyp)
        precision = metrics.precision_curve(gt, hyp, scale=(sx, sy))
        long_term = metrics.long_term_data(gt, hyp)
    curves = {name: [np.asarray(x).tolist(), np.asarray(y).tolist()]
              for name, (x, y) in (("success", success), ("precision", precision))}
    return values, curves, long_term


def frame_classes(trajectory: Trajectory, ground_truth: Sequence[GroundTruthFrame], size: tuple[int, int],
                  t_dist: float) -> list[str]:
    """Per frame of the clip: 'TP', 'FPd', 'FN', 'FPa', 'TN', or 'init' / '' for unscored frames."""
    gt, hyp = trajectory.scored(ground_truth)
    labels = metrics.classify_frames(gt, hyp, width=size[0], height=size[1], t_dist=t_dist)
    out = ["init" if i in trajectory.init_boxes else "" for i in range(trajectory.n_frames)]
    for i, label in zip(trajectory.scored_indices(), labels, strict=True):
        out[i] = label
    return out


def trajectory_from_rows(rows: Sequence[Sequence[Any]]) -> Trajectory:
    """Rebuild a Trajectory from trajectory rows (as stored in a record)."""
    results: list[TrackResult | None] = []
    init_boxes = {}
    extra = [list(row[10:12]) for row in rows if len(row) >= 12]
    for i, (_, x, y, w, h, ok, conf, seconds, _, _, *_) in enumerate(rows):
        box = None if x is None else Box(x, y, w, h)
        if ok is None:
            results.append(None)
            if box is not None:
                init_boxes[i] = box
        else:
            results.append(TrackResult(box, bool(ok), conf, seconds))
    if rows and len(extra) == len(rows):
        return Trajectory(results, init_boxes, states=[e[0] for e in extra], events=[e[1] for e in extra])
    return Trajectory(results, init_boxes)


def score_record(record: dict[str, Any], ground_truth: Sequence[GroundTruthFrame], t_iou: float,
                 t_dist: float) -> dict[str, Any]:
    """A cached run record with its metrics and curves, computed afresh at these thresholds.

    `ground_truth` is the clip's, in native pixels; it is scaled to the run's evaluated size here.
    """
    return score_run(record, ground_truth, t_iou, t_dist)[0]


def score_run(record: dict[str, Any], ground_truth: Sequence[GroundTruthFrame], t_iou: float,
              t_dist: float) -> tuple[dict[str, Any], metrics.LongTermData]:
    """`score_record`, and the run's long-term data (what the summaries need besides the metrics)."""
    size = (int(record["res"]), int(record["height"]))
    native = (int(record["native_width"]), int(record["native_height"]))
    if native == size:
        gt = list(ground_truth)
    else:
        gt = [g if g.box is None else GroundTruthFrame(g.box.rescaled(native, size), g.visibility)
              for g in ground_truth]
    trajectory = trajectory_from_rows(record["trajectory"])
    values, curves, long_term = score_with_long_term(trajectory, gt, size, native, t_iou, t_dist)
    return {**record, "t_iou": t_iou, "t_dist": t_dist, "metrics": values, "curves": curves}, long_term
