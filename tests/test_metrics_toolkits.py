"""Parity of AUC, P20 and LT Pr/Re/F with the GOT-10k and VOT toolkits' conventions, on fixed trajectories.

The reference functions below re-implement, line for line, the published code of
- the GOT-10k toolkit (got10k/utils/metrics.py `rect_iou`, `center_error`; got10k/experiments/otb.py
  `_calc_curves`: 21 IoU thresholds with IoU > tau, centre errors <= 0..50 px, score = curve[20]), and
- the VOT toolkit (vot/analysis/longterm.py `determine_thresholds`, `compute_tpr_curves`, and the
  PrecisionRecallCurve / FScoreCurve / PrecisionRecall aggregation: Pr and Re averaged over sequences at
  each threshold, F from the averages, its maximum),
with nothing from benchmark.metrics. The trajectories are chosen where the conventions coincide (a
hypothesis on every scored frame; OTB sequences without absent frames; whole-pixel boxes for VOT,
which rasterises regions); docs/metrics.md lists where they differ (the initialisation frame, absent
frames, frames without a box, rasterised overlap).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmark.metrics import evaluate, long_term_aggregate, long_term_data, vot_thresholds
from flycamd.core import Box, GroundTruthFrame, TrackResult

W, H = 640, 360


# --- GOT-10k toolkit (OTB experiment) --------------------------------------------------------------


def _got10k_rect_iou(rects1: np.ndarray, rects2: np.ndarray) -> np.ndarray:
    x1 = np.maximum(rects1[..., 0], rects2[..., 0])
    y1 = np.maximum(rects1[..., 1], rects2[..., 1])
    x2 = np.minimum(rects1[..., 0] + rects1[..., 2], rects2[..., 0] + rects2[..., 2])
    y2 = np.minimum(rects1[..., 1] + rects1[..., 3], rects2[..., 1] + rects2[..., 3])
    inter = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)
    union = np.prod(rects1[..., 2:], axis=-1) + np.prod(rects2[..., 2:], axis=-1) - inter
    return np.clip(inter / (union + np.finfo(float).eps), 0.0, 1.0)


def _got10k_center_error(rects1: np.ndarray, rects2: np.ndarray) -> np.ndarray:
    c1 = rects1[..., :2] + (rects1[..., 2:] - 1) / 2
    c2 = rects2[..., :2] + (rects2[..., 2:] - 1) / 2
    return np.sqrt(np.sum(np.power(c1 - c2, 2), axis=-1))


def _got10k_scores(boxes: np.ndarray, anno: np.ndarray) -> tuple[float, float]:
    """(success_score, precision_score) of one sequence, as got10k's ExperimentOTB.report."""
    ious = _got10k_rect_iou(boxes, anno)[:, None]
    errors = _got10k_center_error(boxes, anno)[:, None]
    succ_curve = np.mean(np.greater(ious, np.linspace(0, 1, 21)[None, :]), axis=0)
    prec_curve = np.mean(np.less_equal(errors, np.arange(0, 51)[None, :]), axis=0)
    return float(np.mean(succ_curve)), float(prec_curve[20])


# --- VOT toolkit (long-term) -----------------------------------------------------------------------


def _vot_overlap(a: Box, b: Box, bounds: tuple[int, int] = (W, H)) -> float:
    """vot.region.raster's overlap of two rectangles: both rounded and rasterised to whole pixels
    (x .. x + w - 1), bounded to the image, pixel intersection / pixel union (computed by counting)."""
    def pixels(r: Box) -> tuple[int, int, int, int]:
        x, y, w, h = (round(v) for v in (r.x, r.y, r.w, r.h))
        return x, y, x + w - 1, y + h - 1

    a1, b1 = pixels(a), pixels(b)
    union = (min(a1[0], b1[0]), min(a1[1], b1[1]), max(a1[2], b1[2]), max(a1[3], b1[3]))
    rb = (max(0, union[0]), max(0, union[1]), min(bounds[0] - 1, union[2]), min(bounds[1] - 1, union[3]))
    if rb[0] >= rb[2] or rb[1] >= rb[3]:
        return 0.0

    def area(r: tuple[int, int, int, int]) -> int:
        x0, y0, x1, y1 = max(r[0], rb[0]), max(r[1], rb[1]), min(r[2], rb[2]), min(r[3], rb[3])
        return max(0, x1 - x0 + 1) * max(0, y1 - y0 + 1)

    inter = area((max(a1[0], b1[0]), max(a1[1], b1[1]), min(a1[2], b1[2]), min(a1[3], b1[3])))
    union_px = area(a1) + area(b1) - inter
    return inter / union_px if union_px > 0 else 0.0


