"""Round trips of every annotation reader/writer (FlyCam CSV with extra columns, OTB, MOT, CVAT video XML)."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmark.annotate import formats as F
from benchmark.annotate.formats import AnnotatedFrame, Annotation, Source
from flycamd.core import Box, Visibility
from flycamd.errors import DataError

W, H = 1280, 720


def sample() -> Annotation:
    """Six frames using every source, visibility and a few flags; boxes with awkward fractions."""
    frames = [
        AnnotatedFrame(Box(100.123456, 200.654321, 50.5, 80.25), Visibility.VISIBLE, Source.HUMAN),
        AnnotatedFrame(Box(110.0, 201.0, 51.0, 81.0), Visibility.VISIBLE, Source.DETECTOR, ("low_conf",)),
        AnnotatedFrame(Box(120.5, 202.5, 52.0, 82.0), Visibility.OCCLUDED, Source.TRACKER,
                       ("disagree", "gap")),
        AnnotatedFrame.absent(Source.DETECTOR, ("gap",)),
        AnnotatedFrame(Box(0.0, 0.0, 1279.0, 719.0), Visibility.VISIBLE, Source.INTERPOLATED),
        AnnotatedFrame(Box(1000.333, 600.777, 30.111, 40.999), Visibility.VISIBLE, Source.DETECTOR,
                       ("jump", "ambiguous")),
    ]
    return Annotation("clip", W, H, frames)


def assert_boxes_close(a: Box | None, b: Box | None, tol: float) -> None:
    assert (a is None) == (b is None)
    if a is not None:
        for u, v in zip((a.x, a.y, a.w, a.h), (b.x, b.y, b.w, b.h), strict=True):
            assert abs(u - v) <= tol, (a, b)


def test_flycam_csv_round_trip_with_extra_columns(tmp_path: Path):
    ann = sample()
    path = tmp_path / "clip.csv"
    F.write_flycam_csv(ann, path)
    lines = path.read_text().splitlines()
    assert lines[0] == "frame;x1;y1;w;h;source;visibility;flag"
    assert lines[3] == "3;0.094141;0.281250;0.040625;0.113889;tracker;occluded;disagree|gap"
    assert lines[4] == "4;;;;;detector;absent;gap"
    back = F.read_flycam_csv(path, W, H, 6)
    for a, b in zip(ann.frames, back.frames, strict=True):
        assert_boxes_close(a.box, b.box, 0.5e-6 * W + 1e-9)
        assert (a.visibility, a.source, a.flags) == (b.visibility, b.source, b.flags)
    F.write_flycam_csv(back, tmp_path / "again.csv")
    assert (tmp_path / "again.csv").read_text() == path.read_text()


def test_flycam_csv_seed_format_and_missing_rows(tmp_path: Path):
    path = tmp_path / "seed.csv"
    path.write_text("frame;x1;y1;w;h\n1;0.25;0.5;0.1;0.2\n3;0.5;0.5;0.25;0.25\n")
    ann = F.read_flycam_csv(path, 320, 240, 4)
    assert ann.frames[0].box == Box(80, 120, 32, 48) and ann.frames[0].source is Source.HUMAN
    assert ann.frames[1].visibility is Visibility.ABSENT and ann.frames[3].visibility is Visibility.ABSENT
    assert ann.frames[2].box == Box(160, 120, 80, 60)


def test_flycam_csv_read_by_the_benchmark_reader(tmp_path: Path, data_dir: Path):
    """The written CSV beside a video is ground truth for `open_clip` (the benchmark's own reader)."""
    from benchmark.datasets import open_clip

    src = data_dir / "seedfmt" / "Pedestrian2.mp4"
    video = tmp_path / "Pedestrian2.mp4"
    video.symlink_to(src)
    ours = F.read_flycam_csv(data_dir / "seedfmt" / "Pedestrian2.csv", 320, 240, 338)
    occluded = AnnotatedFrame(ours.frames[4].box, Visibility.OCCLUDED, Source.HUMAN, ("jump",))
    ours = ours.with_frame(5, occluded)
    F.write_flycam_csv(ours, tmp_path / "Pedestrian2.csv")
    clip = open_clip(video)
    assert clip.n_frames == 338
    for a, g in zip(ours.frames, clip.ground_truth, strict=True):
        assert a.visibility == g.visibility
        if a.visibility is Visibility.VISIBLE:
            assert_boxes_close(a.box.clipped(320, 240), g.box, 1e-3)


def test_otb_round_trip(tmp_path: Path):
    ann = sample()
    path = tmp_path / "groundtruth_rect.txt"
    F.write_otb(ann, path)
    lines = path.read_text().splitlines()
    assert lines[0] == "101.12,201.65,50.50,80.25"  # 1-based, 2 decimals
    assert lines[3] == "NaN,NaN,NaN,NaN"
    back = F.read_otb(path, W, H)
    assert back.n_frames == 6
    for a, b in zip(ann.frames, back.frames, strict=True):
        assert_boxes_close(a.box, b.box, 0.005 + 1e-9)
        # OTB has no occlusion: an occluded frame with a box reads back as visible
        expected = Visibility.ABSENT if a.box is None else Visibility.VISIBLE
        assert b.visibility is expected


def test_mot_round_trip(tmp_path: Path):
    ann = sample()
    path = tmp_path / "gt.txt"
    F.write_mot(ann, path)
    lines = path.read_text().splitlines()
    assert len(lines) == 5  # the absent frame has no row
    assert lines[2] == "3,1,121.50,203.50,52.00,82.00,1,1,0.0"
    back = F.read_mot(path, W, H, 6)
    for a, b in zip(ann.frames, back.frames, strict=True):
        assert_boxes_close(a.box, b.box, 0.005 + 1e-9)
        assert a.visibility is b.visibility


def test_mot_several_ids_need_a_choice(tmp_path: Path):
    path = tmp_path / "gt.txt"
    path.write_text("1,1,10,10,5,5,1,1,1\n1,2,20,20,5,5,1,1,1\n")
    with pytest.raises(DataError, match="several object ids"):
        F.read_mot(path, 100, 100, 1)
    assert F.read_mot(path, 100, 100, 1, track_id=2).frames[0].box == Box(19, 19, 5, 5)


def test_cvat_round_trip_is_lossless_to_rounding(tmp_path: Path):
    ann = sample()
    path = tmp_path / "clip.xml"
    F.write_cvat(ann, path)
    back = F.read_cvat(path)
    assert (back.width, back.height, back.n_frames, back.name) == (W, H, 6, "clip")
    for a, b in zip(ann.frames, back.frames, strict=True):
        # corners are written with 2 decimals: w = xbr - xtl is within 0.01
        assert_boxes_close(a.box, b.box, 0.01 + 1e-9)
        assert (a.visibility, a.source, a.flags) == (b.visibility, b.source, b.flags)


def test_cvat_import_interpolates_between_keyframes(tmp_path: Path):
    path = tmp_path / "cvat.xml"
    path.write_text("""<?xml version="1.0" encoding="utf-8"?>
<annotations><version>1.1</version>
<meta><task><name>t</name><size>7</size><original_size><width>100</width><height>80</height></original_size>
</task></meta>
<track id="3" label="person" source="manual">
 <box frame="1" outside="0" occluded="0" keyframe="1" xtl="10" ytl="10" xbr="20" ybr="30" z_order="0"/>
 <box frame="3" outside="0" occluded="0" keyframe="1" xtl="20" ytl="10" xbr="40" ybr="30" z_order="0"/>
 <box frame="4" outside="1" occluded="0" keyframe="1" xtl="20" ytl="10" xbr="40" ybr="30" z_order="0"/>
 <box frame="6" outside="0" occluded="1" keyframe="1" xtl="0" ytl="0" xbr="5" ybr="5" z_order="0"/>
</track></annotations>""")
    ann = F.read_cvat(path)
    f = ann.frames
    assert f[0].visibility is Visibility.ABSENT  # before the first keyframe
    assert f[1].box == Box(10, 10, 10, 20) and f[1].source is Source.HUMAN
    assert f[2].box == Box(15, 10, 15, 20) and f[2].source is Source.INTERPOLATED  # halfway
    assert f[3].box == Box(20, 10, 20, 20)
    assert f[4].visibility is Visibility.ABSENT and f[5].visibility is Visibility.ABSENT
    assert f[6].visibility is Visibility.OCCLUDED and f[6].box == Box(0, 0, 5, 5)


@pytest.mark.parametrize("text, message", [
    ("frame;x1;y1;w;h\n1;0.1;0.1;0.1\n", "4 fields, expected 5"),
    ("frame;x1;y1;w;h\n1;0.1;0.1;0.1;abc\n", "h 'abc' is not a number"),
    ("frame;x1;y1;w;h;source\n1;0.1;0.1;0.1;0.1;robot\n", "source 'robot'"),
    ("frame;x1;y1;w;h\n9;0.1;0.1;0.1;0.1\n", "frame 9 is past the end of the clip \\(3 frames"),
    ("frame;x1;y1;w;h\n1;0.1;0.1;0.1;0.1\n1;0.1;0.1;0.1;0.1\n", "frame 1 already given on line 2"),
    ("x;y\n", "expected header"),
])
def test_flycam_csv_errors_name_file_and_line(tmp_path: Path, text: str, message: str):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=message) as info:
        F.read_flycam_csv(path, 100, 100, 3)
    assert str(path) in str(info.value)


