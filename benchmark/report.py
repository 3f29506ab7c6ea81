"""Summary tables of benchmark results: NaN-aware means per tracker x resolution and per clip.

Input rows are dicts with the keys of results.csv (clip, res, tracker, protocol, run, t_iou, t_dist and
every metric column); values may be numbers or the strings read back from the CSV (empty = NaN).
Optional keys that results.csv does not have: `LONG_TERM_KEY` (a run's `metrics.LongTermData`: summary
rows then take LT-Pr/Re/F the VOT-LT way instead of the mean of the runs' own values) and
`DIFFERS_KEY` (True for a run whose trajectory differs from its repeats).

Every summary row says which clips it covers (`n_clips`); where a resolution group covers fewer clips
than the tracker's `native` group (e.g. `640` skips clips narrower than 640 px), a row
`native@640` beside it holds the native result on exactly those clips, so the two compare like with
like. With several runs per job, the CSV has each key metric's spread over the run numbers
(`<metric>_std`, `_min`, `_max`: the row's mean over its clips for run 1, run 2, ...) and `n_differ`.
"""

from __future__ import annotations

import csv
import io
import logging
import math
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from benchmark.metrics import DEFINITIONS, METRIC_COLUMNS, definitions_markdown, long_term_aggregate
from flycamd import fileio
from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)

ALL = "all"  # the res (or tracker) value of a mean over every group
NATIVE = "native"
TRACKER_TABLE_KEYS = ("tracker", "res", "n_clips", "n_runs")
CLIP_TABLE_KEYS = ("clip", "res", "tracker", "n_runs")
MISSING = "–"  # how NaN shows in Markdown tables
LONG_TERM_KEY = "_long_term"
DIFFERS_KEY = "_differs"
LONG_TERM_COLUMNS = ("lt_pr", "lt_re", "lt_f")
# The metrics of the Markdown tables and the terminal (the CSV files have every metric).
KEY_METRICS = ("sota", "recall", "precision", "fpf", "sodp", "completeness", "coverage", "absence", "auc",
               "p20", "lt_f", "fps")
SPREAD_STATS = ("std", "min", "max")


def _number(row: Mapping[str, object], key: str, index: int) -> float:
    """A metric value as float (None or '' -> NaN); FlycamError naming the row and key otherwise."""
    if key not in row:
        raise FlycamError(f"result row {index}: missing key {key!r}")
    value = row[key]
    if value is None or value == "":
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        raise FlycamError(f"result row {index}: {key}={value!r} is not a number") from None


def nanmean(values: Iterable[float]) -> float:
    """Mean ignoring NaN; NaN when every value is NaN (or there is none)."""
    kept = [v for v in values if not math.isnan(v)]
    return math.fsum(kept) / len(kept) if kept else math.nan


def res_key(value: object) -> int | str:
    """Resolution group of a row: the evaluated width as int, or the text as given (e.g. 'native')."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return str(value)
    return int(number) if number.is_integer() else str(value)


def _res_order(key: int | str) -> tuple[int, float, str]:
    """'native' first, then the largest width first, then other non-numeric groups by name."""
    if key == "native":
        return (0, 0.0, "")
    return (1, -key, "") if isinstance(key, int) else (2, 0.0, key)


def native_label(group: object) -> str:
    """The res label of the native result on the clips of `group` (e.g. 'native@640')."""
    return f"{NATIVE}@{group}"


def _spread(rows: Sequence[Mapping[str, object]], members: Sequence[int]) -> dict[str, float]:
    """Per key metric: std (population), min, max over run numbers of the mean over the group's clips."""
    by_run: dict[str, list[int]] = {}
    for i in members:
        by_run.setdefault(str(rows[i].get("run", "")), []).append(i)
    out: dict[str, float] = {}
    if len(by_run) < 2:
        return out
    for col in KEY_METRICS:
        per_run = np.array([nanmean(_number(rows[i], col, i + 1) for i in idx) for idx in by_run.values()])
        finite = per_run[~np.isnan(per_run)]
        if finite.size:  # equal values have std 0 exactly (the mean of three equal floats may not be them)
            low, high = finite.min(), finite.max()
            stats = (finite.std() if high > low else 0.0, low, high)
        else:
            stats = (math.nan,) * 3
        out.update({f"{col}_{name}": float(v) for name, v in zip(SPREAD_STATS, stats, strict=True)})
    return out


