"""The detection pass: run a detector over every frame of a clip, resumable, into a raw detections CSV.

Layout in the output folder:
- `detections.json`: the pass's parameters (detector, resolution, thresholds, clip) and class names;
- `detections.parts/NNNNNN-MMMMMM.csv`: one file per chunk of frames, each written atomically, so an
  interrupted pass loses at most the chunk in progress and a rerun continues after the last whole chunk;
- `detections.csv`: all rows, `clip,frame,class_id,conf,x1,y1,w,h` (coordinates relative to the frame),
  written when the pass is complete; `classes.txt`: the model's class names, one per line (line = id).
"""

from __future__ import annotations

import json
import logging
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

import cv2
import numpy as np

from flycamd import fileio, gt_formats
from flycamd.core import Detection
from flycamd.errors import DataError, FlycamError

logger = logging.getLogger(__name__)

HEADER = ",".join(gt_formats.DETECTION_COLUMNS)
PARTS_DIR = "detections.parts"


@dataclass(frozen=True)
class PassParams:
    """What determines a detection pass's output (a rerun must match to resume)."""

    clip: str
    n_frames: int
    width: int
    height: int
    detector: str
    res_width: int | None
    conf_threshold: float
    nms_iou: float


def detection_rows(clip_name: str, frame_index: int, detections: Iterable[Detection], width: int,
                   height: int) -> list[str]:
    """CSV rows of one frame's detections (boxes in pixels of a width x height frame -> relative)."""
    import csv
    import io

    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="").writerow([clip_name])  # quoted if it holds a comma or a quote
    name = buffer.getvalue()
    rows = []
    for det in detections:
        rx, ry, rw, rh = det.box.to_relative(width, height)
        rows.append(f"{name},{frame_index},{det.class_id},{det.confidence:.4f},"
                    f"{rx:.6f},{ry:.6f},{rw:.6f},{rh:.6f}")
    return rows


def read_detections(path: Path, width: int, height: int, n_frames: int,
                    class_names: list[str] | None = None) -> list[list[Detection]]:
    """Per-frame detections (index 0 = frame 1) in pixels of a width x height frame from a detections CSV.

    Parsed by the one detector-CSV reader (`flycamd.gt_formats.read_flycam_csv`), the benchmark's too.
    """
    path = Path(path)
    table = gt_formats.read_flycam_csv(path, width, height, n_frames)
    if table.kind != "flycam-detections":
        raise DataError(f"{path}: a FlyCam ground-truth CSV, not detections ({HEADER})")
    per_frame: list[list[Detection]] = [[] for _ in range(n_frames)]
    for row in table.rows:
        name = class_names[row.class_id] if class_names and 0 <= row.class_id < len(class_names) else ""
        per_frame[row.frame - 1].append(Detection(row.box, row.class_id, row.conf, name))
    return per_frame


def _resize(frame: np.ndarray, res_width: int | None) -> np.ndarray:
    if res_width is None or res_width >= frame.shape[1]:
        return frame
    height = max(1, round(frame.shape[0] * res_width / frame.shape[1]))
    return cv2.resize(frame, (res_width, height), interpolation=cv2.INTER_AREA)


class Progress:
    """A one-line progress bar with frames per second, written to a text stream (stderr by default)."""

    def __init__(self, total: int, label: str, stream: TextIO | None = None) -> None:
        self.total, self.label = total, label
        self.stream = stream if stream is not None else sys.stderr
        self.start_s = time.monotonic()
        self.done = 0
        self._last_s = 0.0

    def update(self, done: int, force: bool = False) -> None:
        """Show `done` of `total` frames (at most 5 times a second unless forced)."""
        self.done = done
        now = time.monotonic()
        if not force and now - self._last_s < 0.2:
            return
        self._last_s = now
        elapsed_s = max(now - self.start_s, 1e-9)
        fps = done / elapsed_s
        width = 30
        filled = int(width * done / max(self.total, 1))
        eta = f"{(self.total - done) / fps:5.0f}s" if fps > 0 else "    ?"
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} "
                          f"{fps:6.1f} fps eta {eta}")
        self.stream.flush()

    def finish(self) -> None:
        """Print the final state and a newline."""
        self.update(self.done, force=True)
        self.stream.write("\n")
        self.stream.flush()


