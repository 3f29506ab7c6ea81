"""The real daemon against the pipeline protocol's prediction: `python -m benchmark.daemon_check CLIPS...`.

For each clip: its frames are written losslessly (FFV1) to a temporary video at the clip's frame rate;
`flycamd run` (the real daemon: processes, ring, detector process) plays it in real time with the
target selected on frame 1 (`tracker.initial_box`, the ground-station path) and writes its track log;
the log is scored like a pipeline trajectory (a frame the tracker did not take shows the record before
it) and printed beside the pipeline protocol's prediction for the same config and clip (given cost
table, `--cost`). They should agree within a few points; where they do not, the simulation misses
something (or the machine was busy: the daemon's timing is real).

With `--no-select` the daemon acquires the target by itself; the table then also shows how long it
took to lock on (first frame with IoU >= T_iou after the first visible frame, in seconds of video).
`--track-logs DIR` keeps the daemon's track log of each clip (`flycamd run --track-log`) as
DIR/<clip>.csv, to trace where it and the prediction part.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from flycamd.core import Box, GroundTruthFrame, TrackResult

logger = logging.getLogger(__name__)


def write_lossless(frames: Any, fps: float, path: Path) -> None:
    """The frames as an FFV1 .avi (lossless, so the daemon sees exactly the benchmark's pixels)."""
    import cv2

    writer = None
    for frame in frames:
        if writer is None:
            writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps,
                                     (frame.shape[1], frame.shape[0]))
        writer.write(frame)
    if writer is not None:
        writer.release()


def read_track_log(path: Path, n_frames: int) -> list[TrackResult]:
    """Per frame 1..n the daemon's published result: its own record, or the last one before it."""
    from flycamd.daemon.tracklog import read_track_log as read_rows
    from flycamd.daemon.tracklog import row_box

    records: dict[int, TrackResult] = {}
    for row in read_rows(path):
        box = row_box(row)
        records[int(row["frame"])] = TrackResult(box, box is not None)
    out, last = [], TrackResult.failure()
    for k in range(1, n_frames + 1):
        last = records.get(k, last)
        out.append(last)
    return out


def lock_on_s(gt: list[GroundTruthFrame], results: list[TrackResult], fps: float, t_iou: float) -> float:
    """Seconds of video from the first visible frame to the first frame covered (NaN if never)."""
    first = next((i for i, g in enumerate(gt) if g.has_object), None)
    if first is None:
        return math.nan
    for i in range(first, len(gt)):
        r = results[i]
        if gt[i].has_object and r.has_hypothesis and gt[i].box.iou(r.box) >= t_iou:
            return (i - first) / fps
    return math.nan


def score(gt: list[GroundTruthFrame], results: list[TrackResult | None], t_iou: float
          ) -> tuple[float, float]:
    """(coverage, absence honesty) over the frames with a result."""
    from benchmark.metrics import absence_honesty

    pairs = [(g, r) for g, r in zip(gt, results, strict=True) if r is not None]
    visible = [(g, r) for g, r in pairs if g.has_object]
    cov = (sum(1 for g, r in visible if r.has_hypothesis and g.box.iou(r.box) >= t_iou) / len(visible)
           if visible else math.nan)
    return cov, absence_honesty([g for g, _ in pairs], [r for _, r in pairs])


def run_daemon(cfg: Any, video: Path, first_box: Box | None, size: tuple[int, int], workdir: Path,
               timeout_s: float, log: Path | None = None) -> Path:
    """Run `flycamd run` on the video in real time; the path of its track log (`log`, else in
    `workdir`)."""
    from flycamd.config import replace_path

    if first_box is not None:
        cfg = replace_path(cfg, "tracker.initial_box", list(first_box.to_relative(*size)))
    cfg = replace_path(cfg, "source.realtime", True)
    cfg_file, log = workdir / "daemon.yaml", log or workdir / "track.csv"
    cfg_file.write_text(yaml.safe_dump(dataclasses.asdict(cfg)))
    cmd = [sys.executable, "-m", "flycamd", "run", "--config", str(cfg_file), "--source", str(video),
           "--track-log", str(log), "--metrics-port", "0"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"flycamd run failed on {video} (exit {proc.returncode}): "
                         f"{proc.stderr.strip().splitlines()[-1:]}")
    return log


