"""The shared-memory ring and mailboxes: indices, laps, torn reads, messages, across a real process."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest

from flycamd.core import Box
from flycamd.daemon.detector import ACQUIRE, VERIFY, DetectionAnswer, DetectionRequest
from flycamd.daemon.ring import CONSUMED, FrameRing


@pytest.fixture
def ring():  # noqa: ANN201
    r = FrameRing.create(slots=4, width=8, height=6)
    yield r
    r.close()


def _frame(value: int) -> np.ndarray:
    return np.full((6, 8, 3), value, np.uint8)


def test_frames_are_numbered_from_1_and_lapped(ring):
    assert ring.latest == 0 and ring.read_latest() is None
    for i in range(1, 7):
        assert ring.write(_frame(i), 100.0 + i) == i
    assert ring.latest == 6
    # 4 slots: frames 3..6 are still there, 1 and 2 were overwritten (slot = index % 4).
    assert [i for i in range(1, 7) if ring.holds(i)] == [3, 4, 5, 6]
    assert ring.read(2) is None
    frame, ts = ring.read(5)
    assert ts == 105.0 and int(frame[0, 0, 0]) == 5
    index, frame, ts = ring.read_latest()
    assert (index, ts, int(frame[3, 3, 2])) == (6, 106.0, 6)


def test_copy_is_private_and_view_is_not(ring):
    ring.write(_frame(7), 1.0)
    copy, _ = ring.read(1)
    view, _ = ring.view(1)
    ring.frames[1][...] = 9
    assert int(copy[0, 0, 0]) == 7 and int(view[0, 0, 0]) == 9


def test_frame_being_written_is_not_returned(ring):
    ring.write(_frame(1), 1.0)
    ring.meta[16 + 1] = -1  # what the writer sets while it copies a frame into slot 1
    assert ring.read(1) is None and not ring.holds(1)


def test_other_sizes_are_resized_into_the_slot(ring):
    ring.write(np.zeros((12, 16, 3), np.uint8), 1.0)
    assert ring.read(1)[0].shape == (6, 8, 3)


def test_lossless_writer_waits_for_the_tracker(ring):
    for i in range(1, 3):
        ring.write(_frame(i), float(i))
    stop = mp.Event()
    # slots - 2 = 2 frames ahead of the consumer at most
    assert ring.wait_for_room(3, stop, timeout_s=0.05) is False
    ring.meta[CONSUMED] = 1
    assert ring.wait_for_room(3, stop, timeout_s=0.05) is True


def test_mailbox_messages_and_sequence(ring):
    box = ring.mailbox(0)
    assert box.peek() == (0, pytest.approx(np.zeros(31)))
    box.post([1.5, 2.5])
    seq, payload = box.peek()
    assert seq == 2 and list(payload[:3]) == [1.5, 2.5, 0.0]
    box.post([3.0])
    assert box.peek()[0] == 4
    box._cells[0] = 5  # a writer died between its two sequence updates
    assert box.peek() is None
    box.post([4.0])
    assert box.peek()[0] == 8 and box.peek()[1][0] == 4.0


def test_detection_request_and_answer_round_trip(ring):
    DetectionRequest(17, VERIFY, Box(1, 2, 3, 4)).post(ring.mailbox(0))
    assert DetectionRequest.take(ring.mailbox(0)) == DetectionRequest(17, VERIFY, Box(1, 2, 3, 4))
    refused = DetectionRequest(18, ACQUIRE, Box(1, 2, 3, 4), 1.5, True, 3, False, Box(9, 10, 11, 12), 37.5,
                               Box(5, 6, 7, 8), True)
    refused.post(ring.mailbox(0))
    assert DetectionRequest.take(ring.mailbox(0)) == refused  # every field, in 20 of the mailbox's 31 cells
    DetectionRequest(19, ACQUIRE, None, 2.0, True).post(ring.mailbox(0))
    assert DetectionRequest.take(ring.mailbox(0)) == DetectionRequest(19, ACQUIRE, None, 2.0, True)
    answer = DetectionAnswer(17, VERIFY, 42, 12.25, 3, Box(5, 6, 7, 8), 0.75, 0.031)
    answer.post(ring.mailbox(1))
    assert DetectionAnswer.take(ring.mailbox(1)) == answer
    searched = DetectionAnswer(19, ACQUIRE, 44, 13.5, 3, Box(5, 6, 7, 8), 0.75, 0.031, -1.0, -1.0,
                               (Box(1, 2, 3, 4), Box(9, 10, 11, 12)))
    searched.post(ring.mailbox(1))
    assert DetectionAnswer.take(ring.mailbox(1)) == searched  # with its two next candidates
    DetectionAnswer(18, 0, 43, 13.0, 0, None, 0.0, 0.02).post(ring.mailbox(1))
    assert DetectionAnswer.take(ring.mailbox(1)).target is None


def _child_writes(spec) -> None:  # noqa: ANN001
    ring = FrameRing.attach(spec)
    ring.write(np.full((6, 8, 3), 200, np.uint8), 55.5)
    ring.mailbox(2).post([9.0, 8.0])
    ring.close()


def test_another_process_sees_the_same_ring(ring):
    proc = mp.get_context("spawn").Process(target=_child_writes, args=(ring.spec,))
    proc.start()
    proc.join(30)
    assert proc.exitcode == 0
    index, frame, ts = ring.read_latest()
    assert (index, ts, int(frame.mean())) == (1, 55.5, 200)
    assert list(ring.mailbox(2).peek()[1][:2]) == [9.0, 8.0]
