"""Tracking metrics of the benchmark: pure functions of per-frame ground truth and tracker output.

Inputs are the *scored* frames only (the caller drops the initialisation frame): one `GroundTruthFrame`
and one `TrackResult` per frame, both in pixels of the evaluated resolution (width x height). Nothing
here reads files or images. A metric whose denominator is zero is NaN, never 0 and never an error.

Per scored frame: the object exists iff the ground truth is visible (occluded and absent frames have
no object); a hypothesis exists iff the tracker reported success with a box of positive area. d is the
centre distance in relative coordinates (dx / width, dy / height), IoU the usual overlap.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from flycamd.core import GroundTruthFrame, TrackResult
from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)

Direction = Literal["higher", "lower", "none"]

METRIC_COLUMNS: tuple[str, ...] = (
    "n_frames", "n_objects", "n_match", "tp", "fp", "fn", "tn", "sotp", "sota", "recall", "precision",
    "fpf", "sodp", "completeness", "mt", "pt", "ml", "fm", "frag", "fps", "tr", "auc", "p20", "np20",
    "lt_pr", "lt_re", "lt_f",
    # not in the study: CLEAR-MOT's coverage of the ground truth's length, after the study's columns
    "coverage", "mt_cov", "pt_cov", "ml_cov",
    # not in the study: absence honesty (the policy shows no box while the object is not visible)
    "absence",
)  # fmt: skip

FRAME_CLASSES: tuple[str, ...] = ("TP", "FPd", "FN", "FPa", "TN")

# Success thresholds 0, 0.05, ..., 1 computed as k / 20 so that each equals the decimal literal.
SUCCESS_THRESHOLDS = np.arange(21) / 20.0
P20_PX = 20.0
NP20_THRESHOLD = 0.2
MT_COMPLETENESS = 0.8
ML_COMPLETENESS = 0.2
_TIE_EPS = 1e-12  # F values closer than this are a tie
VOT_THRESHOLD_RESOLUTION = 100  # thresholds of the VOT-LT aggregate (vot-toolkit's default resolution)

_ARROWS = {"higher": "↑", "lower": "↓", "none": ""}


@dataclass(frozen=True, slots=True)
class Metric:
    """One metric column: its name, which direction is better, and a one-line definition."""

    name: str
    direction: Direction
    definition: str
    label: str = ""

    @property
    def title(self) -> str:
        """Display name (e.g. `SOTA`, `LT-F`)."""
        return self.label or self.name.upper()

    @property
    def header(self) -> str:
        """Table header with the direction arrow, e.g. `SOTA ↑`, `FPF ↓`, `PT`."""
        return f"{self.title} {_ARROWS[self.direction]}".rstrip()


FRAME_DEFINITIONS: dict[str, str] = {
    "object": "the ground truth is visible (occluded and absent frames have no object)",
    "hypothesis": "the tracker reported success (ok) with a box of positive area",
    "d": "centre distance in relative coordinates: hypot(dx / width, dy / height)",
    "iou": "intersection over union of the two boxes; 0 when either is missing",
    "TP": "object and hypothesis and d < T_dist",
    "FPd": "object and hypothesis and d >= T_dist",
    "FN": "object and no hypothesis",
    "FPa": "hypothesis and no object",
    "TN": "neither object nor hypothesis",
    "scored": "every frame after the initialisation frame; the initialisation frame is not scored",
}

_METRICS = (
    Metric(
        "n_frames",
        "none",
        "N_frames: number of scored frames (the initialisation frame is not scored).",
        label="N_frames",
    ),
    Metric(
        "n_objects", "none", "N_objects: scored frames with object (ground truth visible).", label="N_objects"
    ),
    Metric(
        "n_match", "higher", "N_match = TP + FPd: frames with both object and hypothesis.", label="N_match"
    ),
    Metric("tp", "higher", "TP: frames with object and hypothesis and d < T_dist."),
    Metric("fp", "lower", "FP = FPd (object and hypothesis, d >= T_dist) + FPa (hypothesis, no object)."),
    Metric("fn", "lower", "FN: frames with object and no hypothesis."),
    Metric("tn", "higher", "TN: frames with neither object nor hypothesis."),
    Metric("sotp", "lower", "SOTP = sum of d over matched frames / N_match; NaN if N_match = 0."),
    Metric("sota", "higher", "SOTA = 1 - (FN + FP) / N_objects (can be negative); NaN if N_objects = 0."),
    Metric("recall", "higher", "Recall = TP / N_objects; NaN if N_objects = 0.", label="Recall"),
    Metric(
        "precision",
        "higher",
        "Precision = TP / (TP + FP); NaN if TP + FP = 0 (no hypothesis at all).",
        label="Precision",
    ),
    Metric("fpf", "lower", "FPF = FP / N_frames (false positives per frame); NaN if N_frames = 0."),
    Metric("sodp", "higher", "SODP = sum of IoU over matched frames / N_match; NaN if N_match = 0."),
    Metric(
        "completeness",
        "higher",
        "Completeness = matched frames with IoU >= T_iou / N_match; NaN if N_match = 0.",
        label="Completeness",
    ),
    Metric("mt", "higher", "MT (mostly tracked) = 1 if Completeness >= 0.8 else 0; NaN if it is NaN."),
    Metric("pt", "none", "PT (partly tracked) = 1 if 0.2 < Completeness < 0.8 else 0; NaN if it is NaN."),
    Metric("ml", "lower", "ML (mostly lost) = 1 if Completeness <= 0.2 else 0; NaN if it is NaN."),
    Metric("fm", "lower", "FM = (FN + FP) / N_objects (the study's; always 1 - SOTA); NaN if N_objects = 0."),
    Metric(
        "frag",
        "lower",
        "Frag = times the object goes from covered (hypothesis with IoU >= T_iou) in one scored frame to "
        "not covered in the next while visible in both; a frame without the object breaks the run.",
        label="Frag",
    ),
    Metric(
        "fps",
        "higher",
        "FPS = frames updated (N_frames) / seconds spent inside the tracker's update calls; NaN if 0 s.",
    ),
    Metric("tr", "higher", "TR (track rate) = N_match / N_objects; NaN if N_objects = 0."),
    Metric(
        "auc",
        "higher",
        "Success AUC = mean over tau in {0, 0.05, ..., 1} of the fraction of frames with object with "
        "IoU > tau (IoU 0 without hypothesis); NaN if N_objects = 0.",
    ),
    Metric(
        "p20",
        "higher",
        "P20 = fraction of frames with object with centre error <= 20 px at native resolution (each axis "
        "scaled by native/evaluated size; infinite without hypothesis); NaN if N_objects = 0.",
    ),
    Metric(
        "np20",
        "higher",
        "NP20 = fraction of frames with object with hypot(dx / gt_w, dy / gt_h) <= 0.2 (infinite "
        "without hypothesis); NaN if N_objects = 0.",
        label="NP20",
    ),
    Metric(
        "lt_pr",
        "higher",
        "LT-Pr = Pr(tau*) = mean IoU over frames with a hypothesis of confidence >= tau* (IoU 0 on "
        "no-object frames; confidence 1 where the tracker reports none); NaN if no hypothesis.",
        label="LT-Pr",
    ),
    Metric(
        "lt_re",
        "higher",
        "LT-Re = Re(tau*) = sum of IoU over frames with object and a hypothesis of confidence >= tau* / "
        "N_objects; 0 if no hypothesis; NaN if N_objects = 0.",
        label="LT-Re",
    ),
    Metric(
        "lt_f",
        "higher",
        "LT-F = max over tau in the distinct observed confidences of 2 Pr Re / (Pr + Re) (0 if Pr = Re = "
        "0; tau* = the lowest tau whose F is within 1e-12 of the maximum); 0 if no hypothesis; NaN if "
        "N_objects = 0. Summary rows aggregate the VOT-LT way (see long_term_aggregate).",
        label="LT-F",
    ),
    Metric(
        "coverage",
        "higher",
        "Coverage = frames with object and a hypothesis with IoU >= T_iou / N_objects (the share of the "
        "ground truth's visible length that is tracked, as CLEAR-MOT's MT/PT/ML use it); NaN if "
        "N_objects = 0.",
        label="Coverage",
    ),
    Metric("mt_cov", "higher", "MT by coverage (CLEAR-MOT) = 1 if Coverage >= 0.8 else 0; NaN if it is NaN.",
           label="MT_cov"),
    Metric("pt_cov", "none", "PT by coverage = 1 if 0.2 < Coverage < 0.8 else 0; NaN if it is NaN.",
           label="PT_cov"),
    Metric("ml_cov", "lower", "ML by coverage (CLEAR-MOT) = 1 if Coverage <= 0.2 else 0; NaN if it is NaN.",
           label="ML_cov"),
    Metric(
        "absence",
        "higher",
        "Absence honesty = frames without object and without a hypothesis / frames without object "
        "(= TN / (TN + FPa): how often no box is shown while the object is not visible); NaN if there "
        "are no frames without object.",
        label="Absence",
    ),
)
DEFINITIONS: dict[str, Metric] = {m.name: m for m in _METRICS}


def describe(t_iou: float = 0.4, t_dist: float = 0.1) -> dict[str, object]:
    """Definitions as plain data for a results file's metadata."""
    return {
        "thresholds": {"t_iou": t_iou, "t_dist": t_dist},
        "frames": dict(FRAME_DEFINITIONS),
        "metrics": {m.name: {"direction": m.direction, "definition": m.definition} for m in _METRICS},
    }


