"""Closed loop on a real clip: the viewport is cut from the full 1280x720 frame where the gimbal points."""

from __future__ import annotations

import math

import pytest

from flycamd.core import Box
from flycamd.daemon.tracklog import TRACK_LOG_COLUMNS
from flycamd.sim.demo import centring, clip_range, read_boxed, read_otb_ground_truth, run_closed_loop_demo

VIEW = (480, 270)
HFOV = 30.0


@pytest.fixture(scope="module")
def person12(data_dir):
    seq = data_dir / "uav123" / "person12_1"
    if not seq.is_dir():
        pytest.skip(f"{seq} not found")
    return seq


def test_a_fixed_camera_would_lose_the_target(person12):
    """The test is not trivial: with the gimbal held at 0/0, the target leaves the viewport."""
    gt = read_otb_ground_truth(person12 / "groundtruth_rect.txt")
    x0, y0 = 640 - VIEW[0] / 2, 360 - VIEW[1] / 2
    log = [(i + 1, 0.0, i + 1, x0, y0, 0.0, 0.0) for i in range(len(gt))]
    result = centring("fixed", log, gt, VIEW, focal_px=895.7)
    assert result.inside_fraction < 0.5  # 37.8% measured


@pytest.mark.parametrize("mode", ["gimbal_rate", "gimbal_angle"])
def test_closed_loop_keeps_the_target_in_view(person12, mode, capsys):
    # The clip plays at its real speed (10 fps of world time, 20 s); at 2x, a loaded machine (other tests
    # running alongside) slows the tracker enough to lose the person during the camera's fast swings.
    result = run_closed_loop_demo(
        mode=mode,
        clip=person12,
        view=VIEW,
        hfov_deg=HFOV,
        fps=30.0,
        clip_fps=10.0,
        tracker="csrt",
        max_s=30.0,
    )
    with capsys.disabled():
        print("\n" + result.summary())
    assert result.frames > 100
    assert result.inside_fraction >= 0.95
    assert result.mean_error_px < 80.0  # a quarter of the view's diagonal would be ~138 px


def test_centring_counts_the_absent_frames_that_show_a_box():
    target = Box(10, 10, 10, 10)
    gt = [target, None, None, target, None]
    log = [(f, 0.0, f, 0.0, 0.0, 0.0, 0.0) for f in range(1, 7)]  # clip frame 6: past the ground truth
    boxed = {1: True, 2: True, 3: False, 4: True}  # no row for frame 5 (the tracker dropped it)
    result = centring("fixed", log, gt, (100, 100), 100.0, boxed)
    assert result.frames == 2 and result.inside_fraction == 1.0
    assert result.mean_error_px == pytest.approx(math.hypot(35, 35))  # centre (15, 15), view's (50, 50)
    assert result.absent_frames == 3 and result.absent_boxed == 0.5  # frame 2 with a box, 3 without
    assert "a box on 50.0% of the 3 frames without the target" in result.summary()
    assert centring("fixed", log, gt, (100, 100), 100.0).absent_boxed is None  # no track log: not known


def test_read_boxed_from_a_track_log(tmp_path):
    path = tmp_path / "track.csv"
    path.write_text(
        ",".join(TRACK_LOG_COLUMNS) + "\n"
        "1,0.0,10.00,10.00,5.00,5.00,1,0.9,tracking,0.01\n"
        "2,0.1,,,,,0,0.0,lost,0.01\n"
        "3,0.2,10.00,10.00,5.00,5.00,0,0.2,searching,0.01\n"  # a box not vouched for is not shown
    )
    assert read_boxed(path) == {1: True, 2: False, 3: False}
    assert read_boxed(tmp_path / "missing.csv") == {}


def test_the_gimbal_range_that_keeps_the_view_inside_the_clip():
    focal = 96 / math.tan(math.radians(15.0))  # a 192 px wide view, 30 deg
    pitch, yaw = clip_range((320, 240), (192, 144), focal)
    assert yaw == pytest.approx((-10.128, 10.128), abs=1e-3)  # atan(64 / 358.3): (320 - 192) / 2 each way
    assert pitch == pytest.approx((-7.630, 7.630), abs=1e-3)  # atan(48 / 358.3)
    pitch, yaw = clip_range((480, 640), (480, 270), 895.7)  # Human3: as wide as the view
    assert yaw == (0.0, 0.0) and pitch == pytest.approx((-11.670, 11.670), abs=1e-3)  # atan(185 / 895.7)
