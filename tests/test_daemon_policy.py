"""The tracker loop's policy pieces, each driven alone with hand-made inputs."""

from __future__ import annotations

import numpy as np
import pytest

from flycamd.config import replace_path
from flycamd.core import Box, Detection, TrackResult
from flycamd.daemon.detector import (
    ACQUIRE,
    VERIFY,
    AppearanceModel,
    DetectionRequest,
    crop_around,
    pick_target,
    similar_shape,
)
from flycamd.daemon.policy import (
    KEEP,
    LOSE,
    REINIT,
    Acquisition,
    Evidence,
    Fit,
    LossPolicy,
    TrackCheck,
    Verification,
    aspect_factor,
)
from flycamd.daemon.settings import DaemonConfig


def _reinit(**changes):  # noqa: ANN003, ANN202
    cfg = DaemonConfig()
    for key, value in changes.items():
        cfg = replace_path(cfg, f"reinit.{key}", value)
    return cfg.reinit


def test_track_check_names_the_cause_of_a_failed_update() -> None:
    check = TrackCheck(score_threshold=0.3, min_box_px=4)
    box = Box(10, 10, 20, 40)
    assert check.cause(TrackResult(box, True, 0.9), 100, 100) is None
    assert check.cause(TrackResult(None, False), 100, 100) == "tracker"
    assert check.cause(TrackResult(box, True, 0.2), 100, 100) == "score"
    assert check.cause(TrackResult(Box(10, 10, 3, 40), True, 0.9), 100, 100) == "size"
    assert check.cause(TrackResult(Box(200, 10, 20, 40), True, 0.9), 100, 100) == "outside"
    assert TrackCheck(None, 4).cause(TrackResult(box, True, 0.01), 100, 100) is None


def test_loss_policy_drops_the_tracker_after_failure_frames_in_a_row() -> None:
    loss = LossPolicy(3)
    assert [loss.on_failure(), loss.on_failure()] == [False, False]
    loss.reset()
    assert [loss.on_failure(), loss.on_failure(), loss.on_failure()] == [False, False, True]


def test_acquisition_asks_for_the_whole_frame_every_nth_request_and_paces_empty_answers() -> None:
    acq = Acquisition(search_interval_s=0.05, full_frame_every=3)
    acq.reset(now=10.0)
    assert [acq.full_frame(True) for _ in range(6)] == [False, False, True, False, False, True]
    acq.reset(now=10.0)  # no last box: the frame's centre at native resolution, then the whole frame
    assert [acq.full_frame(False) for _ in range(4)] == [False, True, False, True]
    assert acq.lost_for(12.5) == pytest.approx(2.5)
    acq.nothing_found(11.0)
    assert not acq.due(11.04) and acq.due(11.05)


def test_verification_keeps_confident_tracks_through_misses_and_ignores_lookalikes() -> None:
    v = Verification(_reinit(confident_score=0.5, absence_checks=2, verify_failures=2, disagree_conf=0.5,
                             verify_iou=0.3, unsure_score=0.0))
    track = Box(100, 100, 20, 50)
    v.seen = True
    for _ in range(5):  # a confident tracker survives any number of misses
        assert v.judge(None, 0.0, track, 0.9).action == KEEP
    far = Box(300, 100, 20, 50)
    assert v.judge(far, 0.9, track, 0.9).event == "verify:lookalike"
    assert v.judge(far, 0.9, track, 0.2, Evidence(0.1, 0.6)).event == "verify:lookalike"
    assert v.judge(far, 0.9, track, 0.2).event == "verify:lookalike"  # no appearance evidence
    # The track sits on background and the detection looks like the target: it moved there.
    assert v.judge(far, 0.9, track, 0.2, Evidence(0.7, 0.1)).event == "verify:disagree"
    v.disagreements = 0
    drifted = Box(110, 100, 20, 50)  # IoU 10x50 / 30x50 = 0.33 >= verify_iou 0.3
    assert v.judge(drifted, 0.9, track, 0.2).event == "verify:agree"
    beside = Box(114, 100, 20, 50)  # IoU 6/34 = 0.18: the tracker drifted off the detection
    assert v.judge(beside, 0.3, track, 0.2).event == "verify:lookalike"  # not confident enough
    assert v.judge(beside, 0.9, track, 0.2).action == KEEP
    assert v.judge(beside, 0.9, track, 0.2).action == REINIT


