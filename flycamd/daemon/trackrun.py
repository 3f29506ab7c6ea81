"""The one tracker-run loop: per-frame tracking with acquisition, re-initialisation, verification, loss.

`TrackRun` is the daemon's tracker logic without any process, ring or wall clock: it takes

- a clock (`() -> seconds`), read for every timed decision (verification interval, search pacing,
  request timeouts);
- a frame store (`read(index) -> frame | None`), for latency compensation on old frames;
- a detector link (`post(DetectionRequest)`, `take() -> DetectionAnswer | None`), the detector
  process or anything that answers like it.

The daemon's tracker process (`flycamd.daemon.tracker.TrackerLoop`) drives it over the shared-memory
ring; the benchmark's `pipeline` protocol drives it over a clip on a simulated clock; the in-process
closed-loop demo (`flycamd.sim.demo`) and the annotation gap filling drive it without a detector.
Each calls `process(index, frame)` for each frame the tracker takes, then `finish(index, result)`.

States: `searching` (no target yet, or stopped by the ground station), `tracking`, `lost` (had a target
and lost it; the detector is asked to find it again; the tracker, if it still exists, keeps updating
and may recover by itself). An absence confirmed with the template (`reinit.patch_check`) keeps the
tracker running unseen (`hidden`): no box is published until the box looks like the target again or
the detector finds the target where it is.

The tracker is wrapped in motion-compensated search (`flycamd.trackers.motion`, `tracker.search_shift`):
a target moving faster than the tracker's window allows is looked for where its motion predicts.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from flycamd import trackers
from flycamd.core import Box, TrackResult, TrackState
from flycamd.daemon import metrics
from flycamd.daemon.detector import (
    ACQUIRE,
    EDGE_MARGIN_PX,
    VERIFY,
    DetectionAnswer,
    DetectionRequest,
    at_frame_edge,
)
from flycamd.daemon.policy import (
    LOSE,
    REINIT,
    Acquisition,
    Evidence,
    Fit,
    LossPolicy,
    PatchTemplate,
    TrackCheck,
    Verification,
    catch_up,
)
from flycamd.daemon.settings import DaemonConfig
from flycamd.trackers.motion import SearchShift

logger = logging.getLogger(__name__)

SEARCH_INTERVAL_S = 0.05  # pause between acquisition attempts that found nothing
HISTORY_FRAMES = 256  # tracked boxes kept to compare a detection with the track on its frame
RECOVER_FRAMES = 2  # consecutive frames on which a hidden track looks like the target again
CROSS_RATIO = 0.75  # someone beside the track this much nearer the template than the track is the target
CROSS_MAX_IOU = 0.4  # ... once apart from the track (overlapping it less than this)
CROSS_MAX_GREY = 0.75  # ... and correlated with the template (grey distance at most this)
FAR_MARGIN = 2.0  # a re-acquisition this far off the template (in excess over its threshold) is refused
HIDDEN_HOLD_S = 1.0  # after the target left at the frame's edge, only the unseen tracker's place can
# bring it back for this long
DETECTION_REASONS = ("start", "lost", "verify")  # inits on a detector's box (others: a person's, the track's)
NEW_TARGET_REASONS = ("select", "initial_box", "start")  # inits that start a target afresh (template, trust)
MOTION_WINDOW_S = 1.0  # the target's speed is its published box's net motion over this long


class DetectorLink(Protocol):
    """How the loop talks to the detector: post a request, take the latest answer (or None)."""

    def post(self, request: DetectionRequest) -> None:
        """Send a request (replacing any earlier one)."""

    def take(self) -> DetectionAnswer | None:
        """The latest answer, or None."""


class NoDetector:
    """A detector link that never answers: the loop then runs on the tracker alone (demo, gap filling)."""

    def post(self, request: DetectionRequest) -> None:
        """Ignore the request."""

    def take(self) -> DetectionAnswer | None:
        """No answer, ever."""
        return None


def shifted(make_tracker: Callable[[], Any], search_shift: float) -> Callable[[], Any]:
    """`make_tracker`, its trackers wrapped in motion-compensated search (`tracker.search_shift`; 0: bare)."""
    if search_shift <= 0:
        return make_tracker
    return lambda: SearchShift(make_tracker(), search_shift)


def _extended(lo: float, hi: float, length: float, cut_lo: bool, cut_hi: bool) -> tuple[float, float]:
    """The span lo..hi, cut by the frame at one end, extended beyond that end to `length`."""
    if hi - lo >= length or cut_lo == cut_hi:
        return lo, hi
    return (hi - length, hi) if cut_lo else (lo, lo + length)


def tracker_only(cfg: DaemonConfig) -> DaemonConfig:
    """The config for a run without a detector: no acquisition, no verification, and a tracker that is
    never dropped (with nobody to re-initialise it, it keeps updating and may recover)."""
    from flycamd.config import replace_path

    cfg = replace_path(cfg, "reinit.auto_acquire", False)
    cfg = replace_path(cfg, "reinit.failure_frames", 1000000)
    return replace_path(cfg, "reinit.verify_interval_s", 0.0)


@dataclass
class Step:
    """The outcome of one frame: the result to publish, the state after it, what happened."""

    result: TrackResult | None
    state: TrackState
    event: str = ""


class TrackRun:
    """The tracker's per-frame logic (module doc); `process` then `finish` for every frame taken."""

    def __init__(
        self,
        cfg: DaemonConfig,
        read_frame: Callable[[int], np.ndarray | None],
        detector: DetectorLink,
        clock: Callable[[], float] = time.monotonic,
        *,
        make_tracker: Callable[[], Any] | None = None,
        initial_box: list[float] | None = None,
        last_box: Box | None = None,
        ever_tracked: bool = False,
        target_id: int = 0,
        request_id_base: int = 0,
        max_catchup_lag: int | None = None,
    ) -> None:
        self.cfg = cfg
        self.read_frame = read_frame
        self.detector = detector
        self.clock = clock
        self.make_tracker = shifted(make_tracker or (lambda: trackers.create(cfg.tracker.name)),
                                    cfg.tracker.search_shift)
        self.initial_box = initial_box
        self.last_box = last_box  # last good box, for gating the next acquisition
        self.ever_tracked = ever_tracked
        self.max_catchup_lag = max_catchup_lag  # how far back the frame store reaches (initial box)
        r = cfg.reinit
        self.check = TrackCheck(cfg.tracker.score_threshold, r.min_box_px)
        self.loss = LossPolicy(r.failure_frames)
        self.acquisition = Acquisition(SEARCH_INTERVAL_S, r.full_frame_every)
        self.verification = Verification(r)
        self.patches = PatchTemplate(r.patch_sd, r.patch_floor, r.patch_ceiling) if r.patch_check else None
        self.state = TrackState.SEARCHING
        self.tracker: Any = None
        self.paused = not r.auto_acquire  # true after a ground-station "stop"
        # frame -> (published box, tracker score, the box's template distance)
        self.history: OrderedDict[int, tuple[Box | None, float | None, float | None]] = OrderedDict()
        self._distance: float | None = None  # this frame's template distance
        self._template_frame: np.ndarray | None = None  # the frame a template was started on, this frame
        self._unlike: bool | None = None  # this frame's box is unlike the target (template)
        # While the target is absent the tracker keeps running unseen: frame -> its box (None: not hidden)
        self.hidden: OrderedDict[int, Box] | None = None
        self._like_run = 0
        self._refused: Box | None = None  # the last detection refused as someone else
        self._exited = False  # the target went absent at the frame's edge
        self._edge_ts: float | None = None  # when a published box last touched the frame's edge
        self._whole: tuple[float, float] | None = None  # (w, h) of the last published box clear of the edges
        self._frame_size = (0, 0)
        self.motion: deque[tuple[float, float, float]] = deque()  # (time, centre x, y) of published boxes
        self.confirmed_ts: float | None = None  # when the target was last placed (init, agreeing check)
        self.placed: Box | None = None  # where: the initial box, or the agreeing check's detection
        self.fit: Fit | None = None  # the published box on the tracker's, from the last agreeing check
        self.pending: tuple[int, int, float] | None = None  # (request id, purpose, sent at)
        self.pending_selection: tuple | None = None
        self.last_index = 0
        self._next_id = request_id_base
        # counts selections (a restarted tracker goes on with its predecessor's): the detector forgets what
        # it learnt of an earlier target when the id changes
        self.target_id = target_id
        # The current track descends from the selection (or the first acquisition) without a detector
        # re-acquisition in between: only such a track teaches the target's appearance template, so a
        # wrong re-acquisition cannot make the template look like someone else.
        self.trusted = True
        self._event = ""
        self.on_state: Callable[[TrackState], None] | None = None

    def warm_up(self, width: int, height: int) -> float:
        """Create, initialise and update one tracker on a synthetic frame of the source's size, and drop
        it: a process's first tracker loads its model (NanoTrack: ~80 ms, 2-3 frames at 30 fps), which
        the first selection would otherwise pay in dropped frames. The run's state is untouched.
        Returns the seconds taken."""
        start = time.perf_counter()
        trackers.exercise(self.make_tracker(), width, height)
        return time.perf_counter() - start

    # --- one frame -----------------------------------------------------------------------------
    def select(self, selection: tuple) -> None:
        """Queue a ground-station message: ('select', (rx, ry, rw, rh)[, frame_index]) or ('stop',);
        or the supervisor's ('resume', (rx, ry, rw, rh), frame_index) for a restarted tracker."""
        self.pending_selection = selection

    def process(self, index: int, frame: np.ndarray) -> Step:
        """Track frame `index` (1-based): selections, answers, the tracker update."""
        self.last_index = index
        self._event = ""
        self._distance = None
        self._unlike = None
        self._template_frame = None
        result = self._process(index, frame)
        if self.patches is not None and self.state == TrackState.TRACKING and result is not None \
                and result.has_hypothesis:
            extent = self.extent(result.box)
            self._distance = self.patches.distance(frame, result.box, extent)
            if self._template_frame is not frame and extent is None:  # on its own frame the distance is 0
                self.patches.observe(self._distance, self.clock())
            self._unlike = self.patches.unlike(self._distance)
            if self._unlike:  # ask the detector now rather than at the interval
                self.verification.schedule(self.clock(), soon=True)
        return Step(result, self.state, self._event)

    def _process(self, index: int, frame: np.ndarray) -> TrackResult | None:
        height, width = frame.shape[:2]
        self._frame_size = (width, height)
        if self.pending_selection is not None:
            selection, self.pending_selection = self.pending_selection, None
            handled = self._apply_selection(selection, index, frame)
            if handled is not None or self.tracker is None:
                return handled
        if self.initial_box is not None:
            # The box describes frame 1: the tracker may start a few frames later (process start-up),
            # so initialise on frame 1 and catch up, as for a detection, while the store still holds it.
            box = Box.from_relative(*self.initial_box, width, height)
            self.initial_box = None
            self._new_target()  # a selection made in advance: the same as the ground station's
            if index == 1:
                return self._init_on(frame, box, "initial_box")
            return self._init_compensated(1, box, index, frame, "initial_box", self.max_catchup_lag)
        answer = self.detector.take()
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
        if self.hidden is not None:
            return self._hidden_update(index, frame, result)
        return self._checked(result, width, height)

    # --- absence: the tracker runs on, unseen ----------------------------------------------------
    def _hide(self) -> None:
        """The target is absent: publish no box, keep the tracker running (the target may walk back
        into it), and ask the detector to find it again."""
        if self.patches is None:
            self._lose("absent")
            return
        logger.info("target absent at frame %d: tracking on unseen", self.last_index)
        metrics.TRACK_FAILURES.labels(cause="absent").inc()
        self.acquisition.reset(self.clock())
        self.pending = None
        self.hidden, self._like_run = OrderedDict(), 0
        self._exited = self._leaving()
        self._set_state(TrackState.LOST, "verify:absent")

    def _hidden_update(self, index: int, frame: np.ndarray, result: TrackResult) -> TrackResult:
        """One unseen update: shown again once the box looks like the target on `RECOVER_FRAMES`."""
        hidden = self.hidden
        assert hidden is not None and self.patches is not None
        if self.check.cause(result, frame.shape[1], frame.shape[0]) is not None:
            self._like_run = 0
            if self.loss.on_failure():
                self._lose("tracker")
            return TrackResult(None, False, result.confidence, result.seconds)
        self.loss.reset()
        hidden[index] = result.box
        while len(hidden) > HISTORY_FRAMES:
            hidden.popitem(last=False)
        unlike = self.patches.unlike(self.patches.distance(frame, result.box, self.extent(result.box)))
        self._like_run = self._like_run + 1 if unlike is False else 0
        if self._like_run >= RECOVER_FRAMES:
            self._unhide("recovered:template")
            return result
        return TrackResult(None, False, result.confidence, result.seconds)

    def _unhide(self, event: str) -> None:
        logger.info("frame %d: the target is back (%s)", self.last_index, event)
        self.hidden, self._like_run = None, 0
        self.loss.reset()
        self.verification.reset(self.clock())
        self._set_state(TrackState.TRACKING, event)

    def start(self, index: int, frame: np.ndarray, box: Box, reason: str = "select") -> Step:
        """Initialise on frame `index` with a pixel box now (a selection without the message queue)."""
        self.last_index = index
        self._event = ""
        self.paused = False
        return Step(self._init_on(frame, box, reason), self.state, self._event)

    def resume(self, frame: np.ndarray) -> Step:
        """After a config reload: re-initialise on the last good box (no result if there is none)."""
        self._event = ""
        result = None if self.last_box is None else self._init_on(frame, self.last_box, "reload")
        return Step(result, self.state, self._event)

    def _apply_selection(self, selection: tuple, index: int, frame: np.ndarray) -> TrackResult | None:
        if selection and selection[0] == "stop":
            logger.info("frame %d: tracking stopped by the ground station", index)
            self.tracker, self.paused, self.pending = None, True, None
            self._set_state(TrackState.SEARCHING, "stop")
            return None
        if selection and selection[0] == "select" and len(selection) > 1:
            rx, ry, rw, rh = (float(v) for v in selection[1])
            box = Box.from_relative(rx, ry, rw, rh, frame.shape[1], frame.shape[0])
            self.paused = False
            logger.info("frame %d: target selected at %s", index, box)
            on = int(selection[2]) if len(selection) > 2 and selection[2] else index
            self._new_target()
            if on < index:
                return self._init_compensated(on, box, index, frame, "select")
            return self._init_on(frame, box, "select")
        if selection and selection[0] == "resume" and len(selection) > 2:
            return self._resume_track(selection, index, frame)
        logger.warning("ignoring unknown selection message %r", selection)
        return None

    def _new_target(self) -> None:
        """A person selected a target: the detector forgets what it learnt of an earlier one (the
        requests carry a new `target_id`), and re-acquires this one only once it has confirmed it."""
        self.target_id += 1
        self.verification.new_target()

    def _resume_track(self, selection: tuple, index: int, frame: np.ndarray) -> TrackResult | None:
        """The predecessor's last good track (box on its frame): the same target, not a new one.

        Initialised on that frame and caught up while the ring still holds it, else on the newest
        frame; the box also gates the next acquisition."""
        rx, ry, rw, rh = (float(v) for v in selection[1])
        box = Box.from_relative(rx, ry, rw, rh, frame.shape[1], frame.shape[0])
        on = min(int(selection[2]), index)
        logger.info("tracker restarted: resuming the target from frame %d", on)
        self.last_box = box
        self.initial_box = None
        if on < index:
            return self._init_compensated(on, box, index, frame, "resume", self.max_catchup_lag)
        return self._init_on(frame, box, "resume")

    def _init_on(self, frame: np.ndarray, box: Box, reason: str) -> TrackResult | None:
        clipped = box.clipped(frame.shape[1], frame.shape[0])
        if clipped is None or clipped.w < 2 or clipped.h < 2:
            logger.warning("cannot initialise on %s: outside the frame", box)
            return None
        self.tracker = self.make_tracker()
        self.tracker.init(frame, clipped)
        self._now_tracking(reason, clipped)
        self._template_on_init(reason, frame, clipped)
        return TrackResult(clipped, True, None)

    def _template_on_init(self, reason: str, frame: np.ndarray, box: Box | None) -> None:
        """A selection starts the grey template afresh; a re-acquisition keeps the target's."""
        if self.patches is None or box is None:
            return
        if reason in NEW_TARGET_REASONS or not self.patches.views:
            self.patches.start(frame, box, self.clock())
            self._template_frame = frame

    def _now_tracking(self, reason: str, box: Box) -> None:
        metrics.REINITS.labels(reason=reason).inc()
        if reason in NEW_TARGET_REASONS:
            self.trusted = True
        elif reason == "lost":
            self.trusted = False
        self.ever_tracked = True
        self.hidden, self._like_run, self._refused = None, 0, None
        self.confirmed_ts, self.placed, self.fit = self.clock(), box, None
        if reason in NEW_TARGET_REASONS:
            self.motion.clear()
            self._edge_ts, self._whole = None, None
        self.loss.reset()
        self.verification.reset(self.clock())
        self.verification.new_track(on_detection=reason in DETECTION_REASONS, area=box.area)
        self.pending = None
        self._set_state(TrackState.TRACKING, f"init:{reason}")

    def _checked(self, result: TrackResult, width: int, height: int) -> TrackResult:
        cause = self.check.cause(result, width, height)
        if cause is not None:
            if self.loss.on_failure():
                self._lose(cause)
            elif self.state != TrackState.LOST:
                metrics.TRACK_FAILURES.labels(cause=cause).inc()
                self._set_state(TrackState.LOST, f"lost:{cause}")  # still updating: it may recover
                self.acquisition.reset(self.clock())
            return TrackResult(None, False, result.confidence, result.seconds)
        if self.state != TrackState.TRACKING:
            self._set_state(TrackState.TRACKING, "recovered")
            self.verification.reset(self.clock())
        self.loss.reset()
        return result

    def _lose(self, cause: str) -> None:
        logger.info("target lost (%s) at frame %d", cause, self.last_index)
        if self.state != TrackState.LOST:
            metrics.TRACK_FAILURES.labels(cause=cause).inc()
            self.acquisition.reset(self.clock())
        self.tracker = None
        self.pending = None
        self.hidden = None
        self._set_state(TrackState.LOST, f"drop:{cause}")

    # --- detections ----------------------------------------------------------------------------
    def _on_answer(self, answer: DetectionAnswer, index: int, frame: np.ndarray) -> TrackResult | None:
        metrics.DETECTION_LATENCY.observe(max(0.0, self.clock() - answer.capture_ts))
        if answer.purpose == ACQUIRE:
            if self.state == TrackState.TRACKING or self.paused:
                return None
            if answer.target is None:
                self.acquisition.nothing_found(self.clock())
                return None
            candidates = [answer.target, *answer.others]
            checked = None  # the answer's frame for the template, read once, where it is first needed
            by_look = bool(self.target_id) and not self.verification.seen
            if by_look:
                checked = self.read_frame(answer.frame_index) if self.patches is not None else None
                # A selected target that no detector has confirmed: the detector offers whoever is in the
                # gate, and only the template can tell the target from them (the companion nearest to
                # where a customer hidden after the selection was selected). The candidate most like it
                # is taken, if at least as like it as the target itself was after its selection.
                candidates = self._as_like_as_selected(candidates, checked)
            if self.hidden is not None:
                unseen = self.hidden.get(answer.frame_index)
                if unseen is not None and any(c.iou(unseen) >= 0.3 for c in candidates):
                    self._unhide("recovered:detector")  # found where the unseen tracker is
                    if by_look:
                        self._found_by_look()
                    return None
                # Shortly after the target left the frame at its edge, someone elsewhere is someone
                # else (a target that vanished mid-frame may be anywhere in the gate). So is anyone
                # while the unseen box looks like the target.
                held = self._exited and self.acquisition.lost_for(self.clock()) < HIDDEN_HOLD_S
                if self._like_run > 0 or held:
                    self.acquisition.nothing_found(self.clock())
                    return None
            # The candidates in the detector's order (the template's, above); one far from the target's
            # look (a detection's box is framed unlike the tracker's, so only a wide margin means someone
            # else) is a companion, not the target coming back: the next one is judged. If all are, the
            # next request asks the detector for anyone but the first.
            if not by_look and self.patches is not None:
                checked = self.read_frame(answer.frame_index)
            for candidate in candidates:
                if self._unlike_on(answer.frame_index, candidate, FAR_MARGIN, checked) is not True:
                    reason = "lost" if self.ever_tracked else "start"
                    result = self._init_compensated(answer.frame_index, candidate, index, frame, reason)
                    if by_look and self.state == TrackState.TRACKING:
                        self._found_by_look()
                    return result
            self.acquisition.nothing_found(self.clock())
            self._refused = answer.target
            self._event = "acquire:unlike"
            return None
        if self.state != TrackState.TRACKING:
            return None
        tracked, score, track_d = self._track_at(answer.frame_index)
        track_unlike = target_unlike = checked = target_d = None
        if self.patches is not None and tracked is not None:
            checked = self.read_frame(answer.frame_index)
            track_unlike = self.patches.unlike(track_d)
            if checked is not None and answer.target is not None:
                target_d = self.patches.distance(checked, answer.target, self.extent(answer.target))
                target_unlike = self.patches.unlike(target_d)
        crossed = self._crossed(answer, tracked, track_d, target_d, track_unlike, checked)
        if crossed is not None:
            logger.info("frame %d: the target is beside the track (%s): re-initialising", index, crossed)
            result = self._init_compensated(answer.frame_index, crossed, index, frame, "verify")
            self._event = "verify:crossed"
            return result
        evidence = Evidence(answer.track_distance, answer.target_distance, track_unlike, target_unlike,
                            now=self.clock() if self.patches else None,
                            colour_varies=self.patches is not None and self.patches.colour_varies(),
                            leaving=self._leaving(), crowded=bool(answer.others))
        verdict = self.verification.judge(answer.target, answer.confidence, tracked, score, evidence)
        if (verdict.event == "verify:agree" and checked is not None and track_unlike is not True
                and answer.target is not None and answer.target.iou(tracked) >= 0.4
                and self.extent(tracked) is None):
            # The detector confirms this view of the target; a box the template finds unlike is never
            # learnt (a detection overlapping a track on background must not teach the background), nor
            # is a part of the target cut by the frame's edge.
            self.patches.learn(checked, tracked, track_d)
        if verdict.event == "verify:agree":
            self.confirmed_ts, self.placed = answer.capture_ts, answer.target
            self.fit = self.verification.refit(answer.target, answer.confidence, tracked)
        self.verification.schedule(self.clock(), soon=self.verification.misses > 0)
        self._event = verdict.event
        if verdict.action == LOSE:
            logger.info("frame %d: the detector confirms the target's absence (%s): lost", index,
                        verdict.event)
            if verdict.event == "verify:unconfirmed" and self.placed is not None:
                # The track was never on the target: the target was last known where it was placed (the
                # selection), with that shape; the track's motion was not the target's.
                self.last_box = self.placed
                self.motion.clear()
            self._hide()
            self._event = verdict.event
            return TrackResult(None, False)
        if verdict.action == REINIT and answer.target is not None:
            logger.info("frame %d: re-initialising on the detector's check (%s)", index, verdict.event)
            result = self._init_compensated(answer.frame_index, answer.target, index, frame, "verify")
            self._event = verdict.event
            return result
        return None

    def _crossed(self, answer: DetectionAnswer, tracked: Box | None, track_d: tuple | None,
                 target_d: tuple | None, track_unlike: bool | None, frame: np.ndarray | None) -> Box | None:
        """Someone a check found beside a track the template finds unlike the target, whom the template
        finds far nearer the target (grey distance at most `CROSS_RATIO` of the track's, `track_d`, and
        of the check's own detection's, `target_d`): the target, the track having left with someone who
        walked past them (a customer standing while people pass). None when there is no such one."""
        if (track_unlike is not True or frame is None or tracked is None or not answer.others
                or track_d is None or track_d[0] is None):
            return None
        nearest = track_d[0]
        if target_d is not None and target_d[0] is not None:
            nearest = min(nearest, target_d[0])
        best: tuple[float, Box] | None = None
        for other in answer.others:
            if other.iou(tracked) >= CROSS_MAX_IOU:
                continue  # not apart from the track yet: still crossing
            d = self.patches.distance(frame, other, self.extent(other))
            if d is None or d[0] is None or d[0] > min(CROSS_RATIO * nearest, CROSS_MAX_GREY):
                continue
            if self.patches.unlike(d, FAR_MARGIN) is True:
                continue  # far off the template (twice the usual excess): someone else after all
            if best is None or d[0] < best[0]:
                best = (d[0], other)
        return None if best is None else best[1]

    def _unlike_on(self, index: int, box: Box, margin: float = 1.0,
                   frame: np.ndarray | None = None) -> bool | None:
        """The template's word on `box` on frame `index` (`frame` if already read): True unlike the
        target, False like it, None without evidence (no template, the frame gone)."""
        if self.patches is None:
            return None
        frame = self.read_frame(index) if frame is None else frame
        if frame is None:
            return None
        return self.patches.unlike(self.patches.distance(frame, box, self.extent(box)), margin)

    def _found_by_look(self) -> None:
        """A target no detector confirmed, found again on the template's word: the template calibrates
        afresh on the next frames (the warm-up after the selection may have seen it going out of view),
        and the track counts as the selection's (its agreeing checks teach the detector its colour)."""
        self.patches.rewarm(self.clock())
        self.trusted = True

    def _as_like_as_selected(self, candidates: list[Box], frame: np.ndarray | None) -> list[Box]:
        """The candidates that the template finds at least as like the target as its own frames after
        the selection (`PatchTemplate.likeness` at most 0), most like first; none without a template."""
        if self.patches is None or frame is None:
            return []
        distances = [(self.patches.distance(frame, c, self.extent(c)), c) for c in candidates]
        scored = [(self.patches.likeness(d), c) for d, c in distances]
        return [c for e, c in sorted(((e, c) for e, c in scored if e is not None and e <= 0.0),
                                     key=lambda t: t[0])]

    def _track_at(self, index: int) -> tuple[Box | None, float | None, float | None]:
        if index in self.history:
            return self.history[index]
        earlier = [i for i in self.history if i <= index]
        return self.history[earlier[-1]] if earlier else (None, None, None)

    def _init_compensated(
        self, k: int, box: Box, index: int, frame: np.ndarray, reason: str, max_lag: int | None = None
    ) -> TrackResult | None:
        """Initialise on frame k with `box` and fast-forward to `index`, or on `index` directly.

        `max_lag` defaults to `reinit.max_catchup_frames`.
        """
        lag = index - k
        max_lag = self.cfg.reinit.max_catchup_frames if max_lag is None else max_lag
        if 0 < lag <= max_lag:
            start = time.perf_counter()
            got = catch_up(self.make_tracker, k, box, index, frame, self.read_frame)
            if got is not None:
                catchup_s = time.perf_counter() - start
                metrics.CATCHUP.observe(catchup_s)
                metrics.CATCHUP_FRAMES.inc(lag)
                self.tracker, result = got
                logger.info("frame %d: re-initialised (%s) on frame %d at %s, caught up %d frames in "
                            "%.0f ms to %s", index, reason, k, box, lag, catchup_s * 1e3, result.box)
                self._now_tracking(reason, result.box)
                self._template_on_init(reason, frame, result.box)
                return self._checked(result, frame.shape[1], frame.shape[0])
        logger.info("frame %d: re-initialised (%s) on the newest frame with the box of frame %d: %s",
                    index, reason, k, box)
        return self._init_on(frame, box, reason)

    def _maybe_request(self) -> None:
        now = self.clock()
        if self.pending is not None:
            if now - self.pending[2] < self.cfg.detector.request_timeout_s:
                return
            logger.warning("detection request %d unanswered after %.1f s; re-sending", self.pending[0],
                           now - self.pending[2])
            self.pending = None
        tracking = self.state == TrackState.TRACKING
        if not (self.verification.due(now) if tracking else not self.paused and self.acquisition.due(now)):
            return
        self._next_id += 1
        # A detector holding nothing of the target (it never confirmed it, or it was restarted) offers
        # whoever is in the gate only where this tracker's template judges the candidates.
        judged = self.patches is not None
        if tracking:
            request = DetectionRequest(self._next_id, VERIFY, self.last_box, target_id=self.target_id,
                                       learn=self.trusted, judged=judged)
        else:
            request = DetectionRequest(
                self._next_id, ACQUIRE, self.last_box, self.acquisition.lost_for(now),
                self.acquisition.full_frame(self.last_box is not None), self.target_id, self.trusted,
                exclude=self._refused, reach_px=self.reach(now), placed=self.placed, judged=judged)
        self.detector.post(request)
        self.pending = (self._next_id, request.purpose, now)

    # --- outputs -------------------------------------------------------------------------------
    def finish(self, index: int, result: TrackResult | None) -> Box | None:
        """After frame `index`: remember its box, ask the detector if due; the published box."""
        box = result.box if result is not None and result.has_hypothesis else None
        if box is not None:
            self.last_box = box
            if self.state == TrackState.TRACKING:
                now = self.clock()
                if self._unlike is not True:  # a box on something else does not move with the target
                    self.motion.append((now, *box.centre()))
                if at_frame_edge(box, *self._frame_size):
                    self._edge_ts = now
                elif self._unlike is not True:
                    self._whole = (box.w, box.h)
                while self.motion and now - self.motion[0][0] > MOTION_WINDOW_S:
                    self.motion.popleft()
        self.history[index] = (box, result.confidence if result is not None else None,
                               self._distance if box is not None else None)
        while len(self.history) > HISTORY_FRAMES:
            self.history.popitem(last=False)
        self._maybe_request()
        return box if box is None or self.fit is None else self.fit.apply(box)

    def extent(self, box: Box) -> Box | None:
        """The target's whole box where `box` is the part of it left inside the frame: `box` touches the
        frame's edge on one side of an axis and is shorter along it than the target's last published box
        clear of the edges, so it is extended out of the frame to that length; None where neither holds."""
        if self._whole is None:
            return None
        width, height = self._frame_size
        (x1, y1, x2, y2), (whole_w, whole_h), m = box.corners(), self._whole, EDGE_MARGIN_PX
        ex1, ex2 = _extended(x1, x2, whole_w, x1 <= m, x2 >= width - m)
        ey1, ey2 = _extended(y1, y2, whole_h, y1 <= m, y2 >= height - m)
        if (ex1, ey1, ex2, ey2) == (x1, y1, x2, y2):
            return None
        return Box.from_corners(ex1, ey1, ex2, ey2)

    def _leaving(self) -> bool:
        """A published box touched the frame's edge within the last `MOTION_WINDOW_S`: the target is
        leaving (or has left) the frame."""
        return self._edge_ts is not None and self.clock() - self._edge_ts <= MOTION_WINDOW_S

    def velocity(self) -> tuple[float, float]:
        """The target's velocity (px/s): its published box's net motion over the last `MOTION_WINDOW_S`
        of tracking, boxes the template found unlike the target left out (a tracker drifting on the
        background after the target vanished is not the target's motion); (0, 0) until it has a tenth
        of a second of motion."""
        if len(self.motion) < 2 or self.motion[-1][0] - self.motion[0][0] < 0.1:
            return 0.0, 0.0
        (t0, x0, y0), (t1, x1, y1) = self.motion[0], self.motion[-1]
        return (x1 - x0) / (t1 - t0), (y1 - y0) / (t1 - t0)

    def reach(self, now: float) -> float:
        """How far (px) the target may have gone since it was last placed, at its speed."""
        if self.confirmed_ts is None:
            return 0.0
        return float(np.hypot(*self.velocity())) * max(0.0, now - self.confirmed_ts)

    def _set_state(self, state: TrackState, event: str = "") -> None:
        if event:
            self._event = event
        if state != self.state:
            logger.info("state %s -> %s at frame %d", self.state, state, self.last_index)
        if state != TrackState.TRACKING:
            self.fit = None  # a track that failed, or a target gone, is sized by its tracker again
        self.state = state
        if self.on_state is not None:
            self.on_state(state)
