"""`report.html`: one self-contained page of a benchmark's results, viewable offline.

Everything is inline (SVG charts, CSS, a few lines of JS for sorting, thumbnails as data URIs); the page
loads nothing from the network. It is built from the output folder alone (`results.json`, the
trajectories, and the clips named in its metadata for ground truth and thumbnails), so
`flycamd report DIR` rebuilds it at any time and `flycamd benchmark --report` writes it after a run.

Sections: the tracker x resolution-group table and the per-clip table (every metric with its direction,
cells coloured per column from worst to best, sortable), the bar grid of every metric, success /
precision / long-term precision-recall curves, breakdowns by the suite's tags, and per run an IoU
timeline over the frames with the tracker's state, its worst span with thumbnails, and a link to its
overlay video when `--videos` made one.
"""

from __future__ import annotations

import argparse
import base64
import csv
import html
import json
import logging
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmark import metrics, report
from benchmark.metrics import DEFINITIONS, METRIC_COLUMNS, P20_PX
from benchmark.plan import scale_ground_truth
from benchmark.replay import Trajectory
from benchmark.report import ALL, nanmean, res_key, summary_by_tracker
from benchmark.scoring import frame_classes, trajectory_from_rows
from flycamd import fileio
from flycamd.core import GroundTruthFrame
from flycamd.errors import DataError, FlycamError

logger = logging.getLogger(__name__)

REPORT_NAME = "report.html"
BAR_METRICS = tuple(c for c in METRIC_COLUMNS if c not in ("n_frames", "n_objects"))
KEY_METRICS = report.KEY_METRICS
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf")
# Frame classes (benchmark.metrics.classify_frames) as timeline bands.
STATE_COLOURS = {"TP": "#c7e9c0", "FPd": "#fdd49e", "FN": "#fcbba1", "FPa": "#dadaeb", "TN": "#f0f0f0",
                 "init": "#9ecae1", "": "#ffffff"}
STATE_NAMES = {"TP": "tracked (TP)", "FPd": "box off target (FPd)", "FN": "lost (FN)",
               "FPa": "box while absent (FPa)", "TN": "absent, no box (TN)", "init": "initialised",
               "": "not scored"}
# The daemon's own state (pipeline / realtime protocols) as a strip under the timeline.
DAEMON_STATE_COLOURS = {"tracking": "#31a354", "lost": "#de2d26", "searching": "#969696"}
THUMB_WIDTH = 200
N_THUMBS = 3


# --- command ----------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `flycamd report`."""
    parser.add_argument("out_dir", metavar="DIR", help="a `flycamd benchmark` output folder")
    parser.add_argument("--no-thumbnails", action="store_true",
                        help="skip the worst-span thumbnails (no clip decoding)")


def main(args: argparse.Namespace) -> int:
    """Write DIR/report.html and print its path."""
    path = write_report(Path(args.out_dir), thumbnails=not args.no_thumbnails)
    print(f"wrote {path.resolve()}")
    return 0


# --- data -------------------------------------------------------------------------------------------


@dataclass
class RunView:
    """What the page shows of one run."""

    row: dict[str, Any]
    stem: str
    size: tuple[int, int]
    native: tuple[int, int]
    trajectory: Trajectory
    gt: list[GroundTruthFrame] | None  # in pixels of `size`; None when the clip could not be reopened
    classes: list[str] | None
    iou: list[float | None] | None  # per frame: IoU when the object is visible (0 without a box)
    worst: tuple[int, int] | None  # 0-based inclusive span of the longest stretch below T_iou


def _cell_value(text: str) -> Any:
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        return text


def read_trajectory(path: Path) -> Trajectory:
    """A trajectory CSV (outputs.TRAJECTORY_COLUMNS) as a Trajectory; DataError naming the file."""
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
        parsed = []
        for row in rows[1:]:
            values = [_cell_value(v) for v in row]
            values[5] = None if values[5] is None else int(values[5])
            parsed.append(values)
        return trajectory_from_rows(parsed)
    except (OSError, ValueError, IndexError) as exc:
        raise DataError(f"{path}: not a benchmark trajectory file ({exc})") from None


