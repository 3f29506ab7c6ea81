"""A target partly out of the frame, at its edge, is compared with its template on the part still inside.

The numbers are worked out by hand: the template's grid is 16 x 32 cells, a 24 x 48 px target is 1.5 px a
cell, so the left 12 px of it are exactly the left 8 columns of its view (area resampling adds nothing).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_daemon_absence import TARGET, _background, _Link, _with_target

from flycamd.config import replace_path
from flycamd.core import Box
from flycamd.daemon.policy import PatchTemplate, grey_distance
from flycamd.daemon.settings import DaemonConfig
from flycamd.daemon.trackrun import TrackRun, _extended

W, H = 320, 240


def _at_right_edge(inside: int) -> tuple[np.ndarray, Box, np.ndarray]:
    """A frame whose right edge cuts the target `inside` px from its left side: (frame, the target's whole
    box reaching out of the frame, the wider canvas the frame was cut from)."""
    canvas = np.concatenate([_background(), _background(seed=4)[:, :48]], axis=1)
    whole = Box(W - inside, TARGET.y, TARGET.w, TARGET.h)
    canvas = _with_target(canvas, whole)
    return np.ascontiguousarray(canvas[:, :W]), whole, canvas


def test_grey_distance_of_a_part_is_one_minus_the_correlation_on_that_window() -> None:
    rng = np.random.default_rng(7)
    view = rng.normal(size=16 * 32).astype(np.float32)
    view -= view.mean()
    view /= np.linalg.norm(view)
    assert grey_distance(view, view) == pytest.approx(0.0, abs=1e-6)
    assert grey_distance(view, -view) == pytest.approx(2.0, abs=1e-6)
    window = (3, 10, 11, 30)  # columns 3..11, rows 10..30
    other = rng.normal(size=(20, 8)).astype(np.float32)
    part = (other - other.mean()).ravel()
    part /= np.linalg.norm(part)
    seen = view.reshape(32, 16)[10:30, 3:11].ravel()
    expected = 1.0 - np.corrcoef(seen, part)[0, 1]  # numpy's own correlation, not the template's
    assert grey_distance(view, (part, window)) == pytest.approx(expected, abs=1e-5)
    same = seen - seen.mean()
    assert grey_distance(view, (same / np.linalg.norm(same), window)) == pytest.approx(0.0, abs=1e-5)
    assert grey_distance(np.zeros_like(view), (part, window)) == 1.0  # a flat window: unrelated


def test_the_part_inside_the_frame_is_the_same_part_of_the_learnt_view() -> None:
    frame, whole, canvas = _at_right_edge(inside=12)
    t = PatchTemplate(sd=3.0, floor=0.3)
    t.start(canvas, whole, 0.0)  # the target's view, whole
    patch, window = PatchTemplate.part_patch(frame, whole)
    assert window == (0, 0, 8, 32)  # 12 of 24 px: the left 8 of 16 columns, every row
    view = t.grey.views[0].reshape(32, 16)[:, :8].ravel()
    assert np.allclose(patch, (view - view.mean()) / np.linalg.norm(view - view.mean()), atol=1e-5)
    visible = Box(W - 12, TARGET.y, 12, TARGET.h)
    grey, colour = t.distance(frame, visible, whole)
    assert grey == pytest.approx(0.0, abs=1e-5)  # compared on its visible half: the target itself
    assert colour is not None
    squashed, _ = t.distance(frame, visible)  # the half box stretched over the whole view: far off
    assert squashed > 0.5
    # 13 of 24 px inside: 8.67 columns, rounded to 9
    assert PatchTemplate.part_patch(frame, Box(W - 13, TARGET.y, TARGET.w, TARGET.h))[1] == (0, 0, 9, 32)
    bottom = Box(TARGET.x, H - 40, TARGET.w, TARGET.h)  # 40 of 48 rows inside: rows 0..27 (26.7)
    assert PatchTemplate.part_patch(_with_target(_background(), Box(TARGET.x, H - 40, 24, 40)), bottom)[1] \
        == (0, 0, 16, 27)


def test_a_target_less_than_half_inside_the_frame_is_out_of_view() -> None:
    frame, whole, canvas = _at_right_edge(inside=11)  # 11 of 24 px: 46 % inside
    t = PatchTemplate(sd=3.0, floor=0.3)
    t.start(canvas, whole, 0.0)
    assert PatchTemplate.out_of_view(whole, W, H) and PatchTemplate.part_patch(frame, whole) is None
    assert t.distance(frame, Box(W - 11, TARGET.y, 11, TARGET.h), whole) == (1.0, None)
    assert not PatchTemplate.out_of_view(Box(W - 12, TARGET.y, TARGET.w, TARGET.h), W, H)  # 50 %
    assert PatchTemplate.out_of_view(Box(W + 1, TARGET.y, TARGET.w, TARGET.h), W, H)  # wholly outside


def test_a_span_cut_at_one_end_is_extended_beyond_it_to_the_targets_length() -> None:
    assert _extended(300, 320, 24, False, True) == (300, 324)  # cut at the right (or bottom)
    assert _extended(0, 10, 24, True, False) == (-14, 10)  # cut at the left (or top)
    assert _extended(0, 320, 24, True, True) == (0, 320)  # cut at both ends: nothing to say which way
    assert _extended(290, 320, 24, False, True) == (290, 320)  # as long as the target: whole
    assert _extended(100, 110, 24, False, False) == (100, 110)  # not cut


def test_the_targets_extent_uses_its_last_whole_box_clear_of_the_edges() -> None:
    run = TrackRun(replace_path(DaemonConfig(), "tracker.name", "nano"), lambda k: None, _Link(),
                   clock=lambda: 0.0)
    run._frame_size = (W, H)
    assert run.extent(Box(308, 100, 12, 48)) is None  # no whole box seen yet
    run._whole = (24.0, 48.0)
    assert run.extent(Box(308, 100, 12, 48)) == Box(308, 100, 24, 48)  # right edge (within 4 px)
    assert run.extent(Box(2, 100, 12, 48)) == Box(-10, 100, 24, 48)  # left edge
    assert run.extent(Box(150, 210, 24, 30)) == Box(150, 210, 24, 48)  # bottom edge
    assert run.extent(Box(310, 210, 10, 30)) == Box(310, 210, 24, 48)  # a corner: both axes
    assert run.extent(Box(150, 100, 12, 48)) is None  # narrower, but clear of the edges: a new pose
    assert run.extent(Box(290, 100, 20, 48)) is None  # 10 px short of the edge: not cut
    assert run.extent(Box(296, 100, 24, 48)) is None  # at the edge, but as wide as the target: whole


def test_a_target_leaving_at_the_edge_stays_like_its_template_while_half_of_it_is_inside(models_dir) -> None:
    from test_daemon_absence import _nano_run

    background = np.concatenate([_background(), _background(seed=4)[:, :48]], axis=1)
    boxes = {k: Box(200 + 3 * (k - 1), TARGET.y, TARGET.w, TARGET.h) for k in range(1, 41)}
    frames = {k: np.ascontiguousarray(_with_target(background, b)[:, :W]) for k, b in boxes.items()}
    run, _, step, _ = _nano_run(frames, verify_interval_s=100.0)
    run.start(1, frames[1], boxes[1])
    run.finish(1, None)
    seen = {}
    for k in range(2, 41):
        s = step(k)
        seen[k] = (s.result.box if s.result is not None else None, run._distance, run._unlike)
    for k in range(20, 34):  # clear of the edge (or as wide as the target at it): compared whole
        box, distance, unlike = seen[k]
        assert run.extent(box) is None and unlike is False
    # NanoTrack's box narrows at the edge, a little behind the target: frames 34-36 are 23, 21 and 19 px
    # of the 24 px wide target, 25 px wide before the edge.
    assert [run.extent(seen[k][0]) for k in (34, 35, 36)] == [
        Box(seen[k][0].x, seen[k][0].y, 25, seen[k][0].h) for k in (34, 35, 36)]
    assert [seen[k][2] for k in (34, 35, 36)] == [False, False, False]  # like the target's visible part
    whole = run.patches.distance(frames[35], seen[35][0])  # the cut box stretched over the whole view
    assert whole[0] > 0.5 > seen[35][1][0] and run.patches.unlike(whole) is True
    assert run.patches.distance(frames[36], seen[36][0]) == (None, None)  # under 90 % inside: no word
    assert seen[38][2] is True  # 9 px inside, the box 7 px behind it: no longer like the target
