"""The tracker process's logic (TrackerLoop) in-process on real frames, against an independent plain loop.

Latency compensation must give exactly what a plain loop gives that initialises the same tracker on the
detection's frame and updates it through every frame since; beyond the catch-up bound it initialises
on the newest frame with the detected box.
"""

from __future__ import annotations

import queue
import time

import cv2
import pytest

from flycamd import trackers
from flycamd.config import replace_path
from flycamd.core import Box, TrackState
from flycamd.daemon.detector import ACQUIRE, VERIFY, DetectionAnswer, DetectionRequest
from flycamd.daemon.records import RecordBoard, resume_selection
from flycamd.daemon.ring import FrameRing
from flycamd.daemon.settings import DaemonConfig
from flycamd.daemon.tracker import ANSWER_MAILBOX, REQUEST_MAILBOX, TrackerLoop


@pytest.fixture(scope="module")
def clip(data_dir):  # noqa: ANN001, ANN201
    """The first 60 frames of TLD pedestrian2 and its ground truth (read here, independently)."""
    cap = cv2.VideoCapture(str(data_dir / "seedfmt" / "Pedestrian2.mp4"))
    frames = []
    while len(frames) < 60:
        ok, frame = cap.read()
        assert ok
        frames.append(frame)
    cap.release()
    gt = {}
    for line in (data_dir / "seedfmt" / "Pedestrian2.csv").read_text().splitlines()[1:]:
        f, x, y, w, h = (float(v) for v in line.split(";"))
        gt[int(f)] = Box(x * 320, y * 240, w * 320, h * 240)
    return frames, gt


def _cfg(**changes) -> DaemonConfig:  # noqa: ANN003
    cfg = DaemonConfig()
    cfg = replace_path(cfg, "tracker.name", "csrt")
    for key, value in changes.items():
        cfg = replace_path(cfg, key.replace("__", "."), value)
    return cfg


@pytest.fixture
def ring():  # noqa: ANN201
    r = FrameRing.create(slots=32, width=320, height=240)
    yield r
    r.close()


def _feed(ring: FrameRing, frames, upto: int) -> None:  # noqa: ANN001
    while ring.latest < upto:
        ring.write(frames[ring.latest], time.monotonic())


def _answer(loop: TrackerLoop, ring: FrameRing, purpose: int, frame_index: int, target: Box | None,
            track_distance: float = -1.0) -> None:
    rid = 1000 + frame_index + purpose
    loop.pending = (rid, purpose, time.monotonic())
    DetectionAnswer(
        rid, purpose, frame_index, time.monotonic() - 0.2, 1 if target else 0, target, 0.9, 0.1,
        track_distance,
    ).post(ring.mailbox(ANSWER_MAILBOX))


def _plain(frames, box: Box, first: int, last: int) -> Box:  # noqa: ANN001
    tracker = trackers.create("csrt")
    tracker.init(frames[first - 1], box)
    result = None
    for i in range(first + 1, last + 1):
        result = tracker.update(frames[i - 1])
    return result.box


def test_detection_on_an_old_frame_is_caught_up_to_the_newest(clip, ring):
    frames, gt = clip
    records = []
    loop = TrackerLoop(_cfg(reinit__max_catchup_frames=8), ring, records.append)
    _feed(ring, frames, 3)
    assert loop.step(0.5).state == TrackState.SEARCHING and records[-1].box is None
    request = DetectionRequest.take(ring.mailbox(REQUEST_MAILBOX))
    assert request is not None and request.purpose == ACQUIRE and request.box is None
    _feed(ring, frames, 10)
    _answer(loop, ring, ACQUIRE, 4, gt[4])  # the detector worked on frame 4; frame 10 is the newest
    record = loop.step(0.5)
    assert record.frame_index == 10 and record.state == TrackState.TRACKING and record.ok
    assert record.box == _plain(frames, gt[4], 4, 10)
    assert record.box.iou(gt[10]) > 0.5
    # Tracking continues on the next frames from the caught-up tracker.
    _feed(ring, frames, 11)
    assert loop.step(0.5).box.iou(gt[11]) > 0.5


