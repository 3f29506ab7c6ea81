"""The tracker loop's policy, in small pieces that a test can drive alone (see docs/daemon.md).

- `TrackCheck`: is one tracker update a failure (its flag, its score, its box)?
- `LossPolicy`: when do failed updates turn into a lost target (the tracker keeps updating meanwhile)?
- `Acquisition`: when to ask the detector for the target, and on which part of the frame.
- `Verification`: when to ask the detector to check a track, and what its answer means: a detector
  miss never ends a confident track; only a confident detection that disagrees re-initialises (or one
  inside a box that has swollen around it); a sustained, detector-confirmed absence (several misses
  while the tracker is not confident) loses it, and so do several detections of someone else beside a
  track the detector never confirmed.
- `PatchTemplate`: does the tracked box still look like the target (grey-level views, self-calibrated)?
- `CatchUp`: initialise on the (old) frame a detection answers for and fast-forward to the newest.

Each piece is plain data + a decision; the loop (`flycamd.daemon.trackrun.TrackRun`) wires them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flycamd.core import Box, TrackResult
from flycamd.daemon.settings import ReinitSettings

logger = logging.getLogger(__name__)

KEEP, REINIT, LOSE = "keep", "reinit", "lose"
INSIDE = 0.8  # a detection with this fraction of its area inside the track's box lies inside it
# A detection sizes the published box only this near its centre (in box widths / heights): a person's
# lower body hidden (a bush, a wave) moves the middle of what is seen up, not sideways.
MAX_FIT_SIDEWAYS, MAX_FIT_OFFSET = 0.1, 0.25
# A misshapen track is not re-initialised on a detection around it more than this many times as wide:
# that may hold the target and whoever is beside them (two walkers merged into one box). Taller is the
# target's own shape coming back (a rider standing up after a crouch).
MISSHAPEN_MAX_WIDENING = 1.5
# The grey patch of the part of a target inside the frame, and where that part lies in a view's grid
# (columns c0..c1, rows r0..r1).
PartPatch = tuple[np.ndarray, tuple[int, int, int, int]]


@dataclass(frozen=True)
class TrackCheck:
    """One update is a failure when the tracker says so, its score is low, or its box is degenerate."""

    score_threshold: float | None
    min_box_px: float

    def cause(self, result: TrackResult, width: int, height: int) -> str | None:
        """Why `result` is a failure ('tracker', 'score', 'size', 'outside'), or None if it is good."""
        if not result.ok or result.box is None:
            return "tracker"
        thr = self.score_threshold
        if thr is not None and result.confidence is not None and result.confidence < thr:
            return "score"
        if result.box.w < self.min_box_px or result.box.h < self.min_box_px:
            return "size"
        if result.box.clipped(width, height) is None:
            return "outside"
        return None


class LossPolicy:
    """Consecutive failed updates: the first makes the state `lost`, `failure_frames` drop the tracker."""

    def __init__(self, failure_frames: int) -> None:
        self.failure_frames = failure_frames
        self.failed = 0

    def reset(self) -> None:
        """A fresh or recovered track."""
        self.failed = 0

    def on_failure(self) -> bool:
        """Count one failed update; True when the tracker should be dropped."""
        self.failed += 1
        return self.failed >= self.failure_frames


class Acquisition:
    """Detection requests while no target is tracked: paced, around the last box, whole frame sometimes.

    Every `full_frame_every`-th request asks for the whole frame; the others ask for a crop around the
    last box, which the detector sees at native resolution (small people in drone footage vanish in a
    downscaled whole frame). Without a last box (nobody tracked yet) the requests alternate between a
    crop at the frame's centre, where the camera is pointed at its customer, and the whole frame.
    """

    def __init__(self, search_interval_s: float, full_frame_every: int) -> None:
        self.search_interval_s = search_interval_s
        self.full_frame_every = max(1, full_frame_every)
        self.next_ts = 0.0
        self.count = 0
        self.lost_since: float | None = None

    def reset(self, now: float | None = None) -> None:
        """A new search starts (the target was lost at `now`, or never tracked)."""
        self.next_ts, self.count, self.lost_since = 0.0, 0, now

    def due(self, now: float) -> bool:
        """True when the next acquisition request may go out."""
        return now >= self.next_ts

    def nothing_found(self, now: float) -> None:
        """The last answer had no target: wait a little before the next request."""
        self.next_ts = now + self.search_interval_s

    def full_frame(self, have_box: bool) -> bool:
        """Whether the next request covers the whole frame (counts the request)."""
        self.count += 1
        if not have_box:
            return self.count % 2 == 0
        return self.count % self.full_frame_every == 0

    def lost_for(self, now: float) -> float:
        """Seconds since the target was lost (0 when never tracked)."""
        return 0.0 if self.lost_since is None else max(0.0, now - self.lost_since)


@dataclass
class Verdict:
    """What a verification answer means for the track."""

    action: str  # KEEP, REINIT, LOSE
    event: str = ""  # e.g. 'verify:agree', 'verify:miss', 'verify:disagree', 'verify:lookalike'


@dataclass(frozen=True)
class Evidence:
    """What else is known when a check answers, beside the detection and the tracked box.

    `track_distance` / `target_distance`: the tracked box's / the detection's colour distance to the
    detector's template of the target (-1: unknown, e.g. nothing learnt yet). `track_unlike` /
    `target_unlike`: the tracker's own grey-level template check (`PatchTemplate`) of those boxes on the
    checked frame (None: no evidence). `now`: the check's time (None: checks are not timed). `colour_varies`:
    the tracker's calibration shows that the target's colour varies too much for any threshold (a rider in
    a jump). `leaving`: a published box touched the frame's edge in the last second. `crowded`: the
    check found someone else overlapping the track or the detection (a crossing, a group).
    """

    track_distance: float = -1.0
    target_distance: float = -1.0
    track_unlike: bool | None = None
    target_unlike: bool | None = None
    now: float | None = None
    colour_varies: bool = False
    leaving: bool = False
    crowded: bool = False


NO_EVIDENCE = Evidence()


def aspect_factor(a: Box, b: Box) -> float:
    """How many times one box's width / height exceeds the other's (1: the same shape)."""
    ra, rb = a.w / a.h, b.w / b.h
    return max(ra / rb, rb / ra)


def _inside(target: Box, tracked: Box) -> bool:
    """`target` lies inside `tracked` (`INSIDE` of its area)."""
    return target.intersection(tracked) >= INSIDE * target.area


@dataclass(frozen=True)
class Fit:
    """The published box relative to the tracker's: centre offset (in the tracker box's width and
    height) and size ratios."""

    dx: float
    dy: float
    sw: float
    sh: float

    def apply(self, box: Box) -> Box:
        """The published box for the tracker's `box`."""
        cx, cy = box.centre()
        return Box.from_centre(cx + self.dx * box.w, cy + self.dy * box.h, box.w * self.sw, box.h * self.sh)


