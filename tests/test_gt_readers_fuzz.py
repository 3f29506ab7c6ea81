"""Property-based tests of every ground-truth reader and importer: arbitrary bytes, and valid files with
random mutations, give either a parse or one DataError line naming the file (and the line where the
problem is on one), never a traceback."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmark.annotate import formats as F
from benchmark.datasets import open_clip
from flycamd import gt_formats
from flycamd.errors import DataError

W, H, N = 32, 24, 3
SETTINGS = settings(max_examples=120, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

# One valid file per format (N frames of a W x H clip), the seed of the mutations.
VALID = {
    "otb": "2,3,10,8\n3,4,10,8\nNaN,NaN,NaN,NaN\n",
    "lasot": "2,3,10,8\n3,4,10,8\n0,0,0,0\n",
    "got10k": "1.5,2,10,8\n2,3,10,8\n3,4,10,8\n",
    "vot": "1,2,10,8\n1,1,12,1,12,9,1,9\nm2,2,4,3,1,2,3,1\n",
    "tld": "2,3,11,10\n3,4,12,11\nNaN,NaN,NaN,NaN\n",
    "mot": "1,1,2,3,10,8,1,1,1.0\n2,1,3,4,10,8,1,1,0.0\n3,2,3,4,10,8,1,1,1.0\n",
    "flycam": "frame;x1;y1;w;h;source;visibility;flag\n1;0.1;0.1;0.3;0.3;human;visible;\n"
              "2;;;;;detector;absent;gap\n3;0.2;0.2;0.3;0.3;tracker;occluded;jump|size\n",
    "detections": "clip,frame,class_id,conf,x1,y1,w,h\nclip,1,0,0.9,0.1,0.1,0.3,0.3\n"
                  "clip,2,0,0.5,0.2,0.1,0.3,0.3\nclip,2,1,0.8,0.2,0.1,0.3,0.3\n",
    "got10k-labels": "0\n0\n1\n",
    "lasot-flags": "0,0,1\n",
    "cvat": '<?xml version="1.0"?><annotations><version>1.1</version><meta><task><name>c</name><size>3</size>'
            '<original_size><width>32</width><height>24</height></original_size></task></meta>'
            '<track id="0" label="person"><box frame="0" xtl="1" ytl="2" xbr="11" ybr="10" outside="0" '
            'occluded="0" keyframe="1"><attribute name="source">human</attribute></box>'
            '<box frame="2" xtl="2" ytl="2" xbr="12" ybr="10" outside="1" occluded="0" keyframe="1"/>'
            '</track></annotations>\n',
}


def _images(folder: Path, digits: int = 4) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(1, N + 1):
        cv2.imwrite(str(folder / f"{i:0{digits}d}.png"), np.full((H, W, 3), 40 * i, np.uint8))


def _video(path: Path) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H))
    for i in range(N):
        writer.write(np.full((H, W, 3), 40 * i, np.uint8))
    writer.release()


@pytest.fixture(scope="module")
def layouts(tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """Per format: (what to open, the ground-truth file the examples overwrite)."""
    root = tmp_path_factory.mktemp("layouts")
    out = {}
    for name, gt_name, img in (("otb", "groundtruth_rect.txt", "img"), ("lasot", "groundtruth.txt", "img"),
                               ("got10k", "groundtruth.txt", "."), ("vot", "groundtruth.txt", "color")):
        folder = root / name
        _images(folder / img, digits=8 if name == "got10k" else 4)
        if name == "lasot":
            (folder / "full_occlusion.txt").write_text("0,0,0\n")
        if name == "got10k":
            (folder / "absence.label").write_text("0\n0\n0\n")
        out[name] = (folder, folder / gt_name)
    (root / "mot" / "gt").mkdir(parents=True)
    _images(root / "mot" / "img1", digits=6)
    out["mot"] = (root / "mot", root / "mot" / "gt" / "gt.txt")
    (root / "tld").mkdir()
    _video(root / "tld" / "clip.avi")
    out["tld"] = (root / "tld", root / "tld" / "gt.txt")
    (root / "csv").mkdir()
    _video(root / "csv" / "clip.avi")
    out["flycam"] = out["detections"] = (root / "csv" / "clip.avi", root / "csv" / "clip.csv")
    # the per-frame label files, with their layout's valid ground truth beside them
    out["got10k-labels"] = (out["got10k"][0], out["got10k"][0] / "absence.label")
    out["lasot-flags"] = (out["lasot"][0], out["lasot"][0] / "full_occlusion.txt")
    return out


def _mutated(seed: str) -> st.SearchStrategy[bytes]:
    """The seed file with a few random byte edits (replace, insert, delete), or arbitrary bytes."""
    data = seed.encode()
    edit = st.tuples(st.sampled_from(["replace", "insert", "delete"]), st.integers(0, len(data)),
                     st.sampled_from(list(b",;. \n\t-+e0123456789naNxmM") + [0, 0xff, 0xc3]))

    def apply(edits: list[tuple[str, int, int]]) -> bytes:
        out = bytearray(data)
        for kind, pos, byte in edits:
            pos = min(pos, len(out))
            if kind == "insert":
                out.insert(pos, byte)
            elif kind == "delete" and pos < len(out):
                del out[pos]
            elif pos < len(out):
                out[pos] = byte
        return bytes(out)

    return st.one_of(st.lists(edit, min_size=1, max_size=6).map(apply), st.binary(max_size=200))


def _check(read: Callable[[], object], gt_file: Path) -> None:
    try:
        read()
    except DataError as exc:
        message = str(exc)
        assert "\n" not in message and "\r" not in message, message
        assert str(gt_file) in message or gt_file.name in message, message
        line = re.search(re.escape(str(gt_file)) + r":(\d+):", message)
        if line:  # a line it names exists in the file
            n_lines = len(gt_file.read_bytes().decode("utf-8", "replace").splitlines())
            assert 1 <= int(line.group(1)) <= max(n_lines, 1), message


@pytest.mark.parametrize("fmt", ["otb", "lasot", "got10k", "vot", "mot", "tld", "flycam", "detections",
                                 "got10k-labels", "lasot-flags"])
def test_clip_readers_parse_or_name_the_problem(layouts, fmt: str) -> None:
    clip_path, gt_file = layouts[fmt]
    base = fmt.split("-")[0]
    if base != fmt:
        layouts[base][1].write_text(VALID[base])
    gt_file.write_text(VALID[fmt])
    clip = open_clip(clip_path)  # the seed itself is valid
    assert len(clip.ground_truth) == N

    @SETTINGS
    @given(_mutated(VALID[fmt]))
    def run(data: bytes) -> None:
        gt_file.write_bytes(data)
        _check(lambda: open_clip(clip_path).ground_truth, gt_file)

    run()


IMPORTERS = {"flycam": "flycam", "otb": "otb", "mot": "mot", "cvat": "cvat"}


@pytest.mark.parametrize("fmt", sorted(IMPORTERS))
def test_annotation_importers_parse_or_name_the_problem(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / f"ann.{fmt}"
    seed = VALID["mot"].replace("3,2,", "3,1,") if fmt == "mot" else VALID[fmt]
    path.write_text(seed)
    assert F.import_file(path, fmt, W, H, N).n_frames == N

    @SETTINGS
    @given(_mutated(seed))
    def run(data: bytes) -> None:
        path.write_bytes(data)
        _check(lambda: F.import_file(path, fmt, W, H, N), path)

    run()


@pytest.mark.parametrize("reader", [gt_formats.read_otb, gt_formats.read_tld, gt_formats.read_mot,
                                    lambda p: gt_formats.read_flycam_csv(p, W, H)])
def test_flycamd_readers_on_arbitrary_bytes(tmp_path: Path, reader) -> None:
    path = tmp_path / "gt.txt"

    @SETTINGS
    @given(st.binary(max_size=300))
    def run(data: bytes) -> None:
        path.write_bytes(data)
        _check(lambda: reader(path), path)

    run()