def test_beyond_the_catch_up_bound_the_newest_frame_takes_the_detected_box(clip, ring):
    frames, gt = clip
    loop = TrackerLoop(_cfg(reinit__max_catchup_frames=3), ring, lambda r: None)
    _feed(ring, frames, 2)
    loop.step(0.5)
    _feed(ring, frames, 20)
    _answer(loop, ring, ACQUIRE, 5, gt[5])
    record = loop.step(0.5)
    assert record.frame_index == 20 and record.box == gt[5].clipped(320, 240)


def test_stop_and_select_from_the_ground_station(clip, ring):
    frames, gt = clip
    selections: queue.Queue = queue.Queue()
    loop = TrackerLoop(_cfg(), ring, lambda r: None, selections)
    _feed(ring, frames, 1)
    loop.step(0.5)
    before = ring.mailbox(REQUEST_MAILBOX).peek()[0]
    selections.put(("stop",))
    _feed(ring, frames, 2)
    assert loop.step(0.5).state == TrackState.SEARCHING
    _feed(ring, frames, 4)
    loop.step(0.5)
    assert ring.mailbox(REQUEST_MAILBOX).peek()[0] == before  # stopped: no detection requests
    rel = gt[5].to_relative(320, 240)
    selections.put(("select", rel))
    _feed(ring, frames, 5)
    record = loop.step(0.5)
    assert record.state == TrackState.TRACKING
    assert record.box == Box.from_relative(*rel, 320, 240).clipped(320, 240)


def test_verification_reinitialises_on_confident_disagreement_ignores_lookalikes_and_loses_on_absence(
        clip, ring):
    frames, gt = clip
    loop = TrackerLoop(
        # checks every millisecond: the test's answers come faster than any interval, and a disagreement
        # counts at most once per interval; the misses' span (tests/test_daemon_policy.py) is not asked for
        _cfg(reinit__verify_failures=2, reinit__absence_checks=2, reinit__verify_iou=0.3,
             reinit__verify_interval_s=0.001, reinit__absence_span_s=0.0,
             tracker__initial_box=list(gt[1].to_relative(320, 240))),
        ring,
        lambda r: None,
    )
    _feed(ring, frames, 1)
    assert loop.step(0.5).state == TrackState.TRACKING
    _feed(ring, frames, 2)
    _answer(loop, ring, VERIFY, 2, gt[2])  # the detector confirms the selected target
    assert loop.step(0.5).state == TrackState.TRACKING
    elsewhere = Box(10, 10, 20, 50)  # a look-alike far from the track: never taken while tracked
    for i in (3, 4, 5):
        _feed(ring, frames, i)
        _answer(loop, ring, VERIFY, i, elsewhere)
        record = loop.step(0.5)
        assert record.state == TrackState.TRACKING and record.box.iou(elsewhere) == 0.0
    def beside(i: int) -> Box:  # overlapping the track but off it: the tracker drifted
        return Box(gt[i].x + 0.6 * gt[i].w, gt[i].y, gt[i].w, gt[i].h)
    _feed(ring, frames, 6)
    _answer(loop, ring, VERIFY, 6, beside(6))
    assert loop.step(0.5).box != beside(6)  # one disagreement is tolerated
    _feed(ring, frames, 7)
    _answer(loop, ring, VERIFY, 7, gt[7])  # an agreeing check resets the count
    loop.step(0.5)
    for i in (8, 9):
        _feed(ring, frames, i)
        _answer(loop, ring, VERIFY, i, beside(i))
        record = loop.step(0.5)
    assert record.state == TrackState.TRACKING and record.box.iou(beside(9)) > 0.999  # init on frame 9
    for i in (10, 11):  # csrt reports no score: two checks without the target, on a box that no
        _feed(ring, frames, i)  # longer looks like it (appearance distance 0.9), are an absence
        _answer(loop, ring, VERIFY, i, None, track_distance=0.9)
        record = loop.step(0.5)
    assert record.state == TrackState.LOST and record.box is None
    request = DetectionRequest.take(ring.mailbox(REQUEST_MAILBOX))
    assert request.purpose == ACQUIRE and request.box is not None  # gated by the last box