def test_someone_else_found_beside_a_track_never_confirmed_means_the_track_is_not_on_the_target() -> None:
    v = Verification(_reinit(absence_checks=2, absence_span_s=0.3, disagree_conf=0.5, verify_interval_s=0.6))
    track, other = Box(100, 100, 20, 50), Box(160, 100, 20, 50)  # apart: IoU 0
    v.reset(0.0)
    assert not v.seen  # a person's selection the detector has not confirmed yet
    # The first sighting of someone else is only counted; a miss in between changes nothing.
    assert v.judge(other, 0.9, track, 0.9, Evidence(now=0.6)).event == "verify:lookalike"
    assert v.judge(None, 0.0, track, 0.9, Evidence(now=0.7)).event == "verify:miss"
    # Two sightings 0.1 s apart do not span absence_span_s; 0.6 s after the first they do: lost.
    assert v.judge(other, 0.9, track, 0.9, Evidence(now=0.7)).event == "verify:lookalike"
    lost = v.judge(other, 0.9, track, 0.9, Evidence(now=1.2))
    assert (lost.action, lost.event) == (LOSE, "verify:unconfirmed")
    # Not counted: an unsure detection, a track the template vouches for, a target the detector confirmed.
    v.reset(0.0)
    for now in (0.6, 1.2, 1.8):
        assert v.judge(other, 0.4, track, 0.9, Evidence(now=now)).action == KEEP
        assert v.judge(other, 0.9, track, 0.9, Evidence(track_unlike=False, now=now)).action == KEEP
    assert v.others == 0
    assert v.judge(track, 0.9, track, 0.9, Evidence(now=2.4)).event == "verify:agree" and v.seen
    for now in (3.0, 3.6, 4.2):
        assert v.judge(other, 0.9, track, 0.9, Evidence(now=now)).event == "verify:lookalike"
    # A new track starts the count afresh.
    v.seen = False
    v.judge(other, 0.9, track, 0.9, Evidence(now=5.0))
    v.reset(5.0)
    assert v.judge(other, 0.9, track, 0.9, Evidence(now=6.0)).action == KEEP


def test_an_unsure_tracker_off_its_target_is_reinitialised_at_the_first_check() -> None:
    v = Verification(_reinit(verify_failures=2, disagree_conf=0.5, unsure_score=0.9,
                             appearance_max_distance=0.45))
    track, found = Box(100, 100, 20, 50), Box(150, 100, 20, 50)  # apart: the rider slipped out of the box
    # Score 0.8 < 0.9, the track fails the colour check (0.6 > 0.45), the detection passes it (0.3).
    assert v.judge(found, 0.9, track, 0.8, Evidence(0.6, 0.3)).action == REINIT
    assert v.judge(found, 0.9, track, 0.8, Evidence(0.6, 0.3)).event == "verify:moved"
    # Any one condition missing: an ordinary disagreement (counted: REINIT only at the second).
    assert v.judge(found, 0.9, track, 0.95, Evidence(0.6, 0.3)).event == "verify:disagree"  # tracker sure
    v.disagreements = 0
    assert v.judge(found, 0.9, track, 0.8, Evidence(0.44, 0.3)).action == KEEP  # the track passes colour
    v.disagreements = 0
    assert v.judge(found, 0.9, track, 0.8, Evidence(0.7, 0.5)).action == KEEP  # the detection fails it
    v.disagreements = 0
    assert v.judge(found, 0.9, track, 0.8, Evidence(0.6, 0.3, False)).action == KEEP  # template vouches
    v.disagreements = 0
    assert v.judge(found, 0.3, track, 0.8, Evidence(0.6, 0.3)).event == "verify:lookalike"  # unsure detection


def test_a_sure_tracker_off_its_target_is_reinitialised_when_the_template_tells_them_apart() -> None:
    v = Verification(_reinit(verify_failures=2, disagree_conf=0.5, unsure_score=0.9,
                             appearance_max_distance=0.45, verify_interval_s=0.6))
    track, found = Box(100, 100, 20, 50), Box(150, 100, 20, 50)  # apart: the track slid onto a wave

    def judge(track_unlike, target_unlike, score=0.99, now=1.0):  # noqa: ANN001, ANN202
        v.disagreements = 0
        return v.judge(found, 0.9, track, score, Evidence(0.6, 0.3, track_unlike, target_unlike, now))

    # NanoTrack's score stays high on the wave; the template finds the track unlike and the detection like
    assert (judge(True, False).action, judge(True, False).event) == (REINIT, "verify:moved")
    # Without either half of the template's evidence, a sure tracker's disagreement is only counted
    assert judge(True, None).event == "verify:disagree" and v.disagreements == 1
    assert judge(True, True).action == KEEP
    assert judge(None, False).action == KEEP
    assert judge(False, False).action == KEEP
    # the colour checks must agree too: a track that passes its own (0.4 <= 0.45) is not moved
    v.disagreements = 0
    assert v.judge(found, 0.9, track, 0.99, Evidence(0.4, 0.3, True, False, now=1.0)).action == KEEP


