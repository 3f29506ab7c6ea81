"""`python -m benchmark.variants`: mirrored and time-reversed copies of a clip, read back by the readers.

The clip is drawn here (four 40x30 frames, each with its own grey level on the left half, white on the
right), so which frame went where and which way it faces is visible despite JPEG; the copies' boxes are
worked out by hand.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark import variants
from benchmark.datasets import resolve_inputs
from flycamd.core import Box

LEVELS = (40, 80, 120, 160)  # frame k's left half
ROWS = ("6,3,10,20", "NaN,NaN,NaN,NaN", "11,4,8,16", "1,1,40,30")  # OTB: 1-based x, y


def _clip(root: Path) -> Path:
    folder = root / "walk"
    (folder / "img").mkdir(parents=True)
    for k, level in enumerate(LEVELS, 1):
        frame = np.full((30, 40, 3), 250, np.uint8)
        frame[:, :20] = level
        cv2.imwrite(str(folder / "img" / f"{k:04d}.png"), frame)
    (folder / "groundtruth_rect.txt").write_text("\n".join(ROWS) + "\n")
    suite = root / "suite.yaml"
    suite.write_text("clips:\n  - path: walk\n    fps: 12.5\n    tags: {view: drone}\n")
    return suite


def _boxes(clip) -> list:  # noqa: ANN001
    return [g.box if g.has_object else None for g in clip.ground_truth]


def test_mirrored_and_reversed_copies_read_back_with_their_boxes_frames_and_frame_rate(tmp_path: Path,
                                                                                        capsys) -> None:
    suite = _clip(tmp_path)
    out = tmp_path / "variants"
    assert variants.main([str(suite), "--out", str(out)]) == 0
    assert capsys.readouterr().out.split() == [str(out / "mirror.yaml"), str(out / "reverse.yaml")]
    mirror = resolve_inputs([out / "mirror.yaml"])[0]
    reverse = resolve_inputs([out / "reverse.yaml"])[0]
    for clip in (mirror, reverse):
        assert (clip.n_frames, clip.width, clip.height, clip.fps) == (4, 40, 30, 12.5)
    assert mirror.tags == {"view": "drone", "variant": "mirror"}
    assert reverse.tags == {"view": "drone", "variant": "reverse"}
    # Mirrored in a 40 px frame: x -> 40 - x - w (5 + 10 -> 25; 10 + 8 -> 22; the whole frame stays).
    assert _boxes(mirror) == [Box(25, 2, 10, 20), None, Box(22, 3, 8, 16), Box(0, 0, 40, 30)]
    # Reversed: frame 4's box first, the absent frame 2 becomes frame 3.
    assert _boxes(reverse) == [Box(0, 0, 40, 30), Box(10, 3, 8, 16), None, Box(5, 2, 10, 20)]
    mirrored, reversed_ = list(mirror.frames()), list(reverse.frames())
    for i, level in enumerate(LEVELS):
        m, r = mirrored[i].astype(int), reversed_[len(LEVELS) - 1 - i].astype(int)
        assert abs(m[:, 20:].mean() - level) < 3 and abs(m[:, :20].mean() - 250) < 3  # grey now on the right
        assert abs(r[:, :20].mean() - level) < 3 and abs(r[:, 20:].mean() - 250) < 3


def test_a_thinned_copy_keeps_every_third_frame_at_a_third_of_the_frame_rate(tmp_path: Path, capsys) -> None:
    suite = _clip(tmp_path)
    out = tmp_path / "variants"
    assert variants.main([str(suite), "--out", str(out), "--kinds", "third"]) == 0
    assert capsys.readouterr().out.split() == [str(out / "third.yaml")]
    third = resolve_inputs([out / "third.yaml"])[0]
    # Frames 1 and 4 of four (1, 1 + 3), at 12.5 / 3 fps.
    assert (third.n_frames, third.width, third.height) == (2, 40, 30)
    assert third.fps == pytest.approx(12.5 / 3)
    assert third.tags == {"view": "drone", "variant": "third"}
    assert _boxes(third) == [Box(5, 2, 10, 20), Box(0, 0, 40, 30)]
    for frame, level in zip(third.frames(), (LEVELS[0], LEVELS[3]), strict=True):
        assert abs(frame[:, :20].astype(int).mean() - level) < 3


def test_a_complete_copy_is_kept_and_an_interrupted_one_written_again(tmp_path: Path, capsys) -> None:
    suite = _clip(tmp_path)
    out = tmp_path / "variants"
    assert variants.main([str(suite), "--out", str(out), "--kinds", "mirror"]) == 0
    first = out / "mirror" / "walk" / "img" / "0001.jpg"
    stamp = first.stat().st_mtime_ns
    (out / "reverse" / "walk.partial" / "img").mkdir(parents=True)  # a copy interrupted half-way
    (out / "reverse" / "walk.partial" / "img" / "0001.jpg").write_bytes(b"half")
    capsys.readouterr()
    assert variants.main([str(suite), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "mirror walk: kept (already complete)" in err and "reverse walk: written" in err
    assert first.stat().st_mtime_ns == stamp
    assert not (out / "reverse" / "walk.partial").exists()
    assert _boxes(resolve_inputs([out / "reverse.yaml"])[0])[0] == Box(0, 0, 40, 30)


def test_bad_input_gets_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    assert variants.main([str(tmp_path / "missing"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "missing" in err[0]
    with pytest.raises(SystemExit) as exc:
        variants.main([str(tmp_path), "--out", str(tmp_path / "out"), "--kinds", "upside_down"])
    assert exc.value.code == 2
    assert "--kinds: unknown kind(s) upside_down" in capsys.readouterr().err