def test_import_file_by_format(tmp_path: Path):
    ann = sample()
    for fmt, name in (("flycam", "a.csv"), ("otb", "a.txt"), ("mot", "m.txt"), ("cvat", "a.xml")):
        F.export(ann, fmt, tmp_path / name)
        back = F.import_file(tmp_path / name, fmt, W, H, 6)
        assert back.n_frames == 6 and back.frames[0].box is not None
    with pytest.raises(DataError, match="6 frames, but the clip has 7"):
        F.import_file(tmp_path / "a.txt", "otb", W, H, 7)


def test_detection_rows_quote_a_clip_name_with_a_comma_and_read_back(tmp_path: Path) -> None:
    from benchmark.annotate.detections import HEADER, detection_rows, read_detections
    from flycamd.core import Detection

    dets = [Detection(Box(32, 24, 64, 48), 0, 0.75)]
    rows = detection_rows('ski run 3, "north"', 2, dets, 320, 240)
    assert rows == ['"ski run 3, ""north""",2,0,0.7500,0.100000,0.100000,0.200000,0.200000']
    path = tmp_path / "detections.csv"
    path.write_text("\n".join([HEADER, *rows]) + "\n", encoding="utf-8")
    got = read_detections(path, 320, 240, 3)
    assert got[0] == [] and got[2] == []
    assert got[1][0].box == Box(32, 24, 64, 48) and got[1][0].confidence == pytest.approx(0.75)