def definitions_markdown() -> str:
    """The metric definitions as a Markdown table (the generated part of docs/metrics.md)."""
    lines = ["| Frame term | Meaning |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in FRAME_DEFINITIONS.items()]
    lines += ["", "| Column | Name | Better | Definition |", "|---|---|---|---|"]
    lines += [f"| `{m.name}` | {m.title} | {m.direction} | {m.definition} |" for m in _METRICS]
    return "\n".join(lines) + "\n"


# --- per-frame data -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Frames:
    """Per-frame arrays shared by all metrics."""

    obj: np.ndarray  # bool: object present
    hyp: np.ndarray  # bool: hypothesis present
    iou: np.ndarray  # IoU where both present, else 0
    dx_px: np.ndarray  # hypothesis centre - gt centre (evaluated px) where both present, else NaN
    dy_px: np.ndarray
    gt_w: np.ndarray  # gt size (px) on object frames, else NaN
    gt_h: np.ndarray
    conf: np.ndarray  # confidence (None/NaN -> 1) where hypothesis, else NaN
    seconds: np.ndarray


_MEMO: list[dict[tuple[int, int], tuple[Any, Any, _Frames]]] = []


@contextlib.contextmanager
def reuse_frames() -> Iterator[None]:
    """Within it, the per-frame arrays of a (gt, hyp) pair are extracted once for every metric asked of
    the same two sequences (by identity; they must not change inside it)."""
    _MEMO.append({})
    try:
        yield
    finally:
        _MEMO.pop()


def _frames(gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult]) -> _Frames:
    """Check lengths and extract the per-frame arrays (once per pair inside `reuse_frames`)."""
    if not _MEMO:
        return _extract_frames(gt, hyp)
    key = (id(gt), id(hyp))
    hit = _MEMO[-1].get(key)
    if hit is None or hit[0] is not gt or hit[1] is not hyp:
        hit = (gt, hyp, _extract_frames(gt, hyp))  # the references keep the ids from being reused
        _MEMO[-1][key] = hit
    return hit[2]