def _group_row(rows: Sequence[Mapping[str, object]], members: Sequence[int]) -> dict[str, object]:
    """n_runs, n_clips, the NaN-aware mean of every metric, VOT-LT long-term figures, spread over runs."""
    means: dict[str, object] = {"n_clips": len({str(rows[i].get("clip", "")) for i in members}),
                                "n_runs": len(members)}
    for col in METRIC_COLUMNS:
        means[col] = nanmean(_number(rows[i], col, i + 1) for i in members)
    if all(LONG_TERM_KEY in rows[i] for i in members):
        lt = long_term_aggregate([rows[i][LONG_TERM_KEY] for i in members])  # type: ignore[misc]
        means.update(dict(zip(LONG_TERM_COLUMNS, lt, strict=True)))
    means["n_differ"] = sum(1 for i in members if rows[i].get(DIFFERS_KEY))
    means.update(_spread(rows, members))
    return means


def _groups(rows: Sequence[Mapping[str, object]],
            key: Callable[[Mapping[str, object]], Hashable]) -> dict[Hashable, list[int]]:
    groups: dict[Hashable, list[int]] = {}
    for i, row in enumerate(rows):
        groups.setdefault(key(row), []).append(i)
    return groups


def _group_means(
    rows: Sequence[Mapping[str, object]], key: Callable[[Mapping[str, object]], Hashable]
) -> dict[Hashable, dict[str, object]]:
    """Per group (in order of first appearance): the summary row of its members."""
    return {k: _group_row(rows, members) for k, members in _groups(rows, key).items()}


def _require(rows: Sequence[Mapping[str, object]], keys: Sequence[str]) -> None:
    """FlycamError naming the first row (1-based) that lacks one of `keys`."""
    for i, row in enumerate(rows, 1):
        for key in keys:
            if key not in row:
                raise FlycamError(f"result row {i}: missing key {key!r}")


def summary_by_tracker(rows: Sequence[Mapping[str, object]]) -> list[dict[str, object]]:
    """Per tracker (in order of appearance): one row per resolution (native first, then largest first),
    each followed by `native@RES` when it covers fewer clips than the native row, then res='all'."""
    _require(rows, ("tracker", "res"))
    by_res = _groups(rows, lambda r: (str(r["tracker"]), res_key(r["res"])))
    by_tracker = _groups(rows, lambda r: str(r["tracker"]))
    out: list[dict[str, object]] = []
    for tracker, all_members in by_tracker.items():
        keys = sorted((k for k in by_res if k[0] == tracker), key=lambda k: _res_order(k[1]))
        native = by_res.get((tracker, NATIVE), [])
        native_clips = {str(rows[i].get("clip", "")) for i in native}
        for k in keys:
            out.append({"tracker": tracker, "res": k[1], **_group_row(rows, by_res[k])})
            clips = {str(rows[i].get("clip", "")) for i in by_res[k]}
            if k[1] != NATIVE and native and clips != native_clips:
                same = [i for i in native if str(rows[i].get("clip", "")) in clips]
                if same:
                    out.append({"tracker": tracker, "res": native_label(k[1]), **_group_row(rows, same)})
        out.append({"tracker": tracker, "res": ALL, **_group_row(rows, all_members)})
    return out


def summary_by_clip(rows: Sequence[Mapping[str, object]]) -> list[dict[str, object]]:
    """Mean per (clip, resolution, tracker) over runs; clips, resolutions, trackers in order of appearance."""
    _require(rows, ("clip", "tracker", "res"))
    means = _group_means(rows, lambda r: (str(r["clip"]), res_key(r["res"]), str(r["tracker"])))
    clips = list(dict.fromkeys(k[0] for k in means))
    return [{"clip": k[0], "res": k[1], "tracker": k[2], **means[k]} for c in clips for k in means
            if k[0] == c]


# Frame counts: shown without decimals when a mean is whole (e.g. a single run).
COUNT_COLUMNS = frozenset({"n_runs", "n_clips", "n_differ", "n_frames", "n_objects", "n_match", "tp", "fp",
                           "fn", "tn", "frag"})
# The columns of the terminal and Markdown tables (the CSV files have every metric).
CONSOLE_COLUMNS = (*TRACKER_TABLE_KEYS, *KEY_METRICS)
CLIP_MD_COLUMNS = (*CLIP_TABLE_KEYS, *KEY_METRICS)