def test_a_restarted_tracker_ignores_the_initial_box_and_keeps_the_last_box(clip, ring):
    frames, gt = clip
    cfg = _cfg(tracker__initial_box=list(gt[1].to_relative(320, 240)))
    first = TrackerLoop(cfg, ring, lambda r: None)
    _feed(ring, frames, 1)
    first.step(0.5)
    _feed(ring, frames, 2)
    last = first.step(0.5).box
    second = TrackerLoop(cfg, ring, lambda r: None)  # as after a SIGKILL of the tracker process
    _feed(ring, frames, 3)
    record = second.step(0.5)
    assert record.state == TrackState.SEARCHING and record.box is None
    assert second.last_box == last and second.ever_tracked


def test_a_restarted_tracker_asks_for_its_predecessors_target_not_a_new_one(clip, ring):
    """The detector process outlives a killed tracker and forgets what it learnt of the target when a
    request carries another target id: the restarted tracker carries the id on (the configured box was
    selection 1, a ground-station selection makes it 2)."""
    frames, gt = clip
    cfg = _cfg(tracker__initial_box=list(gt[1].to_relative(320, 240)))
    requests = ring.mailbox(REQUEST_MAILBOX)
    first = TrackerLoop(cfg, ring, lambda r: None)
    _feed(ring, frames, 1)
    first.step(0.5)
    second = TrackerLoop(cfg, ring, lambda r: None)  # as after a SIGKILL of the tracker process
    _feed(ring, frames, 2)
    second.step(0.5)  # searching: it asks at once, gated by the last box
    request = DetectionRequest.take(requests)
    assert request.purpose == ACQUIRE and request.target_id == 1
    selections: queue.Queue = queue.Queue()
    selections.put(("select", gt[3].to_relative(320, 240)))
    third = TrackerLoop(cfg, ring, lambda r: None, selections)
    _feed(ring, frames, 3)
    assert third.step(0.5).state == TrackState.TRACKING
    fourth = TrackerLoop(cfg, ring, lambda r: None)
    _feed(ring, frames, 4)
    fourth.step(0.5)
    request = DetectionRequest.take(requests)
    assert request.purpose == ACQUIRE and request.target_id == 2


def test_a_restarted_tracker_resumes_the_last_good_track_on_its_frame(clip, ring):
    """The supervisor hands a restarted tracker its predecessor's newest record (box and frame) as a
    `resume` selection: it initialises on that frame and catches up, i.e. it keeps the same person."""
    frames, gt = clip
    cfg = _cfg(tracker__initial_box=list(gt[1].to_relative(320, 240)))
    board = RecordBoard(ring)
    first = TrackerLoop(cfg, ring, board.post)
    for i in range(1, 6):
        _feed(ring, frames, i)
        last = first.step(0.5)
    assert last.state == TrackState.TRACKING and last.frame_index == 5
    died_at = time.monotonic()  # the tracker dies here
    assert resume_selection(ring, died_at + 5.0) is None  # a record older than a second: no resume
    selection = resume_selection(ring, died_at)
    assert selection[0] == "resume" and selection[2] == 5
    selections: queue.Queue = queue.Queue()
    selections.put(selection)
    second = TrackerLoop(cfg, ring, board.post, selections)
    _feed(ring, frames, 15)  # frames went by while the new process started
    record = second.step(0.5)
    assert record.frame_index == 15 and record.state == TrackState.TRACKING
    resumed = Box.from_relative(*selection[1], 320, 240)
    assert record.box == _plain(frames, resumed, 5, 15)
    assert record.box.iou(gt[15]) > 0.5
    # The frames that came during the catch-up are taken one by one (not skipped to the newest).
    _feed(ring, frames, 19)
    assert [second.step(0.5).frame_index for _ in range(4)] == [16, 17, 18, 19]
    # A record that was not tracking hands nothing over.
    second.run.select(("stop",))
    _feed(ring, frames, 20)
    second.step(0.5)
    assert resume_selection(ring, time.monotonic()) is None