def test_a_box_swollen_around_its_detection_is_reinitialised_on_it() -> None:
    v = Verification(_reinit(swollen_ratio=2.0, disagree_conf=0.5, verify_iou=0.1))
    track = Box(100, 100, 40, 100)  # area 4000
    inside = Box(110, 110, 20, 80)  # area 1600, wholly inside: ratio 2.5
    v.new_track(on_detection=False)  # a person's selection: how the detector frames it is not known yet
    assert v.judge(inside, 0.9, track, 0.9).event == "verify:agree" and v.framing == 2.5
    assert v.judge(inside, 0.9, track, 0.9).event == "verify:agree"  # 2.5 < 2 x 2.5: framed as at first
    v.new_track(on_detection=True)  # on a detection's box: ratio 1
    assert v.framing == 1.0
    assert v.judge(inside, 0.3, track, 0.9).event == "verify:agree"  # too unsure a detection to act on
    half_out = Box(130, 110, 20, 80)  # 10 x 80 = 800 of its 1600 inside: not inside
    assert v.judge(half_out, 0.9, track, 0.9).event == "verify:agree"
    assert v.judge(Box(105, 105, 30, 90), 0.9, track, 0.9).event == "verify:agree"  # ratio 1.48 < 2
    assert v.framing == 1.0  # the least of 1 (the detection's box) and the ratios since: 2.5, 2.5, 1.48
    verdict = v.judge(inside, 0.9, track, 0.9)
    assert (verdict.action, verdict.event) == (REINIT, "verify:swollen")
    v.new_track(on_detection=True)
    assert v.judge(Box(90, 90, 60, 120), 0.9, track, 0.9).event == "verify:agree"  # ratio 4000 / 7200
    assert v.framing == pytest.approx(4000 / 7200)
    # the threshold never falls below twice the detection's area: ratio 1.48 is no swelling
    assert v.judge(Box(105, 105, 30, 90), 0.9, track, 0.9).event == "verify:agree"
    off = Verification(_reinit(swollen_ratio=0.0))
    off.new_track(on_detection=True)
    assert off.judge(inside, 0.9, track, 0.9).event == "verify:agree"


def test_a_track_box_out_of_the_target_s_shape_is_reinitialised_on_an_agreeing_detection() -> None:
    v = Verification(_reinit(misshapen_ratio=1.3, disagree_conf=0.5, verify_iou=0.1))
    v.new_track(on_detection=True)
    track = Box(90, 110, 45, 55)  # w / h 0.818; area 2475
    person = Box(100, 100, 25, 80)  # w / h 0.3125: 2.62 times narrower; area 2000; IoU 1375 / 3100 = 0.44
    like = Evidence(target_unlike=False)
    verdict = v.judge(person, 0.9, track, 0.9, like)
    assert (verdict.action, verdict.event) == (REINIT, "verify:misshapen")
    # The template must vouch for the detection; someone near makes it ambiguous; too unsure a detection.
    assert v.judge(person, 0.9, track, 0.9, Evidence()).event == "verify:agree"
    assert v.judge(person, 0.9, track, 0.9, Evidence(target_unlike=True)).event == "verify:agree"
    crowded = Evidence(target_unlike=False, crowded=True)
    assert v.judge(person, 0.9, track, 0.9, crowded).event == "verify:agree"
    assert v.judge(person, 0.3, track, 0.9, like).event == "verify:agree"
    # Shapes within 1.3 times: 30 x 90 (0.333) on the person's 0.3125 is 1.07.
    assert v.judge(person, 0.9, Box(95, 95, 30, 90), 0.9, like).event == "verify:agree"
    # A detection around the track more than 1.5 times as wide may hold someone beside the target: on a
    # 25 x 60 track (w / h 0.417), 60 x 62 around it (1300 of the track's 1500 px inside; w / h 0.968:
    # 2.32 times; IoU 0.33).
    narrow, wide = Box(90, 110, 25, 60), Box(80, 100, 60, 62)
    assert aspect_factor(wide, narrow) == pytest.approx((60 / 62) / (25 / 60))
    assert v.judge(wide, 0.9, narrow, 0.9, like).event == "verify:agree"
    # As wide but beside the track (a tracker lagging a target that grows): 45 x 80 holds 900 of the
    # track's 1500 (w / h 0.5625: 1.35 times; IoU 900 / 4200 = 0.21).
    assert v.judge(Box(100, 100, 45, 80), 0.9, narrow, 0.9, like).event == "verify:misshapen"
    # Around the track but only taller (the legs back in the box): 25 x 90, w / h 0.278, 1.5 times.
    assert v.judge(Box(90, 100, 25, 90), 0.9, narrow, 0.9, like).event == "verify:misshapen"
    off = Verification(_reinit(misshapen_ratio=0.0, disagree_conf=0.5, verify_iou=0.1))
    off.new_track(on_detection=True)
    assert off.judge(person, 0.9, track, 0.9, like).event == "verify:agree"