def _cell(value: object, column: str = "") -> str:
    """Markdown cell: floats to 3 decimals (whole counts without), NaN/None as a dash, ints as they are."""
    if value is None:
        return MISSING
    if isinstance(value, float):
        if math.isnan(value):
            return MISSING
        return f"{value:.0f}" if column in COUNT_COLUMNS and value.is_integer() else f"{value:.3f}"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return str(value).replace("|", "\\|")


def _header(column: str) -> str:
    return DEFINITIONS[column].header if column in DEFINITIONS else column


def _md_cell(row: Mapping[str, object], column: str) -> str:
    """A cell; a metric whose value differs between run numbers shows its spread: `0.734 ±0.012`."""
    text = _cell(row.get(column), column)
    std = row.get(f"{column}_std")
    if isinstance(std, float) and not math.isnan(std) and std > 0:
        text += f" ±{std:.3f}"
    return text


def format_markdown_table(rows: Sequence[Mapping[str, object]], columns: Sequence[str]) -> str:
    """A Markdown table of `columns`; metric headers carry their direction (`SOTA ↑`, `FPF ↓`).

    A column `n_differ` is added when a row has runs that differ from their repeats.
    """
    if any(row.get("n_differ") for row in rows) and "n_differ" not in columns:
        columns = (*columns, "n_differ")
    numeric = [col in DEFINITIONS or col in COUNT_COLUMNS for col in columns]
    lines = [
        "| " + " | ".join(_header(c) for c in columns) + " |",
        "|" + "|".join("---:" if num else "---" for num in numeric) + "|",
    ]
    lines += ["| " + " | ".join(_md_cell(row, c) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _csv_value(value: object) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return "" if value is None else str(value)


def format_csv(rows: Sequence[Mapping[str, object]], columns: Sequence[str]) -> str:
    """CSV text with plain column names; NaN as an empty field, floats at full precision."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([_csv_value(row.get(c)) for c in columns] for row in rows)
    return buf.getvalue()


def _csv_columns(keys: Sequence[str], summary: Sequence[Mapping[str, object]]) -> tuple[str, ...]:
    """Every metric, n_differ, and the spread columns when a row has them."""
    spread = [f"{m}_{s}" for m in KEY_METRICS for s in SPREAD_STATS]
    return (*keys, *METRIC_COLUMNS, "n_differ",
            *(c for c in spread if any(c in row for row in summary)))


def write_tables(rows: Sequence[Mapping[str, object]], out_dir: str | Path) -> str:
    """Write summary_tracker.md/.csv and summary_clip.md/.csv; return the terminal tracker table.

    The Markdown tables have the key metrics (KEY_METRICS), the CSV files every metric.
    """
    out_dir = Path(out_dir)
    by_tracker, by_clip = summary_by_tracker(rows), summary_by_clip(rows)
    tracker_md = format_markdown_table(by_tracker, CONSOLE_COLUMNS)
    # Only what changed is written (a cached re-run at the same thresholds writes none of them).
    write = fileio.write_atomic_if_changed
    write(out_dir / "summary_tracker.md", tracker_md)
    tracker_csv = format_csv(by_tracker, _csv_columns(TRACKER_TABLE_KEYS, by_tracker))
    write(out_dir / "summary_tracker.csv", tracker_csv)
    write(out_dir / "summary_clip.md", format_markdown_table(by_clip, CLIP_MD_COLUMNS))
    write(out_dir / "summary_clip.csv", format_csv(by_clip, _csv_columns(CLIP_TABLE_KEYS, by_clip)))
    logger.info("wrote summary tables of %d runs to %s", len(rows), out_dir)
    return tracker_md


DOC_BEGIN = "<!-- BEGIN GENERATED DEFINITIONS (python -m benchmark.report docs/metrics.md) -->"
DOC_END = "<!-- END GENERATED DEFINITIONS -->"


def render_metrics_doc(text: str) -> str:
    """`text` with the block between DOC_BEGIN and DOC_END replaced by the current definitions."""
    head, sep, rest = text.partition(DOC_BEGIN)
    _, sep2, tail = rest.partition(DOC_END)
    if not sep or not sep2:
        raise FlycamError(f"metrics doc: markers {DOC_BEGIN!r} ... {DOC_END!r} not found")
    return f"{head}{DOC_BEGIN}\n{definitions_markdown()}{DOC_END}{tail}"


if __name__ == "__main__":
    import sys

    doc = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/metrics.md")
    fileio.write_atomic(doc, render_metrics_doc(doc.read_text(encoding="utf-8")))
