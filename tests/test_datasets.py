"""Clip readers on the real sequences in ../shared/data.

Expected values are taken by hand from the files (frame counts from ../shared/README.md, boxes from
specific lines of the ground-truth files, converted 1-based -> 0-based by hand).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark.datasets import Clip, open_clip, resolve_inputs
from flycamd.core import Box, Visibility

# name -> (fmt, frames, width, height, fps), from ../shared/README.md and the containers
EXPECTED = {
    "person12_1": ("otb", 201, 1280, 720, 30.0),
    "wakeboard7": ("otb", 67, 1280, 720, 30.0),
    "Human3": ("otb", 199, 480, 640, 30.0),
    "02_jumping": ("tld", 313, 352, 288, 25.0),
    "03_pedestrian1": ("tld", 140, 320, 240, 25.0),
    "04_pedestrian2": ("tld", 338, 320, 240, 25.0),
    "06_car": ("tld", 945, 320, 240, 25.0),
    "Person12": ("flycam-csv", 201, 1280, 720, 10.0),
    "Pedestrian2": ("flycam-csv", 338, 320, 240, 25.0),
}


@pytest.fixture(scope="module")
def clips(data_dir: Path) -> dict[str, Clip]:
    """All clips under ../shared/data, opened once for the module."""
    return {clip.name: clip for clip in resolve_inputs([data_dir])}


def assert_box(actual: Box | None, x: float, y: float, w: float, h: float, tol: float = 1e-6) -> None:
    assert actual is not None
    assert (actual.x, actual.y, actual.w, actual.h) == pytest.approx((x, y, w, h), abs=tol)


def absent_frames(clip: Clip) -> list[int]:
    return [i + 1 for i, gt in enumerate(clip.ground_truth) if not gt.has_object]


def test_resolve_inputs_finds_all_twelve_clips_sorted_by_path(data_dir: Path) -> None:
    found = resolve_inputs([data_dir])
    assert [clip.name for clip in found] == [
        "MountainBike6", "Human3", "Pedestrian2", "Person12", "02_jumping", "03_pedestrian1",
        "04_pedestrian2",
        "06_car", "group3_2_f523-782", "person12_1", "wakeboard3", "wakeboard7",
    ]


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_format_frame_count_size_and_fps(clips: dict[str, Clip], name: str) -> None:
    clip = clips[name]
    assert (clip.fmt, clip.n_frames, clip.width, clip.height, clip.fps) == EXPECTED[name]
    assert len(clip.ground_truth) == clip.n_frames
    assert clip.tags == {}


def test_otb_boxes_are_shifted_to_zero_based(clips: dict[str, Clip]) -> None:
    person = clips["person12_1"].ground_truth
    assert_box(person[0].box, 489, 234, 34, 85)  # line 1: 490,235,34,85
    assert_box(person[200].box, 661, 139, 37, 85)  # line 201: 662,140,37,85
    assert_box(clips["Human3"].ground_truth[0].box, 263, 310, 37, 69)  # line 1: 264,311,37,69
    assert_box(clips["wakeboard7"].ground_truth[0].box, 622, 298, 11, 38)  # line 1: 623,299,11,38
    assert all(gt.has_object for gt in person)


def test_tld_corners_to_zero_based_box(clips: dict[str, Clip]) -> None:
    jumping = clips["02_jumping"].ground_truth
    # inclusive corners (OpenTLD bb_width.m: x2 - x1 + 1)
    assert_box(jumping[0].box, 146, 109, 34, 33)  # line 1: 147,110,180,142
    assert_box(jumping[1].box, 147.99, 113.07, 34.02, 33.02)  # line 2: 148.99,114.07,182.01,146.09


def test_tld_absent_spans(clips: dict[str, Clip]) -> None:
    assert absent_frames(clips["04_pedestrian2"]) == [*range(34, 40), *range(98, 164)]
    assert absent_frames(clips["06_car"]) == [*range(511, 567), *range(674, 688), *range(773, 788)]
    assert absent_frames(clips["02_jumping"]) == []
    absent = clips["06_car"].ground_truth[510]
    assert absent.box is None and absent.visibility is Visibility.ABSENT


def test_tld_boxes_past_the_border_are_clipped(clips: dict[str, Clip]) -> None:
    # pedestrian2 line 67: 146.17,192.79,168.14,246.73 -> bottom edge 246.73 clipped to 240
    assert_box(clips["04_pedestrian2"].ground_truth[66].box, 145.17, 191.79, 22.97, 48.21)
    # pedestrian2 line 164: 72,199,94,253 -> x 71..94 (w 23), y 198..253 clipped to 240
    assert_box(clips["04_pedestrian2"].ground_truth[163].box, 71, 198, 23, 42)
    # car line 31: -15.651,121.3,74.457,160.35 -> left -16.651 clipped to 0, right edge 74.457
    assert_box(clips["06_car"].ground_truth[30].box, 0, 120.3, 74.457, 40.05)


def test_flycam_csv_relative_to_pixels(clips: dict[str, Clip]) -> None:
    person = clips["Person12"].ground_truth
    # line 2: 1;0.382031;0.325000;0.026562;0.118056 on 1280x720
    assert_box(person[0].box, 488.99968, 234.0, 33.99936, 85.00032)
    # pedestrian2 frames without a row are absent: the same spans as the TLD file
    assert absent_frames(clips["Pedestrian2"]) == [*range(34, 40), *range(98, 164)]


def test_flycam_csv_agrees_with_otb_copy_of_the_same_sequence(clips: dict[str, Clip]) -> None:
    # The CSV stores relative coordinates rounded to 6 decimals: at most 0.5e-6 * 1280 px off.
    csv_gt, otb_gt = clips["Person12"].ground_truth, clips["person12_1"].ground_truth
    assert len(csv_gt) == len(otb_gt) == 201
    for a, b in zip(csv_gt, otb_gt, strict=True):
        assert a.visibility is b.visibility is Visibility.VISIBLE
        assert_box(a.box, b.box.x, b.box.y, b.box.w, b.box.h, tol=1e-3)


def test_flycam_csv_copy_of_pedestrian2_is_one_pixel_narrower_than_opentld(clips: dict[str, Clip]) -> None:
    # The FlyCam CSV copy in seedfmt/ was made with w = x2 - x1; OpenTLD's own code (bb_width.m) reads
    # the corners as inclusive pixels, w = x2 - x1 + 1. Same corner, one pixel less on each side, except
    # where the TLD box reaches the frame border (clipped there).
    tld_clip = clips["04_pedestrian2"]
    for a, b in zip(clips["Pedestrian2"].ground_truth, tld_clip.ground_truth, strict=True):
        assert a.visibility is b.visibility
        if b.box is None:
            continue
        assert_box(a.box, b.box.x, b.box.y, a.box.w, a.box.h, tol=1e-3)
        if b.box.x + b.box.w < tld_clip.width - 1e-3:
            assert abs(b.box.w - a.box.w - 1) < 1e-3
        if b.box.y + b.box.h < tld_clip.height - 1e-3:
            assert abs(b.box.h - a.box.h - 1) < 1e-3


def test_video_frame_count_by_decoding_not_metadata(clips: dict[str, Clip]) -> None:
    car = clips["06_car"]
    cap = cv2.VideoCapture(str(car.video))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 944  # the container under-reports
    cap.release()
    assert car.n_frames == 945


def test_video_frames_decode_all(clips: dict[str, Clip]) -> None:
    frames = list(clips["03_pedestrian1"].frames())
    assert len(frames) == 140
    assert all(f.shape == (240, 320, 3) and f.dtype == np.uint8 for f in frames)


def test_image_frames_are_the_sorted_images(clips: dict[str, Clip], data_dir: Path) -> None:
    clip = clips["wakeboard7"]
    first, second = itertools.islice(clip.frames(), 2)
    img = data_dir / "uav123/wakeboard7/img"
    assert np.array_equal(first, cv2.imread(str(img / "000001.jpg")))
    assert np.array_equal(second, cv2.imread(str(img / "000002.jpg")))
    assert clip.images[-1].name == "000067.jpg"


def test_open_clip_accepts_the_csv_the_video_or_a_gt_file(data_dir: Path, clips: dict[str, Clip]) -> None:
    by_csv = open_clip(data_dir / "seedfmt/Pedestrian2.csv")
    assert (by_csv.name, by_csv.fmt, by_csv.video.name) == ("Pedestrian2", "flycam-csv", "Pedestrian2.mp4")
    assert by_csv.ground_truth == clips["Pedestrian2"].ground_truth
    by_video = open_clip(data_dir / "tld/03_pedestrian1/pedestrian1.mpg", name="ped1")
    assert (by_video.name, by_video.fmt) == ("ped1", "tld")
    assert by_video.ground_truth == clips["03_pedestrian1"].ground_truth
    by_gt = open_clip(data_dir / "otb/Human3/groundtruth_rect.txt")
    assert by_gt.ground_truth == clips["Human3"].ground_truth


def test_content_hash_is_stable_and_memoised(data_dir: Path, clips: dict[str, Clip]) -> None:
    clip = clips["03_pedestrian1"]
    digest = clip.content_hash()
    assert len(digest) == 64 and int(digest, 16) >= 0
    assert open_clip(data_dir / "tld/03_pedestrian1").content_hash() == digest
    assert clips["04_pedestrian2"].content_hash() != digest
    assert clip.content_hash() is clip.content_hash()