def test_an_agreeing_detection_inside_a_larger_track_box_sizes_the_published_box() -> None:
    v = Verification(_reinit(refit_ratio=1.2, swollen_ratio=2.0, disagree_conf=0.5, verify_iou=0.1))
    track = Box(100, 100, 40, 100)  # area 4000, centre (120, 150)
    v.new_track(on_detection=False)
    assert v.refit(Box(110, 110, 20, 80), 0.9, track) is None  # how the detector frames it: not known yet
    v.new_track(on_detection=True)  # framing 1
    shorter = Box(105, 100, 30, 60)  # area 1800, ratio 2.2, wholly inside; centre (120, 130)
    fit = v.refit(shorter, 0.9, track)
    assert fit == Fit(0.0, -0.2, 0.75, 0.6)  # 20 px up of 100; 30 / 40 wide, 60 / 100 tall
    # on a later tracker box 80 x 50 at centre (200, 100): 60 x 30 with its centre 10 px up, at (200, 90)
    published = fit.apply(Box(160, 75, 80, 50))
    assert (published.x, published.y, published.w, published.h) == pytest.approx((170, 75, 60, 30))
    assert v.refit(Box(102, 102, 36, 100), 0.9, track) is None  # ratio 4000 / 3600 = 1.11 < 1.2
    assert v.refit(shorter, 0.3, track) is None  # too unsure a detection
    assert v.refit(Box(125, 100, 30, 60), 0.9, track) is None  # 15 x 60 of 30 x 60 inside: not inside
    # wholly inside but in the box's upper-left corner, centre (110, 120): 0.3 of the height up, beyond
    # 0.25: someone beside the target in a swollen box, not the target framed tighter
    assert v.refit(Box(100, 100, 20, 40), 0.9, track) is None
    v.new_track(on_detection=True, area=4400)  # started on a larger box: shrunk since, not grown around
    assert v.refit(shorter, 0.9, track) is None
    v.new_track(on_detection=True, area=4000)  # no larger than the start is enough
    assert v.refit(shorter, 0.9, track) == Fit(0.0, -0.2, 0.75, 0.6)
    # beside the box's middle by 0.125 of its width (5 px): a part of someone else, not the target
    assert v.refit(Box(110, 100, 30, 60), 0.9, track) is None
    v.framing = 2.0  # a selection framed twice as wide as the detector frames the person
    assert v.refit(shorter, 0.9, track) is None  # 2.2 < 1.2 x 2
    loose = Box(110, 110, 20, 40)  # ratio 5 > 2.4: sized as the selection frames it, sqrt(2) larger
    fit = v.refit(loose, 0.9, track)
    assert fit.sw == pytest.approx(2**0.5 * 20 / 40) and fit.sh == pytest.approx(2**0.5 * 40 / 100)
    assert (fit.dx, fit.dy) == (0.0, -0.2)
    off = Verification(_reinit(refit_ratio=0.0))
    off.new_track(on_detection=True)
    assert off.refit(shorter, 0.9, track) is None


def test_verification_loses_only_after_confirmed_misses_of_a_target_the_detector_has_seen() -> None:
    v = Verification(_reinit(confident_score=0.5, absence_checks=2))
    track = Box(100, 100, 20, 50)
    for _ in range(4):  # never confirmed by the detector (too small for it): misses mean nothing
        assert v.judge(None, 0.0, track, 0.1).action == KEEP
    assert v.judge(track, 0.9, track, 0.1).event == "verify:agree" and v.seen
    assert v.judge(None, 0.0, track, 0.1, Evidence(track_distance=0.1)).action == KEEP  # still looks like it
    assert v.judge(None, 0.0, track, 0.1).action == KEEP  # appearance unknown: no evidence either
    assert v.judge(None, 0.0, track, 0.1, Evidence(track_distance=0.8)).action == KEEP  # 1st miss, background
    assert v.judge(None, 0.0, track, 0.1, Evidence(track_distance=0.8)).action == LOSE
    assert v.judge(None, 0.0, None, 0.1).event == "verify:stale"