def _vot_determine_thresholds(scores: list[float], resolution: int) -> list[float]:
    scores = sorted([s for s in scores if not math.isnan(s)], reverse=True)
    if len(scores) > resolution - 2:
        delta = math.floor(len(scores) / (resolution - 2))
        idxs = np.round(np.linspace(delta, len(scores) - delta, num=resolution - 2)).astype(int)
        thresholds = [scores[idx] for idx in idxs]
    else:
        thresholds = scores
    return [math.inf, *thresholds, -math.inf]


def _vot_tpr_curves(overlaps: np.ndarray, confidence: np.ndarray, n_visible: int,
                    thresholds: list[float]) -> tuple[list[float], list[float]]:
    precision, recall = [0.0] * len(thresholds), [0.0] * len(thresholds)
    for i, threshold in enumerate(thresholds):
        subset = confidence >= threshold
        if np.sum(subset) == 0:
            precision[i], recall[i] = 1, 0
        else:
            precision[i] = np.mean(overlaps[subset])
            recall[i] = np.sum(overlaps[subset]) / n_visible
    return precision, recall


def _vot_precision_recall(sequences: list[tuple[np.ndarray, np.ndarray, int]],
                          resolution: int = 100) -> tuple[float, float, float]:
    """(Pr, Re, F) of one tracker over sequences of (overlaps, confidences, n_visible)."""
    thresholds = _vot_determine_thresholds([c for _, conf, _ in sequences for c in conf], resolution)
    curve = None
    for overlaps, conf, n_visible in sequences:
        pr, re = _vot_tpr_curves(overlaps, conf, n_visible, thresholds)
        partial = list(zip(pr, re, strict=True))
        curve = partial if curve is None else [(a + c, b + d) for (a, b), (c, d) in zip(curve, partial,
                                                                                       strict=True)]
    curve = [(re / len(sequences), pr / len(sequences)) for pr, re in curve]  # the toolkit's (re, pr)
    # The toolkit divides 0 / 0 where Pr = Re = 0 (a NaN that Python's max() may or may not pick); 0 here.
    f_curve = [(2 * pr_ * re_) / (pr_ + re_) if pr_ + re_ > 0 else 0.0 for pr_, re_ in curve]
    best = f_curve.index(max(f_curve))
    return curve[best][1], curve[best][0], max(f_curve)


# --- fixed trajectories ----------------------------------------------------------------------------


def _sequence(seed: int, n: int, absent_every: int = 0, wrong_every: int = 0, decimals: int | None = 2):
    """Ground truth and a trajectory with a box on every frame (rounded so the values are fixed; whole
    pixels with decimals=None, where VOT's rasterised overlap equals the continuous IoU)."""
    rng = np.random.default_rng(seed)

    def r(v: float) -> float:
        return float(round(v)) if decimals is None else round(float(v), decimals)

    gt, hyp = [], []
    for i in range(n):
        x, y = r(rng.uniform(20, W - 120)), r(rng.uniform(20, H - 120))
        w, h = r(rng.uniform(20, 90)), r(rng.uniform(20, 90))
        absent = absent_every and i % absent_every == absent_every - 1
        gt.append(GroundTruthFrame.absent() if absent else GroundTruthFrame(Box(x, y, w, h)))
        jx, jy, jw, jh = (r(v) for v in rng.normal(0, 9, 4))
        if wrong_every and i % wrong_every == 0:
            jx += 150.0
        box = Box(x + jx, y + jy, max(5.0, w + jw), max(5.0, h + jh))
        hyp.append(TrackResult(box, True, round(float(rng.uniform(0.05, 0.99)), 4), 0.01))
    return gt, hyp


