"""Motion-compensated search (`flycamd.trackers.motion.SearchShift`) around real OpenCV trackers."""

from __future__ import annotations

import numpy as np
import pytest

from flycamd import trackers
from flycamd.core import Box
from flycamd.trackers.motion import SearchShift, translated

SIDE = 24


def _accelerating_square(v0: float = 4.0, acc: float = 1.5, width: int = 640, height: int = 480):
    """A three-colour square moving right, `v0` px on the first frame and `acc` px faster on each one
    after, over a fixed low-contrast noise background, until it reaches the frame's right edge."""
    rng = np.random.default_rng(1)
    background = (rng.integers(0, 256, (height, width, 3), dtype=np.uint8) // 4 + 96).astype(np.uint8)
    patch = np.zeros((SIDE, SIDE, 3), np.uint8)
    patch[:, : SIDE // 2], patch[:, SIDE // 2:] = (255, 40, 40), (40, 40, 255)
    patch[SIDE // 3: 2 * SIDE // 3] = (40, 255, 40)
    frames, boxes, x, v, y = [], [], 20.0, v0, height // 2 - SIDE // 2
    while x + SIDE < width:
        frame, xi = background.copy(), int(round(x))
        frame[y: y + SIDE, xi: xi + SIDE] = patch
        frames.append(frame)
        boxes.append(Box(xi, y, SIDE, SIDE))
        x, v = x + v, v + acc
    return frames, boxes


def _ious(tracker, frames, boxes):
    tracker.init(frames[0], boxes[0])
    out = []
    for frame, truth in zip(frames[1:], boxes[1:], strict=True):
        box = tracker.update(frame).box
        out.append(0.0 if box is None else box.iou(truth))
    return out


def test_translated_moves_pixels_by_the_offset_and_repeats_the_edge():
    frame = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    out = translated(frame, 2, -1)  # pixel (u, v) is the frame's (u + 2, v - 1)
    assert out.shape == frame.shape
    assert np.array_equal(out[1, 0], frame[0, 2])
    assert np.array_equal(out[3, 2], frame[2, 4])
    assert np.array_equal(out[0, 0], frame[0, 2])  # above the frame: row 0 repeated
    assert np.array_equal(out[2, 4], frame[1, 4])  # right of it: column 4 repeated


def test_slow_targets_get_the_frame_unchanged():
    """2 px per frame is 0.08 of the square's side, below the threshold: the bare tracker's boxes."""
    frames, boxes = _accelerating_square(v0=2.0, acc=0.0)
    frames, boxes = frames[:30], boxes[:30]
    bare = trackers.create("csrt")
    wrapped = SearchShift(trackers.create("csrt"), 0.6)
    bare.init(frames[0], boxes[0])
    wrapped.init(frames[0], boxes[0])
    for frame in frames[1:]:
        assert wrapped.prediction() == (0, 0)
        assert wrapped.update(frame).box == bare.update(frame).box
    assert wrapped.offset == (0, 0)
    assert wrapped.velocity[0] == pytest.approx(2.0, abs=0.5)


@pytest.mark.parametrize("name", ["csrt", "nano"])
def test_a_target_faster_than_the_search_window_is_followed(name, request):
    """The square accelerates to 1.5 sides per frame: the bare tracker loses it before the frame's edge,
    the wrapped one (boxes in frame pixels) follows it to the end."""
    if name == "nano":
        request.getfixturevalue("models_dir")
    frames, boxes = _accelerating_square()
    bare = _ious(trackers.create(name), frames, boxes)
    shifted = _ious(SearchShift(trackers.create(name), 0.6), frames, boxes)
    assert min(bare[-3:]) < 0.1  # lost at the fastest
    assert min(shifted) >= 0.5
    assert bare[:5] == shifted[:5]  # below the threshold at the start: identical


def test_the_prediction_is_capped_at_one_box_side():
    wrapped = SearchShift(trackers.create("csrt"), 0.6)
    frames, boxes = _accelerating_square()
    wrapped.init(frames[0], boxes[0])
    wrapped.velocity = (100.0, 0.0)  # a jump of four sides: at most one side is predicted
    assert wrapped.prediction() == (SIDE, 0)
    wrapped.velocity = (10.0, 0.0)  # 0.42 of a side: below the threshold
    assert wrapped.prediction() == (0, 0)
    wrapped.velocity = (12.0, -9.0)  # 15 px, 0.625 of a side
    assert wrapped.prediction() == (12, -9)


def test_the_search_shift_benchmark_scores_a_tracker_that_updates_every_step_th_frame(tmp_path, capsys):
    """With a step longer than the clip the first box stands: the square (24 px, 2 px per frame) keeps
    IoU (24 - d) / (24 + d) >= 0.4 with it while d = 2k <= 10, so on frames k = 1..5 of the 29 after the
    first."""
    from benchmark.search_shift import coverage, main
    from flycamd.core import GroundTruthFrame

    frames, boxes = _accelerating_square(v0=2.0, acc=0.0)
    frames, boxes = frames[:30], boxes[:30]
    gt = [GroundTruthFrame(b) for b in boxes]
    assert coverage(lambda: trackers.create("csrt"), frames, gt, step=1000) == pytest.approx(5 / 29)
    assert coverage(lambda: trackers.create("csrt"), frames, gt, step=1) == 1.0
    assert main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip()
    assert "missing" in err and "\n" not in err
