"""Tracker process: one tracker from the registry on every frame it can get, with re-initialisation.

States: `searching` (no target yet, or stopped by the ground station), `tracking`, `lost` (had a target,
lost it: the detector is asked to find it again). See docs/daemon.md for the rules.

Latency compensation: a detection answers for frame k, which is already old when it arrives at frame n.
The tracker initialises on frame k (still in the ring) and fast-forwards through k+1..n, so the track it
resumes with is current. If n - k exceeds `reinit.max_catchup_frames` (or a frame is gone from the ring)
it initialises on frame n with the detected box instead.
"""

from __future__ import annotations

import logging
import queue
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from flycamd import trackers
from flycamd.core import Box, TrackRecord, TrackResult, TrackState
from flycamd.daemon import metrics
from flycamd.daemon.detector import (
    ACQUIRE,
    ANSWER_MAILBOX,
    REQUEST_MAILBOX,
    VERIFY,
    DetectionAnswer,
    DetectionRequest,
)
from flycamd.daemon.process import ChildContext
from flycamd.daemon.records import RecordBoard
from flycamd.daemon.ring import (
    CONSUMED,
    LAST_TRACK_NS,
    LOSSLESS,
    RESUME,
    SOURCE_STATE,
    TRACK_STATE,
    TRACKED,
    TRACKER_READY,
    FrameRing,
    RingSpec,
    SourceState,
)
from flycamd.daemon.settings import DaemonConfig

logger = logging.getLogger(__name__)

STATE_CODES = {TrackState.SEARCHING: 0, TrackState.TRACKING: 1, TrackState.LOST: 2}
LAST_BOX_MAILBOX = 2  # the tracker's last good box, for a restarted tracker's gating
SEARCH_INTERVAL_S = 0.05  # pause between acquisition attempts that found nothing