def _extract_frames(gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult]) -> _Frames:
    if len(gt) != len(hyp):
        raise FlycamError(
            f"metrics: {len(gt)} ground-truth frames but {len(hyp)} tracker results; "
            "expected one result per scored frame"
        )
    n = len(gt)
    obj, has = np.zeros(n, bool), np.zeros(n, bool)
    iou = np.zeros(n)
    dx, dy, gw, gh, conf = (np.full(n, np.nan) for _ in range(5))
    seconds = np.zeros(n)
    for i, (g, h) in enumerate(zip(gt, hyp, strict=True)):
        obj[i], has[i], seconds[i] = g.has_object, h.has_hypothesis, h.seconds
        if obj[i]:
            gw[i], gh[i] = g.box.w, g.box.h
        if has[i]:
            c = h.confidence
            conf[i] = 1.0 if c is None or math.isnan(c) else c
        if obj[i] and has[i]:
            iou[i] = g.box.iou(h.box)
            (gx, gy), (hx, hy) = g.box.centre(), h.box.centre()
            dx[i], dy[i] = hx - gx, hy - gy
    return _Frames(obj, has, iou, dx, dy, gw, gh, conf, seconds)


def _check_size(width: int, height: int, what: str) -> None:
    if not (width > 0 and height > 0):
        raise FlycamError(f"metrics: {what} must be positive, got {width}x{height}")


