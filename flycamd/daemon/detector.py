"""Detector process: answers detection requests from the tracker on the newest frame in the ring.

Requests and answers travel through two lock-free mailboxes in the ring's header (see `DetectionRequest`
and `DetectionAnswer`); the detector picks the target with `select_target` (gated by the box the
tracker sent, else the most confident detection of the target classes).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from flycamd.core import Box, Detection
from flycamd.daemon import metrics
from flycamd.daemon.policy import bhattacharyya, hs_histogram
from flycamd.daemon.process import ChildContext
from flycamd.daemon.ring import FrameRing, Mailbox, RingSpec
from flycamd.daemon.settings import DaemonConfig, DetectorSettings

logger = logging.getLogger(__name__)

REQUEST_MAILBOX = 0
ANSWER_MAILBOX = 1
ACQUIRE, VERIFY = 0, 1
MAX_OTHERS = 2  # an acquisition answer carries the best candidate and up to this many after it
PERSON = 0  # COCO class ids
RIDES = (1, 3)  # bicycle, motorcycle: a rider is boxed as either, or as a person, from frame to frame
PURPOSES = {ACQUIRE: "acquire", VERIFY: "verify"}


def _cells(box: Box | None) -> tuple[float, ...]:
    """A box as four mailbox cells (zeros: none)."""
    return (0.0,) * 4 if box is None else (box.x, box.y, box.w, box.h)


def _box_at(values: np.ndarray, k: int) -> Box | None:
    """The box in cells k..k+3, if any (boxes have an area)."""
    x, y, w, h = (float(v) for v in values[k:k + 4])
    return Box(x, y, w, h) if w > 0 and h > 0 else None


@dataclass(frozen=True)
class DetectionRequest:
    """Tracker -> detector: find the target (acquire) or check the tracked box (verify).

    `lost_s`: seconds since the target was lost (widens the acquisition gate); `full_frame`: run on the
    whole frame rather than on a crop around `box` (with no box: a crop at the frame's centre);
    `reach_px`: how far the target may have moved since it was last placed, at the speed it was moving
    (widens the acquisition gate by that; not the crop). `placed`: where it was last placed (the
    initial box or the last agreeing check's detection): the acquisition gate has a second centre there,
    since the boxes the tracker published after it are unconfirmed (a tracker that drifted off the
    target before the absence was confirmed). `judged`: the tracker judges acquisition candidates with
    its own template of the target, so a detector process that holds nothing of a selected target (it
    never confirmed it, or it was restarted after the one that did died) may offer whoever is in the
    gate.
    """

    request_id: int
    purpose: int
    box: Box | None  # last known / currently tracked box, for gating
    lost_s: float = 0.0
    full_frame: bool = False
    target_id: int = 0  # changes with each ground-station selection: a new target to learn
    learn: bool = True  # the track descends from the selection: an agreeing check may teach the template
    exclude: Box | None = None  # acquire: someone the tracker refused (not the target): rank them last
    reach_px: float = 0.0
    placed: Box | None = None  # acquire: where the target was last placed (the gate's second centre)
    judged: bool = False  # the tracker judges acquisition candidates with its template

    def post(self, mailbox: Mailbox) -> None:
        """Write into the request mailbox."""
        mailbox.post(
            [self.request_id, self.purpose, *_cells(self.box), self.lost_s, 1.0 if self.full_frame else 0.0,
             self.target_id, 1.0 if self.learn else 0.0, *_cells(self.exclude), self.reach_px,
             *_cells(self.placed), 1.0 if self.judged else 0.0]
        )

    @classmethod
    def take(cls, mailbox: Mailbox) -> DetectionRequest | None:
        """Read the current request, if any."""
        got = mailbox.peek()
        if got is None or got[0] == 0:
            return None
        v = got[1]
        return cls(int(v[0]), int(v[1]), _box_at(v, 2), float(v[6]), bool(v[7]), int(v[8]), bool(v[9]),
                   _box_at(v, 10), float(v[14]), _box_at(v, 15), bool(v[19]))


@dataclass(frozen=True)
class DetectionAnswer:
    """Detector -> tracker: the target found on frame `frame_index` (or None), and how long it took.

    `track_distance`: appearance distance of the request's box on that frame to the target's template
    (-1 while nothing is learnt): high when the track sits on background rather than on the target.
    `others`: an acquisition's next candidates after `target` (at most `MAX_OTHERS`), in the order
    the tracker should judge them; a check's other detections near the track or the target
    (`neighbours`).
    """

    request_id: int
    purpose: int
    frame_index: int
    capture_ts: float
    n_detections: int
    target: Box | None
    confidence: float
    inference_s: float
    track_distance: float = -1.0
    target_distance: float = -1.0  # the same for the target box
    others: tuple[Box, ...] = ()  # acquire: the next candidates after `target`; verify: neighbours

    def post(self, mailbox: Mailbox) -> None:
        """Write into the answer mailbox."""
        t = self.target
        mailbox.post(
            [
                self.request_id,
                self.purpose,
                self.frame_index,
                self.capture_ts,
                self.n_detections,
                1.0 if t else 0.0,
                *_cells(t),
                self.confidence,
                self.inference_s,
                self.track_distance,
                self.target_distance,
                *(cell for box in self.others[:MAX_OTHERS] for cell in _cells(box)),
            ]
        )

    @classmethod
    def take(cls, mailbox: Mailbox) -> DetectionAnswer | None:
        """Read the current answer, if any."""
        got = mailbox.peek()
        if got is None or got[0] == 0:
            return None
        v = got[1]
        target = _box_at(v, 6) if v[5] else None
        others = tuple(b for b in (_box_at(v, k) for k in range(14, 14 + 4 * MAX_OTHERS, 4)) if b is not None)
        return cls(
            int(v[0]), int(v[1]), int(v[2]), float(v[3]), int(v[4]), target, float(v[10]), float(v[11]),
            float(v[12]), float(v[13]), others,
        )


def make_detector(settings: DetectorSettings):  # noqa: ANN201 - a flycamd.detectors Detector
    """Build the configured detector (raises FlycamError for a missing or corrupt model)."""
    from flycamd.detectors import create_detector

    return create_detector(
        settings.name,
        conf_threshold=settings.conf_threshold,
        nms_iou=settings.nms_iou,
        classes=tuple(settings.classes),
        input_size=settings.input_size,
        threads=settings.threads,
    )


class AppearanceModel:
    """A multi-view colour template of the target, learnt while it is tracked well.

    The drone sees the athlete from every side, so one histogram is not enough: the model keeps up to
    `max_views` hue/saturation histograms, adding a view when a verified box looks unlike every kept
    one (Bhattacharyya distance > `NEW_VIEW_DISTANCE`) and blending it into the nearest otherwise. A
    candidate's distance is its distance to the nearest view (0 = same, 1 = disjoint); re-acquisition
    takes only candidates within `max_distance`.
    """

    NEW_VIEW_DISTANCE = 0.2

    def __init__(self, max_distance: float, max_views: int = 8) -> None:
        self.max_distance = max_distance
        self.max_views = max_views
        self.views: list[np.ndarray] = []
        self.aspects: list[float] = []  # w / h of the recent boxes learnt (none cut by the frame's edge)

    @property
    def shape(self) -> Box | None:
        """The target's shape as the detector sees it: the median aspect of the recent boxes learnt
        (one odd box, a partial view, does not change it); None until something is learnt."""
        if not self.aspects:
            return None
        return Box(0.0, 0.0, float(np.median(self.aspects)), 1.0)

    @property
    def hist(self) -> np.ndarray | None:
        """The first view (None until something is learnt)."""
        return self.views[0] if self.views else None

    @staticmethod
    def histogram(frame: np.ndarray, box: Box) -> np.ndarray | None:
        """Normalised H-S histogram of the box's pixels, or None if the box is outside the frame."""
        import cv2

        clipped = box.clipped(frame.shape[1], frame.shape[0])
        if clipped is None or clipped.w < 4 or clipped.h < 4:
            return None
        x, y, w, h = clipped.to_cv()
        return hs_histogram(cv2.cvtColor(frame[y : y + h, x : x + w], cv2.COLOR_BGR2HSV))

    def learn(self, frame: np.ndarray, box: Box) -> None:
        """Add the box's histogram as a new view, or blend it into the nearest view."""
        hist = self.histogram(frame, box)
        if hist is None:
            return
        if not at_frame_edge(box, frame.shape[1], frame.shape[0]) and box.h > 0:
            # a box cut by the frame's edge shows part of the target, not its shape
            self.aspects = [*self.aspects[-(MAX_ASPECTS - 1):], box.w / box.h]
        if not self.views:
            self.views.append(hist)
            return
        dists = [bhattacharyya(v, hist) for v in self.views]
        nearest = int(np.argmin(dists))
        if dists[nearest] > self.NEW_VIEW_DISTANCE and len(self.views) < self.max_views:
            self.views.append(hist)
        else:
            self.views[nearest] = 0.7 * self.views[nearest] + 0.3 * hist

    def distance(self, frame: np.ndarray, box: Box) -> float:
        """Distance of a candidate box to the nearest view (0 when nothing is learnt yet)."""
        hist = self.histogram(frame, box)
        if not self.views or hist is None:
            return 0.0
        return min(bhattacharyya(v, hist) for v in self.views)


EDGE_MARGIN_PX = 4  # a box this close to the frame's edge may be cut by it
MAX_ASPECTS = 9  # boxes whose median aspect is the target's shape
EXCLUDE_IOU = 0.3  # a detection overlapping the refused box this much is the one refused
MAX_ASPECT_CHANGE = 1.8  # a detection of another shape than the target (a whole person for a face) is not it


def at_frame_edge(box: Box, width: int, height: int) -> bool:
    """The box reaches within `EDGE_MARGIN_PX` of the frame's edge (it may be cut by it)."""
    x1, y1, x2, y2 = box.corners()
    m = EDGE_MARGIN_PX
    return x1 <= m or y1 <= m or x2 >= width - m or y2 >= height - m


def similar_shape(box: Box, ref: Box, max_change: float = MAX_ASPECT_CHANGE) -> bool:
    """True iff the aspect ratios (w / h) of the two boxes differ by at most the factor `max_change`."""
    if box.h <= 0 or ref.h <= 0 or box.w <= 0 or ref.w <= 0:
        return False
    ratio = (box.w / box.h) / (ref.w / ref.h)
    return 1.0 / max_change <= ratio <= max_change


def widened_jump(lost_s: float, growth_per_s: float) -> float:
    """Centre-jump gate in last-box diagonals after `lost_s` seconds of loss: 2, growing linearly."""
    from flycamd.detectors.selection import DEFAULT_MAX_CENTRE_JUMP_BOXES

    return DEFAULT_MAX_CENTRE_JUMP_BOXES * (1.0 + growth_per_s * max(0.0, lost_s))


def in_widened_gate(detection, centre: Box, request: DetectionRequest, growth_per_s: float,  # noqa: ANN001
                    size: tuple[int, int]) -> bool:
    """The acquisition gate around `centre`: `widened_jump` of its diagonals plus the request's reach."""
    from flycamd.detectors import within_gate

    diagonal = max(math.hypot(centre.w, centre.h), 1e-9)
    jump = widened_jump(request.lost_s, growth_per_s) + request.reach_px / diagonal  # in diagonals
    return within_gate(detection, centre, frame_size=size, max_centre_jump=0.0,
                       max_centre_jump_boxes=jump, max_scale_change=3.0)


def pick_target(
    detections: list,
    request: DetectionRequest,
    frame: np.ndarray,
    classes: tuple[int, ...],
    appearance: AppearanceModel,
    gate_growth_per_s: float = 0.0,
):  # noqa: ANN201 - Detection | None
    """The target among `detections` for `request`.

    Verify: the detection within the gate around the tracked box that best continues it (the tracker
    judges agreement); one that agrees (IoU >= 0.4) teaches the appearance model if the request says
    the track descends from the selection. Acquire: among the detections whose appearance matches the
    target, the best continuation within a gate around the last box (or where the target was last
    placed) that widens with the time since the loss; while nothing is learnt, else the most confident
    anywhere (`rank_candidates` gives them all, best first). A detection the tracker refused
    (`exclude`) comes after everyone else, not never: the tracker judges it afresh (the target's look
    changes, coming out from cover).
    """
    from flycamd.detectors import match_score, within_gate

    if request.purpose == VERIFY:
        size = (frame.shape[1], frame.shape[0])
        candidates = [d for d in detections if d.class_id in classes]
        if request.box is None:
            return None
        # The shape of the track or the target's learnt shape: the tracked box may have drifted out of
        # shape (onto a wave), and the target may change its own (a rider falling).
        shapes = [request.box] + ([appearance.shape] if appearance.shape is not None else [])
        gated = [d for d in candidates if within_gate(d, request.box, frame_size=size)
                 and any(similar_shape(d.box, shape) for shape in shapes)]
        if not gated:
            return None
        best = max(gated, key=lambda d: (match_score(d, request.box), d.confidence))
        if best.box.iou(request.box) >= 0.4 and request.learn:
            appearance.learn(frame, best.box)
        return best
    ranked = rank_candidates(detections, request, frame, classes, appearance, gate_growth_per_s)
    return ranked[0] if ranked else None


def target_classes(learnt: int, configured: tuple[int, ...]) -> tuple[int, ...]:
    """The classes a target learnt as `learnt` is looked for as, among the `configured` ones: a rider
    learnt as a bicycle or motorcycle also as the other ride and as a person (the detector calls the
    same rider each of them in turn); any other class alone (a person is never taken for a bike)."""
    group = (learnt, *[c for c in RIDES if c != learnt], PERSON) if learnt in RIDES else (learnt,)
    return tuple(c for c in group if c in configured) or (learnt,)


def first_class_found(detections: list, classes: tuple[int, ...]) -> tuple[int, ...]:
    """Acquisition without a selection: the first of `classes` (in the configured order) that any of
    `detections` is, alone (a person before a bicycle before a car); the first class when none is."""
    found = {d.class_id for d in detections}
    return next(((c,) for c in classes if c in found), classes[:1])


def neighbours(detections: list, target: Detection, box: Box, classes: tuple[int, ...]) -> list[Detection]:
    """Verify: the other detections of the target's classes that overlap the track's `box` or the
    `target` (someone crossing, a group), most confident first, at most `MAX_OTHERS`."""
    near = [d for d in detections if d is not target and d.class_id in classes
            and (d.box.iou(box) > 0.0 or d.box.iou(target.box) > 0.0)]
    return sorted(near, key=lambda d: -d.confidence)[:MAX_OTHERS]


def rank_candidates(
    detections: list,
    request: DetectionRequest,
    frame: np.ndarray,
    classes: tuple[int, ...],
    appearance: AppearanceModel,
    gate_growth_per_s: float = 0.0,
    gate_only: bool = False,
) -> list:
    """Acquire: the detections that may be the target, best first (`pick_target`), the one the tracker
    refused (`exclude`) after everyone else. A target with learnt views, or `gate_only` (a selected target
    this process holds nothing of, judged by the tracker's template), is looked for only inside the
    gate."""
    candidates = [d for d in detections if d.class_id in classes]
    if request.exclude is None:
        return _ranked(candidates, request, frame, appearance, gate_growth_per_s, gate_only)
    others, refused = [], []
    for d in candidates:
        (refused if d.box.iou(request.exclude) >= EXCLUDE_IOU else others).append(d)
    return (_ranked(others, request, frame, appearance, gate_growth_per_s, gate_only)
            + _ranked(refused, request, frame, appearance, gate_growth_per_s, gate_only))


def _ranked(candidates: list, request: DetectionRequest, frame: np.ndarray, appearance: AppearanceModel,
            gate_growth_per_s: float, gate_only: bool = False) -> list:
    from flycamd.detectors import match_score

    size = (frame.shape[1], frame.shape[0])
    scored = [(appearance.distance(frame, d.box), d) for d in candidates]
    matching = [(dist, d) for dist, d in scored if dist <= appearance.max_distance]
    if request.box is None:
        logger.debug("acquire: appearance distances %s (%d views)", [round(x, 2) for x, _ in scored],
                     len(appearance.views))
    else:
        shape = appearance.shape or request.box  # the last box may have drifted out of shape
        centres = [request.box] + ([request.placed] if request.placed is not None else [])

        def gate(d: Detection) -> bool:
            return any(in_widened_gate(d, centre, request, gate_growth_per_s, size) for centre in centres)

        if logger.isEnabledFor(logging.DEBUG):  # per candidate: box, colour distance, shape ok, in the gate
            seen = [([round(v) for v in _cells(d.box)], round(dist, 2), similar_shape(d.box, shape), gate(d))
                    for dist, d in scored]
            logger.debug("acquire around %s (lost %.1f s, reach %.0f px, %d views): %s",
                         [round(v) for v in _cells(request.box)], request.lost_s, request.reach_px,
                         len(appearance.views), seen)
        matching = [(dist, d) for dist, d in matching if similar_shape(d.box, shape)]
        gated = [(dist, d) for dist, d in matching if gate(d)]
        if gated:
            gated.sort(key=lambda t: (match_score(t[1], request.box) - t[0], t[1].confidence), reverse=True)
            return [d for _, d in gated]
        if appearance.views or gate_only:  # looked for only inside the gate, which widens
            return []
    if not appearance.views:
        return [d for _, d in sorted(matching, key=lambda t: t[1].confidence, reverse=True)]
    return [d for _, d in sorted(matching, key=lambda t: (t[0], -t[1].confidence))]


def crop_around(box: Box, width: int, height: int, side: float) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of a square of `side` px centred on `box`, shifted inside the frame."""
    side_w, side_h = int(min(width, side)), int(min(height, side))
    cx, cy = box.centre()
    x0 = int(round(min(max(0.0, cx - side_w / 2), width - side_w)))
    y0 = int(round(min(max(0.0, cy - side_h / 2), height - side_h)))
    return x0, y0, x0 + side_w, y0 + side_h


class DetectorService:
    """What the detector process does for one request: detect (on a crop or the whole frame), pick.

    A request with a box and without `full_frame` is answered from a crop centred on the box, of side
    max(network input, `crop_scale` x the box's longer side, widened with the time since loss), so the
    network sees small people at (near) native resolution; the detections are mapped back to the frame.

    A selected target that this process holds nothing of (it never confirmed it, or its predecessor did
    and died) is looked for only inside the gate, and only when the tracker judges the candidates with
    its template (`DetectionRequest.judged`); without that, re-acquiring it is left to the tracker's
    own recovery: nothing would tell it from whoever else is in the gate. The target's class is
    learnt from the first check that agrees with the track (the ground station may select a car as
    well as a person; a rider learnt as a bicycle or motorcycle is looked for as either and as a
    person, `target_classes`); until then a search without a box looks for the first of `detector.classes`
    on the whole frame and, in the crop at the frame's centre, for the first of them found there
    (`first_class_found`); anything else for any of them.
    """

    def __init__(self, detector: object, cfg: DaemonConfig) -> None:
        self.detector = detector
        self.classes = tuple(cfg.detector.classes)
        self.reinit = cfg.reinit
        self.appearance = AppearanceModel(cfg.reinit.appearance_max_distance)
        self.target_id = 0
        self.target_class: int | None = None
        self.crop_px = float(cfg.detector.input_size or getattr(detector, "input_size", 416) or 416)

    def detect(self, frame: np.ndarray, request: DetectionRequest) -> list:
        """Detections for the request, in the frame's pixels."""
        if request.full_frame or self.reinit.crop_scale <= 0:
            return self.detector.detect(frame)
        height, width = frame.shape[:2]
        if request.box is None:  # nobody tracked yet: the frame's centre at native resolution
            x0, y0, x1, y1 = crop_around(Box(width / 2, height / 2, 0, 0), width, height, self.crop_px)
        else:
            grow = 1.0 + self.reinit.gate_growth_per_s * request.lost_s
            side = max(self.crop_px, self.reinit.crop_scale * grow * max(request.box.w, request.box.h))
            x0, y0, x1, y1 = crop_around(request.box, width, height, side)
        found = self.detector.detect(np.ascontiguousarray(frame[y0:y1, x0:x1]))
        return [Detection(Box(d.box.x + x0, d.box.y + y0, d.box.w, d.box.h), d.class_id, d.confidence,
                          d.class_name) for d in found]

    def answer(self, request: DetectionRequest, index: int, frame: np.ndarray, capture_ts: float,
               timer: object = time.perf_counter) -> DetectionAnswer:
        """Run the detector for `request` on frame `index` and pick the target."""
        if request.target_id != self.target_id:  # a new selection: forget the old target
            self.target_id, self.target_class = request.target_id, None
            self.appearance = AppearanceModel(self.reinit.appearance_max_distance)
        start = timer()
        detections = self.detect(frame, request)
        inference_s = timer() - start
        if self.target_class is not None:
            classes: tuple[int, ...] = target_classes(self.target_class, self.classes)
        elif request.purpose == ACQUIRE and request.box is None:
            # The whole frame: a person. The frame's centre, where the camera is pointed at its customer:
            # a person there, else the next class found (a rider in the air is often boxed as their bike).
            classes = self.classes[:1] if request.full_frame else first_class_found(detections, self.classes)
        else:
            classes = self.classes
        others: list = []
        unknown = bool(request.target_id) and not self.appearance.views
        if request.purpose == ACQUIRE and unknown and not request.judged:
            # A selected target that this process holds nothing of (a face, a tiny rider, one hidden
            # just after its selection, one its dead predecessor confirmed): any detection could be
            # someone else, and the tracker has no template to judge them.
            target = None
        elif request.purpose == ACQUIRE:
            ranked = rank_candidates(detections, request, frame, classes, self.appearance,
                                     self.reinit.gate_growth_per_s, unknown)
            target, others = (ranked[0], ranked[1:1 + MAX_OTHERS]) if ranked else (None, [])
        else:
            target = pick_target(detections, request, frame, classes, self.appearance,
                                 self.reinit.gate_growth_per_s)
            if target is not None and request.box is not None:
                others = neighbours(detections, target, request.box, classes)
        if (target is not None and request.purpose == VERIFY and self.target_class is None
                and request.box is not None and target.box.iou(request.box) >= 0.4):
            self.target_class = target.class_id
        track_distance = target_distance = -1.0
        if request.purpose == VERIFY and request.box is not None and self.appearance.views:
            track_distance = self.appearance.distance(frame, request.box)
            if target is not None:
                target_distance = self.appearance.distance(frame, target.box)
        return DetectionAnswer(request.request_id, request.purpose, index, capture_ts, len(detections),
                               target.box if target else None, target.confidence if target else 0.0,
                               inference_s, track_distance, target_distance,
                               tuple(d.box for d in others))


def detector_main(ctx: ChildContext, cfg: DaemonConfig, ring_spec: RingSpec) -> int:
    """Serve detection requests until the pipeline stops."""
    service = DetectorService(make_detector(cfg.detector), cfg)
    ring = FrameRing.attach(ring_spec)
    requests, answers = ring.mailbox(REQUEST_MAILBOX), ring.mailbox(ANSWER_MAILBOX)
    bell = ring.doorbell("requests")
    if not bell.listen():
        logger.warning("requests doorbell busy; polling instead")
    last = DetectionAnswer.take(answers)
    answered = last.request_id if last else 0
    logger.info("detector %s ready", cfg.detector.name)
    try:
        while not ctx.should_stop():
            ctx.beat()
            request = DetectionRequest.take(requests)
            if request is None or request.request_id == answered:
                bell.wait(0.1)
                continue
            got = ring.read_latest()
            if got is None:
                time.sleep(0.005)
                continue
            index, frame, capture_ts = got
            answer = service.answer(request, index, frame, capture_ts)
            answer.post(answers)
            answered = request.request_id
            metrics.DETECTOR_INFERENCE.observe(answer.inference_s)
            metrics.DETECTOR_RUNS.labels(purpose=PURPOSES.get(request.purpose, "acquire")).inc()
            metrics.DETECTIONS.inc(answer.n_detections)
            logger.debug("frame %d: %d detections, target %s (%.0f ms)", index, answer.n_detections,
                         answer.target, answer.inference_s * 1e3)
    finally:
        bell.close()
        ring.close()
    return 0
