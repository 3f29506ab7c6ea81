"""A video whose frames were never counted is decoded once: into the frame store, checked against its ground
truth there (the same one-line errors as when opening), and its count remembered for the next run."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark.datasets import facts, open_clip
from benchmark.datasets.clip import deferred_counting
from benchmark.frames import decode_clip
from flycamd.errors import DataError

W, H = 32, 24
SHARED_TLD = Path("/work/shared/data/tld/03_pedestrian1")


def tld(folder: Path, n_rows: int, n_frames: int) -> Path:
    folder.mkdir(parents=True)
    writer = cv2.VideoWriter(str(folder / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H))
    for i in range(n_frames):
        writer.write(np.full((H, W, 3), 30 * i, np.uint8))
    writer.release()
    (folder / "gt.txt").write_text("1,1,5,5\n" * n_rows)
    return folder


@pytest.fixture
def fresh_facts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("FLYCAMD_CACHE_DIR", str(tmp_path / "facts"))
    monkeypatch.setattr(facts, "_FACTS", None)
    monkeypatch.setattr(facts, "_DIRTY", False)
    return tmp_path / "facts" / "file-facts.json"


def count_decodes(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Patch cv2.VideoCapture (the readers import cv2 when they decode) to count the frames each capture
    reads."""
    reads: list[int] = []
    real = cv2.VideoCapture

    class Counting:
        def __init__(self, path: str) -> None:
            self._cap = real(path)
            reads.append(0)

        def __getattr__(self, name: str):  # noqa: ANN204
            return getattr(self._cap, name)

        def read(self, *args):  # noqa: ANN002, ANN202
            reads[-1] += 1
            return self._cap.read(*args)

        def grab(self) -> bool:
            reads[-1] += 1
            return self._cap.grab()

    monkeypatch.setattr(cv2, "VideoCapture", Counting)
    return reads


def test_decoded_once_and_the_count_remembered(tmp_path: Path, fresh_facts: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tld(tmp_path / "seq", n_rows=7, n_frames=7)
    reads = count_decodes(monkeypatch)
    with deferred_counting():
        clip = open_clip(folder)
    assert clip.n_frames == 7 and clip.count_from_gt == folder / "gt.txt"
    assert max(reads) <= 1  # opening read the first frame only
    out = tmp_path / "f.npy"
    decode_clip(clip, [(W, H, str(out))])
    assert np.load(out, mmap_mode="r").shape == (7, H, W, 3)
    assert sorted(reads)[-1] == 8  # one decode: 7 frames and the read that found the end
    clip.count_verified()
    facts.save()
    stored = json.loads(fresh_facts.read_text())
    assert [v for k, v in stored.items() if k.startswith("video")] == [[7, W, H, 25.0]]
    reads.clear()
    with deferred_counting():
        again = open_clip(folder)
    assert again.count_from_gt is None and again.n_frames == 7 and reads == []  # nothing decoded


@pytest.mark.parametrize(("n_rows", "n_frames", "message"), [
    (4, 3, r"gt\.txt: 4 ground-truth rows but .*clip\.avi has only 3 frames \(ground truth longer"),
    (2, 3, r"gt\.txt: 2 ground-truth rows but .*clip\.avi has 3 frames; expected one row per frame"),
])
def test_a_count_mismatch_gives_its_one_line_error_when_decoded(
        tmp_path: Path, fresh_facts: Path, n_rows: int, n_frames: int, message: str) -> None:
    folder = tld(tmp_path / "seq", n_rows, n_frames)
    with pytest.raises(DataError, match=message):
        open_clip(folder)  # outside the benchmark: counted when opened, as before
    facts._FACTS = {}  # forget that count
    with deferred_counting():
        clip = open_clip(folder)
    out = tmp_path / "f.npy"
    with pytest.raises(DataError, match=message) as err:
        decode_clip(clip, [(W, H, str(out))])
    assert "\n" not in str(err.value)
    assert not out.exists() and not list(tmp_path.glob("f.npy.*"))  # nothing half-written left
    assert clip.count_from_gt is not None  # not remembered


@pytest.mark.skipif(not SHARED_TLD.is_dir(), reason="needs the shared TLD clips")
def test_tld_mpg_decoded_count_equals_its_ground_truth_rows(tmp_path: Path, fresh_facts: Path) -> None:
    # CAP_PROP_FRAME_COUNT under-reports on these .mpg files; the decoded count is what must match.
    folder = tmp_path / SHARED_TLD.name
    shutil.copytree(SHARED_TLD, folder)
    rows = len((folder / "gt.txt").read_text().splitlines())
    with deferred_counting():
        clip = open_clip(folder)
    assert clip.count_from_gt is not None and clip.n_frames == rows
    out = tmp_path / "f.npy"
    decode_clip(clip, [(160, 120, str(out))])
    assert np.load(out, mmap_mode="r").shape == (rows, 120, 160, 3)
    assert clip.n_frames == open_clip(folder).n_frames  # the counting open agrees


def test_benchmark_command_decodes_once_and_remembers(tmp_path: Path, fresh_facts: Path) -> None:
    import argparse

    from benchmark.cli import add_arguments, main

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    good = tld(tmp_path / "clips" / "good", 6, 6)
    tld(tmp_path / "clips" / "bad", 5, 6)
    args = parser.parse_args([str(tmp_path / "clips"), "--trackers", "kcf", "--no-progress",
                                      "--out", str(tmp_path / "out"), "--jobs", "1"])
    assert main(args) == 1  # the bad clip's run fails, the good one is scored
    stored = json.loads(fresh_facts.read_text())
    videos = {k.split("\0")[1]: v for k, v in stored.items() if k.startswith("video")}
    assert videos == {str((good / "clip.avi").resolve()): [6, W, H, 25.0]}


def test_saving_facts_keeps_what_another_process_saved(tmp_path: Path, fresh_facts: Path) -> None:
    """Two benchmark processes share the facts file: the one that saves last keeps the other's entries."""
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"a")
    b.write_bytes(b"bb")
    facts.fact("n", a, lambda: 1)  # this process learns a ...
    other = {facts._key("n", b): 2}  # ... while another one saved b
    fresh_facts.parent.mkdir(parents=True)
    fresh_facts.write_text(json.dumps(other))
    facts.save()
    saved = json.loads(fresh_facts.read_text())
    assert saved == {facts._key("n", a): 1, facts._key("n", b): 2}
    assert facts.known("n", b) == 2
