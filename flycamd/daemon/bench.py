"""Daemon throughput benchmark: `python -m flycamd.daemon.bench [--clip FILE.mp4] [--trackers csrt,kcf]`.

For each tracker:
1. a plain single-process loop: every frame decoded into memory first, then the tracker initialised on
   frame 1 and `update` called on every following frame; its rate is the reference;
2. the real daemon (`flycamd run` as a subprocess) on the same clip played as fast as possible
   (`source.realtime: false`: the capture waits for the tracker, so it tracks every frame) from frames
   preloaded into memory (`source.preload: true`, like the plain loop's), with the same first box and
   no detector; its tracker rate comes from the track log (end time of each update = capture_ts +
   latency_s), and its boxes are compared with the plain loop's. Ratio = daemon / plain: the cost of
   the pipeline itself (capture copy into the ring, processes, records, metrics);
3. the decode-inclusive comparison: the same loop decoding the clip as it goes (`+decode`) against the
   daemon decoding it in its capture process (no preload); ratio `+dec` = daemon / loop, both decoding;
4. the daemon again at the clip's own frame rate for `--realtime-s` seconds: p50/p99 frame-to-track
   latency (capture to end of the tracker update) without the queueing of the as-fast-as-possible run.

The first box comes from the FlyCam CSV next to the clip (`frame;x1;y1;w;h`, relative) or `--box`.
"""

from __future__ import annotations

import argparse
import csv
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

from flycamd import gt_formats, trackers
from flycamd.core import Box
from flycamd.errors import FlycamError


def default_clip() -> Path:
    """../shared/data/seedfmt/Person12.mp4 (or under $FLYCAMD_DATA)."""
    data = os.environ.get("FLYCAMD_DATA") or str(
        Path(__file__).resolve().parents[2].parent / "shared" / "data"
    )
    return Path(data) / "seedfmt" / "Person12.mp4"


def first_box(clip: Path, width: int, height: int) -> Box:
    """The frame-1 box from the clip's FlyCam CSV (relative x1;y1;w;h), by the one FlyCam CSV reader."""
    csv_path = clip.with_suffix(".csv")
    for row in gt_formats.read_flycam_csv(csv_path, width, height).rows:
        if row.frame == 1 and getattr(row, "box", None) is not None:
            return row.box
    raise SystemExit(f"{csv_path}: no row for frame 1; give --box x,y,w,h")


def plain_loop(frames: list, name: str, box: Box) -> tuple[list[float], list[Box | None]]:
    """Seconds of each `update` (frames 2..N) after init on frame 1, and the boxes (frame 1 = `box`)."""
    tracker = trackers.create(name)
    tracker.init(frames[0], box)
    boxes: list[Box | None] = [box]
    seconds = []
    for frame in frames[1:]:
        start = time.perf_counter()
        boxes.append(tracker.update(frame).box)
        seconds.append(time.perf_counter() - start)
    return seconds, boxes


def plain_loop_decoding(clip: Path, name: str, box: Box) -> list[float]:
    """Seconds per frame (decode + update) of the same loop reading the clip as it goes."""
    cap = cv2.VideoCapture(str(clip))
    ok, frame = cap.read()
    tracker = trackers.create(name)
    tracker.init(frame, box)
    seconds = []
    while True:
        start = time.perf_counter()
        ok, frame = cap.read()
        if not ok:
            break
        tracker.update(frame)
        seconds.append(time.perf_counter() - start)
    cap.release()
    return seconds


def run_daemon(
    clip: Path,
    name: str,
    rel_box: tuple,
    realtime: bool,
    tmp: Path,
    stop_after_s: float | None = None,
    preload: bool = False,
) -> list[dict[str, str]]:
    """Run `flycamd run` on the clip (`preload`: from frames decoded into memory); its track log rows."""
    config = tmp / f"bench-{name}.yaml"
    config.write_text(f"""
source:
  realtime: {str(realtime).lower()}
  preload: {str(preload).lower()}
  preload_max_mb: 16384
tracker:
  name: {name}
  initial_box: [{", ".join(f"{v:.6f}" for v in rel_box)}]
reinit:
  auto_acquire: false
  verify_interval_s: 0
  failure_frames: 1000000
metrics:
  enabled: false
logging:
  level: warning
""")
    log = tmp / f"track-{name}-{realtime}-{preload}.csv"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "flycamd",
            "run",
            "--config",
            str(config),
            "--source",
            str(clip),
            "--track-log",
            str(log),
        ]
    )
    try:
        if stop_after_s is not None:
            try:
                proc.wait(stop_after_s + 5)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGTERM)
        code = proc.wait(600)
    finally:
        if proc.poll() is None:
            proc.kill()
    if code != 0:
        raise SystemExit(f"daemon exited with {code}")
    with open(log, newline="") as f:
        return list(csv.DictReader(f))