def check_clip(clip: Any, cfg: Any, costs: Any, select: bool, t_iou: float,
               track_log: Path | None = None) -> dict[str, Any]:
    """Daemon and pipeline on one clip: coverage, absence honesty, lock-on, for both (`track_log`: where
    the daemon writes its track log, kept; else a temporary file)."""
    from benchmark.pipeline import Pipeline
    from flycamd import trackers

    frames = list(clip.frames())
    gt = list(clip.ground_truth)
    first = next((i for i, g in enumerate(gt) if g.has_object), None)
    if select and first != 0:
        return {"clip": clip.name, "note": "first visible frame is not frame 1 (initial_box refers to it)"}
    traj = Pipeline(config=cfg, costs=costs, select=select).run(
        lambda: trackers.create(cfg.tracker.name), frames, gt, fps=clip.fps, tracker_name=cfg.tracker.name)
    predicted = [r for r in traj.results]
    with tempfile.TemporaryDirectory(prefix="flycamd-check-") as tmp:
        video = Path(tmp) / "clip.avi"
        write_lossless(frames, clip.fps, video)
        box = gt[0].box if select else None
        timeout_s = 60 + 3 * len(frames) / clip.fps
        log = run_daemon(cfg, video, box, (clip.width, clip.height), Path(tmp), timeout_s, track_log)
        daemon = read_track_log(log, len(frames))
    mask = [r is not None for r in predicted]
    measured: list[TrackResult | None] = [d if m else None for d, m in zip(daemon, mask, strict=True)]
    d_cov, d_abs = score(gt, measured, t_iou)
    p_cov, p_abs = score(gt, predicted, t_iou)
    filled = [r if r is not None else TrackResult.failure() for r in predicted]
    return {"clip": clip.name, "frames": len(frames), "fps": clip.fps, "daemon_cov": d_cov,
            "pipeline_cov": p_cov, "daemon_abs": d_abs, "pipeline_abs": p_abs,
            "daemon_lock_s": lock_on_s(gt, daemon, clip.fps, t_iou),
            "pipeline_lock_s": lock_on_s(gt, filled, clip.fps, t_iou)}


def _f(value: Any, digits: int = 3) -> str:
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def format_table(rows: list[dict[str, Any]], select: bool) -> str:
    """Markdown: per clip the daemon's and the pipeline's coverage and absence honesty (and lock-on)."""
    head = ("| clip | frames | fps | daemon coverage | pipeline coverage | diff | daemon absence "
            "| pipeline absence |")
    sep = "|---|---:|---:|---:|---:|---:|---:|---:|"
    if not select:
        head += " daemon lock-on s | pipeline lock-on s |"
        sep += "---:|---:|"
    lines = [head, sep]
    for r in rows:
        if "note" in r:
            lines.append(f"| {r['clip']} | {r['note']} |")
            continue
        cells = [r["clip"], str(r["frames"]), f"{r['fps']:g}", _f(r["daemon_cov"]), _f(r["pipeline_cov"]),
                 _f(r["daemon_cov"] - r["pipeline_cov"]), _f(r["daemon_abs"]), _f(r["pipeline_abs"])]
        if not select:
            cells += [_f(r["daemon_lock_s"], 2), _f(r["pipeline_lock_s"], 2)]
        lines.append("| " + " | ".join(cells) + " |")
    done = [r for r in rows if "note" not in r]
    if done:
        mean = [sum(r[k] for r in done if not math.isnan(r[k])) / max(1, sum(1 for r in done
                if not math.isnan(r[k]))) for k in ("daemon_cov", "pipeline_cov")]
        lines.append(f"| mean | | | {_f(mean[0])} | {_f(mean[1])} | {_f(mean[0] - mean[1])} | | |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run every clip, print the table."""
    from benchmark.datasets import resolve_inputs
    from benchmark.executor import quiet_opencv
    from benchmark.pipeline import daemon_config, parse_costs
    from flycamd.errors import FlycamError
    from flycamd.fileio import make_folder

    parser = argparse.ArgumentParser(prog="python -m benchmark.daemon_check",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("inputs", nargs="+", help="clips, suite files or folders of clips")
    parser.add_argument("--config", default=None, help="daemon config (default: the daemon's defaults)")
    parser.add_argument("--cost", default="table",
                        help="cost table of the prediction (as for --protocol pipeline)")
    parser.add_argument("--no-select", action="store_true",
                        help="no selection: the daemon acquires by itself")
    parser.add_argument("--t-iou", type=float, default=0.4)
    parser.add_argument("--track-logs", metavar="DIR", type=Path,
                        help="keep the daemon's track log of every clip (per frame its box, state and the "
                             "policy's event): DIR/<clip>.csv")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    quiet_opencv()  # the prediction runs here: the DNN trackers' warnings on every init, as in `flycamd run`
    try:
        cfg = daemon_config(args.config)
        costs = parse_costs(args.cost)
        clips = resolve_inputs(args.inputs)
        if args.track_logs is not None:
            make_folder(args.track_logs, "--track-logs")
    except FlycamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rows = []
    for clip in clips:
        log = args.track_logs / f"{clip.name}.csv" if args.track_logs is not None else None
        rows.append(check_clip(clip, cfg, costs, not args.no_select, args.t_iou, log))
        print(f"{clip.name}: done", file=sys.stderr, flush=True)
    print(f"tracker {cfg.tracker.name}, detector {cfg.detector.name}, prediction costs {costs.describe()}")
    print(format_table(rows, not args.no_select), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
