"""Absence from the tracker's own evidence (reinit.patch_check): the grey template, and the unseen track.

The template's numbers are worked out by hand; the loop runs NanoTrack (the default tracker, which never
reports failure by itself) on frames drawn here: a striped target on a noise background that vanishes and
comes back, with the detector's answers scripted.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_daemon_policy import _reinit  # the reinit settings with changes

from flycamd.config import replace_path
from flycamd.core import Box, TrackState
from flycamd.daemon.detector import ACQUIRE, VERIFY, DetectionAnswer
from flycamd.daemon.policy import KEEP, LOSE, REINIT, Evidence, PatchTemplate, Verification, aspect_factor
from flycamd.daemon.settings import DaemonConfig
from flycamd.daemon.trackrun import FAR_MARGIN, TrackRun

W, H = 320, 240
TARGET = Box(150, 100, 24, 48)


def _background(seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (H // 8, W // 8, 3), dtype=np.uint8)
    return np.kron(small, np.ones((8, 8, 1), dtype=np.uint8))  # 8x8 blocks: texture a tracker can hold


def _with_target(background: np.ndarray, box: Box) -> np.ndarray:
    """A person-like figure: bright head, red body, dark legs, smooth enough to track to the pixel."""
    import cv2

    frame = background.copy()
    x, y, w, h = (int(v) for v in (box.x, box.y, box.w, box.h))
    figure = np.zeros((h, w, 3), dtype=np.uint8)
    figure[:] = (40, 40, 40)
    cv2.circle(figure, (w // 2, h // 8), max(2, w // 4), (230, 230, 230), -1)
    figure[h // 4 : 2 * h // 3] = (30, 30, 220)
    figure[2 * h // 3 :, w // 3 : 2 * w // 3] = (90, 60, 20)
    frame[y : y + h, x : x + w] = cv2.GaussianBlur(figure, (5, 5), 0)
    return frame


def test_patch_distance_is_zero_for_the_learnt_view_two_for_its_negative() -> None:
    frame = _with_target(_background(), TARGET)
    t = PatchTemplate(sd=3.0, floor=0.3)
    assert t.distance(frame, TARGET) is None  # nothing learnt
    t.start(frame, TARGET, 0.0)
    grey, colour = t.distance(frame, TARGET)
    assert grey == pytest.approx(0.0, abs=1e-5) and colour == pytest.approx(0.0, abs=1e-5)
    negative = 255 - frame
    assert t.distance(negative, TARGET)[0] == pytest.approx(2.0, abs=1e-5)  # correlation -1
    assert t.distance(frame, Box(300, 100, 40, 48)) == (None, None)  # half outside the frame: not compared
    flat = np.full_like(frame, 90)
    assert t.distance(flat, TARGET) == (None, None)  # no texture, no colour: no evidence
    grey_frame = np.repeat(frame.mean(axis=2, keepdims=True).astype(np.uint8), 3, axis=2)
    assert t.distance(grey_frame, TARGET)[1] is None  # grey footage has no colour feature


def test_both_channels_must_agree_unless_one_is_far_off() -> None:
    frame = _with_target(_background(), TARGET)
    t = PatchTemplate(sd=3.0, floor=0.0)
    t.start(frame, TARGET, 0.0)
    for d in ((0.1, 0.1), (0.2, 0.1), (0.1, 0.2), (0.2, 0.2)):
        t.observe(d, 0.1)
    # per channel: mean 0.15, sd 0.05, threshold 0.3; excess = 3 x (d - 0.15) / 0.15
    assert t.unlike((0.31, None)) is True and t.unlike((None, 0.29)) is False  # one channel alone
    assert t.unlike((0.35, 0.15)) is False  # excesses 4 and 0: mean 2 < 3
    assert t.unlike((0.5, 0.15)) is True  # 7 and 0: mean 3.5 > 3
    assert t.unlike((0.31, 0.31)) is True and t.unlike((None, None)) is None


def test_a_channel_past_the_ceiling_is_no_evidence_of_unlike_but_is_heard_on_someone_far_off() -> None:
    frame = _with_target(_background(), TARGET)
    t = PatchTemplate(sd=3.0, floor=0.0, ceiling=0.6)
    t.start(frame, TARGET, 0.0)
    for d in ((0.32, 0.225), (0.48, 0.275), (0.32, 0.275), (0.48, 0.225)):
        t.observe(d, 0.1)
    # grey: mean 0.4, sd 0.08, threshold 0.64 > ceiling; colour: mean 0.25, sd 0.025, threshold 0.325
    assert t.unlike((0.9, None)) is None  # grey alone says nothing
    back = (0.5, 0.45)  # the target out from under the trees: excesses grey 1.25, colour 8
    assert t.unlike(back) is True  # colour alone: 8 > 3
    assert t.unlike(back, margin=2.0) is False  # someone else? mean (1.25 + 8) / 2 < 6: no
    companion = (1.0, 0.6)  # excesses 7.5 and 14: mean 10.75 > 6
    assert t.unlike(companion, margin=2.0) is True
    assert t.unlike((0.5, 0.5), margin=2.0) is False  # excesses 1.25 and 10: mean 5.625 < 6
    assert t.unlike((0.6, 0.5), margin=2.0) is True  # 2.5 and 10: mean 6.25 > 6


def test_the_threshold_is_calibrated_on_the_targets_own_distances() -> None:
    frame = _with_target(_background(), TARGET)
    t = PatchTemplate(sd=3.0, floor=0.3)
    t.start(frame, TARGET, 10.0)
    for i, d in enumerate((0.1, 0.1, 0.2)):
        assert t.unlike(0.9) is None  # fewer than 3 calibration distances: no evidence
        t.observe(d, 10.1 + 0.1 * i)
    t.observe(0.2, 10.4)
    t.observe(0.15, 10.5)
    t.observe(5.0, 10.51)  # past the warm-up (0.5 s after the selection): not a calibration distance
    # mean 0.15, population sd sqrt(0.002) = 0.0447: 0.15 + 3 x 0.0447 = 0.284 < floor 0.3
    assert t.threshold() == pytest.approx(0.3)
    assert PatchTemplate(1.0, 0.0).threshold() is None
    loose = PatchTemplate(sd=1.0, floor=0.0)
    loose.start(frame, TARGET, 0.0)
    for d in (0.1, 0.1, 0.2, 0.2, 0.15):
        loose.observe(d, 0.2)
    assert loose.threshold() == pytest.approx(0.15 + np.sqrt(0.002))
    assert loose.unlike(0.2) is True and loose.unlike(0.19) is False
    varied = PatchTemplate(sd=3.0, floor=0.3, ceiling=0.6)
    varied.start(frame, TARGET, 0.0)
    for d in (0.2, 0.6, 0.4, 0.8, 0.3):
        varied.observe(d, 0.2)
    assert varied.threshold() > 0.6 and varied.unlike(1.5) is None  # too varied to tell
    assert not varied.colour_varies()  # no colour calibrated: nothing known of its variation
    for d in ((0.2, 0.2), (0.6, 0.7), (0.4, 0.3), (0.8, 0.9), (0.3, 0.2)):
        varied._add_normal(d)
    assert varied.colour_varies()  # colour mean 0.46 + 3 x 0.28 > ceiling 0.6


def test_the_warm_up_calibrates_only_until_the_confirmed_views_give_their_own() -> None:
    # The frames after a selection are compared with the one view the selection gave: a target whose
    # look changes (a car turning) strays far from it, and those distances kept the grey channel past
    # its ceiling, i.e. without evidence, until 20 checks had pushed them out (16 s on a car clip).
    frame = _with_target(_background(), TARGET)
    t = PatchTemplate(sd=3.0, floor=0.3, ceiling=0.6)
    t.start(frame, TARGET, 0.0)
    for d in (0.4, 0.5, 0.6):
        t.observe(d, 0.1)
    # mean 0.5, population sd 0.0816: threshold 0.745 > ceiling 0.6: no evidence
    assert t.grey.calibration() == pytest.approx((0.5, 0.5 + 3 * np.sqrt(0.02 / 3)))
    assert t.unlike(0.9) is None
    t.learn(frame, TARGET, 0.05)  # checks confirm the target; the distances measured before each view
    t.learn(frame, TARGET, 0.1)
    # two confirmed of three needed: warm-up and confirmed together, mean 0.33, sd 0.218: 0.984
    assert t.grey.calibration() == pytest.approx((0.33, 0.33 + 3 * np.std([0.4, 0.5, 0.6, 0.05, 0.1])))
    t.learn(frame, TARGET, 0.15)
    # the confirmed alone: mean 0.1, sd 0.0408, 0.1 + 0.1225 < floor 0.3
    assert t.grey.calibration() == pytest.approx((0.1, 0.3))
    assert t.unlike(0.5) is True and t.unlike(0.2) is False


def test_likeness_is_the_worst_channel_s_excess_over_the_target_s_own_mean_a_rewarm_recalibrates() -> None:
    frame = _with_target(_background(), TARGET)
    t = PatchTemplate(sd=3.0, floor=0.3, ceiling=0.6)
    t.start(frame, TARGET, 0.0)
    assert t.likeness((0.1, 0.1)) is None  # nothing calibrated
    for d in ((0.7, 0.4), (0.8, 0.5), (0.9, 0.6)):  # the warm-up: the target going out of view
        t.observe(d, 0.1)
    # grey: mean 0.8, threshold 0.8 + 3 x 0.0816 = 1.045 (past the ceiling: still counted here); colour:
    # mean 0.5, threshold 0.745. Excess = 3 x (d - mean) / (threshold - mean).
    sd = np.sqrt(0.02 / 3)
    assert t.likeness((0.5, 0.45)) == pytest.approx(max(3 * -0.3 / (3 * sd), 3 * -0.05 / (3 * sd)))
    assert t.likeness((0.5, 0.45)) < 0  # as like as the target was, in both channels
    assert t.likeness((0.5, 0.6)) > 0  # the colour is farther than the target's own
    assert t.likeness((None, 0.45)) < 0 and t.likeness((None, None)) is None
    assert t.unlike((0.5, 0.6)) is None  # the grey channel past its ceiling gives no word on unlike
    t.rewarm(1.0)  # the target found again: the warm-up's distances are dropped, a new warm-up begins
    assert t.grey.calibration() is None and t.colour.calibration() is None and len(t.views) == 1
    for d in ((0.05, 0.05), (0.1, 0.1), (0.15, 0.15)):
        t.observe(d, 1.2)
    t.observe((0.9, 0.9), 1.6)  # after the new warm-up: not calibrating
    assert t.grey.calibration() == pytest.approx((0.1, 0.3)) and t.unlike((0.5, 0.5)) is True


def test_misses_count_when_the_grey_template_finds_the_box_unlike_and_early_checks_never_disagree() -> None:
    v = Verification(_reinit(absence_checks=2, verify_failures=2, verify_interval_s=0.6, disagree_conf=0.5))
    v.seen = True
    track = Box(100, 100, 20, 40)
    # colour unknown (-1), grey template: like -> a detector miss; unlike -> absence after two
    assert v.judge(None, 0.0, track, None, Evidence(track_unlike=False)).action == KEEP
    assert v.judge(None, 0.0, track, None, Evidence(track_unlike=True)).action == KEEP
    assert v.judge(None, 0.0, track, None, Evidence(track_unlike=True)).action == LOSE
    # the detector's fixed colour threshold (0.45) counts, unless the target's colour varies too much
    v.misses = 0
    assert v.judge(None, 0.0, track, None, Evidence(track_distance=0.6, track_unlike=False)).action == KEEP
    assert v.judge(None, 0.0, track, None, Evidence(track_distance=0.6, track_unlike=False)).action == LOSE
    for _ in range(3):
        evidence = Evidence(track_distance=0.6, track_unlike=False, colour_varies=True)
        assert v.judge(None, 0.0, track, None, evidence).action == KEEP
    v.reset(now=10.0)
    far_iou = Box(118, 100, 20, 40)  # overlaps the track (not a look-alike), IoU 0.05 < verify_iou 0.1
    assert 0 < track.iou(far_iou) < 0.1
    # checks 0.1 s apart: only the first one after an interval counts
    assert v.judge(far_iou, 0.9, track, None, Evidence(now=10.6)).event == "verify:disagree"
    assert v.judge(far_iou, 0.9, track, None, Evidence(now=10.7)).action == KEEP
    assert v.judge(far_iou, 0.9, track, None, Evidence(now=10.8)).action == KEEP
    assert v.judge(far_iou, 0.9, track, None, Evidence(now=11.3)).action == REINIT


class _Link:
    """The detector link, answered by the test."""

    def __init__(self) -> None:
        self.posted = []
        self.answer = None

    def post(self, request) -> None:  # noqa: ANN001
        self.posted.append(request)

    def take(self):  # noqa: ANN201
        got, self.answer = self.answer, None
        return got


def _nano_run(frames: dict, verify_interval_s: float):  # noqa: ANN202
    """NanoTrack in a TrackRun over `frames` at 25 fps with the template on, no auto-acquisition, two
    misses for an absence, the detector answered by the test: (run, link, step(k), now)."""
    cfg = DaemonConfig()
    for key, value in {"tracker.name": "nano", "reinit.patch_check": True, "reinit.auto_acquire": False,
                       "reinit.verify_interval_s": verify_interval_s, "reinit.absence_checks": 2}.items():
        cfg = replace_path(cfg, key, value)
    now = [0.0]
    link = _Link()
    run = TrackRun(cfg, frames.get, link, clock=lambda: now[0])
    run.verification.seen = True  # as if the detector had confirmed the target before

    def step(k: int):  # noqa: ANN202
        now[0] = (k - 1) / 25
        s = run.process(k, frames[k])
        run.finish(k, s.result)
        return s

    return run, link, step, now


def test_an_absent_target_is_tracked_unseen_and_shown_where_the_detector_finds_it(models_dir) -> None:
    background = _background()
    frames = {}
    for k in range(1, 61):
        box = Box(TARGET.x + k, TARGET.y, TARGET.w, TARGET.h)
        frames[k] = background.copy() if 26 <= k <= 45 else _with_target(background, box)
    run, link, step, now = _nano_run(frames, verify_interval_s=0.6)
    run.start(1, frames[1], Box(TARGET.x + 1, TARGET.y, TARGET.w, TARGET.h))
    run.finish(1, None)
    for k in range(2, 26):
        if link.posted and link.posted[-1].request_id != getattr(link, "answered", 0):  # the check agrees
            link.answered = link.posted[-1].request_id
            seen = Box(TARGET.x + k - 1, TARGET.y, TARGET.w, TARGET.h)
            link.answer = DetectionAnswer(link.answered, VERIFY, k - 1, now[0], 1, seen, 0.9, 0.03)
        s = step(k)
        truth = Box(TARGET.x + k, TARGET.y, TARGET.w, TARGET.h)
        assert s.state == TrackState.TRACKING and s.result.box.iou(truth) > 0.5
    assert link.answered and run.pending is None  # one check was asked (at 0.6 s) and answered
    verify_before = sum(r.purpose == VERIFY for r in link.posted)
    s = step(26)  # the target is gone; NanoTrack still reports a box, which no longer looks like it
    assert s.state == TrackState.TRACKING and s.result.has_hypothesis
    assert sum(r.purpose == VERIFY for r in link.posted) == verify_before + 1  # asked at once, not in 0.6 s
    tracker = run.tracker
    # Detector misses on every check (asked at once, frame after frame): absent once they span
    # absence_span_s, 0.15 s: the first at frame 27 (1.04 s), absent at frame 31 (1.20 s), not at 30 (1.16 s).
    for k in range(27, 32):
        rid = link.posted[-1].request_id
        link.answer = DetectionAnswer(rid, VERIFY, k - 1, now[0], 0, None, 0.0, 0.03)
        s = step(k)
        assert (s.state, s.event) == ((TrackState.TRACKING, "verify:miss") if k < 31
                                      else (TrackState.LOST, "verify:absent"))
    assert s.result.box is None
    for k in range(32, 46):
        s = step(k)
        assert s.state == TrackState.LOST and (s.result is None or s.result.box is None)  # no box shown
    assert run.tracker is tracker and run.hidden  # ...but the same tracker runs on, unseen
    s = step(46)  # the target is back; the detector finds it where the unseen tracker is
    unseen = run.hidden[46]
    assert any(r.purpose == ACQUIRE for r in link.posted)
    rid = link.posted[-1].request_id
    link.answer = DetectionAnswer(rid, ACQUIRE, 46, now[0], 1, unseen, 0.9, 0.03)
    s = step(47)
    assert s.state == TrackState.TRACKING and s.event == "recovered:detector" and s.result.has_hypothesis
    assert run.tracker is tracker  # recovered, not re-initialised


def test_an_absent_target_walking_back_into_the_unseen_tracker_is_shown_on_its_second_frame_back(
        models_dir) -> None:
    """No detector answers after the absence: the unseen NanoTrack picks the target up where it comes
    back (frame 32, just after its absence was confirmed at 31), and the box is shown again once the
    template finds it like the target on `RECOVER_FRAMES` (2) frames in a row: on the second, not the
    first (with 3, on frame 34)."""
    background = _background()
    frames = {k: background.copy() if 26 <= k <= 31 else
              _with_target(background, Box(TARGET.x + k, TARGET.y, TARGET.w, TARGET.h)) for k in range(1, 61)}
    run, link, step, now = _nano_run(frames, verify_interval_s=0.6)
    run.start(1, frames[1], Box(TARGET.x + 1, TARGET.y, TARGET.w, TARGET.h))
    run.finish(1, None)
    for k in range(2, 32):
        if link.posted and link.posted[-1].request_id != getattr(link, "answered", 0):
            link.answered = link.posted[-1].request_id
            seen = Box(TARGET.x + k - 1, TARGET.y, TARGET.w, TARGET.h) if k <= 26 else None
            link.answer = DetectionAnswer(link.answered, link.posted[-1].purpose, k - 1, now[0],
                                          int(seen is not None), seen, 0.9 if seen else 0.0, 0.03)
        step(k)
    assert run.state == TrackState.LOST and run.hidden is not None  # absent, tracked on unseen
    link.answer = None  # from here on the detector never answers: only the template can show the box
    runs, states = [], []
    for k in range(32, 42):
        s = step(k)
        runs.append(run._like_run)
        states.append((s.state, s.event))
        if s.state == TrackState.TRACKING:
            break
    assert states[-1] == (TrackState.TRACKING, "recovered:template"), states
    back = 32 + len(states) - 1
    assert back == 33, states  # the second frame back
    truth = Box(TARGET.x + back, TARGET.y, TARGET.w, TARGET.h)
    assert s.result.box.iou(truth) > 0.5
    assert states[-2] == (TrackState.LOST, "") and runs[-2] == 1  # the frame before: like once, not shown


def _crossing(second_is_target: bool):  # noqa: ANN202
    """NanoTrack on the figure walking right (checks agree) until frame 20; from frame 21 the figure
    stands 120 px to the left, so the track is left on the background. Each check from then on finds
    someone at the track and, as its neighbour, `second_is_target` the figure, else a patch of the
    background 120 px to the left. Returns the (frame, state, event, box) steps from frame 21."""
    background = _background()
    moved = Box(TARGET.x + 20 - 120, TARGET.y, TARGET.w, TARGET.h)
    frames = {k: _with_target(background, Box(TARGET.x + k, TARGET.y, TARGET.w, TARGET.h)) if k <= 20
              else _with_target(background, moved) for k in range(1, 41)}
    run, link, step, now = _nano_run(frames, verify_interval_s=0.2)
    run.start(1, frames[1], Box(TARGET.x + 1, TARGET.y, TARGET.w, TARGET.h))
    run.finish(1, None)
    steps = []
    for k in range(2, 41):
        if link.posted and link.posted[-1].request_id != getattr(link, "answered", 0):
            request = link.posted[-1]
            link.answered = request.request_id
            if k <= 21:  # the check agrees with the track on the figure
                seen, others = Box(TARGET.x + k - 1, TARGET.y, TARGET.w, TARGET.h), ()
            else:  # someone at the track (a passer-by), and beside it the figure or nobody like it
                seen, others = request.box, (moved if second_is_target else Box(moved.x, 20, 24, 48),)
            link.answer = DetectionAnswer(request.request_id, VERIFY, k - 1, now[0], 1 + len(others), seen,
                                          0.9, 0.03, others=others)
        s = step(k)
        if k >= 21:
            steps.append((k, s.state, s.event, s.result.box if s.result is not None else None))
    return steps, moved


def test_a_track_left_with_a_passer_by_goes_back_to_the_target_the_check_found_beside_it(
        models_dir) -> None:
    """A customer who stands while someone walks past: the track leaves with the passer-by (here it
    is left on the background), every check finds someone at the track, and beside it the customer,
    whom the template finds far nearer the target than the track (`TrackRun._crossed`): the track is
    re-initialised on them (`verify:crossed`). A neighbour the template finds no nearer is no reason."""
    steps, moved = _crossing(second_is_target=True)
    crossed = [k for k, _, event, _ in steps if event == "verify:crossed"]
    assert crossed, steps
    after = [(k, box) for k, state, _, box in steps if k > crossed[0]]
    assert after and all(box is not None and box.iou(moved) > 0.5 for _, box in after), after
    steps, moved = _crossing(second_is_target=False)
    assert all(event != "verify:crossed" for _, _, event, _ in steps), steps
    assert all(box is None or box.iou(moved) < 0.1 for _, _, _, box in steps)  # never taken to the figure


def test_the_template_calibrates_on_the_frames_after_a_selection_by_time_not_on_its_own_frame(
        models_dir) -> None:
    background = _background()
    frames = {k: _with_target(background, Box(TARGET.x + k, TARGET.y, TARGET.w, TARGET.h))
              for k in range(1, 30)}
    run, _, step, _ = _nano_run(frames, verify_interval_s=0.0)
    run.select(("select", Box(TARGET.x + 1, TARGET.y, TARGET.w, TARGET.h).to_relative(W, H), 1))
    assert step(1).event == "init:select"
    # the distance on the frame the template was taken from is 0 by construction: not a sample
    assert run.patches.grey.provisional == [] and run.patches.colour.provisional == []
    for k in range(2, 30):  # frame k at (k - 1) / 25 s: frames 2..13 are within 0.5 s of the selection
        step(k)
    # provisional samples: they calibrate until the checks' confirmed views give their own (no check here)
    assert len(run.patches.grey.provisional) == 12 and len(run.patches.colour.provisional) == 12
    assert run.patches.grey.normal == [] and run.patches.grey.calibration() is not None
    assert min(run.patches.grey.provisional) > 0.0


def _absent_after_25_frames(start_x: int):  # noqa: ANN202
    """NanoTrack on the target moving right 1 px per frame at 25 fps from `start_x`; every check agrees
    until frame 25; the target is gone from frame 26 and the checks miss it: absent at the second miss
    (frame 28) if it left at the frame's edge, else once the misses span absence_span_s (0.15 s: the
    first is answered at frame 27, 1.04 s; frame 31, 1.20 s). Returns the frame it became absent."""
    background = _background()
    frames = {k: _with_target(background, Box(start_x + k, TARGET.y, TARGET.w, TARGET.h)) if k < 26
              else background.copy() for k in range(1, 61)}
    run, link, step, now = _nano_run(frames, verify_interval_s=0.2)
    agreed = []
    run.start(1, frames[1], Box(start_x + 1, TARGET.y, TARGET.w, TARGET.h))
    run.finish(1, None)
    for k in range(2, 40):
        if link.posted and link.posted[-1].request_id != getattr(link, "answered", 0):
            link.answered = link.posted[-1].request_id
            if k - 1 < 26:  # the check (on the previous frame) agrees
                seen = Box(start_x + k - 1, TARGET.y, TARGET.w, TARGET.h)
                link.answer = DetectionAnswer(link.answered, VERIFY, k - 1, now[0], 1, seen, 0.9, 0.03)
                agreed.append(now[0])
                link.last_seen = seen
            else:
                link.answer = DetectionAnswer(link.answered, VERIFY, k - 1, now[0], 0, None, 0.0, 0.03)
        s = step(k)
        if k == 25:
            velocity = run.velocity()
        if s.state == TrackState.LOST:
            break
    assert s.state == TrackState.LOST and s.event == "verify:absent"
    link.frames = frames  # a test may draw what the detector answers about next
    return run, link, step, velocity, agreed, now, k


def test_the_search_reaches_as_far_as_the_target_can_have_gone_at_its_speed(models_dir) -> None:
    run, link, _, velocity, agreed, now, absent_at = _absent_after_25_frames(100)
    assert absent_at == 31  # vanished mid-frame: the misses span 0.15 s
    vx, vy = velocity
    assert vx == pytest.approx(25.0, abs=3.0) and vy == pytest.approx(0.0, abs=3.0)  # 1 px x 25 fps
    request = link.posted[-1]
    assert request.purpose == ACQUIRE
    # since the last agreeing check, at the target's speed (its boxes stop at the loss)
    assert request.reach_px == pytest.approx(25.0 * (now[0] - agreed[-1]), rel=0.15)
    assert request.reach_px > 0
    # ... from where it was last placed: the last agreeing check's detection, not the tracker's last box
    assert request.placed == link.last_seen and link.last_seen.x < 100 + 25
    assert request.box != request.placed


@pytest.mark.parametrize(("start_x", "taken"), [(100, True), (W - TARGET.w - 27, False)])
def test_someone_elsewhere_is_held_off_for_a_while_only_after_the_target_left_the_frame(
        models_dir, start_x, taken) -> None:
    # Mid-frame the target vanished (an occlusion, a slip of the tracker): a detection elsewhere may be
    # it. At the frame's edge it left: someone elsewhere within HIDDEN_HOLD_S is someone else.
    run, link, step, _, _, now, absent_at = _absent_after_25_frames(start_x)
    assert run._exited is not taken
    assert absent_at == (31 if taken else 28)  # at the edge the second miss makes it absent at once
    elsewhere = Box(-8, TARGET.y, TARGET.w, TARGET.h)  # cut by the edge: the template gives no evidence
    link.answer = DetectionAnswer(link.posted[-1].request_id, ACQUIRE, absent_at, now[0], 1, elsewhere,
                                  0.9, 0.03)
    s = step(absent_at + 1)
    assert (s.state == TrackState.TRACKING) is taken
    assert (s.event == "init:lost") is taken


@pytest.mark.parametrize("others", [True, False])
def test_a_search_takes_the_first_candidate_the_template_does_not_find_far_from_the_target(
        models_dir, others) -> None:
    # The target vanished mid-frame; it is back at frame `absent_at` 20 px left of where it was, and the
    # detector's best candidate is a box on the background (someone else, to the template).
    run, link, step, _, _, now, absent_at = _absent_after_25_frames(100)
    back = Box(105, TARGET.y, TARGET.w, TARGET.h)
    link.frames[absent_at] = _with_target(link.frames[absent_at], back)
    elsewhere = Box(40, 150, TARGET.w, TARGET.h)
    assert run._unlike_on(absent_at, elsewhere, FAR_MARGIN) is True
    assert run._unlike_on(absent_at, back, FAR_MARGIN) is False
    link.answer = DetectionAnswer(link.posted[-1].request_id, ACQUIRE, absent_at, now[0], 2, elsewhere,
                                  0.9, 0.03, others=(back,) if others else ())
    s = step(absent_at + 1)
    if others:  # the next candidate is judged: the target, taken
        assert (s.state, s.event) == (TrackState.TRACKING, "init:lost")
        assert run.placed.iou(back) > 0.5 and run._refused is None  # started on it, caught up one frame
    else:  # nobody else: refused, and the next request asks for anyone but them
        assert (s.state, s.event) == (TrackState.LOST, "acquire:unlike")
        assert run._refused == elsewhere
        asked = len(link.posted)
        for k in range(absent_at + 2, absent_at + 20):  # the search is paced after an empty answer
            step(k)
            if len(link.posted) > asked:
                break
        assert link.posted[-1].purpose == ACQUIRE and link.posted[-1].exclude == elsewhere


def _checks(run, link, step, now):  # noqa: ANN001, ANN202
    """advance(k): step frame k, noting the frame each request was posted on; check(k, found): the last
    request (a check) answered with `found`, then frame k: (its step, the tracked box it checked)."""
    asked_on = {}  # request id -> the frame it was posted on

    def advance(k: int):  # noqa: ANN202
        before = len(link.posted)
        s = step(k)
        for request in link.posted[before:]:
            asked_on[request.request_id] = k
        return s

    def check(k: int, found: Box):  # noqa: ANN202
        request = link.posted[-1]
        assert request.purpose == VERIFY
        link.answer = DetectionAnswer(request.request_id, VERIFY, asked_on[request.request_id], now[0], 1,
                                      found, 0.9, 0.03)
        return advance(k), run.history[asked_on[request.request_id]][0]

    return advance, check


def test_a_check_finding_the_box_swollen_around_the_target_restarts_the_tracker_on_it(models_dir) -> None:
    frames = {k: _with_target(_background(), TARGET) for k in range(1, 12)}
    run, link, step, now = _nano_run(frames, verify_interval_s=0.1)
    run.start(1, frames[1], TARGET)  # a person's selection: the detector's framing is learnt at a check
    run.finish(1, None)
    assert run.verification.framing is None
    advance, check = _checks(run, link, step, now)

    for k in range(2, 5):
        advance(k)
    s, tracked = check(5, TARGET)
    assert s.event == "verify:agree"
    assert run.verification.framing == pytest.approx(tracked.area / TARGET.area)
    answered, k = link.posted[-1].request_id, 6
    while link.posted[-1].request_id == answered:  # the next check, 0.1 s later
        advance(k)
        k += 1
    tracker = run.tracker
    tight = Box(TARGET.x + 6, TARGET.y + 6, 12, 36)  # inside, 3/8 of the target's area: ratio ~2.7
    s, _ = check(k, tight)
    assert s.event == "verify:swollen" and run.tracker is not tracker
    assert s.result.box.iou(tight) > 0.5 and run.verification.framing == 1.0


def test_a_check_finding_the_box_out_of_the_target_s_shape_restarts_the_tracker_unless_someone_is_near(
    models_dir,
) -> None:
    frames = {k: _with_target(_background(), TARGET) for k in range(1, 30)}
    run, link, step, now = _nano_run(frames, verify_interval_s=0.1)
    run.start(1, frames[1], TARGET)
    run.finish(1, None)
    advance, check = _checks(run, link, step, now)
    for k in range(2, 5):
        advance(k)
    s, _ = check(5, TARGET)  # the template learns this view
    assert s.event == "verify:agree"
    # NanoTrack's box is 21-22 x 48-51 on this figure (w / h 0.41-0.46); the detector frames it 14 x 48
    # (0.29, over 1.4 times narrower), which the template finds like the target.
    thinner = Box(TARGET.x + 5, TARGET.y, 14, TARGET.h)

    def next_check(k: int, others: tuple = ()):  # noqa: ANN202
        answered = link.posted[-1].request_id
        while link.posted[-1].request_id == answered:  # the next check, 0.1 s later
            advance(k)
            k += 1
        request, asked = link.posted[-1], k - 1
        tracked = run.history[asked][0]
        assert aspect_factor(thinner, tracked) >= 1.3, tracked
        link.answer = DetectionAnswer(request.request_id, VERIFY, asked, now[0], 1 + len(others), thinner,
                                      0.9, 0.03, others=others)
        return advance(k), k + 1

    tracker = run.tracker
    beside = Box(TARGET.x + 20, TARGET.y, 24, 48)  # someone overlapping the detection: a crossing
    s, k = next_check(6, (beside,))
    assert s.event == "verify:agree" and run.tracker is tracker
    s, _ = next_check(k)
    assert s.event == "verify:misshapen" and run.tracker is not tracker
    assert s.result.box.iou(thinner) > 0.5


def test_an_agreeing_check_on_a_shorter_detection_inside_the_box_sizes_the_published_box(models_dir) -> None:
    # The person's legs hidden (a bush, a wave): the detector frames the upper 70 %; the tracker runs on.
    frames = {k: _with_target(_background(), TARGET) for k in range(1, 16)}
    run, link, step, now = _nano_run(frames, verify_interval_s=0.1)
    run.start(1, frames[1], TARGET)
    run.finish(1, None)
    assert run.verification.start_area == TARGET.area
    # NanoTrack's box settles 2 px narrower on this figure: as if it had started no larger than that
    run.verification.start_area = 0.0
    advance, check = _checks(run, link, step, now)

    for k in range(2, 5):
        advance(k)
    s, _ = check(5, TARGET)  # framing learnt: about 1
    assert s.event == "verify:agree" and run.fit is None
    answered, k = link.posted[-1].request_id, 6
    while link.posted[-1].request_id == answered:
        advance(k)
        k += 1
    tracker = run.tracker
    upper = Box(TARGET.x + 2, TARGET.y, TARGET.w - 4, round(TARGET.h * 0.7))  # 20 x 34: ratio ~1.7 < 2
    s, tracked = check(k, upper)
    assert s.event == "verify:agree" and run.tracker is tracker  # not re-initialised
    assert run.fit is not None
    result = run.process(k + 1, frames[k + 1])
    raw = result.result.box
    published = run.finish(k + 1, result.result)
    assert run.history[k + 1][0] == raw and run.last_box == raw  # the tracker's own box is kept
    assert published.w / raw.w == pytest.approx(upper.w / tracked.w)
    assert published.h / raw.h == pytest.approx(upper.h / tracked.h)
    assert published.iou(upper) > 0.8 and raw.iou(upper) < 0.75
    fit = run.fit
    run._hide()  # a confirmed absence (the target gone): the tracker's box again once it is back
    assert run.fit is None and run.state == TrackState.LOST
    run.fit = fit
    run._now_tracking("verify", TARGET)  # and after any new start
    assert run.fit is None


def test_a_check_finding_the_track_unlike_and_the_detection_like_the_target_moves_the_track(
        models_dir) -> None:
    background = _background()
    moved = Box(20, TARGET.y, TARGET.w, TARGET.h)  # 130 px to the left from frame 21 on
    frames = {k: _with_target(background, TARGET if k <= 20 else moved) for k in range(1, 40)}
    run, link, step, now = _nano_run(frames, verify_interval_s=10.0)  # no regular check: only early ones
    run.verification.s = replace_path(run.cfg, "reinit.unsure_score", 0.0).reinit  # the score has no say
    run.start(1, frames[1], TARGET)
    run.finish(1, None)
    for k in range(2, 21):  # the template calibrates on the target for 0.5 s
        assert step(k).state == TrackState.TRACKING
    for k in range(21, 40):  # the tracker stays on the background where the target was
        posted = len(link.posted)
        s = step(k)
        if len(link.posted) > posted:
            break
    else:
        raise AssertionError("the template never asked for a check of the track on the background")
    request = link.posted[-1]
    assert request.purpose == VERIFY and run.patches.unlike(run.history[k][2]) is True
    tracker = run.tracker
    link.answer = DetectionAnswer(request.request_id, VERIFY, k, now[0], 1, moved, 0.9, 0.03,
                                  track_distance=0.6, target_distance=0.1)
    s = step(k + 1)
    assert s.event == "verify:moved" and run.tracker is not tracker
    assert s.result.box.iou(moved) > 0.5


@pytest.mark.parametrize("confirmed", [False, True])
def test_a_track_the_detector_never_confirmed_is_lost_when_it_finds_someone_else_beside_it(
        models_dir, confirmed: bool) -> None:
    # The target is selected on frame 1 and hidden from frame 2 on (a skier behind a tree just after the
    # tap): NanoTrack goes on on the background, and the template, calibrating on it, gives no evidence.
    background = _background()
    frames = {1: _with_target(background, TARGET), **{k: background.copy() for k in range(2, 31)}}
    run, link, step, now = _nano_run(frames, verify_interval_s=0.2)
    run.verification.seen = confirmed
    run.start(1, frames[1], TARGET)
    run.finish(1, None)
    advance, check = _checks(run, link, step, now)
    someone = Box(20, 20, 24, 48)  # a person elsewhere, of the target's size
    events, answered = {}, set()
    for k in range(2, 31):
        request = link.posted[-1] if link.posted else None
        if request is not None and request.purpose == VERIFY and request.request_id not in answered:
            answered.add(request.request_id)
            s, _ = check(k, someone)
        else:
            s = advance(k)
        events[k] = s.event
        if not confirmed and k >= 13:
            assert s.state == TrackState.LOST and (s.result is None or s.result.box is None)
        else:
            assert s.state == TrackState.TRACKING and s.result.has_hypothesis
    # Checks are asked every 0.2 s at 25 fps: on frames 6, 12 and 18 (0.20, 0.44, 0.68 s), answered on
    # the next frame. The second answer comes 0.24 s after the first, past absence_span_s (0.15 s).
    checked = {k: e for k, e in events.items() if e}
    if confirmed:  # someone else beside a confirmed track is a look-alike, whatever the count
        assert checked == {7: "verify:lookalike", 13: "verify:lookalike", 19: "verify:lookalike",
                           25: "verify:lookalike"}
        return
    assert checked == {7: "verify:lookalike", 13: "verify:unconfirmed"}
    # The search starts where the target was selected, with its shape, not on the track's last box.
    acquire = [r for r in link.posted if r.purpose == ACQUIRE]
    assert acquire and acquire[0].box == TARGET


@pytest.mark.parametrize("patch_check", [True, False])
def test_a_target_no_detector_confirmed_is_re_acquired_on_the_candidate_most_like_its_template(
        models_dir, patch_check: bool) -> None:
    # The target is selected on frame 1 and hidden on frames 2-17 (a customer under trees just after the
    # tap): NanoTrack goes on on the background, the checks find someone else beside it and the target
    # counts as absent (verify:unconfirmed, frame 13), never confirmed by the detector. It is back from
    # frame 18, 90 px left of the selection (clear of the unseen tracker, which holds the background).
    # The detector offers whoever is in the gate, best first by its own lights: a box on the background
    # first, then the target. Both are as like the template as the target was after its selection (the
    # warm-up saw the background); the one most like it, the target, is taken (the first not far off the
    # template was: the background), the template calibrates afresh on the frames after it, and the
    # track counts as the selection's (its checks teach the detector). Without the template none is taken.
    background = _background()
    back = Box(TARGET.x - 90, TARGET.y, TARGET.w, TARGET.h)
    frames = {1: _with_target(background, TARGET), **{k: background.copy() for k in range(2, 18)},
              **{k: _with_target(background, back) for k in range(18, 40)}}
    run, link, step, now = _nano_run(frames, verify_interval_s=0.2)
    if not patch_check:
        run.patches = None
    run._new_target()  # a selection (as the ground station's): a target no detector has confirmed
    run.start(1, frames[1], TARGET)
    run.finish(1, None)
    advance, check = _checks(run, link, step, now)
    for k in range(2, 14):
        request = link.posted[-1] if link.posted else None
        checking = request is not None and request.purpose == VERIFY
        s = check(k, Box(20, 20, 24, 48))[0] if checking else advance(k)
    assert (s.state, s.event) == (TrackState.LOST, "verify:unconfirmed") and not run.verification.seen
    background_box = Box(TARGET.x + 60, TARGET.y + 30, TARGET.w, TARGET.h)  # inside the gate too
    taken = None
    for k in range(14, 40):
        request = link.posted[-1]
        if k >= 19 and request.purpose == ACQUIRE and link.answer is None and taken is None:
            if patch_check:  # the background is not far off a template calibrated on the background
                assert run._unlike_on(18, background_box, FAR_MARGIN) is not True
                likeness = [run.patches.likeness(run.patches.distance(frames[18], b))
                            for b in (back, background_box)]
                assert likeness[0] < likeness[1] <= 0.0
            link.answer = DetectionAnswer(request.request_id, ACQUIRE, 18, now[0], 2, background_box, 0.9,
                                          0.03, others=(back,))
            taken = k
        s = advance(k)
        if k == taken:
            break
    if not patch_check:
        assert (s.state, s.event) == (TrackState.LOST, "acquire:unlike")
        return
    assert (s.state, s.event) == (TrackState.TRACKING, "init:lost") and run.placed.iou(back) > 0.5
    assert run.trusted  # the template vouched for it: agreeing checks teach the detector its look
    # The warm-up after the selection (the background) is dropped: the frames tracked on the target in
    # the next 0.5 s calibrate, so the template can tell the target from the background again.
    assert run.patches.grey.calibration() is None
    for k in range(taken + 1, taken + 14):
        s = advance(k)
    assert s.state == TrackState.TRACKING and run.patches.unlike(run.patches.distance(frames[18],
                                                                                      background_box)) is True


def test_the_configured_initial_box_is_a_selection_as_the_ground_stations_is(models_dir) -> None:
    # tracker.initial_box is the tap made before take-off: its requests carry a new target id, as a
    # ground-station selection's do, so for a target it never confirmed the detector offers only who is
    # inside the gate, for the tracker's template to judge (the daemon had started the configured box as
    # target 0, the one it acquires by itself, and re-acquired whoever came nearest after a loss; the
    # pipeline protocol selects through the ground-station path, so the real daemon and its prediction
    # differed).
    from flycamd.core import Detection
    from flycamd.daemon.detector import DetectionRequest, DetectorService

    frames = {k: _with_target(_background(), TARGET) for k in range(1, 20)}
    cfg = DaemonConfig()
    for key, value in {"tracker.name": "nano", "reinit.verify_interval_s": 0.2}.items():
        cfg = replace_path(cfg, key, value)
    ids = {}
    for how in ("initial_box", "ground station"):
        now, link = [0.0], _Link()
        rel = list(TARGET.to_relative(W, H))
        run = TrackRun(cfg, frames.get, link, clock=lambda now=now: now[0],
                       initial_box=rel if how == "initial_box" else None)
        if how == "ground station":
            run.select(("select", rel, 1))
        for k in range(1, 12):
            now[0] = (k - 1) / 25
            run.finish(k, run.process(k, frames[k]).result)
        assert run.state == TrackState.TRACKING and run.verification.seen is False
        ids[how] = {r.target_id for r in link.posted}
    assert ids == {"initial_box": {1}, "ground station": {1}}

    far = Box(TARGET.x + 150, TARGET.y, TARGET.w, TARGET.h)  # 2.8 diagonals: outside the gate (2.5)

    class Someone:  # the detector's answer: a person far from where the target was
        input_size = 416

        def detect(self, image: np.ndarray) -> list:
            return [Detection(far, 0, 0.9)]

    frame = frames[1]
    for target_id, found in ((1, None), (0, far)):
        service = DetectorService(Someone(), cfg)
        answer = service.answer(DetectionRequest(5, ACQUIRE, TARGET, 0.5, True, target_id), 12, frame, 0.5)
        assert answer.target == found


def test_a_detector_holding_nothing_of_a_selected_target_offers_the_gate_only_where_the_tracker_judges(
        models_dir) -> None:
    # A detector process that died took the target's views with it, and one that never confirmed the
    # target has none: either looks for it inside the gate only, and only when the requests say that the
    # tracker judges the candidates with its template (without it, nothing would tell the target from
    # whoever else is in the gate: the tracker is left to its own recovery).
    from flycamd.core import Detection
    from flycamd.daemon.detector import DetectionRequest, DetectorService

    frames = {k: _with_target(_background(), TARGET) for k in range(1, 20)}
    cfg = replace_path(replace_path(DaemonConfig(), "tracker.name", "nano"), "reinit.verify_interval_s", 0.2)
    for patch_check in (True, False):
        now, link = [0.0], _Link()
        run = TrackRun(replace_path(cfg, "reinit.patch_check", patch_check), frames.get, link,
                       clock=lambda now=now: now[0])
        run.select(("select", list(TARGET.to_relative(W, H)), 1))
        for k in range(1, 8):  # a check is due at 0.2 s (frame 6)
            now[0] = (k - 1) / 25
            run.finish(k, run.process(k, frames[k]).result)
        check = link.posted[-1]
        assert check.purpose == VERIFY and check.target_id == 1 and check.judged is patch_check

    near = Detection(Box(TARGET.x + 30, TARGET.y, TARGET.w, TARGET.h), 0, 0.8)  # 30 px: inside the gate
    far = Detection(Box(TARGET.x + 150, TARGET.y, TARGET.w, TARGET.h), 0, 0.9)  # 150 px: 2.8 diagonals

    class Two:
        input_size = 416

        def detect(self, image: np.ndarray) -> list:
            return [far, near]

    def acquire(service: DetectorService, judged: bool, target_id: int = 1):  # noqa: ANN202
        request = DetectionRequest(5, ACQUIRE, TARGET, 0.5, True, target_id, judged=judged)
        return service.answer(request, 12, frames[1], 0.5)

    # The gate at lost_s 0.5 (growth 0.5/s) is 2 x 1.25 = 2.5 diagonals of 53.7 px: 134 px.
    answer = acquire(DetectorService(Two(), cfg), judged=True)
    assert answer.target == near.box and answer.others == ()  # far is outside the gate: not offered
    assert acquire(DetectorService(Two(), cfg), judged=False).target is None
    service = DetectorService(Two(), cfg)
    answer = acquire(service, judged=True, target_id=2)  # a new selection in a process that answered
    assert answer.target == near.box and answer.others == ()
    # No selection, no box yet: the most confident anywhere, judged or not.
    answer = service.answer(DetectionRequest(6, ACQUIRE, None, 0.5, True, 0), 12, frames[1], 0.5)
    assert answer.target == far.box and answer.others == (near.box,)
