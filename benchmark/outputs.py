"""Benchmark output files: results.csv / results.json, per-run trajectories, summary tables and plots.

Every file is written atomically (a temporary file in the same folder, then os.replace).
"""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import io
import json
import logging
import math
import platform
import sys
from collections import Counter
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

import flycamd
from benchmark import metrics, report
from benchmark.plan import scale_ground_truth
from benchmark.runner import BenchmarkConfig, BenchmarkResult, Job
from benchmark.scoring import trajectory_from_rows
from flycamd import fileio

logger = logging.getLogger(__name__)

RUN_COLUMNS: tuple[str, ...] = ("clip", "res", "tracker", "protocol", "run", "t_iou", "t_dist")
RESULT_COLUMNS: tuple[str, ...] = RUN_COLUMNS + tuple(metrics.METRIC_COLUMNS)
TRAJECTORY_COLUMNS: tuple[str, ...] = ("frame", "x", "y", "w", "h", "ok", "confidence", "seconds", "width",
                                       "height")

TRAJECTORY_FORMAT = (
    "one row per frame of the clip: frame (1-based), x,y,w,h (tracker box in pixels of the evaluated "
    "resolution, empty when none), ok (1/0; EMPTY on frames that are not scored: before the first "
    "visible frame and on initialisation frames, which carry the ground-truth box the tracker was "
    "given), confidence (empty when the tracker reports none), seconds (time inside the update call), "
    "width,height (evaluated frame size)"
)


