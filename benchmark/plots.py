"""PNG plots of benchmark results: a bar-chart grid of every metric, and success / precision curves.

matplotlib is optional (the `report` extra) and imported only when a plot is drawn; figures are made
with the object API on the Agg canvas, so no global pyplot state or display is involved.
"""

from __future__ import annotations

import io
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.metrics import DEFINITIONS, METRIC_COLUMNS, P20_PX
from benchmark.report import ALL, summary_by_tracker
from flycamd import fileio
from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)

# Clip properties, not tracker results: the same for every tracker, so not worth a chart.
GRID_METRICS: tuple[str, ...] = tuple(c for c in METRIC_COLUMNS if c not in ("n_frames", "n_objects"))
GRID_COLUMNS = 5


def _figure(**kwargs: Any) -> Any:
    """A matplotlib Figure on the Agg canvas; FlycamError with the install hint if matplotlib is missing."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise FlycamError(
            "plots need matplotlib: install the report extra: pip install 'flycamd[report]'"
        ) from None
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: str | Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    fileio.write_atomic(Path(path), buf.getvalue())
    logger.info("wrote %s", path)


def _group_label(group: object) -> str:
    """Legend text of a summary group: 'native', '640 px', 'native on the 640 px clips', 'mean'."""
    text = str(group)
    if group == ALL:
        return "mean of all runs"
    if "@" in text:
        res, _, clips = text.partition("@")
        return f"{res} on the {clips} px clips"
    return text if not text.isdigit() else f"{text} px"


LOG_METRICS = frozenset({"fps"})  # spans orders of magnitude (KCF ~1000 fps, CSRT ~40): log axis


def plot_metric_grid(
    rows: Sequence[Mapping[str, object]], path: str | Path, metrics: Sequence[str] = GRID_METRICS
) -> None:
    """One bar chart per metric: per tracker, a bar per resolution group and one for the tracker mean.

    The groups are the summary's rows, so a resolution that covers fewer clips than `native` has the
    `native@RES` bar (native on the same clips) beside it. FPS is drawn on a log axis.
    """
    _save(metric_grid_figure(rows, path, metrics), path)


def metric_grid_figure(rows: Sequence[Mapping[str, object]], path: str | Path = "",
                       metrics: Sequence[str] = GRID_METRICS) -> Any:
    """The figure of `plot_metric_grid` (one axis per metric, in order), not saved."""
    summary = summary_by_tracker(rows)
    if not summary:
        raise FlycamError(f"plot {path}: no result rows to plot")
    trackers = list(dict.fromkeys(str(r["tracker"]) for r in summary))
    groups = list(dict.fromkeys(r["res"] for r in summary if r["res"] != ALL)) + [ALL]
    value = {(str(r["tracker"]), r["res"]): r for r in summary}
    n_rows = math.ceil(len(metrics) / GRID_COLUMNS)
    # Fixed margins rather than the constrained layout engine: the same look, a second less to draw.
    height_in = 2.6 * n_rows + 0.6
    legend_in = 0.45 + 0.2 * math.ceil(len(groups) / 4)
    fig = _figure(figsize=(3.2 * GRID_COLUMNS, height_in))
    fig.subplots_adjust(left=0.04, right=0.99, bottom=0.7 / height_in, top=1 - (legend_in + 0.3) / height_in,
                        wspace=0.28, hspace=0.8)
    axes = fig.subplots(n_rows, GRID_COLUMNS, squeeze=False).ravel()
    x = np.arange(len(trackers))
    width = 0.8 / len(groups)
    for ax, metric in zip(axes, metrics, strict=False):
        positive = False
        for j, group in enumerate(groups):
            heights = [value.get((t, group), {}).get(metric, math.nan) for t in trackers]
            positive = positive or any(h > 0 for h in heights if isinstance(h, (int, float)))
            label = _group_label(group)
            ax.bar(x + (j - (len(groups) - 1) / 2) * width, heights, width, label=label, color=f"C{j}")
        log = metric in LOG_METRICS and positive  # (a log axis needs a positive value to show)
        ax.set_title(DEFINITIONS[metric].header + (" (log)" if log else ""), fontsize=10)
        if log:
            ax.set_yscale("log")
        ax.set_xticks(x, trackers, rotation=45, ha="right", fontsize=8)
        ax.tick_params(axis="y", labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[len(metrics) :]:
        ax.set_visible(False)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncols=min(len(groups), 4), title="resolution",
               fontsize=9, title_fontsize=9, frameon=False)
    return fig


def _fmt(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.3f}"


def _auc(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.mean(y))


def _p20(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.interp(P20_PX, x, y))


# kind -> (x label, y label, name of the figure in the legend, how to get it from a curve)
_CURVES: dict[str, tuple[str, str, str, Callable[[np.ndarray, np.ndarray], float]]] = {
    "success": ("overlap threshold (IoU)", "success rate", "AUC", _auc),
    "precision": ("centre error threshold (px, native)", "precision", "P20", _p20),
}


def _plot_curve_kind(
    curves: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]], kind: str, path: str | Path
) -> None:
    """One plot of `kind` curves, best tracker first in the legend, a fixed colour per tracker."""
    xlabel, ylabel, name, figure = _CURVES[kind]
    data = {t: tuple(np.asarray(v, float) for v in c[kind]) for t, c in curves.items()}
    score = {t: figure(*xy) for t, xy in data.items()}
    fig = _figure(figsize=(6.4, 4.8))
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.11, top=0.93)
    ax = fig.subplots()
    for i, tracker in sorted(enumerate(data), key=lambda it: -np.nan_to_num(score[it[1]], nan=-1.0)):
        ax.plot(*data[tracker], color=f"C{i % 10}", label=f"{tracker} [{name} {_fmt(score[tracker])}]")
    if kind == "precision":
        ax.axvline(P20_PX, color="grey", linestyle=":", linewidth=1)
    ax.set(xlabel=xlabel, ylabel=ylabel, ylim=(0, 1.02), title=f"{ylabel} plot")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right" if kind == "success" else "lower right")
    _save(fig, path)


def plot_curves(
    curves: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    path_success: str | Path,
    path_precision: str | Path,
) -> None:
    """Success (AUC in the legend) and precision (P20 in the legend) plots, one line per tracker."""
    if not curves:
        raise FlycamError(f"plot {path_success}: no curves to plot")
    for tracker, c in curves.items():
        if "success" not in c or "precision" not in c:
            raise FlycamError(f"plot: curves of {tracker!r} need 'success' and 'precision', got {sorted(c)}")
    _plot_curve_kind(curves, "success", path_success)
    _plot_curve_kind(curves, "precision", path_precision)