def _ratio(num: float, den: float) -> float:
    """num / den, NaN when den is 0."""
    return float(num) / den if den else math.nan


def _labels(f: _Frames, width: int, height: int, t_dist: float) -> list[str]:
    """Frame classes from the per-frame arrays."""
    d = np.hypot(f.dx_px / width, f.dy_px / height)
    out = []
    for i in range(len(f.obj)):
        if f.obj[i] and f.hyp[i]:
            out.append("TP" if d[i] < t_dist else "FPd")
        elif f.obj[i]:
            out.append("FN")
        else:
            out.append("FPa" if f.hyp[i] else "TN")
    return out


def classify_frames(
    gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult], *, width: int, height: int, t_dist: float
) -> list[str]:
    """Class of every scored frame: 'TP', 'FPd', 'FN', 'FPa' or 'TN'."""
    _check_size(width, height, "evaluated frame size")
    return _labels(_frames(gt, hyp), width, height, t_dist)


# --- standard figures -----------------------------------------------------------------------------


def _success(f: _Frames) -> np.ndarray:
    iou = f.iou[f.obj]
    if iou.size == 0:
        return np.full(SUCCESS_THRESHOLDS.size, np.nan)
    return np.array([np.mean(iou > tau) for tau in SUCCESS_THRESHOLDS])


def _centre_errors(f: _Frames, sx: float, sy: float) -> np.ndarray:
    """Centre error in pixels (axes scaled by sx, sy) on object frames; inf without hypothesis."""
    err = np.hypot(f.dx_px * sx, f.dy_px * sy)[f.obj]
    return np.where(f.hyp[f.obj], err, np.inf)


def success_curve(
    gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult]
) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds 0, 0.05, ..., 1 and the fraction of frames with object with IoU > tau (NaN if none)."""
    return SUCCESS_THRESHOLDS.copy(), _success(_frames(gt, hyp))


def precision_curve(
    gt: Sequence[GroundTruthFrame],
    hyp: Sequence[TrackResult],
    *,
    scale: float | tuple[float, float] = 1.0,
    max_px: int = 50,
) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds 0..max_px px and the fraction of frames with object with centre error <= t.

    Errors are multiplied by `scale` (one factor, or (sx, sy) per axis) to express them in native
    pixels. NaN fractions if there is no frame with object.
    """
    sx, sy = (scale, scale) if isinstance(scale, (int, float)) else scale
    thresholds = np.arange(max_px + 1, dtype=float)
    err = _centre_errors(_frames(gt, hyp), sx, sy)
    if err.size == 0:
        return thresholds, np.full(thresholds.size, np.nan)
    return thresholds, np.array([np.mean(err <= t) for t in thresholds])


# --- long-term figures ----------------------------------------------------------------------------


def _harmonic(pr: float, re: float) -> float:
    """F = 2 Pr Re / (Pr + Re); 0 when both are 0 (a measured worst score, not an undefined one)."""
    return 2.0 * pr * re / (pr + re) if pr + re > 0 else 0.0