def _arrays(gt, hyp) -> tuple[np.ndarray, np.ndarray]:
    boxes = np.array([[r.box.x, r.box.y, r.box.w, r.box.h] for r in hyp], float)
    anno = np.array([[g.box.x, g.box.y, g.box.w, g.box.h] for g in gt], float)
    return boxes, anno


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_auc_and_p20_equal_got10k_otb(seed: int) -> None:
    gt, hyp = _sequence(seed, 150, wrong_every=7)
    got = evaluate(gt, hyp, width=W, height=H)
    succ, prec = _got10k_scores(*_arrays(gt, hyp))
    assert 0.1 < succ < 0.9 and 0.1 < prec < 0.95  # the trajectory is neither perfect nor lost
    assert got["auc"] == succ
    assert got["p20"] == prec


def _vot_inputs(gt, hyp) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-frame overlaps as VOT computes them (0 where the ground truth is empty), confidences, n_visible."""
    overlaps = np.array([_vot_overlap(r.box, g.box) if g.has_object else 0.0
                         for g, r in zip(gt, hyp, strict=True)])
    conf = np.array([r.confidence for r in hyp], float)
    return overlaps, conf, sum(g.has_object for g in gt)


@pytest.mark.parametrize("seed", [21, 22])
def test_long_term_of_one_run_equals_vot(seed: int) -> None:
    # 90 frames: fewer confidences than VOT's 98 quantile thresholds, so VOT tries every one, as we do.
    gt, hyp = _sequence(seed, 90, absent_every=6, wrong_every=5, decimals=None)
    got = evaluate(gt, hyp, width=W, height=H)
    pr, re, f = _vot_precision_recall([_vot_inputs(gt, hyp)])
    assert 0.2 < f < 0.9
    assert (got["lt_pr"], got["lt_re"], got["lt_f"]) == pytest.approx((pr, re, f), abs=1e-12)


def test_long_term_summary_equals_vot_over_sequences() -> None:
    sequences = [_sequence(31, 120, absent_every=5, wrong_every=4, decimals=None),
                 _sequence(32, 80, wrong_every=9, decimals=None),
                 _sequence(33, 200, absent_every=11, wrong_every=3, decimals=None)]
    got = long_term_aggregate([long_term_data(gt, hyp) for gt, hyp in sequences])
    want = _vot_precision_recall([_vot_inputs(gt, hyp) for gt, hyp in sequences])
    assert 0.2 < want[2] < 0.9
    assert got == pytest.approx(want, abs=1e-12)
    # and it is not the mean of the per-run maxima (what the summaries reported before)
    mean_of_maxima = np.mean([evaluate(gt, hyp, width=W, height=H)["lt_f"] for gt, hyp in sequences])
    assert mean_of_maxima != pytest.approx(got[2], abs=1e-9)


def test_vot_overlap_is_rasterised() -> None:
    # whole pixels: the continuous IoU; fractional boxes are rounded first, so they differ
    a, b = Box(10, 10, 20, 20), Box(15, 10, 20, 20)
    assert _vot_overlap(a, b) == a.iou(b) == 0.6
    assert _vot_overlap(Box(10.4, 10, 20, 20), b) != Box(10.4, 10, 20, 20).iou(b)


def test_vot_thresholds_match_the_toolkit() -> None:
    scores = [round(v, 3) for v in np.random.default_rng(5).uniform(0, 1, 437).tolist()]
    assert vot_thresholds(scores).tolist() == _vot_determine_thresholds(scores, 100)
    assert vot_thresholds([0.5, 0.2]).tolist() == [math.inf, 0.5, 0.2, -math.inf]