class Verification:
    """Periodic detector checks of a track and their meaning (module doc).

    `confident`: the tracker's own confidence in its box (its score >= `reinit.confident_score`; a
    tracker without a score, or whose score carries no information (confident_score 1), is never
    confident by itself). A confident track survives any number of detector misses. Misses count
    towards absence only once the detector has confirmed this target (`seen`): a target too small for
    the detector is missed all the time, and that says nothing about whether it is there. A detection
    that does not overlap the track is a look-alike and never re-initialises it: a track that has left
    its target is caught by the misses around it instead. Except before the detector has confirmed the
    target: then `absence_checks` confident detections of someone else near the track (spanning
    `absence_span_s`), while the template does not vouch for the track, mean that the detector sees
    people of this size here but not on the track, which is not on a person (a target hidden just
    after its selection, before its look was learnt): lost (`verify:unconfirmed`).
    """

    def __init__(self, settings: ReinitSettings) -> None:
        self.s = settings
        self.due_ts = 0.0
        self.disagreements = 0
        self.misses = 0
        self.first_miss_ts: float | None = None
        self.seen = False  # the detector has confirmed this target at least once: its misses mean something
        self.others = 0  # detections of someone else near a track the detector never confirmed
        self.first_other_ts: float | None = None
        self.counted_ts = 0.0  # when a disagreement last counted: at most one per interval
        # The least area ratio track / detection over this track's agreeing checks: how the detector
        # frames this target against the tracker's box (None: no check yet on a person's selection).
        self.framing: float | None = None
        self.start_area = 0.0  # of the box this track started on

    def new_track(self, on_detection: bool, area: float = 0.0) -> None:
        """A track starts: on a detection's box (the detector's framing, ratio 1) or on a person's, of
        `area` px^2."""
        self.framing = 1.0 if on_detection else None
        self.start_area = area

    def _swollen(self, target: Box, target_conf: float, tracked: Box) -> bool:
        """`target` lies inside `tracked`, whose area is `swollen_ratio` times the least ratio seen."""
        if self.s.swollen_ratio <= 0 or self.framing is None or target_conf < self.s.disagree_conf:
            return False
        threshold = self.s.swollen_ratio * max(1.0, self.framing) * target.area
        return _inside(target, tracked) and tracked.area >= threshold

    def refit(self, target: Box, target_conf: float, tracked: Box) -> Fit | None:
        """After an agreeing check: how the published box sits on the tracker's, when the detection lies
        inside a track box of `refit_ratio` times its area (and the least ratio seen), and no smaller
        than the box the track started on; None: as it is.

        The tracker's box has grown around its target (a person partly hidden, clutter beside them)
        less than a re-initialisation needs (`swollen_ratio`)."""
        if self.s.refit_ratio <= 0 or self.framing is None or target_conf < self.s.disagree_conf:
            return None
        scale = max(1.0, self.framing)
        least = max(self.s.refit_ratio * scale * target.area, self.start_area)
        if not _inside(target, tracked) or tracked.area < least:
            return None  # not larger than the detection, or shrunk since the start: not grown around it
        (tx, ty), (cx, cy), k = tracked.centre(), target.centre(), math.sqrt(scale)
        dx, dy = (cx - tx) / tracked.w, (cy - ty) / tracked.h
        if abs(dx) > MAX_FIT_SIDEWAYS or abs(dy) > MAX_FIT_OFFSET:
            return None  # off the box's middle: someone beside the target (a passer-by), not the target
        return Fit(dx, dy, min(1.0, k * target.w / tracked.w), min(1.0, k * target.h / tracked.h))

    def new_target(self) -> None:
        """A new target was selected: what the detector saw of the old one no longer counts."""
        self.seen = False

    def reset(self, now: float) -> None:
        """A fresh track: counts cleared, first check after one interval."""
        self.disagreements = self.misses = self.others = 0
        self.counted_ts = now
        self.schedule(now)

    def schedule(self, now: float, soon: bool = False) -> None:
        """The next check is one interval from now (`soon`: at once, to confirm a suspected absence)."""
        self.due_ts = now if soon else now + self.s.verify_interval_s

    def due(self, now: float) -> bool:
        """True when a check should be requested."""
        return self.s.verify_interval_s > 0 and now >= self.due_ts

    def confident(self, score: float | None) -> bool:
        """The tracker's own confidence in its current box."""
        return score is not None and score >= self.s.confident_score

    def judge(self, target: Box | None, target_conf: float, tracked: Box | None, score: float | None,
              evidence: Evidence = NO_EVIDENCE) -> Verdict:
        """The meaning of a check that found `target` (or nothing) for a track at `tracked` (`Evidence`).

        A miss on a box that still looks like the target, or on one smaller than `miss_min_px`, is the
        detector's failure, not an absence: a miss counts when either template finds the box unlike,
        the detector's fixed colour threshold only unless the target's colour varies too much for any
        threshold. Checks asked for early (a box unlike the target) confirm an absence quickly, but a
        disagreement counts at most once per `verify_interval_s`, as with regular checks only, and the
        misses that make an absence must span `absence_span_s` unless the target was leaving at the
        frame's edge. Someone else found beside a track that neither template vouches for (the template
        finds them unlike the target too) is a miss of the target, not a look-alike or a disagreement.
        """
        track_distance, target_distance = evidence.track_distance, evidence.target_distance
        track_unlike, target_unlike, now = evidence.track_unlike, evidence.target_unlike, evidence.now
        if tracked is None:
            return Verdict(KEEP, "verify:stale")
        if target is None:
            self.disagreements = 0
            return self._miss(tracked, score, evidence, "verify:miss")
        iou = target.iou(tracked)
        # Beside the track (within one of its longer sides, where a companion walks, not anywhere in the
        # frame), the template finds neither the track nor the detection like the target, and the
        # detector's colour check does not vouch for the track either: the detector found someone else
        # (a companion beside a customer gone behind a tree), not the target.
        beside = target.centre_distance(tracked) <= max(tracked.w, tracked.h)
        someone_else = (iou < self.s.verify_iou and beside and track_unlike is True
                        and target_unlike is True and track_distance > self.s.appearance_max_distance)
        if not someone_else:
            self.misses = 0
        if self._swollen(target, target_conf, tracked):
            # The detection is the target, inside a box that has grown around it since the track began
            # (NanoTrack's box swells on a thin person against clutter): start again on the detection.
            self.disagreements = 0
            self.seen = True
            return Verdict(REINIT, "verify:swollen")
        if iou >= self.s.verify_iou:
            self.disagreements = 0
            self.seen = True
            ratio = tracked.area / target.area
            self.framing = ratio if self.framing is None else min(self.framing, ratio)
            if (self.s.misshapen_ratio > 0 and target_conf >= self.s.disagree_conf
                    and aspect_factor(target, tracked) >= self.s.misshapen_ratio
                    and not (_inside(tracked, target) and target.w > MISSHAPEN_MAX_WIDENING * tracked.w)
                    and evidence.target_unlike is False and not evidence.crowded):
                return Verdict(REINIT, "verify:misshapen")
            return Verdict(KEEP, "verify:agree")
        # A detection that does not even touch the track (and none that does: the answer is the best
        # continuation) is a look-alike unless the tracker is unsure and the detection looks more like
        # the target than the track does: never jump to a look-alike while the target is tracked.
        moved = (not self.confident(score) and track_distance >= 0.0
                 and 0.0 <= target_distance < track_distance)
        lookalike = iou <= 0.0 and not moved
        if target_conf < self.s.disagree_conf or lookalike:
            self.disagreements = 0
            if lookalike and target_conf >= self.s.disagree_conf and self._unconfirmed(track_unlike, now):
                return Verdict(LOSE, "verify:unconfirmed")
            if someone_else:
                return self._miss(tracked, score, evidence, "verify:lookalike")
            return Verdict(KEEP, "verify:lookalike")
        unsure = score is not None and score < self.s.unsure_score and track_unlike is not False
        told_apart = track_unlike is True and target_unlike is False
        if (moved and (unsure or told_apart)
                and target_distance <= self.s.appearance_max_distance < track_distance):
            # The track fails the target's colour check where the detection passes it, and either the
            # tracker is unsure and its template does not vouch for the track (a fast rider slipping out
            # of the box, whom the next check may no longer find near it), or the template itself finds
            # the track unlike the target and the detection like it (a track that slid onto a wave,
            # where NanoTrack's score stays high). Now, not after `verify_failures` checks.
            self.disagreements = 0
            return Verdict(REINIT, "verify:moved")
        if someone_else:
            self.disagreements = 0
            return self._miss(tracked, score, evidence, "verify:disagree")
        if now is not None and now - self.counted_ts < self.s.verify_interval_s:
            return Verdict(KEEP, "verify:disagree")  # an early check: it does not count
        if now is not None:
            self.counted_ts = now
        self.disagreements += 1
        if self.disagreements < self.s.verify_failures:
            return Verdict(KEEP, "verify:disagree")
        self.disagreements = 0
        return Verdict(REINIT, "verify:disagree")

    def _miss(self, tracked: Box, score: float | None, evidence: Evidence, event: str) -> Verdict:
        """No detection of the target (`event` names the answer): an absence once `absence_checks` such
        answers span `absence_span_s` (or the target was leaving), unless the track still looks like it."""
        # Either template may show the box on something else; unknown appearance (-1: nothing learnt,
        # e.g. a restarted detector; None: no usable grey template) is no evidence.
        now = evidence.now
        colour_like = evidence.colour_varies or evidence.track_distance <= self.s.appearance_max_distance
        looks_like = evidence.track_unlike is not True and colour_like
        too_small = max(tracked.w, tracked.h) < self.s.miss_min_px  # the detector misses such people
        if not self.seen or self.confident(score) or looks_like or too_small:
            return Verdict(KEEP, event)  # a detector miss never ends a confident track
        self.misses += 1
        if self.misses == 1:
            self.first_miss_ts = now
        spanned = (evidence.leaving or now is None or self.first_miss_ts is None
                   or now - self.first_miss_ts >= self.s.absence_span_s)
        if self.misses < self.s.absence_checks or not spanned:
            return Verdict(KEEP, event)
        self.misses = 0
        return Verdict(LOSE, "verify:absent")

    def _unconfirmed(self, track_unlike: bool | None, now: float | None) -> bool:
        """Someone else was found near a track the detector never confirmed: True once that happened
        `absence_checks` times over `absence_span_s` while the template does not vouch for the track."""
        if self.seen or track_unlike is False:
            return False
        self.others += 1
        if self.others == 1:
            self.first_other_ts = now
        spanned = (now is None or self.first_other_ts is None
                   or now - self.first_other_ts >= self.s.absence_span_s)
        if self.others < self.s.absence_checks or not spanned:
            return False
        self.others = 0
        return True