def _chunk_ranges(n_frames: int, chunk: int) -> list[tuple[int, int]]:
    return [(a, min(a + chunk - 1, n_frames)) for a in range(1, n_frames + 1, chunk)]


def _part_name(a: int, b: int) -> str:
    return f"{a:06d}-{b:06d}.csv"


def _check_resume(meta_path: Path, params: PassParams, restart: bool) -> None:
    if not meta_path.exists() or restart:
        return
    try:
        old = json.loads(meta_path.read_text(encoding="utf-8"))["params"]
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(f"{meta_path}: unreadable ({exc}); use --restart to start the pass again") from None
    if old != asdict(params):
        new = asdict(params)
        diff = ", ".join(f"{k}: {old.get(k)!r} -> {v!r}" for k, v in new.items() if old.get(k) != v)
        raise FlycamError(f"{meta_path}: an earlier detection pass in this folder used other settings "
                          f"({diff}); use another --out folder or --restart")


def run_detection_pass(frames: Iterator[np.ndarray], params: PassParams, detect: Callable[[np.ndarray],
                       list[Detection]], class_names: list[str], out_dir: Path, chunk: int = 25,
                       restart: bool = False, progress: Progress | None = None) -> Path:
    """Detect on every frame (resized to `params.res_width`), write chunk files, then `detections.csv`.

    Chunks already on disk from an earlier run with the same params are skipped (their frames are decoded
    but not detected). Returns the path of `detections.csv`.
    """
    out_dir = Path(out_dir)
    parts = out_dir / PARTS_DIR
    meta_path = out_dir / "detections.json"
    _check_resume(meta_path, params, restart)
    if restart and parts.is_dir():
        for old in parts.glob("*.csv"):
            old.unlink()
    parts.mkdir(parents=True, exist_ok=True)
    meta = {"params": asdict(params), "class_names": class_names}
    fileio.write_atomic(meta_path, json.dumps(meta, indent=1))
    ranges = _chunk_ranges(params.n_frames, chunk)
    done = {_part_name(a, b) for a, b in ranges if (parts / _part_name(a, b)).exists()}
    if done:
        logger.info("resuming: %d of %d chunks already done", len(done), len(ranges))
    frame_iter = iter(frames)
    n_done = 0
    for a, b in ranges:
        name = _part_name(a, b)
        rows: list[str] = []
        for frame_index in range(a, b + 1):
            frame = next(frame_iter, None)
            if frame is None:
                raise DataError(f"{params.clip}: clip ended at frame {frame_index - 1}, "
                                f"expected {params.n_frames}")
            if name in done:
                continue
            small = _resize(frame, params.res_width)
            dets = detect(small)
            rows += detection_rows(params.clip, frame_index, dets, small.shape[1], small.shape[0])
            if progress is not None:
                progress.update(n_done + frame_index - a + 1)
        n_done += b - a + 1
        if name not in done:
            fileio.write_atomic(parts / name, "".join(r + "\n" for r in rows))
        if progress is not None:
            progress.update(n_done)
    all_rows = [HEADER]
    for a, b in ranges:
        all_rows += (parts / _part_name(a, b)).read_text(encoding="utf-8").splitlines()
    out = out_dir / "detections.csv"
    fileio.write_atomic(out, "\n".join(all_rows) + "\n")
    fileio.write_atomic(out_dir / "classes.txt", "".join(n + "\n" for n in class_names))
    return out


def load_meta(out_dir: Path) -> dict[str, Any]:
    """The `detections.json` of a finished or partial pass."""
    path = Path(out_dir) / "detections.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{path}: missing (run the detection pass first)") from None
    except ValueError as exc:
        raise DataError(f"{path}: not valid JSON: {exc}") from None