def _rate(rows: list[dict[str, str]]) -> float:
    """Tracker updates per second from a track log: (rows - 1) intervals between update end times."""
    done = [float(r["capture_ts"]) + float(r["latency_s"]) for r in rows]
    return (len(done) - 1) / (done[-1] - done[0])


def _percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q * (len(values) - 1))))]


def main(argv: list[str] | None = None) -> int:
    """Print, per tracker, the daemon/plain throughput ratio and the frame-to-track latency."""
    parser = argparse.ArgumentParser(
        prog="python -m flycamd.daemon.bench", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--clip", type=Path, default=default_clip())
    parser.add_argument("--trackers", default="csrt,kcf")
    parser.add_argument("--box", help="first box x,y,w,h in pixels (default: from the clip's CSV)")
    parser.add_argument("--realtime-s", type=float, default=8.0, help="length of the latency run")
    parser.add_argument("--repeats", type=int, default=1, help="best of N runs of each rate (noisy machines)")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.trackers.split(",") if n.strip()]
    try:
        for name in names:
            trackers.get_spec(name)
    except FlycamError as exc:
        parser.error(f"--trackers: {exc}")
    if not names:
        parser.error("--trackers: give at least one tracker, e.g. nano,csrt")
    if not args.clip.is_file():
        parser.error(f"--clip {args.clip}: no such video file")
    box_parts = args.box.split(",") if args.box else []
    try:
        box_values = [float(v) for v in box_parts]
    except ValueError:
        box_values = []
    if args.box and (len(box_values) != 4 or box_values[2] <= 0 or box_values[3] <= 0):
        parser.error(f"--box {args.box!r}: expected x,y,w,h in pixels, w and h > 0")
    cap = cv2.VideoCapture(str(args.clip))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    if not frames:
        raise SystemExit(f"{args.clip}: no frames")
    height, width = frames[0].shape[:2]
    box = Box(*box_values) if args.box else first_box(args.clip, width, height)
    rel_box = box.to_relative(width, height)
    print(
        f"clip {args.clip} ({len(frames)} frames, {width}x{height}); first box {box}; {os.cpu_count()} CPUs"
    )
    print("the daemon keeps updating through failures (reinit.failure_frames) like the plain loop")
    print(
        f"{'tracker':<8} {'span':>5} {'plain fps':>9} {'daemon fps':>10} {'ratio':>6} {'+decode':>8} "
        f"{'daemon+dec':>10} {'ratio+dec':>9} {'same boxes':>10} {'p50 ms':>7} {'p99 ms':>7}"
    )
    with tempfile.TemporaryDirectory(prefix="flycamd-bench-") as tmp_name:
        tmp = Path(tmp_name)
        for name in names:
            first = Box(*box.to_cv())
            plain_fps = decoding_fps = daemon_fps = daemon_dec_fps = 0.0
            for _ in range(max(1, args.repeats)):
                plain_s, plain_boxes = plain_loop(frames, name, first)
                rows = run_daemon(args.clip, name, rel_box, realtime=False, tmp=tmp, preload=True)
                decoding_s = plain_loop_decoding(args.clip, name, first)
                dec_rows = run_daemon(args.clip, name, rel_box, realtime=False, tmp=tmp, preload=False)
                span = len(rows)
                if [int(r["frame"]) for r in rows] != list(range(1, len(frames) + 1)):
                    raise SystemExit(f"{name}: the daemon did not track every frame 1..{len(frames)} once")
                daemon_fps = max(daemon_fps, _rate(rows))
                daemon_dec_fps = max(daemon_dec_fps, _rate(dec_rows))
                plain_fps = max(plain_fps, (span - 1) / sum(plain_s[: span - 1]))
                decoding_fps = max(decoding_fps, (len(dec_rows) - 1) / sum(decoding_s[: len(dec_rows) - 1]))
            same = sum(
                1
                for r in rows
                if r["x"]
                and plain_boxes[int(r["frame"]) - 1] is not None
                and abs(float(r["x"]) - plain_boxes[int(r["frame"]) - 1].x) < 0.01
                and abs(float(r["w"]) - plain_boxes[int(r["frame"]) - 1].w) < 0.01
                and abs(float(r["y"]) - plain_boxes[int(r["frame"]) - 1].y) < 0.01
            )
            with_box = sum(1 for r in rows if r["x"])
            live = run_daemon(args.clip, name, rel_box, realtime=True, tmp=tmp, stop_after_s=args.realtime_s)
            lat = [float(r["latency_s"]) * 1e3 for r in live]
            print(
                f"{name:<8} {span:>5} {plain_fps:>9.1f} {daemon_fps:>10.1f} {daemon_fps / plain_fps:>6.2f} "
                f"{decoding_fps:>8.1f} {daemon_dec_fps:>10.1f} {daemon_dec_fps / decoding_fps:>9.2f} "
                f"{same:>4}/{with_box:<5} {_percentile(lat, 0.5):>7.1f} {_percentile(lat, 0.99):>7.1f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