class TrackerLoop:
    """The tracker's per-frame logic over a ring; `step()` processes one frame and emits its record."""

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
        self.requests = ring.mailbox(REQUEST_MAILBOX)
        self.frames_bell = ring.doorbell("frames")
        if not self.frames_bell.listen():
            logger.warning("frames doorbell busy; polling the ring instead")
        self.requests_bell = ring.doorbell("requests")
        self.answers = ring.mailbox(ANSWER_MAILBOX)
        self.lossless = bool(ring.meta[LOSSLESS])
        self.state = TrackState.SEARCHING
        self.tracker: Any = None
        self.last_box: Box | None = None  # last good box, for gating the next acquisition
        self.ever_tracked = int(ring.meta[TRACKED]) > 0  # a restarted tracker re-acquires a lost target
        self.paused = not cfg.reinit.auto_acquire  # true after a ground-station "stop"
        # A restarted tracker must not jump back to the configured first box: only the first generation
        # uses it, and later ones resume the gating from the last box the previous one published.
        self.initial_box = cfg.tracker.initial_box if int(ring.meta[TRACKED]) == 0 else None
        self.last_box_mailbox = ring.mailbox(LAST_BOX_MAILBOX)
        self.history: OrderedDict[int, Box | None] = OrderedDict()
        self.last_index = int(ring.meta[CONSUMED])
        self.pending: tuple[int, int, float] | None = None  # (request id, purpose, sent at)
        self.next_search_ts = 0.0
        self.verify_due_ts = 0.0
        self.verify_failures = 0
        self.failed_updates = 0  # consecutive failed updates of the current tracker
        self.pending_selection: tuple | None = None
        got = ring.mailbox(LAST_BOX_MAILBOX).peek()
        if got is not None and got[0] and got[1][2] > 0 and got[1][3] > 0:
            self.last_box = Box(*(float(v) for v in got[1][:4]))
        self._fps_count, self._fps_t0 = 0, clock()
        self._publish_state()

    # --- inputs --------------------------------------------------------------------------------
    def _poll_selections(self) -> None:
        if self.selections is None:
            return
        while True:
            try:
                self.pending_selection = self.selections.get_nowait()
            except queue.Empty:
                return
            except (OSError, EOFError, ValueError):
                return

    def _next_index(self, timeout_s: float) -> int | None:
        if self.lossless:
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
        result = self._process(index, frame)
        return self._finish(index, capture_ts, frame.shape[1], frame.shape[0], result)

    def _process(self, index: int, frame: np.ndarray) -> TrackResult | None:
        height, width = frame.shape[:2]
        if self.pending_selection is not None:
            selection, self.pending_selection = self.pending_selection, None
            handled = self._apply_selection(selection, index, frame)
            if handled is not None or self.tracker is None:
                return handled
        if self.initial_box is not None:
            # The box describes frame 1: the tracker may start a few frames later (process start-up),
            # so initialise on frame 1 and catch up, as for a detection, while the ring still holds it.
            box = Box.from_relative(*self.initial_box, width, height)
            self.initial_box = None
            if index == 1:
                return self._init_on(frame, box, "initial_box")
            return self._init_compensated(1, box, index, frame, "initial_box", self.ring.slots - 1)
        if self.ring.meta[RESUME]:
            self.ring.meta[RESUME] = 0
            if self.last_box is not None:
                return self._init_on(frame, self.last_box, "reload")
        answer = DetectionAnswer.take(self.answers)
        if answer is not None and self.pending is not None and answer.request_id == self.pending[0]:
            self.pending = None
            reinit = self._on_answer(answer, index, frame)
            if reinit is not None:
                return reinit
        if self.tracker is None:
            return None
        start = time.perf_counter()
        result = self.tracker.update(frame)
        metrics.TRACKER_UPDATE.observe(time.perf_counter() - start)
        return self._checked(result, width, height)

    def _apply_selection(self, selection: tuple, index: int, frame: np.ndarray) -> TrackResult | None:
        if selection and selection[0] == "stop":
            logger.info("frame %d: tracking stopped by the ground station", index)
            self.tracker, self.paused, self.pending = None, True, None
            self._set_state(TrackState.SEARCHING)
            return None
        if selection and selection[0] == "select" and len(selection) > 1:
            rx, ry, rw, rh = (float(v) for v in selection[1])
            box = Box.from_relative(rx, ry, rw, rh, frame.shape[1], frame.shape[0])
            self.paused = False
            logger.info("frame %d: target selected at %s", index, box)
            return self._init_on(frame, box, "select")
        logger.warning("ignoring unknown selection message %r", selection)
        return None

    def _init_on(self, frame: np.ndarray, box: Box, reason: str) -> TrackResult | None:
        clipped = box.clipped(frame.shape[1], frame.shape[0])
        if clipped is None or clipped.w < 2 or clipped.h < 2:
            logger.warning("cannot initialise on %s: outside the frame", box)
            return None
        self.tracker = trackers.create(self.cfg.tracker.name)
        self.tracker.init(frame, clipped)
        self._now_tracking(reason)
        return TrackResult(clipped, True, None)

    def _now_tracking(self, reason: str) -> None:
        metrics.REINITS.labels(reason=reason).inc()
        self.ever_tracked = True
        self.verify_failures = 0
        self.failed_updates = 0
        self.verify_due_ts = self.clock() + self.cfg.reinit.verify_interval_s
        self.pending = None
        self._set_state(TrackState.TRACKING)

    def _checked(self, result: TrackResult, width: int, height: int) -> TrackResult:
        thr = self.cfg.tracker.score_threshold
        min_px = self.cfg.reinit.min_box_px
        cause = None
        if not result.ok or result.box is None:
            cause = "tracker"
        elif thr is not None and result.confidence is not None and result.confidence < thr:
            cause = "score"
        elif result.box.w < min_px or result.box.h < min_px:
            cause = "size"
        elif result.box.clipped(width, height) is None:
            cause = "outside"
        if cause is not None:
            self.failed_updates += 1
            if self.failed_updates >= self.cfg.reinit.failure_frames:
                self._lose(cause)
            elif self.state != TrackState.LOST:
                metrics.TRACK_FAILURES.labels(cause=cause).inc()
                self._set_state(TrackState.LOST)  # still updating: it may find the target again
            return TrackResult(None, False, result.confidence, result.seconds)
        if self.state != TrackState.TRACKING:
            self._set_state(TrackState.TRACKING)
        self.failed_updates = 0
        return result

    def _lose(self, cause: str) -> None:
        logger.info("target lost (%s) at frame %d", cause, self.last_index)
        if self.state != TrackState.LOST:
            metrics.TRACK_FAILURES.labels(cause=cause).inc()
        self.tracker = None
        self.pending = None
        self.next_search_ts = 0.0
        self._set_state(TrackState.LOST)

    # --- detections ----------------------------------------------------------------------------
    def _on_answer(self, answer: DetectionAnswer, index: int, frame: np.ndarray) -> TrackResult | None:
        metrics.DETECTION_LATENCY.observe(max(0.0, self.clock() - answer.capture_ts))
        if answer.purpose == ACQUIRE:
            if self.state == TrackState.TRACKING or self.paused:
                return None
            if answer.target is None:
                self.next_search_ts = self.clock() + SEARCH_INTERVAL_S
                return None
            reason = "lost" if self.ever_tracked else "start"
            return self._init_compensated(answer.frame_index, answer.target, index, frame, reason)
        if self.state != TrackState.TRACKING:
            return None
        self.verify_due_ts = self.clock() + self.cfg.reinit.verify_interval_s
        tracked = self._box_at(answer.frame_index)
        agree = (
            answer.target is not None
            and tracked is not None
            and answer.target.iou(tracked) >= self.cfg.reinit.verify_iou
        )
        self.verify_failures = 0 if agree else self.verify_failures + 1
        if self.verify_failures < self.cfg.reinit.verify_failures:
            return None
        self.verify_failures = 0
        if answer.target is None:
            logger.info(
                "frame %d: verification found no target %d times: lost",
                index,
                self.cfg.reinit.verify_failures,
            )
            self._lose("verify")
            return TrackResult(None, False)
        logger.info("frame %d: verification disagrees with the track: re-initialising", index)
        return self._init_compensated(answer.frame_index, answer.target, index, frame, "verify")

    def _box_at(self, index: int) -> Box | None:
        if index in self.history:
            return self.history[index]
        earlier = [i for i in self.history if i <= index]
        return self.history[earlier[-1]] if earlier else None

    def _init_compensated(
        self, k: int, box: Box, index: int, frame: np.ndarray, reason: str, max_lag: int | None = None
    ) -> TrackResult | None:
        """Initialise on frame k with `box` and fast-forward to `index`, or on `index` directly.

        `max_lag` defaults to `reinit.max_catchup_frames`.
        """
        lag = index - k
        max_lag = self.cfg.reinit.max_catchup_frames if max_lag is None else max_lag
        if 0 < lag <= max_lag and all(self.ring.holds(j) for j in range(k, index)):
            start = time.perf_counter()
            old = self.ring.read(k)
            tracker = trackers.create(self.cfg.tracker.name)
            clipped = box.clipped(self.ring.width, self.ring.height) if old is not None else None
            if old is not None and clipped is not None and clipped.w >= 2 and clipped.h >= 2:
                tracker.init(old[0], clipped)
                result = TrackResult(clipped, True)
                for j in range(k + 1, index + 1):
                    view = frame if j == index else self.ring.read(j)
                    if view is None:
                        break
                    result = tracker.update(view if j == index else view[0])
                    if not result.has_hypothesis:
                        break
                else:
                    catchup_s = time.perf_counter() - start
                    metrics.CATCHUP.observe(catchup_s)
                    metrics.CATCHUP_FRAMES.inc(lag)
                    logger.info(
                        "frame %d: re-initialised (%s) on frame %d at %s, caught up %d frames in "
                        "%.0f ms to %s",
                        index,
                        reason,
                        k,
                        clipped,
                        lag,
                        catchup_s * 1e3,
                        result.box,
                    )
                    self.tracker = tracker
                    self._now_tracking(reason)
                    return self._checked(result, frame.shape[1], frame.shape[0])
        logger.info(
            "frame %d: re-initialised (%s) on the newest frame with the box of frame %d: %s",
            index,
            reason,
            k,
            box,
        )
        return self._init_on(frame, box, reason)

    def _maybe_request(self) -> None:
        now = self.clock()
        if self.pending is not None:
            if now - self.pending[2] < self.cfg.detector.request_timeout_s:
                return
            logger.warning(
                "detection request %d unanswered after %.1f s; re-sending",
                self.pending[0],
                now - self.pending[2],
            )
            self.pending = None
        if self.state != TrackState.TRACKING:
            if self.paused or now < self.next_search_ts:
                return
            purpose, box = ACQUIRE, self.last_box
        else:
            if self.cfg.reinit.verify_interval_s <= 0 or now < self.verify_due_ts:
                return
            purpose, box = VERIFY, self.last_box
        request_id = time.monotonic_ns() // 1000
        DetectionRequest(request_id, purpose, box).post(self.requests)
        self.requests_bell.ring()
        self.pending = (request_id, purpose, now)

    # --- outputs -------------------------------------------------------------------------------
    def _finish(
        self, index: int, capture_ts: float, width: int, height: int, result: TrackResult | None
    ) -> TrackRecord:
        box = result.box if result is not None and result.has_hypothesis else None
        if box is not None:
            self.last_box = box
            self.last_box_mailbox.post([box.x, box.y, box.w, box.h])
        self.history[index] = box
        while len(self.history) > 2 * self.ring.slots:
            self.history.popitem(last=False)
        self._maybe_request()
        now = self.clock()
        record = TrackRecord(
            index,
            capture_ts,
            box,
            box is not None,
            result.confidence if result is not None else None,
            self.state,
            max(0.0, now - capture_ts),
            width,
            height,
        )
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

    def _set_state(self, state: TrackState) -> None:
        if state != self.state:
            logger.info("state %s -> %s at frame %d", self.state, state, self.last_index)
        self.state = state
        self._publish_state()

    def _publish_state(self) -> None:
        self.ring.meta[TRACK_STATE] = STATE_CODES[self.state]
        for s in TrackState:
            metrics.STATE.labels(state=s.value).set(1 if s == self.state else 0)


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
    ring.meta[TRACKER_READY] = 1
    logger.info("tracker %s ready (%s)", cfg.tracker.name, "lossless" if loop.lossless else "newest frame")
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