def reopen_clip(info: Mapping[str, Any]) -> Any | None:
    """The clip reader of a results.json clip entry, if its content is unchanged; None otherwise."""
    try:
        if info["fmt"] == "synthetic":
            from benchmark.demo import SyntheticClip
            from flycamd.synthetic import SyntheticScene

            match = re.fullmatch(r"synthetic-(\d+)x(\d+)-(\d+)f-seed(-?\d+)", Path(info["path"]).name)
            if not match:
                return None
            w, h, n, seed = (int(v) for v in match.groups())
            clip = SyntheticClip(SyntheticScene(w, h, n, seed=seed), name=info["name"])
        else:
            from benchmark.datasets import open_clip

            clip = open_clip(info["path"], mot_object_id=info.get("object_id"))
        if clip.content_hash() != info["content_hash"]:
            logger.warning("%s: the clip changed since the benchmark; no timelines for it", info["path"])
            return None
        return clip
    except (FlycamError, OSError) as exc:
        logger.warning("%s: cannot reopen the clip (%s); no timelines for it", info.get("path"), exc)
        return None


def per_frame_iou(trajectory: Trajectory, gt: Sequence[GroundTruthFrame]) -> list[float | None]:
    """Per frame: IoU of the tracker's box with a visible object (0 when it has none); None otherwise."""
    out: list[float | None] = []
    for result, g in zip(trajectory.results, gt, strict=True):
        if result is None or not g.has_object:
            out.append(None)
        else:
            out.append(g.box.iou(result.box) if result.has_hypothesis else 0.0)
    return out


def worst_span(iou: Sequence[float | None], t_iou: float) -> tuple[int, int] | None:
    """The longest stretch of consecutive frames with a visible object and IoU < t_iou (first if tied)."""
    best: tuple[int, int] | None = None
    start = None
    for i, value in enumerate([*iou, None]):
        below = value is not None and value < t_iou
        if below and start is None:
            start = i
        elif not below and start is not None:
            if best is None or i - 1 - start > best[1] - best[0]:
                best = (start, i - 1)
            start = None
    return best


def load_runs(out_dir: Path, doc: Mapping[str, Any], clips: Mapping[str, Any]) -> list[RunView]:
    """Every run of results.json with its trajectory and, where the clip reopened, frame data."""
    meta = doc["metadata"]
    t_iou, t_dist = meta["thresholds"]["t_iou"], meta["thresholds"]["t_dist"]
    infos = {c["name"]: c for c in meta["clips"]}
    scaled: dict[tuple[str, int, int], list[GroundTruthFrame]] = {}
    views = []
    for run in doc["runs"]:
        extra = run["extra"]
        info = infos[run["clip"]]
        size, native = (int(run["res"]), int(extra["height"])), (int(info["width"]), int(info["height"]))
        trajectory = read_trajectory(out_dir / extra["trajectory"])
        clip = clips.get(run["clip"])
        gt = classes = iou = worst = None
        if clip is not None:
            key = (run["clip"], *size)
            if key not in scaled:
                scaled[key] = scale_ground_truth(clip.ground_truth, native, size)
            gt = scaled[key]
            classes = frame_classes(trajectory, gt, size, t_dist)
            iou = per_frame_iou(trajectory, gt)
            worst = worst_span(iou, t_iou)
        stem = Path(extra["trajectory"]).stem
        row = {**run, "res_group": extra.get("res_group") or run["res"]}
        if gt is not None:  # long-term data, so summary rows aggregate LT-Pr/Re/F the VOT way
            row[report.LONG_TERM_KEY] = metrics.long_term_data(*trajectory.scored(gt))
        views.append(RunView(row, stem, size, native, trajectory, gt, classes, iou, worst))
    return views


# --- SVG --------------------------------------------------------------------------------------------


def _esc(text: object) -> str:
    return html.escape(str(text), quote=True)


def _num(value: object) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan
    return number


def _fmt(value: object, column: str = "") -> str:
    number = _num(value)
    if math.isnan(number):
        return "–" if value is None or isinstance(value, float) else _esc(value)
    if column in ("n_runs", "n_frames", "n_objects", "n_match", "tp", "fp", "fn", "tn", "frag") and \
            number.is_integer():
        return f"{number:.0f}"
    if column == "fps":
        return f"{number:.1f}"
    return f"{number:.3f}"


def _nice_max(value: float) -> float:
    if not math.isfinite(value) or value <= 0:
        return 1.0
    exp = 10 ** math.floor(math.log10(value))
    for step in (1, 2, 2.5, 5, 10):
        if value <= step * exp:
            return step * exp
    return 10 * exp