def test_misses_make_an_absence_only_when_they_span_absence_span_s_unless_the_target_was_leaving() -> None:
    v = Verification(_reinit(confident_score=0.5, absence_checks=2, absence_span_s=0.3))
    track = Box(100, 100, 20, 50)
    assert v.judge(track, 0.9, track, 0.1, Evidence(now=0.5)).event == "verify:agree"

    def miss(now: float, leaving: bool = False) -> str:
        return v.judge(None, 0.0, track, 0.1, Evidence(track_distance=0.8, now=now, leaving=leaving)).event

    # checks asked at once land on nearly the same frame: 0.07 and 0.29 s after the first miss are
    # not yet 0.3 s of absence; 0.30 s is
    assert [miss(1.0), miss(1.07), miss(1.29), miss(1.30)] == ["verify:miss"] * 3 + ["verify:absent"]
    # a target leaving at the frame's edge: the second miss, however soon
    assert [miss(2.0), miss(2.04, leaving=True)] == ["verify:miss", "verify:absent"]
    # a detection in between starts the span afresh
    assert miss(3.0) == "verify:miss"
    assert v.judge(track, 0.9, track, 0.1, Evidence(now=3.1)).event == "verify:agree"
    assert [miss(3.2), miss(3.45), miss(3.55)] == ["verify:miss", "verify:miss", "verify:absent"]


def test_a_miss_on_a_box_smaller_than_miss_min_px_says_nothing() -> None:
    # a 10x15 px wakeboarder (a drone's camera at 640 px): the detector misses him while he is tracked
    v = Verification(_reinit(confident_score=0.5, absence_checks=2, absence_span_s=0.0, miss_min_px=16))
    tiny, small = Box(100, 100, 10, 15), Box(100, 100, 10, 16)
    assert v.judge(tiny, 0.9, tiny, 0.1).event == "verify:agree"  # confirmed: misses could count
    unlike = Evidence(track_unlike=True, track_distance=0.8)
    assert [v.judge(None, 0.0, tiny, 0.1, unlike).action for _ in range(4)] == [KEEP] * 4
    # its longer side at the threshold: the misses count as before, absent at the second
    assert [v.judge(None, 0.0, small, 0.1, unlike).action for _ in range(2)] == [KEEP, LOSE]


def _patch(colour: tuple[int, int, int]) -> np.ndarray:
    frame = np.zeros((100, 200, 3), np.uint8)
    frame[:, :100] = colour
    frame[:, 100:] = (255 - colour[0], 128, 30)
    return frame


def test_appearance_keeps_several_views_and_measures_to_the_nearest() -> None:
    model = AppearanceModel(max_distance=0.45)
    red, blue = _patch((0, 0, 255)), _patch((255, 0, 0))
    left = Box(10, 10, 60, 60)
    model.learn(red, left)
    assert len(model.views) == 1 and model.distance(red, left) == pytest.approx(0.0, abs=1e-6)
    assert model.distance(blue, left) > 0.9
    model.learn(blue, left)  # another side of the athlete: a second view
    assert len(model.views) == 2 and model.distance(blue, left) == pytest.approx(0.0, abs=1e-6)


def test_shape_and_crop_helpers() -> None:
    assert similar_shape(Box(0, 0, 20, 50), Box(0, 0, 22, 50))
    assert not similar_shape(Box(0, 0, 33, 32), Box(0, 0, 32, 105))  # a whole person is not a face
    assert crop_around(Box(5, 5, 10, 10), 1280, 720, 416) == (0, 0, 416, 416)
    assert crop_around(Box(1270, 700, 10, 10), 1280, 720, 416) == (864, 304, 1280, 720)
    assert crop_around(Box(600, 300, 10, 10), 320, 240, 416) == (0, 0, 320, 240)


def test_pick_target_verify_takes_the_best_continuation_and_acquire_needs_the_look() -> None:
    frame = _patch((0, 0, 255))
    track = Box(20, 20, 30, 60)
    near, other = Detection(Box(22, 20, 30, 60), 0, 0.8), Detection(Box(120, 20, 30, 60), 0, 0.95)
    model = AppearanceModel(max_distance=0.45)
    got = pick_target([other, near], DetectionRequest(1, VERIFY, track), frame, (0,), model)
    assert got is near and len(model.views) == 1  # an agreeing check teaches the template
    # Acquisition: the other person is within the gate but looks different: not taken.
    lost = DetectionRequest(2, ACQUIRE, track, lost_s=1.0)
    assert pick_target([other], lost, frame, (0,), model) is None
    assert pick_target([other, near], lost, frame, (0,), model) is near


