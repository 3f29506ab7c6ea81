"""Tracker process: the one tracker-run loop (`flycamd.daemon.trackrun.TrackRun`) over the frame ring.

`TrackerLoop` connects `TrackRun` to the process's inputs and outputs: the newest frame of the
shared-memory ring (a frame nobody took is dropped and counted), the ring's detector mailboxes, the
ground station's selections, the track records and the Prometheus metrics. The policy itself
(states, acquisition, re-initialisation with catch-up, verification, loss) is in `TrackRun` and the
pieces of `flycamd.daemon.policy`; see docs/daemon.md.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from flycamd.core import Box, TrackRecord, TrackState
from flycamd.daemon import metrics
from flycamd.daemon.detector import ANSWER_MAILBOX, REQUEST_MAILBOX, DetectionAnswer, DetectionRequest
from flycamd.daemon.process import ChildContext
from flycamd.daemon.records import RecordBoard
from flycamd.daemon.ring import (
    CONSUMED,
    LAST_TRACK_NS,
    LOSSLESS,
    RESUME,
    SOURCE_STATE,
    TARGET_ID,
    TRACK_STATE,
    TRACKED,
    TRACKER_READY,
    FrameRing,
    RingSpec,
    SourceState,
)
from flycamd.daemon.settings import DaemonConfig
from flycamd.daemon.trackrun import TrackRun

logger = logging.getLogger(__name__)

__all__ = ["ANSWER_MAILBOX", "LAST_BOX_MAILBOX", "REQUEST_MAILBOX", "RingDetectorLink", "TrackerLoop",
           "tracker_main"]

STATE_CODES = {TrackState.SEARCHING: 0, TrackState.TRACKING: 1, TrackState.LOST: 2}
LAST_BOX_MAILBOX = 2  # the tracker's last good box, for a restarted tracker's gating


class RingDetectorLink:
    """The detector process, reached through the ring's request / answer mailboxes and doorbell."""

    def __init__(self, ring: FrameRing) -> None:
        self.requests = ring.mailbox(REQUEST_MAILBOX)
        self.answers = ring.mailbox(ANSWER_MAILBOX)
        self.bell = ring.doorbell("requests")

    def post(self, request: DetectionRequest) -> None:
        """Write the request and wake the detector."""
        request.post(self.requests)
        self.bell.ring()

    def take(self) -> DetectionAnswer | None:
        """The detector's latest answer."""
        return DetectionAnswer.take(self.answers)