def hs_histogram(hsv: np.ndarray) -> np.ndarray:
    """The normalised 16 x 8 hue-saturation histogram of HSV pixels: the colour feature of a box (the
    detector's `AppearanceModel` and the tracker's `PatchTemplate` both use it)."""
    import cv2

    hist = cv2.calcHist([hsv], [0, 1], None, [16, 8], [0, 180, 0, 256])
    return cv2.normalize(hist, hist).flatten().astype(np.float32)


def bhattacharyya(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two colour features (0 = same, 1 = disjoint)."""
    import cv2

    return float(cv2.compareHist(a, b, cv2.HISTCMP_BHATTACHARYYA))


def grey_distance(view: np.ndarray, feature: np.ndarray | PartPatch) -> float:
    """1 - the normalised cross-correlation of a grey view and a box's patch; a patch of the part of a
    target inside the frame, `(patch, (c0, r0, c1, r1))`, is compared with that window of the view (the
    view's normalisation is redone on the window: zero mean and unit norm do not depend on it)."""
    if not isinstance(feature, tuple):
        return 1.0 - float(view @ feature)
    patch, (c0, r0, c1, r1) = feature
    w, h = PatchTemplate.SIZE
    part = view.reshape(h, w)[r0:r1, c0:c1].ravel()
    part = part - part.mean()
    norm = float(np.linalg.norm(part))
    return 1.0 if norm <= 1e-6 else 1.0 - float(part @ patch) / norm


class _Channel:
    """One kind of view (grey patch or colour histogram): views, and its own calibration."""

    MAX_VIEWS = 8
    MAX_NORMAL = 20
    MIN_NORMAL = 3

    def __init__(self, compare: Callable[[np.ndarray, np.ndarray], float], sd: float, floor: float) -> None:
        self.compare = compare
        self.sd, self.floor = sd, floor
        self.views: list[np.ndarray] = []
        self.normal: list[float] = []
        self.provisional: list[float] = []
        self._next_slot = 1
        self._calibration: tuple[float, float] | None = None  # recomputed only when a distance is added

    def distance(self, feature: np.ndarray | None) -> float | None:
        if feature is None or not self.views:
            return None
        return min(self.compare(view, feature) for view in self.views)

    def add_view(self, feature: np.ndarray | None) -> None:
        if feature is None:
            return
        if len(self.views) < self.MAX_VIEWS:
            self.views.append(feature)
        else:  # the first view (the selection) is kept; the others are replaced in turn
            self.views[self._next_slot] = feature
            self._next_slot = 1 + self._next_slot % (self.MAX_VIEWS - 1)

    def add_normal(self, distance: float | None, provisional: bool = False) -> None:
        """A distance seen on the target; `provisional` (the warm-up's) ones calibrate only until
        `MIN_NORMAL` confirmed ones exist."""
        if distance is None:
            return
        pool = self.provisional if provisional else self.normal
        pool.append(distance)
        del pool[: -self.MAX_NORMAL]
        self._recalibrate()

    def forget_provisional(self) -> None:
        """Drop the warm-up's distances (a new warm-up begins)."""
        self.provisional = []
        self._recalibrate()

    def _recalibrate(self) -> None:
        self._calibration = None
        used = self.normal if len(self.normal) >= self.MIN_NORMAL else self.provisional + self.normal
        if len(used) >= self.MIN_NORMAL:
            a = np.asarray(used)
            mean = float(a.mean())
            self._calibration = mean, max(self.floor, mean + self.sd * float(a.std()))

    def calibration(self) -> tuple[float, float] | None:
        """(mean, threshold) of the distances seen on the target, or None before MIN_NORMAL of them."""
        return self._calibration


class PatchTemplate:
    """A multi-view template of the target in two channels, checked on every frame in the tracker process.

    - grey: the box's pixels in grey, resized to `SIZE`, zero-mean and unit-norm; distance = 1 - the
      best normalised cross-correlation with a view (0 = identical, 1 = unrelated, up to 2);
    - colour: the box's hue-saturation histogram; distance = the smallest Bhattacharyya distance to a
      view. A box with almost no saturation (grey footage) has no colour feature.

    What counts as unlike the target is calibrated on the target itself, per channel: the distances
    measured just before each confirmed view was learnt give a mean and a threshold, mean + `sd` x their
    spread and at least `floor`. Until `MIN_NORMAL` of them exist, the distances of the frames of the
    `WARMUP_S` after a selection (not the selection's own frame) count with them: those compare the
    target with one view only, and a target whose look changes at once would keep them high. A channel
    whose threshold passes `ceiling` (a walking person's swinging legs in a small patch, a rider in a
    jump) varies too much to mean anything and gives no evidence, except to the test for someone far
    off (`unlike` with a margin). Each channel's excess over its mean is scaled so that its threshold
    sits at `sd`; a box is `unlike` the target when the mean excess of the channels that give evidence
    passes `sd`: with one channel, its own threshold; with both, one channel far off can outvote the
    other only by a wide margin. Cheap (0.17 ms for a 34x85 box on 720p): it works where the colour
    histogram cannot (grey footage) and in between detections, which is what lets misses mean absence
    quickly.
    """

    SIZE = (16, 32)  # (w, h): upright people; other shapes are resized all the same
    WARMUP_S = 0.5  # the frames tracked this long after a selection are taken as the target's own look
    MIN_INSIDE = 0.9  # a box less inside the frame than this (leaving it, say) is not compared
    MIN_VISIBLE = 0.5  # a target whose whole box is less inside the frame than this is not compared
    MIN_SATURATION = 20.0  # mean HSV saturation below which a box has no colour to speak of

    def __init__(self, sd: float, floor: float, ceiling: float = 1.0) -> None:
        self.sd = sd
        self.floor = floor
        self.ceiling = ceiling
        self.reset()

    def reset(self) -> None:
        """A new target: forget every view."""
        self.grey = _Channel(grey_distance, self.sd, self.floor)
        self.colour = _Channel(bhattacharyya, self.sd, self.floor)
        self.warmup_until = -math.inf

    @property
    def views(self) -> list[np.ndarray]:
        """The grey views (empty until something is learnt)."""
        return self.grey.views

    @classmethod
    def _crop(cls, frame: np.ndarray, box: Box) -> np.ndarray | None:
        clipped = box.clipped(frame.shape[1], frame.shape[0])
        if clipped is None or clipped.w < 3 or clipped.h < 3 or clipped.area < cls.MIN_INSIDE * box.area:
            return None  # mostly outside the frame: a part of the target is not the target's look
        x, y, w, h = clipped.to_cv()
        return frame[y : y + h, x : x + w]

    @staticmethod
    def _grey_vector(crop: np.ndarray, size: tuple[int, int]) -> np.ndarray | None:
        """`crop` in grey, resized to `size` (w, h), zero mean and unit norm; None if flat."""
        import cv2

        grey = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY) if crop.ndim == 3 else crop
        v = cv2.resize(grey, size, interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
        v -= v.mean()
        norm = float(np.linalg.norm(v))
        return v / norm if norm > 1e-6 else None

    @classmethod
    def patch(cls, frame: np.ndarray, box: Box) -> np.ndarray | None:
        """The box's normalised grey patch, or None if too little of it is inside the frame or flat."""
        crop = cls._crop(frame, box)
        return None if crop is None else cls._grey_vector(crop, cls.SIZE)

    @classmethod
    def out_of_view(cls, extent: Box, width: int, height: int) -> bool:
        """Less than `MIN_VISIBLE` of a target's whole box `extent` is inside a width x height frame."""
        clipped = extent.clipped(width, height)
        return clipped is None or clipped.area < cls.MIN_VISIBLE * extent.area

    @classmethod
    def part_patch(cls, frame: np.ndarray, extent: Box) -> PartPatch | None:
        """The normalised grey patch of the part of `extent` (a target's whole box, reaching out of the
        frame) inside the frame, and where that part lies in a view's `SIZE` grid (columns c0..c1, rows
        r0..r1); None if less than `MIN_VISIBLE` of it is inside, or the part is flat."""
        clipped = extent.clipped(frame.shape[1], frame.shape[0])
        if clipped is None or clipped.w < 3 or clipped.h < 3 or clipped.area < cls.MIN_VISIBLE * extent.area:
            return None
        w, h = cls.SIZE
        cx1, cy1, cx2, cy2 = clipped.corners()
        c0, c1 = round(w * (cx1 - extent.x) / extent.w), round(w * (cx2 - extent.x) / extent.w)
        r0, r1 = round(h * (cy1 - extent.y) / extent.h), round(h * (cy2 - extent.y) / extent.h)
        x, y, cw, ch = clipped.to_cv()
        v = cls._grey_vector(frame[y : y + ch, x : x + cw], (c1 - c0, r1 - r0))
        return None if v is None else (v, (c0, r0, c1, r1))

    @classmethod
    def histogram(cls, frame: np.ndarray, box: Box) -> np.ndarray | None:
        """The box's normalised hue-saturation histogram, or None for a grey (or outside) box."""
        import cv2

        crop = cls._crop(frame, box)
        if crop is None or crop.ndim != 3:
            return None
        hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)
        if float(hsv[..., 1].mean()) < cls.MIN_SATURATION:
            return None
        return hs_histogram(hsv)

    def distance(self, frame: np.ndarray, box: Box, extent: Box | None = None
                 ) -> tuple[float | None, float | None] | None:
        """(grey, colour) distances to the nearest views; None while nothing is learnt.

        `extent`: the target's whole box where `box` is the part of it left inside the frame (a target
        partly out of view at the edge). That part is then compared with the same part of the grey views
        (the colour histogram, of the box, as it is). A target less than `MIN_VISIBLE` inside the frame is
        out of view: grey distance 1 (unrelated), no colour."""
        if not self.grey.views and not self.colour.views:
            return None
        if extent is not None and self.out_of_view(extent, frame.shape[1], frame.shape[0]):
            return 1.0, None
        grey = self.patch(frame, box) if extent is None else self.part_patch(frame, extent)
        return self.grey.distance(grey), self.colour.distance(self.histogram(frame, box))

    def start(self, frame: np.ndarray, box: Box, now: float) -> None:
        """A selected target at time `now`: its first views; the frames tracked in the next `WARMUP_S`
        count as its normal look (by time, not by count, so the calibration does not depend on how
        many frames the tracker keeps up with)."""
        self.reset()
        self.learn(frame, box, None)
        self.warmup_until = now + self.WARMUP_S

    def rewarm(self, now: float) -> None:
        """The target was found again by its look alone, before any detector confirmed it: the frames
        tracked in the next `WARMUP_S` calibrate afresh, in place of those after the selection (which
        may have shown it going out of view: a customer selected while walking under trees)."""
        self.grey.forget_provisional()
        self.colour.forget_provisional()
        self.warmup_until = now + self.WARMUP_S

    def observe(self, distance: tuple[float | None, float | None] | None, now: float) -> None:
        """A tracked frame's distances at time `now` (not of the frame the template was taken from);
        within `WARMUP_S` of a selection they calibrate the thresholds, provisionally."""
        if now <= self.warmup_until and distance is not None:
            self._add_normal(distance, provisional=True)

    def learn(self, frame: np.ndarray, box: Box, distance: tuple[float | None, float | None] | None) -> None:
        """A confirmed box: `distance` (measured before) calibrates, its features become views."""
        if distance is not None:
            self._add_normal(distance)
        self.grey.add_view(self.patch(frame, box))
        self.colour.add_view(self.histogram(frame, box))

    def _add_normal(self, distance: tuple[float | None, float | None] | float,
                    provisional: bool = False) -> None:
        grey, colour = distance if isinstance(distance, tuple) else (distance, None)
        self.grey.add_normal(grey, provisional)
        self.colour.add_normal(colour, provisional)

    def threshold(self) -> float | None:
        """The grey distance above which a box is unlike the target (None until calibrated)."""
        cal = self.grey.calibration()
        return None if cal is None else cal[1]

    def _excess(self, channel: _Channel, distance: float | None, capped: bool = True) -> float | None:
        cal = channel.calibration()
        if cal is None or distance is None or (capped and cal[1] > self.ceiling):
            return None
        mean, thr = cal
        return self.sd * (distance - mean) / max(thr - mean, 1e-6)

    def colour_varies(self) -> bool:
        """True when the target's colour, as calibrated, varies past `ceiling`: no colour evidence."""
        cal = self.colour.calibration()
        return cal is not None and cal[1] > self.ceiling

    def _excesses(self, distance: tuple[float | None, float | None] | float | None,
                  capped: bool) -> list[float]:
        """Each calibrated channel's scaled excess over its mean for `distance` (grey, colour)."""
        if distance is None:
            return []
        grey, colour = distance if isinstance(distance, tuple) else (distance, None)
        return [e for e in (self._excess(self.grey, grey, capped),
                            self._excess(self.colour, colour, capped)) if e is not None]

    def likeness(self, distance: tuple[float | None, float | None] | float | None) -> float | None:
        """The largest excess of a channel's distance over the target's own mean distance, scaled as in
        `unlike` (every calibrated channel counts, however much it varies): at most 0 means at least as
        like the target, in every channel, as the target itself was on the frames that calibrated the
        template; None without a calibrated channel."""
        excess = self._excesses(distance, capped=False)
        return max(excess) if excess else None

    def unlike(self, distance: tuple[float | None, float | None] | float | None,
               margin: float = 1.0) -> bool | None:
        """True / False: the box is unlike / like the target; None: no evidence either way.

        `margin` > 1 asks for a box far off (someone else, not the target): `margin` times the usual
        excess, and a channel that varies past `ceiling` counts too. Such a channel cannot say that a
        box is unlike the target (the target itself strays that far), but it can say that a box is
        like it: a person coming out from under trees whose colour moved off its calibration while the
        grey patch is the target's own is the target, not a companion."""
        excess = self._excesses(distance, capped=margin <= 1.0)
        if not excess:
            return None
        return sum(excess) / len(excess) > self.sd * margin


Frames = Callable[[int], np.ndarray | None]  # frame by 1-based index, or None if gone


def catch_up(make_tracker: Callable[[], object], k: int, box: Box, index: int, frame: np.ndarray,
             read: Frames) -> tuple[object, TrackResult] | None:
    """A tracker initialised on frame k with `box` and updated on k+1..index (`frame` is frame index).

    None if a frame is gone or the tracker loses the box on the way; the caller then initialises on
    the newest frame instead.
    """
    old = read(k)
    if old is None:
        return None
    clipped = box.clipped(old.shape[1], old.shape[0])
    if clipped is None or clipped.w < 2 or clipped.h < 2:
        return None
    tracker = make_tracker()
    tracker.init(old, clipped)
    result = TrackResult(clipped, True)
    for j in range(k + 1, index + 1):
        view = frame if j == index else read(j)
        if view is None:
            return None
        result = tracker.update(view)
        if not result.has_hypothesis:
            return None
    return tracker, result