def test_a_check_takes_a_detection_of_the_targets_shape_or_the_tracks() -> None:
    frame = np.zeros((200, 400, 3), np.uint8)
    frame[:, :, 2] = 255
    model = AppearanceModel(max_distance=0.45)
    for _ in range(3):
        model.learn(frame, Box(100, 50, 20, 40))  # the target learnt upright: aspect 0.5
    drifted = Box(100, 60, 40, 20)  # the track slid onto a wave: aspect 2
    rider = Detection(Box(125, 50, 20, 40), 0, 0.9)  # aspects 0.5 / 2: a factor 4 from the track's
    assert not similar_shape(rider.box, drifted)
    check = DetectionRequest(1, VERIFY, drifted, learn=False)
    assert pick_target([rider], check, frame, (0,), model) is rider  # the target's own shape
    assert pick_target([rider], check, frame, (0,), AppearanceModel(0.45)) is None  # nothing learnt
    fallen = Detection(Box(98, 62, 42, 20), 0, 0.9)  # the rider in the water, tracked as he fell
    assert pick_target([fallen], check, frame, (0,), model) is fallen  # the track's shape
    odd = Detection(Box(110, 40, 12, 60), 0, 0.9)  # aspect 0.2: neither's
    assert pick_target([odd], check, frame, (0,), model) is None


def test_acquisition_skips_the_detection_the_tracker_refused() -> None:
    frame = _patch((0, 0, 255))
    track = Box(20, 20, 30, 60)
    model = AppearanceModel(max_distance=1.0)  # the colour tells nobody apart here
    model.learn(frame, track)
    near, beside = Detection(Box(24, 20, 30, 60), 0, 0.9), Detection(Box(60, 20, 30, 60), 0, 0.8)
    lost = DetectionRequest(2, ACQUIRE, track, lost_s=1.0)
    assert pick_target([near, beside], lost, frame, (0,), model) is near
    refused = DetectionRequest(3, ACQUIRE, track, lost_s=1.0, exclude=Box(25, 21, 30, 60))  # near, moved
    assert pick_target([near, beside], refused, frame, (0,), model) is beside
    # Nobody else qualifies (the far one is outside the gate of 2 diagonals, 134 px): the refused one
    # is offered again, for the tracker to judge afresh on this frame (the target coming out of cover).
    far = Detection(Box(300, 20, 30, 60), 0, 0.95)  # 280 px away: outside the gate
    assert pick_target([near, far], refused, frame, (0,), model) is near
    assert pick_target([far], refused, frame, (0,), model) is None


def test_an_acquisition_answer_ranks_its_candidates_with_the_refused_one_last() -> None:
    from flycamd.daemon.detector import DetectorService, rank_candidates

    frame = np.zeros((200, 400, 3), np.uint8)
    frame[:, :, 2] = 255
    track = Box(20, 20, 30, 60)  # diagonal 67 px: the gate at lost_s 1 (growth 0.5/s) is 3 of them, 201 px
    model = AppearanceModel(max_distance=1.0)  # the colour tells nobody apart here
    model.learn(frame, track)
    near = Detection(Box(24, 20, 30, 60), 0, 0.9)
    beside = Detection(Box(90, 20, 30, 60), 0, 0.8)
    far = Detection(Box(300, 20, 30, 60), 0, 0.95)  # 280 px away: outside the gate
    lost = DetectionRequest(2, ACQUIRE, track, lost_s=1.0)
    assert rank_candidates([far, beside, near], lost, frame, (0,), model, 0.5) == [near, beside]
    refused = DetectionRequest(3, ACQUIRE, track, lost_s=1.0, exclude=Box(25, 21, 30, 60))
    assert rank_candidates([far, beside, near], refused, frame, (0,), model, 0.5) == [beside, near]

    class Scripted:  # a detector that finds these three on any image
        input_size = 416

        def detect(self, image: np.ndarray) -> list:
            return [far, beside, near]

    service = DetectorService(Scripted(), DaemonConfig())
    service.appearance = model
    answer = service.answer(DetectionRequest(3, ACQUIRE, track, 1.0, True, exclude=Box(25, 21, 30, 60)),
                            7, frame, 1.0)
    assert answer.target == beside.box and answer.others == (near.box,)
    check = service.answer(DetectionRequest(4, VERIFY, track, 0.0, True), 8, frame, 1.1)
    assert check.target == near.box and check.others == ()  # nobody else overlaps the track (20-50 px)
    crossing = Detection(Box(45, 30, 30, 60), 0, 0.6)  # x 45-75: overlaps the track and `near` (24-54)
    scripted = [far, beside, near, crossing]
    service.detector.detect = lambda image: scripted
    check = service.answer(DetectionRequest(5, VERIFY, track, 0.0, True), 9, frame, 1.2)
    assert check.target == near.box and check.others == (crossing.box,)  # beside (90-120) is not near