def svg_bars(title: str, groups: Sequence[str], series: Sequence[tuple[str, Sequence[float]]],
             width: int = 230, height: int = 160) -> str:
    """A small bar chart: one cluster per group (tracker), one bar per series (resolution group)."""
    left, right, top, bottom = 34, 6, 18, 38
    values = [v for _, vs in series for v in vs if math.isfinite(v)]
    lo = min(0.0, min(values, default=0.0))
    hi = _nice_max(max(values, default=1.0))
    span = hi - lo or 1.0
    plot_w, plot_h = width - left - right, height - top - bottom

    def y(v: float) -> float:
        return top + plot_h * (hi - v) / span

    parts = [f'<svg class="chart" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'viewBox="0 0 {width} {height}" role="img" aria-label="{_esc(title)}">',
             f'<rect width="{width}" height="{height}" fill="#fff"/>',
             f'<text x="{width / 2}" y="12" text-anchor="middle" class="t">{_esc(title)}</text>']
    for frac in (0, 0.5, 1):
        v = lo + span * frac
        parts.append(f'<line x1="{left}" x2="{width - right}" y1="{y(v):.1f}" y2="{y(v):.1f}" class="g"/>'
                     f'<text x="{left - 3}" y="{y(v) + 3:.1f}" text-anchor="end" class="a">{v:.3g}</text>')
    n_groups, n_series = max(1, len(groups)), max(1, len(series))
    slot = plot_w / n_groups
    bar = slot * 0.8 / n_series
    for gi, group in enumerate(groups):
        for si, (name, vs) in enumerate(series):
            v = vs[gi]
            if not math.isfinite(v):
                continue
            x = left + gi * slot + slot * 0.1 + si * bar
            y0, y1 = sorted((y(0.0), y(v)))
            parts.append(f'<rect x="{x:.1f}" y="{y0:.1f}" width="{max(bar - 1, 1):.1f}" '
                         f'height="{max(y1 - y0, 0.5):.1f}" fill="{PALETTE[si % len(PALETTE)]}">'
                         f'<title>{_esc(group)} {_esc(name)}: {v:.4g}</title></rect>')
        cx = left + (gi + 0.5) * slot
        parts.append(f'<text x="{cx:.1f}" y="{height - bottom + 12}" text-anchor="end" class="a" '
                     f'transform="rotate(-35 {cx:.1f} {height - bottom + 12})">{_esc(group)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def svg_lines(title: str, xlabel: str, ylabel: str, lines: Sequence[tuple[str, Sequence[float],
              Sequence[float]]], x_range: tuple[float, float] | None = None, width: int = 420,
              height: int = 300, marker_x: float | None = None) -> str:
    """A line chart with a legend (one line per tracker); y from 0 to 1."""
    left, right, top, bottom = 40, 130, 20, 36
    xs = [x for _, lx, _ in lines for x in lx if math.isfinite(x)]
    x0, x1 = x_range or (min(xs, default=0.0), max(xs, default=1.0))
    x1 = x1 if x1 > x0 else x0 + 1.0
    plot_w, plot_h = width - left - right, height - top - bottom

    def px(x: float) -> float:
        return left + plot_w * (x - x0) / (x1 - x0)

    def py(v: float) -> float:
        return top + plot_h * (1.0 - v)

    parts = [f'<svg class="chart" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'viewBox="0 0 {width} {height}" role="img" aria-label="{_esc(title)}">',
             f'<rect width="{width}" height="{height}" fill="#fff"/>',
             f'<text x="{left + plot_w / 2}" y="13" text-anchor="middle" class="t">{_esc(title)}</text>',
             f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" stroke="#999"/>']
    for frac in (0, 0.25, 0.5, 0.75, 1):
        parts.append(f'<line x1="{left}" x2="{left + plot_w}" y1="{py(frac):.1f}" y2="{py(frac):.1f}" '
                     f'class="g"/><text x="{left - 4}" y="{py(frac) + 3:.1f}" text-anchor="end" '
                     f'class="a">{frac:g}</text>')
        xv = x0 + (x1 - x0) * frac
        parts.append(f'<text x="{px(xv):.1f}" y="{top + plot_h + 12}" text-anchor="middle" '
                     f'class="a">{xv:.3g}</text>')
    parts.append(f'<text x="{left + plot_w / 2}" y="{height - 4}" text-anchor="middle" class="a">'
                 f'{_esc(xlabel)}</text><text x="10" y="{top + plot_h / 2}" text-anchor="middle" class="a" '
                 f'transform="rotate(-90 10 {top + plot_h / 2})">{_esc(ylabel)}</text>')
    if marker_x is not None:
        parts.append(f'<line x1="{px(marker_x):.1f}" x2="{px(marker_x):.1f}" y1="{top}" '
                     f'y2="{top + plot_h}" stroke="#888" stroke-dasharray="2,2"/>')
    for i, (name, lx, ly) in enumerate(lines):
        colour = PALETTE[i % len(PALETTE)]
        pts = " ".join(f"{px(x):.1f},{py(min(max(v, 0.0), 1.0)):.1f}" for x, v in zip(lx, ly, strict=True)
                       if math.isfinite(x) and math.isfinite(v))
        if pts.count(" ") == 0 and pts:
            cx, cy = pts.split(",")
            parts.append(f'<circle cx="{cx}" cy="{cy}" r="3" fill="{colour}"/>')
        elif pts:
            parts.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" stroke-width="1.6"/>')
        ly_ = top + 10 + 14 * i
        parts.append(f'<line x1="{width - right + 8}" x2="{width - right + 22}" y1="{ly_}" y2="{ly_}" '
                     f'stroke="{colour}" stroke-width="2"/><text x="{width - right + 26}" y="{ly_ + 3}" '
                     f'class="a">{_esc(name)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def svg_timeline(view: RunView, t_iou: float, width: int = 900, height: int = 64) -> str:
    """Per-frame IoU of one run over bands of the tracker's state; the worst span outlined."""
    assert view.classes is not None and view.iou is not None
    n = max(1, len(view.classes))
    left, top, plot_h = 4, 4, height - 8
    plot_w = width - 2 * left
    fw = plot_w / n
    parts = [f'<svg class="chart timeline" xmlns="http://www.w3.org/2000/svg" width="{width}" '
             f'height="{height}" viewBox="0 0 {width} {height}" role="img" aria-label="IoU timeline">',
             f'<rect width="{width}" height="{height}" fill="#fff"/>']
    start = 0
    for i in range(1, n + 1):
        if i == n or view.classes[i] != view.classes[start]:
            state = view.classes[start]
            parts.append(f'<rect x="{left + start * fw:.2f}" y="{top}" width="{(i - start) * fw:.2f}" '
                         f'height="{plot_h}" fill="{STATE_COLOURS.get(state, "#fff")}"><title>frames '
                         f'{start + 1}-{i}: {_esc(STATE_NAMES.get(state, state))}</title></rect>')
            start = i
    ty = top + plot_h * (1 - t_iou)
    parts.append(f'<line x1="{left}" x2="{left + plot_w}" y1="{ty:.1f}" y2="{ty:.1f}" stroke="#888" '
                 'stroke-dasharray="3,3"/>')
    segment: list[str] = []
    segments = []
    for i, v in enumerate([*view.iou, None]):
        if v is None:
            if segment:
                segments.append(segment)
            segment = []
        else:
            segment.append(f"{left + (i + 0.5) * fw:.1f},{top + plot_h * (1 - v):.1f}")
    for seg in segments:
        parts.append(f'<polyline points="{" ".join(seg)}" fill="none" stroke="#08306b" stroke-width="1.2"/>')
    if view.worst is not None:
        a, b = view.worst
        parts.append(f'<rect x="{left + a * fw:.2f}" y="{top}" width="{(b - a + 1) * fw:.2f}" '
                     f'height="{plot_h}" fill="none" stroke="#d62728" stroke-width="1.5"/>')
    states = view.trajectory.states
    if states and len(states) == n:
        start = 0
        for i in range(1, n + 1):
            if i == n or states[i] != states[start]:
                state = str(states[start] or "")
                colour = DAEMON_STATE_COLOURS.get(state, "#ffffff")
                parts.append(f'<rect x="{left + start * fw:.2f}" y="{height - 4}" '
                             f'width="{(i - start) * fw:.2f}" height="4" fill="{colour}"><title>frames '
                             f'{start + 1}-{i}: daemon state {_esc(state)}</title></rect>')
                start = i
    parts.append("</svg>")
    return "".join(parts)


# --- tables -----------------------------------------------------------------------------------------


def _scale(values: Sequence[float], direction: str) -> list[str]:
    """Background colours from worst (red) to best (green) of one column; '' where not comparable."""
    finite = [v for v in values if math.isfinite(v)]
    if direction not in ("higher", "lower") or len(finite) < 2 or max(finite) == min(finite):
        return [""] * len(values)
    lo, hi = min(finite), max(finite)
    out = []
    for v in values:
        if not math.isfinite(v):
            out.append("")
            continue
        t = (v - lo) / (hi - lo)
        t = t if direction == "higher" else 1 - t
        out.append(f"hsl({120 * t:.0f},65%,82%)")
    return out


def html_table(rows: Sequence[Mapping[str, Any]], keys: Sequence[str], metrics: Sequence[str],
               table_id: str) -> str:
    """A sortable table: key columns, then metric columns (header with direction, colour-scaled)."""
    head = "".join(f'<th data-type="text">{_esc(k)}</th>' for k in keys)
    head += "".join(f'<th data-type="num" title="{_esc(DEFINITIONS[m].definition)}">'
                    f'{_esc(DEFINITIONS[m].header if m in DEFINITIONS else m)}</th>' for m in metrics)
    colours = {m: _scale([_num(r.get(m)) for r in rows],
                         DEFINITIONS[m].direction if m in DEFINITIONS else "none") for m in metrics}
    body = []
    for i, row in enumerate(rows):
        cells = "".join(f"<td>{_esc(row.get(k))}</td>" for k in keys)
        for m in metrics:
            v = _num(row.get(m))
            style = f' style="background:{colours[m][i]}"' if colours[m][i] else ""
            cells += f'<td data-v="{"" if math.isnan(v) else repr(v)}"{style}>{_fmt(row.get(m), m)}</td>'
        body.append(f"<tr>{cells}</tr>")
    return (f'<table class="sortable" id="{_esc(table_id)}"><thead><tr>{head}</tr></thead>'
            f'<tbody>{"".join(body)}</tbody></table>')


def _group_means(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Mean of every metric per distinct value of `keys` (order of first appearance)."""
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in keys), []).append(row)
    out = []
    for values, members in groups.items():
        mean = {m: nanmean(_num(r.get(m)) for r in members) for m in METRIC_COLUMNS}
        out.append({**dict(zip(keys, values, strict=True)), "n_runs": len(members), **mean})
    return out


# --- curves -----------------------------------------------------------------------------------------


def lt_curve(views: Sequence[RunView], n_points: int = 60) -> tuple[list[float], list[float], float]:
    """Long-term precision-recall curve of a tracker's runs, averaged over runs at each confidence
    threshold (the VOT-LT way); returns (recall, precision, max F). Confidence None counts as 1."""
    per_run = []
    for view in views:
        if view.iou is None or view.gt is None:
            continue
        conf, iou = [], []
        n_objects = sum(1 for r, g in zip(view.trajectory.results, view.gt, strict=True)
                        if r is not None and g.has_object)
        for result, g in zip(view.trajectory.results, view.gt, strict=True):
            if result is not None and result.has_hypothesis:
                conf.append(1.0 if result.confidence is None else float(result.confidence))
                iou.append(g.box.iou(result.box) if g.has_object else 0.0)
        if n_objects:
            per_run.append((np.asarray(conf), np.asarray(iou), n_objects))
    all_conf = np.concatenate([c for c, _, _ in per_run]) if per_run else np.zeros(0)
    if not all_conf.size:
        return [], [], math.nan
    taus = np.unique(np.quantile(all_conf, np.linspace(0, 1, n_points)))
    pr, re = [], []
    for tau in taus:
        prs, res = [], []
        for conf, iou, n_objects in per_run:
            sel = conf >= tau
            prs.append(float(iou[sel].mean()) if sel.any() else math.nan)
            res.append(float(iou[sel].sum()) / n_objects)
        pr.append(nanmean(prs))
        re.append(nanmean(res))
    f = [2 * p * r / (p + r) if math.isfinite(p) and p + r > 0 else math.nan for p, r in zip(pr, re,
                                                                                                strict=True)]
    finite = [v for v in f if math.isfinite(v)]
    return re, pr, max(finite) if finite else math.nan


def run_curves(view: RunView) -> dict[str, tuple[list[float], list[float]]]:
    """Success and precision curves of one run (as `benchmark.scoring.score` computes them)."""
    assert view.gt is not None
    gt, hyp = view.trajectory.scored(view.gt)
    scale = (view.native[0] / view.size[0], view.native[1] / view.size[1])
    out = {}
    for name, (x, y) in (("success", metrics.success_curve(gt, hyp)),
                         ("precision", metrics.precision_curve(gt, hyp, scale=scale))):
        out[name] = (list(map(float, np.asarray(x))), list(map(float, np.asarray(y))))
    return out


def mean_curve(views: Sequence[RunView], name: str) -> tuple[list[float], list[float]]:
    """A curve averaged over runs (runs whose curve is undefined, e.g. no object, skipped)."""
    xs, ys = None, []
    for view in views:
        if view.gt is None:
            continue
        x, y = run_curves(view)[name]
        arr = np.asarray(y, float)
        if arr.size and not np.all(np.isnan(arr)):
            xs = x
            ys.append(arr)
    if xs is None:
        return [], []
    return xs, list(map(float, np.nanmean(np.vstack(ys), axis=0)))


# --- thumbnails -------------------------------------------------------------------------------------


def _frames_at(clip: Any, indices: set[int]) -> dict[int, np.ndarray]:
    """The clip's native frames at these 0-based indices (image clips read only those files)."""
    out: dict[int, np.ndarray] = {}
    if not indices:
        return out
    images = getattr(clip, "images", ())
    if images:
        from benchmark.datasets.clip import read_image

        return {i: read_image(images[i]) for i in sorted(indices) if i < len(images)}
    last = max(indices)
    for i, frame in enumerate(clip.frames()):
        if i in indices:
            out[i] = frame
        if i >= last:
            break
    return out


def _thumb_indices(span: tuple[int, int]) -> list[int]:
    a, b = span
    return sorted({a, (a + b) // 2, b})[:N_THUMBS]


def _thumbnail(frame: np.ndarray, view: RunView, index: int) -> str:
    """A JPEG data URI of one frame (native), ground truth in green, the tracker's box in red."""
    import cv2

    from flycamd.overlay import GREEN, RED, draw_box

    image = frame.copy()
    assert view.gt is not None
    g = view.gt[index]  # boxes are in pixels of the evaluated size; the frame is native
    if g.box is not None:
        draw_box(image, g.box.rescaled(view.size, view.native), GREEN, "", 2)
    result = view.trajectory.results[index]
    if result is not None and result.box is not None:
        draw_box(image, result.box.rescaled(view.size, view.native), RED, "", 2)
    h = max(1, round(image.shape[0] * THUMB_WIDTH / image.shape[1]))
    small = cv2.resize(image, (THUMB_WIDTH, h), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 70])
    return "data:image/jpeg;base64," + base64.b64encode(data.tobytes()).decode() if ok else ""


def make_thumbnails(views: Sequence[RunView], clips: Mapping[str, Any]) -> dict[tuple[str, int], str]:
    """(run stem, frame index) -> data URI, for the worst span of every run; each clip decoded once."""
    wanted: dict[str, set[int]] = {}
    for view in views:
        if view.worst is not None:
            wanted.setdefault(view.row["clip"], set()).update(_thumb_indices(view.worst))
    out: dict[tuple[str, int], str] = {}
    for name, indices in wanted.items():
        try:
            frames = _frames_at(clips[name], indices)
        except (FlycamError, OSError) as exc:
            logger.warning("%s: no thumbnails (%s)", name, exc)
            continue
        for view in views:
            if view.row["clip"] == name and view.worst is not None:
                for i in _thumb_indices(view.worst):
                    if i in frames:
                        out[(view.stem, i)] = _thumbnail(frames[i], view, i)
    return out


# --- page -------------------------------------------------------------------------------------------


CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:16px;color:#222;background:#fafafa}
h1{font-size:20px}h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ccc}h3{font-size:14px}
table{border-collapse:collapse;font-size:12px;background:#fff;margin:6px 0}
th,td{border:1px solid #ddd;padding:2px 5px;text-align:right;white-space:nowrap}
th{background:#eee;cursor:pointer;user-select:none;position:sticky;top:0}
th[data-dir=asc]::after{content:" \\25B2"}th[data-dir=desc]::after{content:" \\25BC"}
td:first-child,th:first-child{text-align:left}
.wrap{overflow-x:auto}.grid{display:flex;flex-wrap:wrap;gap:6px}
.chart .t{font-size:11px;font-weight:600}.chart .a{font-size:9px;fill:#444}.chart .g{stroke:#e5e5e5}
.run{background:#fff;border:1px solid #ddd;padding:6px 10px;margin:8px 0}
.thumbs img{margin-right:6px;border:1px solid #ccc}.legend span{display:inline-block;padding:0 6px;
margin-right:4px;border:1px solid #ccc;font-size:11px}.note{color:#666;font-size:12px}
"""

JS = """
document.querySelectorAll('table.sortable').forEach(function (table) {
  table.querySelectorAll('th').forEach(function (th, col) {
    th.addEventListener('click', function () {
      var asc = th.dataset.dir !== 'asc';
      table.querySelectorAll('th').forEach(function (h) { delete h.dataset.dir; });
      th.dataset.dir = asc ? 'asc' : 'desc';
      var num = th.dataset.type === 'num';
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      function key(row) {
        var cell = row.cells[col];
        if (!num) return cell.textContent;
        var v = cell.dataset.v;
        return v === '' || v === undefined ? NaN : parseFloat(v);
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (num) {
          if (isNaN(x) && isNaN(y)) return 0;
          if (isNaN(x)) return 1;
          if (isNaN(y)) return -1;
          return asc ? x - y : y - x;
        }
        return asc ? x.localeCompare(y) : y.localeCompare(x);
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
"""


def _res_label(value: Any) -> str:
    key = res_key(value)
    return "mean" if value == ALL else (f"{key} px" if isinstance(key, int) else str(key))


def _bar_grid(rows: Sequence[Mapping[str, Any]]) -> str:
    summary = summary_by_tracker(rows)
    trackers = list(dict.fromkeys(str(r["tracker"]) for r in summary))
    groups = list(dict.fromkeys(r["res"] for r in summary if r["res"] != ALL)) + [ALL]
    value = {(str(r["tracker"]), r["res"]): r for r in summary}
    legend = "".join(f'<span style="background:{PALETTE[i % len(PALETTE)]};color:#fff">'
                     f'{_esc(_res_label(g))}</span>' for i, g in enumerate(groups))
    charts = []
    for metric in BAR_METRICS:
        series = [(_res_label(g), [_num(value.get((t, g), {}).get(metric)) for t in trackers])
                  for g in groups]
        charts.append(svg_bars(DEFINITIONS[metric].header, trackers, series))
    return f'<p class="legend">resolution group: {legend}</p><div class="grid">{"".join(charts)}</div>'


def _curves(views: Sequence[RunView]) -> str:
    success, precision, lt = [], [], []
    for tracker in dict.fromkeys(v.row["tracker"] for v in views):
        mine = [v for v in views if v.row["tracker"] == tracker]
        x, y = mean_curve(mine, "success")
        if x:
            success.append((f"{tracker} [AUC {nanmean(y):.3f}]", x, y))
        x, y = mean_curve(mine, "precision")
        if x:
            p20 = float(np.interp(P20_PX, x, y))
            precision.append((f"{tracker} [P20 {p20:.3f}]", x, y))
        re, pr, f = lt_curve(mine)
        if re:
            lt.append((f"{tracker} [F {f:.3f}]", re, pr))
    return ('<div class="grid">'
            + svg_lines("success plot", "overlap threshold (IoU)", "success rate", success, (0.0, 1.0))
            + svg_lines("precision plot", "centre error threshold (px, native)", "precision", precision,
                        marker_x=P20_PX)
            + svg_lines("long-term precision / recall", "recall", "precision", lt, (0.0, 1.0))
            + "</div>")


def _tag_sections(rows: Sequence[Mapping[str, Any]], clip_tags: Mapping[str, Mapping[str, str]]) -> str:
    keys = sorted({k for tags in clip_tags.values() for k in tags})
    parts = []
    for key in keys:
        tagged = [{**r, key: clip_tags.get(r["clip"], {}).get(key, "(none)")} for r in rows]
        if len({r[key] for r in tagged}) < 2:
            continue
        table = html_table(_group_means(tagged, (key, "tracker")), (key, "tracker", "n_runs"), KEY_METRICS,
                           f"tag-{key}")
        parts.append(f"<h3>by {_esc(key)} (mean over runs)</h3><div class='wrap'>{table}</div>")
    if not parts:
        return "<p class='note'>No tag with two or more values (tags come from the suite file).</p>"
    return "".join(parts)


def _run_section(view: RunView, t_iou: float, thumbs: Mapping[tuple[str, int], str], out_dir: Path) -> str:
    row = view.row
    title = f"{row['clip']} · {row['res']} px · {row['tracker']} · {row['protocol']} · run {row['run']}"
    summary = " · ".join(f"{DEFINITIONS[m].title} {_fmt(row.get(m), m)}" for m in ("sota", "auc", "lt_f"))
    parts = [f'<div class="run" id="run-{_esc(view.stem)}"><h3>{_esc(title)}</h3>'
             f'<p class="note">{_esc(summary)}</p>']
    if view.classes is None:
        parts.append("<p class='note'>The clip could not be reopened: no timeline.</p>")
    else:
        parts.append(svg_timeline(view, t_iou))
        if view.worst is None:
            parts.append(f"<p class='note'>No frame with a visible object below IoU {t_iou}.</p>")
        else:
            a, b = view.worst
            imgs = "".join(f'<img src="{thumbs[(view.stem, i)]}" alt="frame {i + 1}" title="frame {i + 1}">'
                           for i in _thumb_indices(view.worst) if (view.stem, i) in thumbs)
            parts.append(f"<p>worst span: frames {a + 1}-{b + 1} ({b - a + 1} frames with IoU &lt; {t_iou})"
                         f"</p><div class='thumbs'>{imgs}</div>")
    video = out_dir / "videos" / f"{view.stem}.mp4"
    if video.exists():
        parts.append(f'<p><a href="videos/{_esc(video.name)}">overlay video</a></p>')
    parts.append("</div>")
    return "".join(parts)


def render(out_dir: Path, doc: Mapping[str, Any], views: Sequence[RunView],
           thumbs: Mapping[tuple[str, int], str]) -> str:
    """The page's HTML."""
    meta = doc["metadata"]
    t_iou = meta["thresholds"]["t_iou"]
    rows = [v.row | {"res": v.row["res_group"]} for v in views]
    tracker_rows = report.summary_by_tracker(rows)
    for r in tracker_rows:
        r["res"] = _res_label(r["res"])
    clip_rows = report.summary_by_clip(rows)
    legend = "".join(f'<span style="background:{c}">{_esc(STATE_NAMES[s])}</span>'
                     for s, c in STATE_COLOURS.items())
    daemon = "".join(f'<span style="background:{c};color:#fff">{_esc(s)}</span>'
                     for s, c in DAEMON_STATE_COLOURS.items())
    v = meta.get("versions", {})
    info = (f"{len(views)} runs on {len(meta['clips'])} clip(s); protocol {meta['protocol']['name']}; "
            f"T_iou {t_iou}, T_dist {meta['thresholds']['t_dist']}; flycamd {v.get('flycamd')}, "
            f"OpenCV {v.get('opencv')}")
    clip_tags = {c["name"]: c.get("tags", {}) for c in meta["clips"]}
    curves = _curves(views)
    tracker_table = html_table(tracker_rows, report.TRACKER_TABLE_KEYS, METRIC_COLUMNS, "tbl-trackers")
    clip_table = html_table(clip_rows, report.CLIP_TABLE_KEYS, METRIC_COLUMNS, "tbl-clips")
    return "".join([
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta http-equiv='Content-Security-Policy' content=\"default-src 'none'; img-src data:; "
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'; media-src 'self'\">",
        f"<title>FlyCam benchmark report</title><style>{CSS}</style></head><body>",
        f"<h1>FlyCam benchmark report</h1><p class='note'>{_esc(info)}</p>",
        "<p><a href='#trackers'>trackers</a> · <a href='#clips'>per clip</a> · "
        "<a href='#bars'>bar grid</a> · "
        "<a href='#curves'>curves</a> · <a href='#tags'>tags</a> · <a href='#runs'>runs</a></p>",
        "<h2 id='trackers'>Tracker × resolution group</h2><p class='note'>Click a header to sort. Cells "
        "are coloured per column from worst (red) to best (green) by the metric's direction.</p>",
        f"<div class='wrap'>{tracker_table}</div><h2 id='clips'>Per clip</h2>",
        f"<div class='wrap'>{clip_table}</div>",
        f"<h2 id='bars'>Every metric by tracker and resolution group</h2>{_bar_grid(rows)}",
        f"<h2 id='curves'>Curves (mean over runs)</h2>{curves}",
        f"<h2 id='tags'>Breakdowns by tag</h2>{_tag_sections(rows, clip_tags)}",
        f"<h2 id='runs'>Runs</h2><p class='legend'>tracker state: {legend} · line: IoU with the ground "
        f"truth (dashed: T_iou {t_iou}) · red outline: worst span · bottom strip (pipeline and realtime "
        f"protocols): the daemon's state, {daemon}</p>",
        "".join(_run_section(view, t_iou, thumbs, out_dir) for view in views),
        f"<script>{JS}</script></body></html>\n",
    ])


def write_report(out_dir: Path, clips: Sequence[Any] | None = None, thumbnails: bool = True) -> Path:
    """Write OUT/report.html from the output folder; `clips` (readers, by name) saves reopening them."""
    results = out_dir / "results.json"
    try:
        doc = json.loads(results.read_text(encoding="utf-8"))
        if not isinstance(doc["metadata"]["clips"], list) or not isinstance(doc["runs"], list):
            raise TypeError("clips and runs must be lists")
    except FileNotFoundError:
        raise FlycamError(f"{results}: not found; run `flycamd benchmark ... --out {out_dir}` "
                          "first") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{results}: not a benchmark results file ({exc})") from None
    given = {c.name: c for c in clips or ()}
    readers = {}
    for info in doc["metadata"]["clips"]:
        clip = given.get(info["name"]) or reopen_clip(info)
        if clip is not None:
            readers[info["name"]] = clip
    views = load_runs(out_dir, doc, readers)
    thumbs = make_thumbnails(views, readers) if thumbnails else {}
    path = out_dir / REPORT_NAME
    fileio.write_atomic(path, render(out_dir, doc, views, thumbs))
    logger.info("wrote %s", path)
    return path
