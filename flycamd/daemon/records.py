"""The newest track record in shared memory: the tracker posts it, the control process reads it directly.

One seqlock mailbox in the ring's header holds the newest `TrackRecord` (13 float64 cells). The tracker
writes it after every frame; the control process polls it at its command rate and takes a record once
(by frame index). No queue and no relay thread sit between them, and a writer killed mid-write leaves
an odd sequence number that readers skip.
"""

from __future__ import annotations

import math
import queue

from flycamd.core import Box, TrackRecord, TrackState
from flycamd.daemon.ring import LAST_TRACK_NS, FrameRing, Mailbox

RECORD_MAILBOX = 5  # mailbox number in the ring header (0, 1: detector; 2: last box)
RESUME_MAX_AGE_S = 1.0  # a restarted tracker resumes a track published at most this long before the death
_STATES = (TrackState.SEARCHING, TrackState.TRACKING, TrackState.LOST)
_CODES = {s: i for i, s in enumerate(_STATES)}


def encode(record: TrackRecord) -> list[float]:
    """The mailbox payload of a record."""
    box = record.box
    x, y, w, h = (box.x, box.y, box.w, box.h) if box is not None else (math.nan,) * 4
    conf = math.nan if record.confidence is None else float(record.confidence)
    return [
        float(record.frame_index),
        float(record.capture_ts),
        1.0 if box is not None else 0.0,
        x,
        y,
        w,
        h,
        1.0 if record.ok else 0.0,
        conf,
        float(_CODES[record.state]),
        float(record.latency_s),
        float(record.width),
        float(record.height),
    ]


def decode(cells: list[float]) -> TrackRecord:
    """The record of a mailbox payload (inverse of `encode`)."""
    index, ts, has_box, x, y, w, h, ok, conf, state, latency, width, height = (float(v) for v in cells[:13])
    return TrackRecord(
        int(index),
        ts,
        Box(x, y, w, h) if has_box else None,
        bool(ok),
        None if math.isnan(conf) else conf,
        _STATES[int(state)],
        latency,
        int(width),
        int(height),
    )


class RecordBoard:
    """Post / read the newest track record of one ring."""

    def __init__(self, ring: FrameRing) -> None:
        self._box: Mailbox = ring.mailbox(RECORD_MAILBOX)
        self._taken = 0  # frame index of the newest record handed out

    def post(self, record: TrackRecord) -> None:
        """Publish `record` as the newest (tracker side)."""
        self._box.post(encode(record))

    def newest(self) -> TrackRecord | None:
        """The newest record, or None if none was posted (or it is being written)."""
        got = self._box.peek()
        if got is None or got[0] == 0:
            return None
        return decode(list(got[1]))

    def get_nowait(self) -> TrackRecord:
        """The newest record not handed out yet (queue-like; `queue.Empty` when there is none)."""
        record = self.newest()
        if record is None or record.frame_index == self._taken:
            raise queue.Empty
        self._taken = record.frame_index
        return record


def resume_selection(ring: FrameRing, now_s: float, max_age_s: float = RESUME_MAX_AGE_S) -> tuple | None:
    """The selection that hands a restarted tracker its predecessor's target, or None.

    ('resume', (rx, ry, rw, rh), frame_index) from the newest record if it was tracking with a box and
    was published at most `max_age_s` before `now_s` (monotonic seconds, the tracker's death); an old or
    not-tracking record gives None (the new tracker then re-acquires as before)."""
    record = RecordBoard(ring).newest()
    if record is None or record.state != TrackState.TRACKING or record.box is None:
        return None
    if record.width <= 0 or record.height <= 0:
        return None
    if now_s - int(ring.meta[LAST_TRACK_NS]) / 1e9 > max_age_s:
        return None
    return ("resume", record.box.to_relative(record.width, record.height), record.frame_index)