def test_the_acquisition_gate_reaches_as_far_as_the_target_can_have_moved() -> None:
    frame = np.zeros((200, 400, 3), np.uint8)
    frame[:, :, 2] = 255
    track = Box(20, 20, 30, 40)  # diagonal 50: the gate at lost_s 0 is 2 diagonals, 100 px
    model = AppearanceModel(max_distance=1.0)
    model.learn(frame, track)
    ahead = Detection(Box(170, 20, 30, 40), 0, 0.9)  # 150 px on
    assert pick_target([ahead], DetectionRequest(2, ACQUIRE, track), frame, (0,), model) is None
    reach = DetectionRequest(2, ACQUIRE, track, reach_px=49.0)  # 100 + 49 < 150
    assert pick_target([ahead], reach, frame, (0,), model) is None
    reach = DetectionRequest(2, ACQUIRE, track, reach_px=51.0)
    assert pick_target([ahead], reach, frame, (0,), model) is ahead


def test_the_acquisition_gate_is_also_centred_where_the_target_was_last_placed() -> None:
    frame = np.zeros((200, 400, 3), np.uint8)
    frame[:, :, 2] = 255
    drifted = Box(20, 20, 30, 40)  # the tracker's last box, off the target; diagonal 50: gate 100 px
    placed = Box(200, 20, 30, 40)  # the last agreeing check's detection
    model = AppearanceModel(max_distance=1.0)
    model.learn(frame, placed)
    back = Detection(Box(260, 20, 30, 40), 0, 0.9)  # 240 px from the last box, 60 px from the placed one
    assert pick_target([back], DetectionRequest(2, ACQUIRE, drifted), frame, (0,), model) is None
    both = DetectionRequest(2, ACQUIRE, drifted, placed=placed)
    assert pick_target([back], both, frame, (0,), model) is back
    beyond = Detection(Box(330, 20, 30, 40), 0, 0.9)  # 130 px from the placed box: outside both gates
    assert pick_target([beyond], both, frame, (0,), model) is None
    near_last = Detection(Box(80, 20, 30, 40), 0, 0.9)  # 60 px from the last box: its gate still counts
    assert pick_target([near_last], both, frame, (0,), model) is near_last


def test_the_targets_shape_is_the_median_aspect_of_boxes_not_cut_by_the_frame_edge() -> None:
    frame = np.zeros((200, 200, 3), np.uint8)
    frame[:, :, 2] = 255
    model = AppearanceModel(max_distance=0.45)
    assert model.shape is None
    for w in (20, 30, 25):  # aspects 0.4, 0.6, 0.5: median 0.5
        model.learn(frame, Box(50, 50, w, 50))
    model.learn(frame, Box(50, 170, 30, 30))  # cut by the bottom edge: a partial view
    model.learn(frame, Box(60, 60, 50, 50))  # one odd box (aspect 1) barely moves the median
    assert model.shape.w / model.shape.h == pytest.approx(0.55)  # median of 0.4, 0.5, 0.6, 1.0


def test_a_search_without_a_last_box_looks_at_the_frame_centre_at_native_resolution() -> None:
    from flycamd import detectors
    from flycamd.daemon.detector import DetectorService

    class Spy:  # the built-in HOG people detector, recording what it is shown
        def __init__(self) -> None:
            self.inner, self.shown, self.input_size = detectors.create_detector("hog"), [], 416

        def detect(self, image: np.ndarray) -> list:
            self.shown.append(image.copy())
            return self.inner.detect(image)

    spy = Spy()
    service = DetectorService(spy, DaemonConfig())
    frame = np.random.default_rng(1).integers(0, 256, (720, 1280, 3), dtype=np.uint8)
    service.detect(frame, DetectionRequest(1, ACQUIRE, None, full_frame=False))
    service.detect(frame, DetectionRequest(2, ACQUIRE, None, full_frame=True))
    centre, whole = spy.shown
    assert np.array_equal(centre, frame[152:568, 432:848])  # 416 x 416 about (640, 360)
    assert np.array_equal(whole, frame)


