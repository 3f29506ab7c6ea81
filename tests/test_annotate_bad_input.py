"""`flycamd annotate` on bad input: the reader's one line, before any detection pass."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent


def _video(path: Path, n: int = 4) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    for i in range(n):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    return path


def _annotate(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flycamd", "annotate", *args, "--quiet"], cwd=cwd,
                          capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


def test_init_from_gt_on_a_malformed_csv_reports_the_parse_error(tmp_path: Path) -> None:
    video = _video(tmp_path / "clip.avi")
    (tmp_path / "clip.csv").write_text("frame;x1;y1;w;h\n1;0.1;0.1;0.2;0.2\n2;0.1;oops;0.2;0.2\n")
    result = _annotate(str(video), "--init-from-gt", "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.strip() == (f"flycamd annotate: error: {tmp_path / 'clip.csv'}:3: y1 'oops' is not "
                                     "a number")
    assert not (tmp_path / "out").exists()


def test_compare_without_ground_truth_fails_before_the_detection_pass(tmp_path: Path) -> None:
    video = _video(tmp_path / "bare.avi")
    result = _annotate(str(video), "--compare", "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert result.returncode == 2
    assert "--compare: the clip has no ground truth to compare with" in result.stderr
    assert result.stderr.strip().count("\n") == 0
    assert not (tmp_path / "out").exists()  # nothing was detected or written