def test_the_initial_box_refers_to_frame_1_even_when_the_tracker_starts_later(clip, ring):
    """A tracker that starts late (process start-up) initialises on frame 1 and catches up."""
    frames, gt = clip
    box = gt[1]
    loop = TrackerLoop(_cfg(tracker__initial_box=list(box.to_relative(320, 240))), ring, lambda r: None)
    _feed(ring, frames, 20)  # 19 frames went by before the first step (more than max_catchup_frames)
    record = loop.step(0.5)
    assert record.frame_index == 20 and record.state == TrackState.TRACKING
    # The same as a plain loop started on frame 1 with the (relative -> pixel round-tripped) box.
    assert record.box == _plain(frames, Box.from_relative(*box.to_relative(320, 240), 320, 240), 1, 20)
    assert record.box.iou(gt[20]) > 0.5


def test_the_tracker_updates_on_its_own_copy_even_when_the_capture_laps_the_slot_under_it(clip, ring):
    """A zero-copy ring view would be overwritten while the tracker works on it (the capture laps the
    ring during a slow update or catch-up): the update must see the frame as it was read."""
    frames, gt = clip
    loop = TrackerLoop(_cfg(reinit__max_catchup_frames=8), ring, lambda r: None)
    _feed(ring, frames, 3)
    loop.step(0.5)
    _feed(ring, frames, 10)
    _answer(loop, ring, ACQUIRE, 4, gt[4])
    assert loop.step(0.5).box == _plain(frames, gt[4], 4, 10)
    _feed(ring, frames, 11)
    process = loop.run.process
    black = frames[0] * 0

    def lapped_then_process(index, frame):  # noqa: ANN001, ANN202
        for _ in range(ring.slots):  # the writer laps every slot, frame 11's included
            ring.write(black, time.monotonic())
        assert not ring.holds(11)
        return process(index, frame)

    loop.run.process = lapped_then_process
    record = loop.step(0.5)
    assert record.frame_index == 11
    assert record.box == _plain(frames, gt[4], 4, 11)  # tracked on frame 11, not on the black overwrite


def test_the_warm_up_runs_one_tracker_on_a_frame_of_the_sources_size_and_leaves_the_run_as_it_was(
        models_dir) -> None:
    from flycamd.daemon.trackrun import TrackRun

    calls = []

    class Spy:  # real NanoTrack, recording what it is given
        def __init__(self) -> None:
            self.inner = trackers.create("nano")
            calls.append("create")

        def init(self, frame, box) -> None:  # noqa: ANN001
            calls.append(("init", frame.shape, box))
            self.inner.init(frame, box)

        def update(self, frame):  # noqa: ANN001, ANN201
            calls.append(("update", frame.shape))
            return self.inner.update(frame)

    posted = []

    class Link:
        def post(self, request) -> None:  # noqa: ANN001
            posted.append(request)

        def take(self) -> None:
            return None

    cfg = replace_path(DaemonConfig(), "tracker.name", "nano")
    run = TrackRun(cfg, lambda k: None, Link(), clock=lambda: 0.0, make_tracker=Spy)
    assert run.warm_up(1280, 720) >= 0.0
    assert calls == ["create", ("init", (720, 1280, 3), Box(608, 296, 64, 128)), ("update", (720, 1280, 3))]
    assert run.tracker is None and run.state == TrackState.SEARCHING and posted == []
    calls.clear()
    run.warm_up(320, 240)  # a small frame: the box at most a quarter of its height
    assert calls[1] == ("init", (240, 320, 3), Box(128, 90, 64, 60))
