"""Clip readers on small files built in tmp_path: GOT-10k, LaSOT, VOT, MOT, FlyCam CSV variants, suites,
and every class of malformed input (each must be ONE line naming the file and line).

Frames are real JPEG images / MJPG videos written with OpenCV; expected boxes are worked out by hand.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark.datasets import load_suite, open_clip, resolve_inputs
from flycamd.core import Box, GroundTruthFrame, Visibility
from flycamd.errors import DataError

W, H = 64, 48  # size of every synthetic frame


def write_images(folder: Path, n: int, digits: int = 8) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(1, n + 1):
        cv2.imwrite(str(folder / f"{i:0{digits}d}.jpg"), np.full((H, W, 3), 20 * i, np.uint8))


def write_video(path: Path, n: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H))
    for i in range(n):
        writer.write(np.full((H, W, 3), 30 * i, np.uint8))
    writer.release()


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def otb(folder: Path, rows: str, n_images: int = 3) -> Path:
    write_images(folder / "img", n_images, digits=4)
    write(folder / "groundtruth_rect.txt", rows)
    return folder


def tld(folder: Path, rows: str, n_frames: int = 3) -> Path:
    write_video(folder / "clip.avi", n_frames)
    write(folder / "gt.txt", rows)
    return folder


def flycam(folder: Path, csv_text: str, n_frames: int = 5, stem: str = "clip") -> Path:
    write_video(folder / f"{stem}.avi", n_frames)
    write(folder / f"{stem}.csv", csv_text)
    return folder / f"{stem}.avi"


def box_of(gt: GroundTruthFrame) -> tuple[float, float, float, float]:
    assert gt.box is not None
    return (gt.box.x, gt.box.y, gt.box.w, gt.box.h)


def data_error(match: str, fn, *args, **kwargs) -> str:
    """Call fn, expect a one-line DataError matching `match`; return the message."""
    with pytest.raises(DataError, match=match) as info:
        fn(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


# --- formats without real data here --------------------------------------------------------------


def test_got10k_labels_map_to_visibility(tmp_path: Path) -> None:
    seq = tmp_path / "GOT-10k_Val_000001"
    write_images(seq, 4)
    write(seq / "groundtruth.txt", "10,5,20,10\n11,6,20,10\n0,0,0,0\n60,40,10,10\n")
    write(seq / "absence.label", "0\n0\n1\n0\n")
    write(seq / "cover.label", "8\n0\n0\n5\n")
    clip = open_clip(seq)
    assert (clip.name, clip.fmt, clip.n_frames, clip.width, clip.height) == (seq.name, "got10k", 4, W, H)
    assert clip.fps == 10.0
    gt = clip.ground_truth
    assert box_of(gt[0]) == (10, 5, 20, 10) and gt[0].visibility is Visibility.VISIBLE  # 0-based: as written
    assert box_of(gt[1]) == (11, 6, 20, 10) and gt[1].visibility is Visibility.OCCLUDED  # cover 0
    assert gt[2] == GroundTruthFrame.absent()  # absence 1
    assert box_of(gt[3]) == (60, 40, 4, 8)  # clipped to 64x48


def test_lasot_flags_and_one_based_boxes(tmp_path: Path) -> None:
    seq = tmp_path / "person-1"
    write_images(seq / "img", 4)
    write(seq / "groundtruth.txt", "11,6,20,10\n12,7,20,10\n13,8,20,10\n14,9,20,10\n")
    write(seq / "full_occlusion.txt", "0,1,0,1")
    write(seq / "out_of_view.txt", "0,0,1,1")
    clip = open_clip(seq)
    assert (clip.fmt, clip.n_frames, clip.fps) == ("lasot", 4, 30.0)
    gt = clip.ground_truth
    assert box_of(gt[0]) == (10, 5, 20, 10) and gt[0].has_object
    assert box_of(gt[1]) == (11, 6, 20, 10) and gt[1].visibility is Visibility.OCCLUDED
    assert gt[2].visibility is Visibility.ABSENT and gt[3].visibility is Visibility.ABSENT  # out of view wins


def test_vot_rectangles_polygons_masks_and_nan(tmp_path: Path) -> None:
    seq = tmp_path / "ball"
    write_images(seq / "color", 5)
    write(seq / "groundtruth.txt", "\n".join([
        "1.5,2.5,10,20",  # rectangle, 0-based
        "10,20,30,10,40,30,20,40",  # rotated square: x 10..40, y 10..40
        "m5,6,4,3,5,2,3,2",  # 4x3 patch: ones at (row 1, col 1..2) and (row 2, col 2..3)
        "nan,nan,nan,nan",
        "m0,0,2,2,4",  # empty mask
    ]) + "\n")
    write(seq / "occlusion.tag", "0\n1\n0\n0\n0\n")
    clip = open_clip(seq)
    assert (clip.fmt, clip.n_frames) == ("vot", 5)
    gt = clip.ground_truth
    assert box_of(gt[0]) == (1.5, 2.5, 10, 20)
    assert box_of(gt[1]) == (10, 10, 30, 30)
    assert box_of(gt[2]) == (6, 7, 3, 2)
    assert gt[3] == GroundTruthFrame.absent() and gt[4] == GroundTruthFrame.absent()


def test_vot_images_directly_in_the_folder(tmp_path: Path) -> None:
    seq = tmp_path / "old_vot"
    write_images(seq, 2)
    write(seq / "groundtruth.txt", "1,2,3,4\n1,2,3,4\n")
    assert open_clip(seq).images[0].parent == seq


def mot_sequence(tmp_path: Path) -> Path:
    seq = tmp_path / "MOT17-02"
    write_images(seq / "img1", 5, digits=6)
    write(seq / "seqinfo.ini", "[Sequence]\nname=MOT17-02\nframeRate=25\nseqLength=5\n")
    rows = [
        "1,1,1,1,10,10,1,1,1.0", "2,1,2,2,10,10,1,1,1.0",  # id 1: 2 frames
        "1,2,11,21,10,8,1,1,1.0", "2,2,12,21,10,8,1,1,0.5",  # id 2: 4 frames, visibility 0 in frame 3
        "3,2,13,21,10,8,1,1,0.0", "4,2,14,21,10,8,1,1,0.3",
        *(f"{f},3,30,30,5,5,0,7,1.0" for f in range(1, 6)),  # id 3: 5 frames but conf flag 0 (ignored)
    ]
    write(seq / "gt/gt.txt", "\n".join(rows) + "\n")
    return seq


def test_mot_follows_the_id_in_most_frames(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    seq = mot_sequence(tmp_path)
    with caplog.at_level(logging.INFO, logger="benchmark.datasets.mot"):
        clip = open_clip(seq)
    assert "following MOT object id 2 (present in 4 of 5 frames" in caplog.text
    assert (clip.fmt, clip.n_frames, clip.fps) == ("mot", 5, 25.0)
    gt = clip.ground_truth
    assert box_of(gt[0]) == (10, 20, 10, 8)  # 1-based 11,21 -> 10,20
    assert gt[1].has_object
    assert gt[2].visibility is Visibility.OCCLUDED and box_of(gt[2]) == (12, 20, 10, 8)  # visibility 0
    assert gt[3].has_object and gt[4] == GroundTruthFrame.absent()


def test_mot_explicit_object_id_and_hash(tmp_path: Path) -> None:
    seq = mot_sequence(tmp_path)
    one = open_clip(seq, mot_object_id=1)
    assert [gt.has_object for gt in one.ground_truth] == [True, True, False, False, False]
    assert box_of(one.ground_truth[1]) == (1, 1, 10, 10)
    assert one.content_hash() != open_clip(seq).content_hash()  # same files, other object
    data_error(r"gt\.txt: object id 9 not found", open_clip, seq, mot_object_id=9)


def test_detector_csv_takes_the_most_confident_person(tmp_path: Path) -> None:
    video = flycam(tmp_path, "\n".join([
        "clip,frame,class_id,conf,x1,y1,w,h",
        "clip,1,0,0.5,0.0,0.0,0.5,0.5",
        "clip,1,0,0.9,0.25,0.5,0.25,0.25",
        "clip,1,2,0.99,0.5,0.5,0.5,0.5",
        "clip,3,1,0.8,0.1,0.1,0.1,0.1",
        "clip,4,0,0.7,0.5,0.5,0.75,0.75",
    ]) + "\n")
    clip = open_clip(video)
    assert clip.fmt == "flycam-detections"
    gt = clip.ground_truth
    assert box_of(gt[0]) == (16, 24, 16, 12)  # 0.25*64, 0.5*48, 0.25*64, 0.25*48
    assert gt[2] == GroundTruthFrame.absent()  # only a class-1 row
    assert box_of(gt[3]) == (32, 24, 32, 24)  # clipped at the border
    assert [g.has_object for g in gt] == [True, False, False, True, False]


def test_flycam_csv_with_annotation_tool_columns(tmp_path: Path) -> None:
    video = flycam(tmp_path, "\n".join([
        "frame,x1,y1,w,h,source,visibility,flag",
        "1,0.25,0.5,0.25,0.25,human,visible,",
        "2,,,,,human,occluded,",
        "3,0.25,0.5,0.25,0.25,interpolated,occluded,check",
        "4,,,,,human,absent,",
        "5,1.5,1.5,0.1,0.1,human,,",  # entirely outside -> absent
    ]) + "\n")
    clip = open_clip(tmp_path / "clip.csv")
    assert (clip.fmt, clip.path, clip.video) == ("flycam-csv", tmp_path / "clip.csv", video)
    gt = clip.ground_truth
    assert box_of(gt[0]) == (16, 24, 16, 12) and gt[0].has_object
    assert gt[1] == GroundTruthFrame(None, Visibility.OCCLUDED)
    assert box_of(gt[2]) == (16, 24, 16, 12) and gt[2].visibility is Visibility.OCCLUDED
    assert gt[3] == GroundTruthFrame.absent() and gt[4] == GroundTruthFrame.absent()


def test_headerless_flycam_csv_and_multi_clip_detections(tmp_path: Path) -> None:
    video = flycam(tmp_path / "a", "1;0.25;0.5;0.25;0.25\n3;0.5;0.5;0.25;0.25\n")
    assert [g.has_object for g in open_clip(video).ground_truth] == [True, False, True, False, False]
    video = flycam(tmp_path / "b", "other,1,0,0.9,0.0,0.0,0.5,0.5\nclip,2,0,0.5,0.25,0.5,0.25,0.25\n")
    clip = open_clip(video)
    assert clip.fmt == "flycam-detections"
    assert [g.has_object for g in clip.ground_truth] == [False, True, False, False, False]
    assert box_of(clip.ground_truth[1]) == (16, 24, 16, 12)


def test_otb_separators_and_uav123_10fps(tmp_path: Path) -> None:
    seq = otb(tmp_path / "UAV123_10fps/data_seq/bike1", "11,6,20,10,\n11\t6\t20\t10\n11, 6, 20, 10\n")
    clip = open_clip(seq)
    assert [box_of(g) for g in clip.ground_truth] == [(10, 5, 20, 10)] * 3
    assert (clip.name, clip.fps) == ("bike1", 10.0)


def test_video_frames_and_content_hash_follow_the_files(tmp_path: Path) -> None:
    video = flycam(tmp_path, "frame;x1;y1;w;h\n2;0.5;0.5;0.25;0.25\n")
    clip = open_clip(video)
    frames = list(clip.frames())
    assert len(frames) == 5 and frames[0].shape == (H, W, 3)
    assert [g.has_object for g in clip.ground_truth] == [False, True, False, False, False]
    before = clip.content_hash()
    (tmp_path / "clip.csv").write_text("frame;x1;y1;w;h\n2;0.5;0.5;0.25;0.26\n")
    assert open_clip(video).content_hash() != before


# --- malformed input --------------------------------------------------------------------------------


def test_non_numeric_field(tmp_path: Path) -> None:
    otb(tmp_path / "seq", "1,2,3,4\n1,2,x,4\n1,2,3,4\n")
    data_error(r"groundtruth_rect\.txt:2: field 3 'x' is not a number", open_clip, tmp_path / "seq")
    video = flycam(tmp_path / "f", "frame;x1;y1;w;h\n1;0.1;zero;0.1;0.1\n")
    data_error(r"clip\.csv:2: y1 'zero' is not a number", open_clip, video)


def test_negative_size(tmp_path: Path) -> None:
    otb(tmp_path / "otb", "1,2,3,4\n1,2,-3,4\n1,2,3,4\n")
    data_error(r"groundtruth_rect\.txt:2: negative box size", open_clip, tmp_path / "otb")
    tld(tmp_path / "tld", "1,1,5,5\n5,5,1,9\n1,1,5,5\n")
    data_error(r"gt\.txt:2: negative box size", open_clip, tmp_path / "tld")


def test_ground_truth_longer_than_the_video(tmp_path: Path) -> None:
    tld(tmp_path / "tld", "1,1,5,5\n" * 4, n_frames=3)
    data_error(r"gt\.txt: 4 ground-truth rows but .*clip\.avi has only 3 frames \(ground truth longer",
               open_clip, tmp_path / "tld")
    video = flycam(tmp_path / "f", "frame;x1;y1;w;h\n6;0.1;0.1;0.1;0.1\n", n_frames=5)
    data_error(r"clip\.csv:2: frame 6 is past the end of .*clip\.avi \(5 frames", open_clip, video)
    otb(tmp_path / "otb", "1,1,5,5\n" * 4, n_images=3)
    data_error(r"4 ground-truth rows but .*img has only 3 frames", open_clip, tmp_path / "otb")


def test_fewer_rows_than_images(tmp_path: Path) -> None:
    otb(tmp_path / "otb", "1,1,5,5\n" * 2, n_images=3)
    data_error(r"groundtruth_rect\.txt: 2 ground-truth rows but .*img has 3 frames", open_clip,
               tmp_path / "otb")


def test_unknown_layout_and_missing_files(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    data_error(r"no known clip layout at .*empty: expected a video with a same-named \.csv", open_clip,
               tmp_path / "empty")
    write_video(tmp_path / "lonely.avi", 2)
    data_error("no known clip layout at .*lonely.avi", open_clip, tmp_path / "lonely.avi")
    data_error(r"nope: no such file or folder", open_clip, tmp_path / "nope")
    data_error(r"nope: no such file or folder", resolve_inputs, [tmp_path / "nope"])
    data_error(r"empty: no clips found under this folder", resolve_inputs, [tmp_path / "empty"])
    seq = tmp_path / "got"
    write_images(seq, 2)
    write(seq / "groundtruth.txt", "1,2,3,4\n1,2,3,4\n")
    write(seq / "absence.label", "0\n")
    data_error(r"absence\.label: 1 labels, expected one per ground-truth row \(2\)", open_clip, seq)
    write(seq / "absence.label", "0\n2\n")
    data_error(r"absence\.label:2: label 2 not in 0\.\.1", open_clip, seq)
    write(tmp_path / "orphan.csv", "frame;x1;y1;w;h\n")
    data_error(r"orphan\.csv: missing video: no orphan\{\.avi/", open_clip, tmp_path / "orphan.csv")
    write(tmp_path / "tld/gt.txt", "1,1,5,5\n")
    data_error(r"tld: TLD layout needs exactly one video beside gt\.txt, found 0", open_clip,
               tmp_path / "tld")
    write(tmp_path / "otb/groundtruth_rect.txt", "1,1,5,5\n")
    data_error(r"otb/img: missing image folder", open_clip, tmp_path / "otb")
    write(tmp_path / "mot/gt/gt.txt", "1,1,1,1,5,5,1,1,1\n")
    (tmp_path / "mot/img1").mkdir()
    data_error(r"mot/img1: no image files", open_clip, tmp_path / "mot")


def test_bad_rows_of_each_reader(tmp_path: Path) -> None:
    otb(tmp_path / "otb", "1,2,3\n1,2,3,4\n1,2,3,4\n")
    data_error(r"groundtruth_rect\.txt:1: expected x,y,w,h, got 3 fields", open_clip, tmp_path / "otb")
    seq = tmp_path / "vot"
    write_images(seq / "color", 1)
    write(seq / "groundtruth.txt", "1,2,3,4,5\n")
    data_error(r"groundtruth\.txt:1: expected x,y,w,h or a polygon", open_clip, seq)
    seq = mot_sequence(tmp_path)
    with (seq / "gt/gt.txt").open("a") as fh:
        fh.write("2,2,1,1,3,3,1,1,1.0\n")
    data_error(r"gt\.txt:12: object 2 already has a box in frame 2", open_clip, seq)
    data_error(r"an object id applies only to MOT clips \(this is otb\)", open_clip, tmp_path / "otb",
               mot_object_id=1)


@pytest.mark.parametrize(("csv_text", "match"), [
    ("frame;x1;y1;w;h;colour\n", r"clip\.csv:1: unknown column 'colour'"),
    ("frame;x1;y1;w\n", r"clip\.csv:1: missing column\(s\) h"),
    ("frame;x1;y1;w;h\n1;0.1;0.1;0.1\n", r"clip\.csv:2: 4 fields, expected 5"),
    ("frame;x1;y1;w;h\n1;0.1;0.1;0.1;0.1\n1;0.1;0.1;0.1;0.1\n",
     r"clip\.csv:3: frame 1 already given on line 2"),
    ("frame;x1;y1;w;h\n1;120;80;30;40\n",
     r"clip\.csv:2: x1=120 is outside -2\.\.2: coordinates must be relative"),
    ("frame;x1;y1;w;h\n0;0.1;0.1;0.1;0.1\n", r"clip\.csv:2: frame 0 < 1"),
    ("frame;x1;y1;w;h\n1.5;0.1;0.1;0.1;0.1\n", r"clip\.csv:2: frame '1\.5' is not an integer"),
    ("frame;x1;y1;w;h\n1;0.1;0.1;-0.1;0.1\n", r"clip\.csv:2: negative box size"),
    ("frame;x1;y1;w;h;visibility\n1;0.1;0.1;0.1;0.1;hidden\n",
     r"clip\.csv:2: visibility 'hidden' is not one of"),
    ("frame;x1;y1;w;h;visibility\n1;;;;;visible\n", r"clip\.csv:2: a visible row needs x1, y1, w, h"),
    ("frame;x1;y1;w;h\n1;0.1;;0.1;0.1\n", r"clip\.csv:2: empty y1"),
    ("a;b;c\n", r"clip\.csv:1: expected header frame;x1;y1;w;h"),
    ("", r"clip\.csv: empty file"),
])
def test_malformed_flycam_csv(tmp_path: Path, csv_text: str, match: str) -> None:
    data_error(match, open_clip, flycam(tmp_path, csv_text, n_frames=2))


# --- suites and resolve_inputs ----------------------------------------------------------------------


def test_suite_names_tags_object_ids_and_relative_paths(tmp_path: Path) -> None:
    otb(tmp_path / "data/otb_seq", "1,1,5,5\n" * 3)
    mot_sequence(tmp_path / "data")
    suite = write(tmp_path / "suites/s.yaml", "\n".join([
        "description: two clips",
        "clips:",
        "  - path: ../data/otb_seq",
        "    name: walk",
        "    tags: {sport: ski, difficulty: hard, level: 3}",
        "    fps: 12.5",
        "  - path: ../data/MOT17-02",
        "    object_id: 1",
        "  - ../data/otb_seq",
    ]) + "\n")
    first, second, third = load_suite(suite)
    assert (first.name, first.tags, first.fps, first.fmt) == ("walk", {"sport": "ski", "difficulty": "hard",
                                                                      "level": "3"}, 12.5, "otb")
    assert (second.name, second.tags, second.n_frames) == ("MOT17-02", {}, 5)
    assert [g.has_object for g in second.ground_truth] == [True, True, False, False, False]  # object 1
    assert (third.name, third.fps) == ("otb_seq", 30.0)
    assert first.path == tmp_path / "data/otb_seq"
    # resolve_inputs: the repeated clip (same files) is kept once
    assert [c.name for c in resolve_inputs([suite])] == ["walk", "MOT17-02"]


@pytest.mark.parametrize(("text", "match"), [
    ("clips:\n  - path: a\n    nmae: x\n",
     r"s\.yaml:3: clips\[0\]: unknown key 'nmae' \(expected path, name"),
    ("clip: []\n", r"s\.yaml:1: unknown key 'clip'"),
    ("clips:\n  - name: x\n", r"s\.yaml:2: clips\[0\]: missing key 'path'"),
    ("description: x\n", r"s\.yaml:1: missing key 'clips'"),
    ("clips: []\n", r"s\.yaml:1: 'clips' must be a non-empty list"),
    ("clips:\n  - path: seq\n    tags: [a, b]\n", r"s\.yaml:3: clips\[0\]: tags must be a mapping"),
    ("clips:\n  - path: seq\n    object_id: two\n", r"s\.yaml:3: clips\[0\]: object_id must be an integer"),
    ("clips:\n  - path: seq\n    fps: 0\n", r"s\.yaml:3: clips\[0\]: fps must be a number > 0"),
    ("clips:\n  - path: seq\n  - path: [x\n", r"s\.yaml:\d+: invalid YAML"),
    ("clips:\n  - path: seq\n    name: a\n  - path: seq\n    name: a\n",
     r"s\.yaml:4: clips\[1\]: name 'a' already used by clips\[0\]"),
    ("clips:\n  - path: missing\n", r"s\.yaml:2: clips\[0\]: .*missing: no such file or folder"),
    ("clips:\n  - path: seq\n    object_id: 2\n", r"s\.yaml:2: clips\[0\]: .*only to MOT clips"),
])
def test_malformed_suite(tmp_path: Path, text: str, match: str) -> None:
    otb(tmp_path / "seq", "1,1,5,5\n" * 3)
    data_error(match, load_suite, write(tmp_path / "s.yaml", text))


def test_missing_suite_file(tmp_path: Path) -> None:
    data_error(r"nope\.yaml: missing suite file", resolve_inputs, [tmp_path / "nope.yaml"])


def test_resolve_inputs_folder_of_clips_and_duplicate_names(tmp_path: Path) -> None:
    otb(tmp_path / "a/seq", "1,1,5,5\n" * 3)
    otb(tmp_path / "b/seq", "2,2,5,5\n" * 3)
    flycam(tmp_path / "b", "frame;x1;y1;w;h\n", stem="seq")  # a video clip also called 'seq'
    write(tmp_path / "b/notes.txt", "not a clip")
    clips = resolve_inputs([tmp_path])
    assert [(c.name, c.fmt) for c in clips] == [("a-seq", "otb"), ("b-seq", "otb"), ("b-seq-2", "flycam-csv")]
    assert box_of(clips[1].ground_truth[0]) == (1, 1, 5, 5)
    # the same folder twice: every clip once
    assert len(resolve_inputs([tmp_path / "a", tmp_path / "a/seq"])) == 1


def test_box_conversion_matches_core_box(tmp_path: Path) -> None:
    # TLD corners are inclusive 1-based pixels (OpenTLD bb_width.m: x2 - x1 + 1): (11.5, 21.5)-(31.5, 41.5)
    # covers 0-based (10.5, 20.5) up to the far edge of pixel 30.5, i.e. 31.5
    tld(tmp_path / "t", "11.5,21.5,31.5,41.5\n" * 3)
    gt = open_clip(tmp_path / "t").ground_truth[0]
    assert gt.box == Box.from_corners(10.5, 20.5, 31.5, 41.5).clipped(W, H)
    assert (gt.box.w, gt.box.h) == (21.0, 21.0)