class TrackerLoop:
    """The tracker process's loop over a ring; `step()` processes one frame and emits its record."""

    def __init__(
        self,
        cfg: DaemonConfig,
        ring: FrameRing,
        emit: Callable[[TrackRecord], None],
        selections: Any = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.ring = ring
        self.emit = emit
        self.selections = selections
        self.clock = clock
        self.frames_bell = ring.doorbell("frames")
        if not self.frames_bell.listen():
            logger.warning("frames doorbell busy; polling the ring instead")
        self.lossless = bool(ring.meta[LOSSLESS])
        generation_1 = int(ring.meta[TRACKED]) == 0
        self.last_box_mailbox = ring.mailbox(LAST_BOX_MAILBOX)
        last_box = None
        got = self.last_box_mailbox.peek()
        if got is not None and got[0] and got[1][2] > 0 and got[1][3] > 0:
            last_box = Box(*(float(v) for v in got[1][:4]))
        # A restarted tracker must not jump back to the configured first box: only the first generation
        # uses it; later ones re-acquire, gated by the last box the previous one published.
        self.run = TrackRun(
            cfg, self._read, RingDetectorLink(ring), clock,
            initial_box=cfg.tracker.initial_box if generation_1 else None,
            last_box=last_box, ever_tracked=not generation_1,
            # a restarted tracker asks for its predecessor's target, not a new one: the detector process
            # (which survived) keeps what it learnt of it only while the requests carry the same id
            target_id=int(ring.meta[TARGET_ID]),
            request_id_base=time.monotonic_ns() // 1000, max_catchup_lag=ring.slots - 1,
        )
        self.run.on_state = self._publish_state
        self.last_index = int(ring.meta[CONSUMED])
        # After a restarted tracker resumed its predecessor's track (initialised on an old frame and
        # caught up), the frames that arrived during the catch-up are taken one by one, at most
        # `reinit.max_catchup_frames` of them: skipping them could lose a fast-moving target at once.
        self._drain = 0
        self._fps_count, self._fps_t0 = 0, clock()
        self._publish_state(self.run.state)

    # --- views of the run's state, for tests and logs --------------------------------------------
    @property
    def state(self) -> TrackState:
        """The tracker's state."""
        return self.run.state

    @property
    def last_box(self) -> Box | None:
        """The last good box."""
        return self.run.last_box

    @property
    def ever_tracked(self) -> bool:
        """Whether a target was ever tracked (by this or an earlier generation of the process)."""
        return self.run.ever_tracked

    @property
    def pending(self) -> tuple[int, int, float] | None:
        """The detection request waiting for its answer: (id, purpose, sent at)."""
        return self.run.pending

    @pending.setter
    def pending(self, value: tuple[int, int, float] | None) -> None:
        self.run.pending = value

    # --- inputs --------------------------------------------------------------------------------
    def _read(self, index: int) -> np.ndarray | None:
        got = self.ring.read(index)
        return None if got is None else got[0]

    def _poll_selections(self) -> None:
        if self.selections is None:
            return
        while True:
            try:
                self.run.select(self.selections.get_nowait())
            except queue.Empty:
                return
            except (OSError, EOFError, ValueError):
                return

    def _next_index(self, timeout_s: float) -> int | None:
        draining = self._drain > 0 and self.ring.latest > self.last_index + 1
        self._drain = self._drain - 1 if draining else 0
        if self.lossless or draining:
            found = self.ring.wait_newer(self.last_index, timeout_s, self.frames_bell)
            return None if found is None else self.last_index + 1
        return self.ring.wait_newer(self.last_index, timeout_s, self.frames_bell)

    def source_finished(self) -> bool:
        """True when a file source has ended and every frame up to its last was taken."""
        return int(self.ring.meta[SOURCE_STATE]) == SourceState.ENDED and self.last_index >= self.ring.latest

    # --- one frame -----------------------------------------------------------------------------
    def step(self, timeout_s: float = 0.1) -> TrackRecord | None:
        """Wait for the next frame, process it, emit and return its record (None if no frame came)."""
        self._poll_selections()
        index = self._next_index(timeout_s)
        if index is None:
            return None
        # A private copy, verified after the copy: a zero-copy view could be overwritten by the capture
        # while the tracker (or a long catch-up) still works on it.
        got = self.ring.read(index)
        if got is None:  # overwritten before we got to it (a lapped ring)
            self.last_index = index
            return None
        frame, capture_ts = got
        self.ring.meta[CONSUMED] = index
        if self.last_index and index > self.last_index + 1:
            metrics.FRAMES_DROPPED.inc(index - self.last_index - 1)
        self.last_index = index
        if self.ring.meta[RESUME]:
            self.ring.meta[RESUME] = 0
            self.run.last_index = index
            step = self.run.resume(frame)
            if step.result is None:
                step = self.run.process(index, frame)
        else:
            step = self.run.process(index, frame)
            if step.event == "init:resume":
                self._drain = self.cfg.reinit.max_catchup_frames
        result = step.result
        self.ring.meta[TARGET_ID] = self.run.target_id
        box = self.run.finish(index, result)
        if box is not None:
            self.last_box_mailbox.post([box.x, box.y, box.w, box.h])
        return self._emit(index, capture_ts, frame.shape[1], frame.shape[0], box,
                          result.confidence if result is not None else None, step.event)

    # --- outputs -------------------------------------------------------------------------------
    def _emit(self, index: int, capture_ts: float, width: int, height: int, box: Box | None,
              confidence: float | None, event: str = "") -> TrackRecord:
        now = self.clock()
        record = TrackRecord(index, capture_ts, box, box is not None, confidence, self.run.state,
                             max(0.0, now - capture_ts), width, height, event)
        self.emit(record)
        metrics.FRAMES_TRACKED.inc()
        metrics.FRAME_TO_TRACK.observe(record.latency_s)
        self.ring.meta[TRACKED] += 1
        self.ring.meta[LAST_TRACK_NS] = time.monotonic_ns()
        self._fps_count += 1
        if now - self._fps_t0 >= 1.0:
            metrics.TRACKER_FPS.set(self._fps_count / (now - self._fps_t0))
            self._fps_count, self._fps_t0 = 0, now
        return record

    def _publish_state(self, state: TrackState) -> None:
        self.ring.meta[TRACK_STATE] = STATE_CODES[state]
        for s in TrackState:
            metrics.STATE.labels(state=s.value).set(1 if s == state else 0)


def tracker_main(
    ctx: ChildContext, cfg: DaemonConfig, ring_spec: RingSpec, records: Any, selections: Any
) -> int:
    """Track until the pipeline stops or the file source is used up."""
    ring = FrameRing.attach(ring_spec)

    board = RecordBoard(ring)

    def emit(record: TrackRecord) -> None:
        board.post(record)  # the control process reads the newest record from here directly
        try:
            records.put_nowait(record)
        except queue.Full:
            metrics.RECORDS_DROPPED.labels(consumer="supervisor").inc()

    loop = TrackerLoop(cfg, ring, emit, selections)
    warm_s = loop.run.warm_up(ring_spec.width, ring_spec.height)  # before the source plays
    ring.meta[TRACKER_READY] = 1
    logger.info("tracker %s ready (%s; warmed up in %.0f ms)", cfg.tracker.name,
                "lossless" if loop.lossless else "newest frame", warm_s * 1e3)
    try:
        while not ctx.should_stop():
            ctx.beat()
            if loop.step(0.1) is None and loop.source_finished():
                logger.info("source finished; tracker done at frame %d", loop.last_index)
                break
    finally:
        loop.frames_bell.close()
        del loop
        ring.close()
    return 0
