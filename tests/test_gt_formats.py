"""flycamd.gt_formats, the one reader and writer per format, and its users outside the benchmark."""

from __future__ import annotations

from pathlib import Path

import pytest

from flycamd import gt_formats
from flycamd.core import Box, Visibility
from flycamd.errors import DataError


def test_otb_is_one_based_and_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "groundtruth_rect.txt"
    path.write_text("11\t21\t30\t40\nNaN,NaN,NaN,NaN\n1;1;0;0\n")
    rows = gt_formats.read_otb(path)
    assert [r.box for r in rows] == [Box(10, 20, 30, 40), None, Box(0, 0, 0, 0)]
    assert rows[1].where == f"{path}:2"
    gt_formats.write_otb([r.box for r in rows], tmp_path / "back.txt")
    assert [r.box for r in gt_formats.read_otb(tmp_path / "back.txt")] == [r.box for r in rows]


def test_tld_corners_are_inclusive(tmp_path: Path) -> None:
    path = tmp_path / "gt.txt"
    path.write_text("1,1,1,1\n147,110,180,142\n")
    assert [r.box for r in gt_formats.read_tld(path)] == [Box(0, 0, 1, 1), Box(146, 109, 34, 33)]


def test_mot_rows_and_writer(tmp_path: Path) -> None:
    path = tmp_path / "gt.txt"
    gt_formats.write_mot([(Box(0, 1, 5, 6), Visibility.VISIBLE), (None, Visibility.ABSENT),
                          (Box(2, 2, 3, 3), Visibility.OCCLUDED)], path, track_id=7)
    rows = gt_formats.read_mot(path, n_frames=3)
    assert [(r.frame, r.object_id, r.box, r.visibility) for r in rows] == [
        (1, 7, Box(0, 1, 5, 6), 1.0), (3, 7, Box(2, 2, 3, 3), 0.0)]
    with pytest.raises(DataError, match=r"gt\.txt:1: frame 1 is past the end of the clip"):
        gt_formats.read_mot(path, n_frames=0)


def test_flycam_csv_round_trip(tmp_path: Path) -> None:
    rows = [(Box(10, 20, 30, 40), Visibility.VISIBLE, "human", ()),
            (None, Visibility.ABSENT, "detector", ("gap",)),
            (Box(0, 0, 8, 8), Visibility.OCCLUDED, "tracker", ("jump", "size"))]
    path = tmp_path / "clip.csv"
    gt_formats.write_flycam_csv(rows, 200, 100, path)
    table = gt_formats.read_flycam_csv(path, 200, 100, n_frames=3)
    assert table.kind == "flycam-csv"
    got = [(r.frame, r.box, r.visibility, r.source, r.flags) for r in table.rows]
    assert got[1] == (2, None, Visibility.ABSENT, "detector", ("gap",))
    assert got[2][1:] == (Box(0, 0, 8, 8), Visibility.OCCLUDED, "tracker", ("jump", "size"))
    assert got[0][1].x == pytest.approx(10) and got[0][1].h == pytest.approx(40)


def test_sim_demo_reads_otb_one_based_like_the_benchmark(data_dir: Path) -> None:
    from benchmark.datasets import open_clip
    from flycamd.sim.demo import read_otb_ground_truth

    seq = data_dir / "uav123" / "person12_1"
    demo = read_otb_ground_truth(seq / "groundtruth_rect.txt")
    bench = [g.box for g in open_clip(seq).ground_truth]
    assert demo[0] == bench[0]
    first = (seq / "groundtruth_rect.txt").read_text().splitlines()[0]
    x = float(first.replace("\t", ",").split(",")[0])
    assert demo[0].x == x - 1  # OTB is 1-based


def test_daemon_bench_first_box_is_the_benchmarks(data_dir: Path) -> None:
    from benchmark.datasets import open_clip
    from flycamd.daemon.bench import first_box

    clip = open_clip(data_dir / "seedfmt" / "Person12.mp4")
    box = first_box(data_dir / "seedfmt" / "Person12.mp4", clip.width, clip.height)
    want = clip.ground_truth[0].box  # (clipped to the frame by the benchmark: equal to rounding)
    assert (box.x, box.y, box.w, box.h) == pytest.approx((want.x, want.y, want.w, want.h), abs=1e-9)
