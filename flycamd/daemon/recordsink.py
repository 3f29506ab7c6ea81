"""The supervisor's consumer of track records: the track log CSV and the overlay video.

Records arrive on the tracker generation's queue and are applied by a reader thread
(flycamd.daemon.children.reader); the control process does not go through here (it reads the newest
record from the ring, flycamd.daemon.records).
"""

from __future__ import annotations

import logging
import threading

from flycamd.core import TrackRecord
from flycamd.daemon.ring import FrameRing
from flycamd.daemon.tracklog import OverlayRecorder, TrackLog

logger = logging.getLogger(__name__)


class RecordSink:
    """Writes every track record to the track log and (with the frame from the ring) the overlay video."""

    def __init__(self, track_log: str | None, record: str | None) -> None:
        self.track_log = TrackLog(track_log) if track_log else None
        self._record_path = record
        self.recorder: OverlayRecorder | None = None
        self.ring: FrameRing | None = None
        self.fps: float | None = None
        self.records_seen = 0
        self.lock = threading.Lock()

    def attach(self, ring: FrameRing | None, fps: float | None = None) -> None:
        """Use `ring` for the overlay frames (None: detach before the ring is closed)."""
        with self.lock:
            self.ring = ring
            if fps is not None:
                self.fps = fps

    def __call__(self, record: TrackRecord) -> None:
        """Handle one record (reader thread)."""
        with self.lock:
            self.records_seen += 1
            if self.track_log is not None:
                self.track_log.write(record)
            if self._record_path and self.ring is not None:
                got = self.ring.read(record.frame_index)
                if got is not None:
                    if self.recorder is None:
                        self.recorder = OverlayRecorder(self._record_path, self.fps or 25.0)
                    self.recorder.write(record, got[0])

    def close(self) -> None:
        """Finish the track log and the video."""
        with self.lock:
            if self.track_log is not None:
                self.track_log.close()
            if self.recorder is not None:
                self.recorder.close()
