"""Consumers of the track stream in the supervisor: the CSV track log and the overlay video."""

from __future__ import annotations

import csv
import logging
import os
from pathlib import Path
from typing import Any

from flycamd.core import Box, TrackRecord

logger = logging.getLogger(__name__)

TRACK_LOG_COLUMNS = ("frame", "capture_ts", "x", "y", "w", "h", "ok", "confidence", "state", "latency_s",
                     "event")


def record_row(record: TrackRecord) -> list[str]:
    """One CSV row of the track log."""
    box = record.box
    coords = [f"{v:.2f}" for v in (box.x, box.y, box.w, box.h)] if box is not None else ["", "", "", ""]
    conf = "" if record.confidence is None else f"{record.confidence:.4f}"
    return [
        str(record.frame_index),
        f"{record.capture_ts:.6f}",
        *coords,
        "1" if record.ok else "0",
        conf,
        str(record.state),
        f"{record.latency_s:.6f}",
        record.event,
    ]


class TrackLog:
    """Writes every record as a CSV row to `path` (via `path.tmp`, renamed into place on close)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._tmp = self.path.with_name(self.path.name + ".tmp")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self._tmp, "w", newline="")  # noqa: SIM115 - closed in close()
        self._writer = csv.writer(self._file)
        self._writer.writerow(TRACK_LOG_COLUMNS)
        self.rows = 0

    def write(self, record: TrackRecord) -> None:
        """Append one record (ignored once closed)."""
        if self._file.closed:
            return
        self._writer.writerow(record_row(record))
        self.rows += 1
        if self.rows % 50 == 0:
            self._file.flush()

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self._file.closed:
            return
        self._file.close()
        os.replace(self._tmp, self.path)
        logger.info("track log: %d records in %s", self.rows, self.path)


class OverlayRecorder:
    """Draws each record's box and state on its frame (read back from the ring) into an MP4 file."""

    COLOURS = {"tracking": (0, 220, 0), "lost": (0, 0, 255), "searching": (0, 200, 255)}

    def __init__(self, path: str | Path, fps: float) -> None:
        import cv2

        self._cv2 = cv2
        self.path = Path(path)
        self._tmp = self.path.with_name(self.path.stem + ".tmp" + (self.path.suffix or ".mp4"))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fps = fps if fps and fps > 0 else 25.0
        self._writer: Any = None
        self.frames = 0

    def write(self, record: TrackRecord, frame: Any) -> None:
        """Draw and append one frame."""
        cv2 = self._cv2
        if self._writer is None:
            h, w = frame.shape[:2]
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self._fps, (w, h))
        img = frame.copy()
        colour = self.COLOURS.get(str(record.state), (255, 255, 255))
        if record.box is not None:
            x, y, w, h = record.box.to_cv()
            cv2.rectangle(img, (x, y), (x + w, y + h), colour, 2)
        cv2.putText(
            img,
            f"{record.frame_index} {record.state} {record.latency_s * 1e3:.0f} ms",
            (8, 20),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            colour,
            1,
            cv2.LINE_AA,
        )
        self._writer.write(img)
        self.frames += 1

    def close(self) -> None:
        """Finish the video and move it into place."""
        if self._writer is None:
            return
        self._writer.release()
        self._writer = None
        os.replace(self._tmp, self.path)
        logger.info("overlay video: %d frames in %s", self.frames, self.path)


def read_track_log(path: str | Path) -> list[dict[str, str]]:
    """The rows of a track log as dicts (for the demo and tests)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def row_box(row: dict[str, str]) -> Box | None:
    """The box a track-log row published (`record_row`'s inverse), or None: no box, or not ok."""
    if not row.get("x") or row.get("ok") != "1":
        return None
    return Box(float(row["x"]), float(row["y"]), float(row["w"]), float(row["h"]))