def _cumulative(conf: np.ndarray, iou: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct confidences (ascending), and per threshold the count and IoU sum of frames with conf >= it.

    One sort and two cumulative sums: O(n log n) for n hypotheses.
    """
    order = np.argsort(-conf, kind="stable")  # descending confidence
    c, cum_n, cum_iou = conf[order], np.arange(1, conf.size + 1), np.cumsum(iou[order])
    last = np.r_[c[1:] != c[:-1], True]  # the last frame of each run of equal confidence
    return c[last][::-1], cum_n[last][::-1], cum_iou[last][::-1]


def _long_term(f: _Frames, n_objects: int) -> tuple[float, float, float]:
    """(Pr, Re, F) at the confidence threshold that maximises F."""
    conf, iou = f.conf[f.hyp], f.iou[f.hyp]  # iou is 0 on no-object frames
    if conf.size == 0:
        # No hypothesis: nothing to average for Pr; recall (and so F) is 0 when there were objects.
        zero = 0.0 if n_objects else math.nan
        return math.nan, zero, zero
    if n_objects == 0:
        # Every hypothesis is on a no-object frame: Pr = 0 at every tau, Re and F undefined.
        return float(iou.mean()), math.nan, math.nan
    _, count, total = _cumulative(conf, iou)
    pr, re = total / count, total / n_objects
    fscore = np.where(pr + re > 0, 2.0 * pr * re / np.where(pr + re > 0, pr + re, 1.0), 0.0)
    best = int(np.argmax(fscore >= fscore.max() - _TIE_EPS))  # the lowest tau within the tie tolerance
    return float(pr[best]), float(re[best]), float(fscore[best])


@dataclass(frozen=True, slots=True)
class LongTermData:
    """What the VOT-LT aggregate needs of one run: confidence and IoU of every hypothesis, N_objects."""

    confidence: tuple[float, ...]
    iou: tuple[float, ...]
    n_objects: int


def long_term_data(gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult]) -> LongTermData:
    """The per-run input of `long_term_aggregate` (confidence None/NaN counts as 1, as in `evaluate`)."""
    f = _frames(gt, hyp)
    return LongTermData(tuple(f.conf[f.hyp].tolist()), tuple(f.iou[f.hyp].tolist()), int(f.obj.sum()))


def vot_thresholds(confidences: Sequence[float], resolution: int = VOT_THRESHOLD_RESOLUTION) -> np.ndarray:
    """VOT-LT's thresholds: up to `resolution` - 2 quantiles of the pooled confidences, then +inf, -inf.

    The vot-toolkit's `determine_thresholds`: confidences sorted descending; with more than
    `resolution` - 2 of them, every `delta`-th one (delta = floor(n / (resolution - 2))), else all.
    """
    scores = np.sort(np.asarray([c for c in confidences if not math.isnan(c)], float))[::-1]
    if scores.size > resolution - 2:
        delta = math.floor(scores.size / (resolution - 2))
        idx = np.round(np.linspace(delta, scores.size - delta, num=resolution - 2)).astype(int)
        scores = scores[idx]
    return np.concatenate(([math.inf], scores, [-math.inf]))


def long_term_aggregate(runs: Sequence[LongTermData],
                        resolution: int = VOT_THRESHOLD_RESOLUTION) -> tuple[float, float, float]:
    """(Pr, Re, F) over several runs the VOT-LT way.

    At each threshold of `vot_thresholds` (over every run's confidences), Pr and Re of each run (Pr = 1
    and Re = 0 where no hypothesis reaches it, as the toolkit does), averaged over the runs; F from the
    averages; the maximum F and its Pr, Re (the highest threshold on a tie). Runs without an object frame
    are left out (their recall is undefined); NaN if none is left.
    """
    kept = [r for r in runs if r.n_objects > 0]
    if not kept:
        return math.nan, math.nan, math.nan
    thresholds = vot_thresholds([c for r in kept for c in r.confidence], resolution)
    pr_sum, re_sum = np.zeros(thresholds.size), np.zeros(thresholds.size)
    for run in kept:
        conf, iou = np.asarray(run.confidence, float), np.asarray(run.iou, float)
        if conf.size == 0:
            pr_sum += 1.0
            continue
        levels, count, total = _cumulative(conf, iou)
        # frames with conf >= t: the entry of the lowest distinct confidence >= t
        pos = np.searchsorted(levels, thresholds, side="left")
        has = pos < levels.size
        safe = np.minimum(pos, levels.size - 1)
        pr_sum += np.where(has, total[safe] / count[safe], 1.0)
        re_sum += np.where(has, total[safe] / run.n_objects, 0.0)
    pr, re = pr_sum / len(kept), re_sum / len(kept)
    fscore = np.where(pr + re > 0, 2.0 * pr * re / np.where(pr + re > 0, pr + re, 1.0), 0.0)
    best = int(np.argmax(fscore))
    return float(pr[best]), float(re[best]), float(fscore[best])


# --- all metrics ----------------------------------------------------------------------------------


def _completeness_flags(completeness: float) -> tuple[float, float, float]:
    """(MT, PT, ML) as 1/0, NaN when completeness is NaN."""
    if math.isnan(completeness):
        return math.nan, math.nan, math.nan
    mt = completeness >= MT_COMPLETENESS
    ml = completeness <= ML_COMPLETENESS  # the same 0.8 / 0.2 bounds for coverage (CLEAR-MOT's)
    return float(mt), float(not mt and not ml), float(ml)


def absence_honesty(gt: Sequence[GroundTruthFrame], hyp: Sequence[TrackResult]) -> float:
    """Frames without object and without a hypothesis / frames without object (NaN if there are none)."""
    f = _frames(gt, hyp)
    return _ratio(int(np.sum(~f.obj & ~f.hyp)), int(np.sum(~f.obj)))


def _frag(f: _Frames, t_iou: float) -> int:
    """Covered -> not covered transitions between consecutive scored frames with object."""
    covered = f.obj & f.hyp & (f.iou >= t_iou)
    return int(np.sum(f.obj[:-1] & f.obj[1:] & covered[:-1] & ~covered[1:]))


def evaluate(
    gt: Sequence[GroundTruthFrame],
    hyp: Sequence[TrackResult],
    *,
    width: int,
    height: int,
    native_width: int | None = None,
    native_height: int | None = None,
    t_iou: float = 0.4,
    t_dist: float = 0.1,
) -> dict[str, float]:
    """All metrics of one run, keyed by METRIC_COLUMNS (counts are ints, the rest floats or NaN)."""
    _check_size(width, height, "evaluated frame size")
    native_width, native_height = native_width or width, native_height or height
    _check_size(native_width, native_height, "native frame size")
    if not 0.0 <= t_iou <= 1.0:
        raise FlycamError(f"metrics: t_iou must be in [0, 1], got {t_iou}")
    if not t_dist > 0.0:
        raise FlycamError(f"metrics: t_dist must be > 0, got {t_dist}")
    f = _frames(gt, hyp)
    labels = _labels(f, width, height, t_dist)
    n = {c: labels.count(c) for c in FRAME_CLASSES}
    n_frames, n_objects = len(labels), int(f.obj.sum())
    n_match, fp = n["TP"] + n["FPd"], n["FPd"] + n["FPa"]
    matched = f.obj & f.hyp
    d = np.hypot(f.dx_px / width, f.dy_px / height)
    covered = int(np.sum(matched & (f.iou >= t_iou)))
    completeness, coverage = _ratio(covered, n_match), _ratio(covered, n_objects)
    mt, pt, ml = _completeness_flags(completeness)
    mt_cov, pt_cov, ml_cov = _completeness_flags(coverage)
    total_s = float(f.seconds.sum())
    errors_native = _centre_errors(f, native_width / width, native_height / height)
    errors_norm = np.where(f.hyp, np.hypot(f.dx_px / f.gt_w, f.dy_px / f.gt_h), np.inf)[f.obj]
    lt_pr, lt_re, lt_f = _long_term(f, n_objects)
    return {
        "n_frames": n_frames,
        "n_objects": n_objects,
        "n_match": n_match,
        "tp": n["TP"],
        "fp": fp,
        "fn": n["FN"],
        "tn": n["TN"],
        "sotp": _ratio(d[matched].sum(), n_match),
        "sota": 1.0 - _ratio(n["FN"] + fp, n_objects),
        "recall": _ratio(n["TP"], n_objects),
        "precision": _ratio(n["TP"], n["TP"] + fp),
        "fpf": _ratio(fp, n_frames),
        "sodp": _ratio(f.iou[matched].sum(), n_match),
        "completeness": completeness,
        "mt": mt,
        "pt": pt,
        "ml": ml,
        "fm": _ratio(n["FN"] + fp, n_objects),
        "frag": _frag(f, t_iou),
        "fps": n_frames / total_s if total_s > 0 else math.nan,
        "tr": _ratio(n_match, n_objects),
        "auc": float(np.mean(_success(f))),
        "p20": _ratio(np.sum(errors_native <= P20_PX), n_objects),
        "np20": _ratio(np.sum(errors_norm <= NP20_THRESHOLD), n_objects),
        "lt_pr": lt_pr,
        "lt_re": lt_re,
        "lt_f": lt_f,
        "coverage": coverage,
        "mt_cov": mt_cov,
        "pt_cov": pt_cov,
        "ml_cov": ml_cov,
        "absence": _ratio(n["TN"], n["TN"] + n["FPa"]),
    }