def test_a_first_search_takes_a_person_anywhere_else_the_first_class_found_at_the_frame_centre() -> None:
    from flycamd.daemon.detector import DetectorService

    frame = np.zeros((240, 320, 3), np.uint8)  # smaller than the crop: the centre crop is the frame
    car = Detection(Box(10, 100, 90, 40), 2, 0.9)
    bike = Detection(Box(150, 100, 30, 35), 1, 0.6)  # a rider in the air, boxed with the bike
    spectator = Detection(Box(250, 90, 15, 40), 0, 0.45)

    class Scripted:  # a detector that finds these on any image
        input_size = 416
        found: list = []

        def detect(self, image: np.ndarray) -> list:
            return list(self.found)

    service = DetectorService(Scripted(), DaemonConfig())  # detector.classes [0, 1, 2, 3]
    centre = DetectionRequest(1, ACQUIRE, None, full_frame=False)
    whole = DetectionRequest(2, ACQUIRE, None, full_frame=True)
    Scripted.found = [car, bike]  # no person: the bicycle (class 1) comes before the car (class 2)
    assert service.answer(centre, 1, frame, 0.0).target == bike.box
    assert service.answer(whole, 2, frame, 0.1).target is None  # the whole frame: a person or nobody
    Scripted.found = [car]
    assert service.answer(centre, 3, frame, 0.2).target == car.box
    Scripted.found = [car, bike, spectator]  # a person, however unsure, comes first
    assert service.answer(centre, 4, frame, 0.3).target == spectator.box
    assert service.answer(whole, 5, frame, 0.4).target == spectator.box
    Scripted.found = []
    assert service.answer(centre, 6, frame, 0.5).target is None


def test_someone_else_found_while_neither_template_vouches_for_the_track_counts_as_a_miss() -> None:
    v = Verification(_reinit(confident_score=0.5, absence_checks=2, absence_span_s=0.15,
                             verify_interval_s=0.6, verify_failures=2, disagree_conf=0.5))
    track = Box(100, 100, 20, 50)
    assert v.judge(track, 0.9, track, 0.1, Evidence(now=0.5)).event == "verify:agree"
    beside = Box(125, 100, 20, 50)  # a companion beside the track (IoU 0): a look-alike
    near = Box(118, 100, 20, 50)  # overlapping the track, IoU 2 x 50 / (2 x 1000 - 100) = 0.053 < verify_iou
    assert track.iou(near) == pytest.approx(100 / 1900) and track.iou(beside) == 0.0

    def check(box: Box, now: float, track_d: float = 0.6, target_unlike: bool | None = True):  # noqa: ANN202
        evidence = Evidence(track_distance=track_d, target_distance=0.7, track_unlike=True,
                            target_unlike=target_unlike, now=now)
        return v.judge(box, 0.9, track, 0.1, evidence)

    # the track unlike the target in both templates (grey unlike, colour 0.6 > 0.45) and the detection
    # unlike it: two such answers 0.15 s apart are an absence, whether the detection touches the track
    assert [check(beside, 1.0).event, check(beside, 1.1).event, check(beside, 1.2).event] == \
        ["verify:lookalike", "verify:lookalike", "verify:absent"]
    assert check(near, 2.0).action == KEEP and check(near, 2.2).event == "verify:absent"
    # a plain miss and such an answer count together
    plain = Evidence(track_distance=0.6, track_unlike=True, now=3.0)
    assert v.judge(None, 0.0, track, 0.1, plain).action == KEEP
    assert check(beside, 3.2).event == "verify:absent"
    # someone farther than the track's longer side (50 px) from it is not beside it: no miss
    far = Box(100, 151, 20, 50)  # centres 51 px apart
    assert [check(far, 3.5).event, check(far, 3.7).event] == ["verify:lookalike"] * 2
    # the detector's colour check vouches for the track (0.3 <= 0.45): a look-alike, no miss
    assert [check(beside, 4.0, track_d=0.3).event, check(beside, 4.5, track_d=0.3).event] == \
        ["verify:lookalike"] * 2
    # the template does not find the detection unlike: a disagreement, counted once per interval
    assert [check(near, t, target_unlike=None).action for t in (5.0, 5.1, 5.7)] == [KEEP, KEEP, REINIT]
    # the misses start afresh after an agreeing detection
    assert check(near, 6.0).action == KEEP
    assert v.judge(track, 0.9, track, 0.1, Evidence(now=6.1)).action == KEEP
    assert check(near, 6.2).action == KEEP