def versions() -> dict[str, str]:
    """Versions of what produced the results (OpenCV's without importing it when it is remembered)."""
    from benchmark.plan import opencv_version

    def dist(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "absent"

    return {
        "flycamd": flycamd.__version__,
        "opencv": opencv_version(),
        "numpy": np.__version__,
        "onnxruntime": dist("onnxruntime"),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
    }


def result_row(record: dict[str, Any]) -> dict[str, Any]:
    """The results.csv row of a run record."""
    row = {name: record[name] for name in RUN_COLUMNS}
    row.update({name: record["metrics"][name] for name in metrics.METRIC_COLUMNS})
    return row


def _cell(value: Any) -> str:
    """CSV cell: '' for None and NaN, repr for floats (exact round trip), str otherwise."""
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def csv_text(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """CSV text with a header row; empty cells for missing values."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([_cell(v) for v in row] for row in rows)
    return buf.getvalue()


def _json_safe(value: Any) -> Any:
    """NaN and infinities -> None, recursively (JSON has no NaN)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def metadata(config: BenchmarkConfig, result: BenchmarkResult, clips: Sequence[Any]) -> dict[str, Any]:
    """The metadata block of results.json."""
    return {
        "versions": versions(),
        "thresholds": {"t_iou": config.t_iou, "t_dist": config.t_dist},
        "protocol": {"name": config.protocol.name, "params": config.protocol.params(),
                     "description": (type(config.protocol).__doc__ or "").strip()},
        "trackers": config.trackers,
        "tracker_params": config.tracker_params,
        "resolutions": ["native" if r == 0 else r for r in config.resolutions],
        "resolution_policy": "res = evaluated width in pixels, aspect ratio kept, ground truth scaled; "
                             "widths larger than a clip's own are skipped unless --upscale",
        "runs_per_job": config.runs,
        "clips": [{"name": job_clip.name, "path": job_clip.path, "fmt": job_clip.fmt,
                   "width": job_clip.width, "height": job_clip.height, "n_frames": len(job_clip.ground_truth),
                   "content_hash": job_clip.content_hash, "tags": dict(job_clip.tags),
                   **({} if job_clip.object_id is None else {"object_id": job_clip.object_id})}
                  for job_clip in _unique_clips(result.jobs)],
        "definitions": metrics.describe(config.t_iou, config.t_dist),
        "trajectory_format": TRAJECTORY_FORMAT,
        "timing": {"wall_s": result.wall_s, "runs_cached": result.n_cached,
                   "runs_computed": result.n_computed, "jobs": config.jobs, "opencv_threads_per_job": 1},
    }


def _unique_clips(jobs: Sequence[Job]) -> list[Any]:
    seen: dict[int, Any] = {}
    for job in jobs:
        seen.setdefault(job.clip.index, job.clip)
    return list(seen.values())


def write_results(out_dir: Path, result: BenchmarkResult, meta: dict[str, Any]) -> list[dict[str, Any]]:
    """results.csv (exactly RESULT_COLUMNS) and results.json (metadata + rows + per-run extras)."""
    rows = [result_row(r) for r in result.records]
    table = [[row[c] for c in RESULT_COLUMNS] for row in rows]
    fileio.write_atomic_if_changed(out_dir / "results.csv", csv_text(RESULT_COLUMNS, table))
    runs = []
    for row, record, job, differs in zip(rows, result.records, result.jobs, differs_from_repeats(result),
                                         strict=True):
        extra = {"params": record["params"], "protocol_params": record["protocol_params"],
                 "height": record["height"], "init_frames": record["init_frames"],
                 "failures": record["failures"], "errors": record["errors"], "cache_key": record["key"],
                 "res_group": job.res_group, "trajectory": f"trajectories/{job.stem}.csv",
                 "differs_from_repeats": differs}
        runs.append({**row, "extra": extra})
    doc = {"metadata": meta, "columns": list(RESULT_COLUMNS), "runs": runs}
    text = json.dumps(_json_safe(doc), indent=1, ensure_ascii=False) + "\n"
    fileio.write_atomic(out_dir / "results.json", text)
    return rows


def _path_signature(record: dict[str, Any]) -> tuple:
    """What must repeat exactly between repeats of a run: every frame's box, ok and confidence."""
    return tuple((tuple(r[1:5]), r[5], r[6]) for r in record["trajectory"])


def differs_from_repeats(result: BenchmarkResult) -> list[bool]:
    """Per run: True when its trajectory differs from its repeats (the most common trajectory of the
    same clip, size, tracker, parameters and protocol; run 1's on a tie)."""
    def group(job: Job) -> tuple:
        return (job.clip.index, job.width, job.height, job.tracker, job.params, job.protocol)

    signatures = [_path_signature(record) for record in result.records]
    by_group: dict[tuple, list[tuple]] = {}
    for sig, job in zip(signatures, result.jobs, strict=True):
        by_group.setdefault(group(job), []).append(sig)
    reference = {g: Counter(sigs).most_common(1)[0][0] for g, sigs in by_group.items()}
    return [sig != reference[group(job)] for sig, job in zip(signatures, result.jobs, strict=True)]


def summary_rows(result: BenchmarkResult, rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Result rows for the summaries: res = the --res entry that produced the run, plus each run's
    long-term data (so summary rows aggregate LT-Pr/Re/F the VOT way) and whether its trajectory
    differs from its repeats (`differs_from_repeats`)."""
    out = []
    known = result.long_term if len(result.long_term) == len(result.records) else [None] * len(result.records)
    for row, record, job, differs, long_term in zip(rows, result.records, result.jobs,
                                                    differs_from_repeats(result), known, strict=True):
        if long_term is None:  # a result not from run_benchmark's scoring
            size, native = (job.width, job.height), (job.clip.width, job.clip.height)
            gt, hyp = trajectory_from_rows(record["trajectory"]).scored(
                scale_ground_truth(job.clip.ground_truth, native, size))
            long_term = metrics.long_term_data(gt, hyp)
        out.append({**row, "res": job.res_group or row["res"],
                    report.LONG_TERM_KEY: long_term, report.DIFFERS_KEY: differs})
    return out


def differing_runs(rows: Sequence[dict[str, Any]]) -> list[str]:
    """'clip@res tracker' of every job whose repeated runs gave different trajectories."""
    return list(dict.fromkeys(f"{r['clip']}@{r['res']} {r['tracker']}" for r in rows
                              if r.get(report.DIFFERS_KEY)))


def write_trajectories(out_dir: Path, result: BenchmarkResult) -> None:
    """trajectories/<clip>__<res>__<tracker>__<protocol>__<run>.csv for every run."""
    folder = out_dir / "trajectories"
    # A trajectory file is a function of its run's cached record (its key and timing) and this code:
    # `.keys.json` names the record each file was written from, so a cached re-run neither rewrites nor
    # even formats them.
    stamp_path = folder / TRAJECTORY_STAMP
    try:
        stamp = json.loads(stamp_path.read_text())
        written = stamp.get("files", {}) if stamp.get("format") == _trajectory_code() else {}
    except (OSError, ValueError, AttributeError):
        written = {}
    keys = {}
    for record, job in zip(result.records, result.jobs, strict=True):
        name = f"{job.stem}.csv"
        keys[name] = f"{record['key']} {record.get('wall_s')!r}"  # a --force re-run has new timings
        if written.get(name) == keys[name] and (folder / name).is_file():
            continue
        rows = record["trajectory"]
        columns = TRAJECTORY_COLUMNS + (("state", "event") if rows and len(rows[0]) == 12 else ())
        # Unchanged files are left alone (no fsync of each).
        fileio.write_atomic_if_changed(folder / name, csv_text(columns, rows))
    fileio.write_atomic_if_changed(stamp_path, json.dumps({"format": _trajectory_code(),
                                                           "files": {**written, **keys}}, sort_keys=True))


TRAJECTORY_STAMP = ".keys.json"


def _trajectory_code() -> str:
    """What else a trajectory file depends on: the code that formats it."""
    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


def mean_curves(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Success and precision curves per tracker, averaged over its runs (runs without objects skipped)."""
    by_tracker: dict[str, dict[str, list[tuple[list[float], list[float]]]]] = {}
    for record in records:
        curves = by_tracker.setdefault(record["tracker"], {"success": [], "precision": []})
        for name in ("success", "precision"):
            x, y = record["curves"][name]
            curves[name].append((x, y))
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for tracker, curves in by_tracker.items():
        out[tracker] = {}
        for name, items in curves.items():
            x = np.asarray(items[0][0], float)
            ys = np.array([np.asarray(y, float) for _, y in items])
            ys = ys[~np.all(np.isnan(ys), axis=1)] if ys.size else ys
            out[tracker][name] = (x, ys.mean(axis=0) if len(ys) else np.full(x.shape, np.nan))
    return out


PLOTS = ("metrics.png", "success.png", "precision.png")
PLOTS_STAMP = ".plots.sha256"  # digest of what the PNGs show: unchanged inputs are not redrawn


def _plots_digest(rows: Sequence[dict[str, Any]], curves: Any) -> str:
    """sha256 over the plotted rows and curves and the plotting code."""
    from benchmark import plots

    digest = hashlib.sha256(Path(plots.__file__).read_bytes())
    payload = {"rows": list(rows),
               "curves": {t: {k: [np.asarray(v).tolist() for v in xy] for k, xy in c.items()}
                          for t, c in curves.items()}}
    digest.update(json.dumps(_json_safe(payload), sort_keys=True, default=str).encode())
    return digest.hexdigest()


def write_reports(out_dir: Path, rows: Sequence[dict[str, Any]], records: Sequence[dict[str, Any]],
                  plotter: Any = None) -> tuple[str, list[str]]:
    """Summary tables (Markdown + CSV) and, if matplotlib is installed, the PNG plots.

    Returns the terminal tracker table and the names of the PNGs. The PNGs are redrawn only when what
    they show changed (their inputs' digest is kept in `.plots.sha256`). With a
    `benchmark.plot_worker.PlotWorker`, they are drawn there: the caller waits for it.
    """
    table = report.write_tables(list(rows), out_dir)
    if importlib.util.find_spec("matplotlib") is None:
        logger.warning("matplotlib is not installed: no plots (pip install 'flycamd[report]')")
        return table, []
    curves = mean_curves(records)
    digest = _plots_digest(rows, curves)
    stamp = out_dir / PLOTS_STAMP
    current = all((out_dir / name).exists() for name in PLOTS) and stamp.exists() and \
        stamp.read_text().strip() == digest
    if not current:
        if plotter is not None:
            plotter.draw(out_dir, list(rows), curves, (PLOTS_STAMP, digest + "\n"))
        else:
            from benchmark.plot_worker import draw_plots

            draw_plots(out_dir, list(rows), curves, (PLOTS_STAMP, digest + "\n"))
    return table, list(PLOTS)
