"""Metric engine: hand-computed cases on tiny sequences, degenerate cases, and a parity check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmark import metrics
from benchmark.metrics import (
    DEFINITIONS,
    METRIC_COLUMNS,
    absence_honesty,
    classify_frames,
    evaluate,
    precision_curve,
    success_curve,
)
from flycamd.core import Box, GroundTruthFrame, TrackResult, Visibility
from flycamd.errors import FlycamError

NAN = math.nan
W = H = 100  # evaluated frame size of the hand cases: relative d = pixel distance / 100

# The ground-truth box of most cases: 20 x 20 px, centre (20, 20), area 400.
G = Box(10, 10, 20, 20)
G5 = Box(15, 10, 20, 20)  # shifted 5 px right: overlap 15*20 = 300, union 500 -> IoU 0.6; d = 0.05
G15 = Box(25, 10, 20, 20)  # shifted 15 px: overlap 5*20 = 100, union 700 -> IoU 1/7; d = 0.15
G20 = Box(30, 10, 20, 20)  # shifted 20 px: edges touch -> IoU 0; d = 0.2


def vis(box: Box = G) -> GroundTruthFrame:
    return GroundTruthFrame(box)


def occ(box: Box = G) -> GroundTruthFrame:
    return GroundTruthFrame(box, Visibility.OCCLUDED)


def absent() -> GroundTruthFrame:
    return GroundTruthFrame.absent()


def hyp(box: Box = G, conf: float | None = None, s: float = 0.25) -> TrackResult:
    return TrackResult(box, True, conf, s)


def miss(s: float = 0.25, conf: float | None = None) -> TrackResult:
    return TrackResult.failure(seconds=s, confidence=conf)


def assert_metrics(got: dict[str, float], expected: dict[str, float]) -> None:
    """Every expected key matches (NaN must be NaN)."""
    for key, want in expected.items():
        value = got[key]
        if isinstance(want, float) and math.isnan(want):
            assert math.isnan(value), f"{key}: expected NaN, got {value}"
        else:
            assert value == pytest.approx(want, abs=1e-12), f"{key}: expected {want}, got {value}"


# --- definitions ----------------------------------------------------------------------------------


def test_definitions_cover_every_column_once() -> None:
    assert tuple(DEFINITIONS) == METRIC_COLUMNS
    for m in DEFINITIONS.values():
        assert m.direction in ("higher", "lower", "none")
        assert m.definition and "\n" not in m.definition
    assert DEFINITIONS["sota"].header == "SOTA ↑"
    assert DEFINITIONS["fpf"].header == "FPF ↓"
    assert DEFINITIONS["pt"].header == "PT"
    assert DEFINITIONS["lt_f"].header == "LT-F ↑"


def test_describe_is_plain_data() -> None:
    meta = metrics.describe(0.5, 0.2)
    assert meta["thresholds"] == {"t_iou": 0.5, "t_dist": 0.2}
    assert list(meta["metrics"]) == list(METRIC_COLUMNS)
    assert meta["metrics"]["fm"]["direction"] == "lower"


# --- the five frame classes -----------------------------------------------------------------------

FIVE_GT = [vis(), vis(), vis(), vis(), absent(), absent(), occ(), occ()]
FIVE_HYP = [hyp(G), hyp(G5), hyp(G20), miss(), hyp(G), miss(), miss(), hyp(G)]


def test_classify_all_five_classes() -> None:
    # f1 d=0 TP; f2 d=0.05 TP; f3 d=0.2 FPd; f4 FN; f5 absent+hyp FPa; f6 TN;
    # f7 occluded, no hyp: TN; f8 occluded with a perfect box: still FPa (occluded = no object).
    assert classify_frames(FIVE_GT, FIVE_HYP, width=W, height=H, t_dist=0.1) == [
        "TP", "TP", "FPd", "FN", "FPa", "TN", "TN", "FPa",
    ]  # fmt: skip


def test_classify_distance_boundary_and_relative_axes() -> None:
    # d == T_dist is FPd (TP needs d < T_dist). Width 100, height 50: a 5 px vertical shift is
    # d = 5/50 = 0.1 -> FPd, a 5 px horizontal one d = 5/100 = 0.05 -> TP.
    gt = [vis(), vis(), vis()]
    res = [hyp(Box(20, 10, 20, 20)), hyp(Box(10, 15, 20, 20)), hyp(Box(15, 10, 20, 20))]
    assert classify_frames(gt, res, width=100, height=50, t_dist=0.1) == ["FPd", "FPd", "TP"]
    assert classify_frames(gt, res, width=100, height=50, t_dist=0.1000001) == ["TP", "TP", "TP"]


def test_no_hypothesis_when_ok_false_or_box_empty() -> None:
    # ok=False with a box, and ok=True with a zero-area box, are both "no hypothesis" -> FN.
    gt = [vis(), vis(), vis()]
    res = [TrackResult(G, False), TrackResult(Box(10, 10, 0, 20), True), TrackResult(None, True)]
    assert classify_frames(gt, res, width=W, height=H, t_dist=0.1) == ["FN", "FN", "FN"]


def test_evaluate_five_class_sequence_by_hand() -> None:
    got = evaluate(FIVE_GT, FIVE_HYP, width=W, height=H)
    assert tuple(got) == METRIC_COLUMNS
    # Object frames f1..f4 with IoU [1, 0.6, 0, 0 (no hyp)], d [0, 0.05, 0.2, -].
    # Success: IoU > tau for tau = k/20: k=0..11 -> 2 frames (0.6 > 0.55), k=12..19 -> 1 (0.6 > 0.6 is false),
    # k=20 -> 0; sum of fractions = (12*2 + 8*1) / 4 = 8 -> AUC = 8/21.
    # Long-term: no confidences -> all 1 -> one threshold; hypotheses f1,f2,f3,f5,f8 with IoU 1,0.6,0,0,0:
    # Pr = 1.6/5 = 0.32, Re = 1.6/4 = 0.4, F = 2*0.32*0.4/0.72 = 0.256/0.72.
    assert_metrics(
        got,
        {
            "n_frames": 8, "n_objects": 4, "n_match": 3, "tp": 2, "fp": 3, "fn": 1, "tn": 2,
            "sotp": 0.25 / 3,  # (0 + 0.05 + 0.2) / 3
            "sota": 0.0,  # 1 - (1 + 3) / 4
            "recall": 0.5,  # 2 / 4
            "precision": 0.4,  # 2 / (2 + 3)
            "fpf": 0.375,  # 3 / 8
            "sodp": 1.6 / 3,  # (1 + 0.6 + 0) / 3
            "completeness": 2 / 3,  # f1, f2 have IoU >= 0.4
            "mt": 0.0, "pt": 1.0, "ml": 0.0,
            "fm": 1.0,  # (1 + 3) / 4
            "frag": 1,  # covered f2 -> uncovered f3 (f3 -> f4 was already uncovered)
            "fps": 4.0,  # 8 frames / (8 * 0.25 s)
            "tr": 0.75,  # 3 / 4
            "auc": 8 / 21,
            "p20": 0.75,  # centre errors 0, 5, 20, inf px -> three <= 20
            "np20": 0.25,  # errors / 20 px gt size: 0, 0.25, 1, inf -> one <= 0.2
            "lt_pr": 0.32, "lt_re": 0.4, "lt_f": 0.256 / 0.72,
        },
    )  # fmt: skip


def test_curves_by_hand() -> None:
    x, y = success_curve(FIVE_GT, FIVE_HYP)
    assert x.shape == (21,) and x[0] == 0.0 and x[1] == 0.05 and x[12] == 0.6 and x[-1] == 1.0
    expected = [0.5] * 12 + [0.25] * 8 + [0.0]  # see the AUC comment above
    np.testing.assert_array_equal(y, expected)
    x, y = precision_curve(FIVE_GT, FIVE_HYP)
    np.testing.assert_array_equal(x, np.arange(51))
    # errors 0, 5, 20, inf: <= t counts 1 for t 0..4, 2 for 5..19, 3 for 20..50 (of 4 object frames)
    np.testing.assert_array_equal(y, [0.25] * 5 + [0.5] * 15 + [0.75] * 31)
    _, y = precision_curve(FIVE_GT, FIVE_HYP, max_px=10, scale=2.0)  # errors 0, 10, 40, inf
    np.testing.assert_array_equal(y, [0.25] * 10 + [0.5])


# --- degenerate trackers and empty denominators ---------------------------------------------------


def test_tracker_that_never_reports_failure() -> None:
    # Hypothesis on every frame, also the two absent ones -> TP, TP, FPa, FPa.
    gt = [vis(), vis(), absent(), absent()]
    res = [hyp(G), hyp(G), hyp(G), hyp(G)]
    assert classify_frames(gt, res, width=W, height=H, t_dist=0.1) == ["TP", "TP", "FPa", "FPa"]
    assert_metrics(
        evaluate(gt, res, width=W, height=H),
        {
            "tp": 2, "fp": 2, "fn": 0, "tn": 0, "recall": 1.0, "precision": 0.5, "sota": 0.0, "fm": 1.0,
            "fpf": 0.5, "tr": 1.0, "completeness": 1.0, "mt": 1.0, "pt": 0.0, "ml": 0.0,
            "frag": 0,  # covered -> absent is not a fragmentation
            "auc": 20 / 21,  # IoU 1 > tau except tau = 1
            "lt_pr": 0.5,  # IoU 1, 1, 0, 0 over the 4 hypotheses
            "lt_re": 1.0, "lt_f": 2 * 0.5 / 1.5,
        },
    )  # fmt: skip


def test_tracker_that_always_fails() -> None:
    gt = [vis(), vis(), vis(), absent()]
    res = [miss(0.0)] * 4
    assert_metrics(
        evaluate(gt, res, width=W, height=H),
        {
            "n_match": 0, "tp": 0, "fp": 0, "fn": 3, "tn": 1,
            "recall": 0.0, "precision": NAN,  # TP + FP = 0
            "sotp": NAN, "sodp": NAN, "completeness": NAN, "mt": NAN, "pt": NAN, "ml": NAN,  # N_match = 0
            "sota": 0.0, "fm": 1.0, "fpf": 0.0, "tr": 0.0, "frag": 0,
            "fps": NAN,  # zero seconds spent in update
            "auc": 0.0, "p20": 0.0, "np20": 0.0,
            "lt_pr": NAN, "lt_re": 0.0, "lt_f": 0.0,  # no hypothesis: Pr undefined, Re = 0 -> F = 0
        },
    )  # fmt: skip


def test_no_object_frames() -> None:
    gt = [absent(), occ(), absent()]
    res = [hyp(G), miss(), miss()]
    got = evaluate(gt, res, width=W, height=H)
    assert_metrics(
        got,
        {
            "n_objects": 0, "fp": 1, "tn": 2, "fpf": 1 / 3,
            "precision": 0.0,  # 0 / (0 + 1)
            "sota": NAN, "recall": NAN, "fm": NAN, "tr": NAN, "auc": NAN, "p20": NAN, "np20": NAN,
            "sotp": NAN, "completeness": NAN, "mt": NAN,
            "lt_pr": 0.0,  # the one hypothesis is on a no-object frame (IoU 0)
            "lt_re": NAN, "lt_f": NAN,
        },
    )  # fmt: skip
    _, y = success_curve(gt, res)
    assert np.isnan(y).all() and y.shape == (21,)
    _, y = precision_curve(gt, res)
    assert np.isnan(y).all()


def test_no_object_and_no_hypothesis() -> None:
    got = evaluate([absent(), absent()], [miss(), miss()], width=W, height=H)
    assert_metrics(got, {"tn": 2, "fpf": 0.0, "precision": NAN, "lt_pr": NAN, "lt_re": NAN, "lt_f": NAN})


def test_empty_sequence_does_not_crash() -> None:
    got = evaluate([], [], width=W, height=H)
    assert got["n_frames"] == 0 and got["frag"] == 0
    for key in ("fpf", "fps", "sota", "precision", "auc", "lt_pr", "lt_re", "lt_f", "mt"):
        assert math.isnan(got[key]), key


# --- MT / PT / ML and Frag ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n_covered", "flags"),
    [
        (0, (0.0, 0.0, 1.0)),  # completeness 0
        (1, (0.0, 0.0, 1.0)),  # 0.2 -> ML (<= 0.2)
        (2, (0.0, 1.0, 0.0)),  # 0.4 -> PT
        (3, (0.0, 1.0, 0.0)),  # 0.6 -> PT
        (4, (1.0, 0.0, 0.0)),  # 0.8 -> MT (>= 0.8)
        (5, (1.0, 0.0, 0.0)),  # 1.0
    ],
)
def test_mt_pt_ml_boundaries(n_covered: int, flags: tuple[float, float, float]) -> None:
    # Five matched frames: n_covered with IoU 1, the rest with IoU 1/7 < 0.4.
    res = [hyp(G)] * n_covered + [hyp(G15)] * (5 - n_covered)
    got = evaluate([vis()] * 5, res, width=W, height=H)
    assert got["completeness"] == n_covered / 5
    assert (got["mt"], got["pt"], got["ml"]) == flags


def test_completeness_counts_iou_equal_to_threshold() -> None:
    # IoUs 1 and 0.6: with T_iou = 0.6 both count, with 0.61 only one.
    gt, res = [vis(), vis()], [hyp(G), hyp(G5)]
    assert evaluate(gt, res, width=W, height=H, t_iou=0.6)["completeness"] == 1.0
    assert evaluate(gt, res, width=W, height=H, t_iou=0.61)["completeness"] == 0.5


def test_frag_counts_covered_to_uncovered_while_visible() -> None:
    gt = [vis(), vis(), vis(), vis(), vis(), absent(), vis(), vis()]
    res = [hyp(G), hyp(G15), hyp(G), miss(), hyp(G), miss(), miss(), hyp(G)]
    # covered (IoU >= 0.4): 1 yes, 2 no (1/7), 3 yes, 4 no, 5 yes, 6 absent, 7 no, 8 yes.
    # 1->2 frag, 3->4 frag, 5->6 absent (no), 6->7 run broken (no) -> 2.
    assert evaluate(gt, res, width=W, height=H)["frag"] == 2
    # With T_iou = 0.1 the IoU-1/7 box covers: only 3->4 remains.
    assert evaluate(gt, res, width=W, height=H, t_iou=0.1)["frag"] == 1
    # Occluded frames break the run like absent ones: covered -> occluded -> uncovered is no frag.
    gt2, res2 = [vis(), occ(), vis()], [hyp(G), hyp(G), miss()]
    assert evaluate(gt2, res2, width=W, height=H)["frag"] == 0


# --- P20 at native resolution and NP20 ------------------------------------------------------------


def test_p20_is_measured_at_native_resolution() -> None:
    # Evaluated at 100x100, native 400x200: x errors scale by 4, y errors by 2.
    g = Box(40, 40, 20, 20)
    gt = [vis(g)] * 5
    res = [
        hyp(Box(45, 40, 20, 20)),  # dx 5 -> native 20: yes
        hyp(Box(46, 40, 20, 20)),  # dx 6 -> 24: no
        hyp(Box(40, 50, 20, 20)),  # dy 10 -> 20: yes
        hyp(Box(40, 51, 20, 20)),  # dy 11 -> 22: no
        hyp(Box(43, 44, 20, 20)),  # (3, 4) -> (12, 8), 14.4: yes
    ]
    assert evaluate(gt, res, width=100, height=100)["p20"] == 1.0  # all errors <= 11 px
    got = evaluate(gt, res, width=100, height=100, native_width=400, native_height=200)
    assert got["p20"] == pytest.approx(3 / 5)
    _, y = precision_curve(gt, res, scale=(4.0, 2.0))
    assert y[20] == pytest.approx(3 / 5) and y[19] == pytest.approx(1 / 5)  # only the 14.4 px one < 20
    # One factor 4 for both axes: errors 20, 24, 40, 44, hypot(12, 16) = 20 -> two <= 20.
    _, y = precision_curve(gt, res, scale=4.0)
    assert y[20] == pytest.approx(2 / 5)
    # The relative distance and so the frame classes do not change with the native size.
    assert got["tp"] == evaluate(gt, res, width=100, height=100)["tp"] == 3


def test_np20_normalises_each_axis_by_the_ground_truth_size() -> None:
    g = Box(0, 0, 40, 10)  # 40 wide, 10 high
    gt = [vis(g)] * 4
    res = [
        hyp(Box(6, 0, 40, 10)),  # 6/40 = 0.15: yes
        hyp(Box(0, 2, 40, 10)),  # 2/10 = 0.2: yes (<=)
        hyp(Box(0, 3, 40, 10)),  # 3/10 = 0.3: no
        miss(),  # no hypothesis: infinite error
    ]
    assert evaluate(gt, res, width=W, height=H)["np20"] == 0.5


# --- long-term figures ----------------------------------------------------------------------------


def test_long_term_precision_recall_f_by_hand() -> None:
    gt = [vis(), vis(), vis(), absent(), vis(), vis()]
    res = [
        hyp(G, 0.9),  # IoU 1
        hyp(G5, 0.5),  # IoU 0.6
        hyp(G20, 0.2),  # IoU 0
        hyp(G, 0.3),  # no object: IoU 0
        miss(conf=0.8),  # no hypothesis: its confidence is ignored
        hyp(G5, None),  # no confidence -> 1; IoU 0.6
    ]
    # N_objects = 5; thresholds 0.2, 0.3, 0.5, 0.9, 1.0:
    #  0.2: all 5: Pr = 2.2/5 = 0.44, Re = 2.2/5 = 0.44, F = 0.44
    #  0.3: Pr = 2.2/4 = 0.55, Re = 0.44, F = 0.484/0.99 = 0.4889
    #  0.5: Pr = 2.2/3 = 11/15, Re = 11/25, F = (242/375) / (440/375) = 0.55  <- max
    #  0.9: Pr = 1.6/2 = 0.8, Re = 0.32, F = 0.512/1.12 = 0.457
    #  1.0: Pr = 0.6, Re = 0.12, F = 0.144/0.72 = 0.2
    got = evaluate(gt, res, width=W, height=H)
    assert_metrics(got, {"lt_pr": 11 / 15, "lt_re": 0.44, "lt_f": 0.55})


def test_long_term_all_wrong_gives_zero_not_nan() -> None:
    # Hypotheses with confidences 0.3 and 0.7, both IoU 0: Pr = Re = 0 at every tau -> F = 0.
    got = evaluate([vis(), vis()], [hyp(G20, 0.3), hyp(G20, 0.7)], width=W, height=H)
    assert (got["lt_pr"], got["lt_re"], got["lt_f"]) == (0.0, 0.0, 0.0)


def test_long_term_tie_picks_the_lowest_threshold() -> None:
    # N_objects = 4. Box(10, 10, 4, 20) lies inside G: IoU = 80 / 400 = 0.2.
    # tau 0.5: IoU 1 + 0.2 over 2 -> Pr 0.6, Re 1.2/4 = 0.3, F = 0.36/0.9 = 0.4
    # tau 0.9: IoU 1 -> Pr 1, Re 0.25, F = 0.5/1.25 = 0.4  (tie: keep tau 0.5)
    res = [hyp(G, 0.9), hyp(Box(10, 10, 4, 20), 0.5), miss(), miss()]
    got = evaluate([vis()] * 4, res, width=W, height=H)
    assert_metrics(got, {"lt_pr": 0.6, "lt_re": 0.3, "lt_f": 0.4})


def test_nan_confidence_counts_as_one() -> None:
    # Confidence NaN is treated like None (= 1): thresholds 0.5 and 1.
    # tau 0.5: IoU 1, 0.6 -> Pr 0.8, Re 0.8, F 0.8;  tau 1: only the NaN one (IoU 1) -> Pr 1, Re 0.5, F 2/3.
    got = evaluate([vis(), vis()], [hyp(G, NAN), hyp(G5, 0.5)], width=W, height=H)
    assert_metrics(got, {"lt_pr": 0.8, "lt_re": 0.8, "lt_f": 0.8})


# --- bad input ------------------------------------------------------------------------------------


def test_bad_input_raises_flycam_error() -> None:
    with pytest.raises(FlycamError, match="2 ground-truth frames but 1 tracker results"):
        evaluate([vis(), vis()], [hyp()], width=W, height=H)
    with pytest.raises(FlycamError, match="t_iou"):
        evaluate([vis()], [hyp()], width=W, height=H, t_iou=1.5)
    with pytest.raises(FlycamError, match="t_dist"):
        evaluate([vis()], [hyp()], width=W, height=H, t_dist=0)
    with pytest.raises(FlycamError, match="evaluated frame size"):
        classify_frames([vis()], [hyp()], width=0, height=H, t_dist=0.1)


# --- parity with an independent, vectorised implementation ----------------------------------------


def _random_sequence(rng: np.random.Generator, n: int, width: int, height: int):
    gt, res = [], []
    for _ in range(n):
        state = rng.choice(["visible", "visible", "visible", "occluded", "absent"])
        x, y = rng.uniform(0, width - 60), rng.uniform(0, height - 60)
        box = Box(x, y, rng.uniform(5, 60), rng.uniform(5, 60))
        if state == "absent":
            gt.append(GroundTruthFrame.absent())
        else:
            gt.append(GroundTruthFrame(box, Visibility(state)))
        jitter = rng.normal(0, 12, 4) if rng.random() < 0.8 else rng.normal(0, 80, 4)
        hw, hh = max(0.0, box.w + jitter[2]), max(0.0, box.h + jitter[3])
        hbox = Box(box.x + jitter[0], box.y + jitter[1], hw, hh)
        if rng.random() < 0.05:
            hbox = Box(hbox.x, hbox.y, 0.0, hbox.h)  # ok but empty: no hypothesis
        conf = None if rng.random() < 0.2 else round(float(rng.uniform(0, 1)), 2)
        res.append(TrackResult(hbox, bool(rng.random() < 0.8), conf, float(rng.uniform(0.001, 0.02))))
    return gt, res


def _reference(gt, res, width, height, nw, nh, t_iou, t_dist) -> dict[str, float]:
    """Recompute every metric from raw arrays with numpy, without benchmark.metrics."""
    obj = np.array([g.visibility == "visible" for g in gt])
    ok = np.array([r.ok for r in res])
    gb = np.array([[g.box.x, g.box.y, g.box.w, g.box.h] if g.box else [0, 0, 0, 0] for g in gt], float)
    hb = np.array([[r.box.x, r.box.y, r.box.w, r.box.h] if r.box else [0, 0, 0, 0] for r in res], float)
    hy = ok & (hb[:, 2] * hb[:, 3] > 0)
    both = obj & hy
    g2, h2 = gb[:, :2] + gb[:, 2:], hb[:, :2] + hb[:, 2:]  # bottom-right corners
    ixy = np.clip(np.minimum(g2, h2) - np.maximum(gb[:, :2], hb[:, :2]), 0, None)
    ix, iy = ixy[:, 0], ixy[:, 1]
    inter = ix * iy
    union = gb[:, 2] * gb[:, 3] + hb[:, 2] * hb[:, 3] - inter
    iou = np.where(both, inter / np.where(union > 0, union, 1), 0.0)
    dxp = (hb[:, 0] + hb[:, 2] / 2) - (gb[:, 0] + gb[:, 2] / 2)
    dyp = (hb[:, 1] + hb[:, 3] / 2) - (gb[:, 1] + gb[:, 3] / 2)
    d = np.sqrt((dxp / width) ** 2 + (dyp / height) ** 2)
    tp, fpd = np.sum(both & (d < t_dist)), np.sum(both & (d >= t_dist))
    fn, fpa, tn = np.sum(obj & ~hy), np.sum(~obj & hy), np.sum(~obj & ~hy)
    n, no, nm, fp = len(gt), obj.sum(), tp + fpd, fpd + fpa
    comp = np.sum(both & (iou >= t_iou)) / nm
    cov = both & (iou >= t_iou)
    frag = np.sum(obj[:-1] & obj[1:] & cov[:-1] & ~cov[1:])
    tau = np.arange(21) / 20
    succ = (iou[obj][None, :] > tau[:, None]).mean(axis=1)
    err_native = np.where(hy, np.sqrt((dxp * nw / width) ** 2 + (dyp * nh / height) ** 2), np.inf)[obj]
    with np.errstate(divide="ignore", invalid="ignore"):  # gt size 0 on absent frames, dropped by [obj]
        err_norm = np.where(hy, np.sqrt((dxp / gb[:, 2]) ** 2 + (dyp / gb[:, 3]) ** 2), np.inf)[obj]
    conf = np.array([1.0 if r.confidence is None else r.confidence for r in res])[hy]
    lt_iou = iou[hy]
    thr = np.unique(conf)
    sel = conf[None, :] >= thr[:, None]
    pr = (sel @ lt_iou) / sel.sum(axis=1)
    re = (sel @ lt_iou) / no
    f = np.where(pr + re > 0, 2 * pr * re / np.where(pr + re > 0, pr + re, 1), 0.0)
    best = int(np.argmax(f))
    return {
        "n_frames": n, "n_objects": no, "n_match": nm, "tp": tp, "fp": fp, "fn": fn, "tn": tn,
        "sotp": d[both].sum() / nm, "sota": 1 - (fn + fp) / no, "recall": tp / no,
        "precision": tp / (tp + fp),
        "fpf": fp / n, "sodp": iou[both].sum() / nm, "completeness": comp,
        "mt": float(comp >= 0.8), "pt": float(0.2 < comp < 0.8), "ml": float(comp <= 0.2),
        "coverage": cov.sum() / no, "mt_cov": float(cov.sum() / no >= 0.8),
        "pt_cov": float(0.2 < cov.sum() / no < 0.8), "ml_cov": float(cov.sum() / no <= 0.2),
        "fm": (fn + fp) / no, "frag": frag, "fps": n / sum(r.seconds for r in res), "tr": nm / no,
        "auc": succ.mean(), "p20": np.mean(err_native <= 20), "np20": np.mean(err_norm <= 0.2),
        "lt_pr": pr[best], "lt_re": re[best], "lt_f": f[best], "absence": tn / (tn + fpa),
    }  # fmt: skip


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_parity_with_vectorised_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    width, height, nw, nh = 640, 360, 1920, 1080
    gt, res = _random_sequence(rng, 300, width, height)
    t_iou, t_dist = 0.4, 0.05
    got = evaluate(
        gt, res, width=width, height=height, native_width=nw, native_height=nh, t_iou=t_iou, t_dist=t_dist
    )
    ref = _reference(gt, res, width, height, nw, nh, t_iou, t_dist)
    assert set(ref) == set(METRIC_COLUMNS)
    labels = classify_frames(gt, res, width=width, height=height, t_dist=t_dist)
    assert all(labels.count(c) > 10 for c in ("TP", "FPd", "FN", "FPa", "TN"))  # the sequence exercises all
    for key in METRIC_COLUMNS:
        assert got[key] == pytest.approx(float(ref[key]), abs=1e-9, rel=1e-9), key
    x, y = success_curve(gt, res)
    assert np.mean(y) == pytest.approx(ref["auc"], abs=1e-9)


# --- coverage (CLEAR-MOT's MT/PT/ML) and the VOT-LT aggregate --------------------------------------


def test_coverage_counts_the_ground_truth_length_not_the_matches() -> None:
    # 3 covered frames out of 200 visible, then failure: the study's Completeness is 3/3 (mostly
    # tracked), coverage is 3/200 (mostly lost, as CLEAR-MOT counts it).
    res = [hyp()] * 3 + [miss()] * 197
    got = evaluate([vis()] * 200, res, width=W, height=H)
    assert_metrics(got, {"completeness": 1.0, "mt": 1.0, "ml": 0.0, "coverage": 0.015, "mt_cov": 0.0,
                         "pt_cov": 0.0, "ml_cov": 1.0})


def test_coverage_bounds_and_empty_cases() -> None:
    # 4 of 5 visible frames covered (IoU 1), one with IoU 1/7 < 0.4: coverage 0.8 -> MT by coverage.
    got = evaluate([vis()] * 5 + [absent()], [hyp()] * 4 + [hyp(G15), hyp()], width=W, height=H)
    assert_metrics(got, {"coverage": 0.8, "mt_cov": 1.0, "pt_cov": 0.0, "ml_cov": 0.0})
    got = evaluate([absent()] * 2, [hyp(), miss()], width=W, height=H)
    assert all(math.isnan(got[k]) for k in ("coverage", "mt_cov", "pt_cov", "ml_cov"))


def test_absence_honesty_counts_absent_frames_without_a_box() -> None:
    # 4 absent frames, 3 of them without a box: 0.75; visible frames do not count, boxes or not.
    gt = [vis(), vis(), absent(), absent(), absent(), absent()]
    res = [hyp(), miss(), hyp(), miss(), miss(), miss()]
    got = evaluate(gt, res, width=W, height=H)
    assert_metrics(got, {"absence": 0.75, "tn": 3})
    assert absence_honesty(gt, res) == 0.75
    assert math.isnan(evaluate([vis()] * 3, [miss()] * 3, width=W, height=H)["absence"])
    assert math.isnan(absence_honesty([vis()], [hyp()]))  # a clip without absent frames: NaN
    assert evaluate([absent()] * 2, [miss()] * 2, width=W, height=H)["absence"] == 1.0


def test_long_term_aggregate_by_hand() -> None:
    # Run A: 2 objects; hypotheses conf 0.9 IoU 1, conf 0.5 IoU 0.4. Run B: 2 objects; conf 0.7 IoU 0.
    # Thresholds (VOT): inf, 0.9, 0.7, 0.5, -inf.
    #   inf: A Pr 1 Re 0, B Pr 1 Re 0 -> Pr 1, Re 0, F 0
    #   0.9: A Pr 1 Re 0.5; B none -> Pr 1 Re 0 -> mean Pr 1, Re 0.25, F = 0.5/1.25 = 0.4
    #   0.7: A Pr 1 Re 0.5; B Pr 0 Re 0 -> Pr 0.5, Re 0.25, F = 0.25/0.75 = 1/3
    #   0.5 / -inf: A Pr 0.7 Re 0.7; B Pr 0 Re 0 -> Pr 0.35, Re 0.35, F 0.35
    # (the mean of the per-run maxima is (0.7 + 0) / 2 = 0.35: A's best threshold is 0.5 on its own)
    a = metrics.LongTermData((0.9, 0.5), (1.0, 0.4), 2)
    b = metrics.LongTermData((0.7,), (0.0,), 2)
    assert metrics.long_term_aggregate([a, b]) == pytest.approx((1.0, 0.25, 0.4))
    # A run without objects is left out; none left -> NaN
    empty = metrics.LongTermData((0.3,), (0.0,), 0)
    assert metrics.long_term_aggregate([a, empty]) == pytest.approx(metrics.long_term_aggregate([a]))
    assert all(math.isnan(v) for v in metrics.long_term_aggregate([empty]))


def test_long_term_is_fast_on_long_clips() -> None:
    # O(n log n): 200k hypotheses with distinct confidences (the O(n k) loop took minutes here).
    rng = np.random.default_rng(0)
    n = 200_000
    conf, iou = rng.permutation(n) / n, rng.uniform(0, 1, n)
    data = metrics.LongTermData(tuple(conf.tolist()), tuple(iou.tolist()), n)
    levels, count, total = metrics._cumulative(conf, iou)
    assert levels.size == n and count[0] == n and total[0] == pytest.approx(iou.sum())
    pr, re, f = metrics.long_term_aggregate([data])
    assert 0.0 < f <= 1.0
