"""A fully cached re-run imports no OpenCV and rewrites no trajectory file."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
RUN = """
import runpy, sys
sys.argv = ["flycamd", "benchmark", *sys.argv[1:]]
try:
    runpy.run_module("flycamd", run_name="__main__")
except SystemExit as exc:
    code = exc.code
else:
    code = 0
print("CV2", "cv2" in sys.modules)
sys.exit(code)
"""


def test_cached_rerun_imports_no_opencv(tmp_path: Path) -> None:
    folder = tmp_path / "clips" / "seq"
    folder.mkdir(parents=True)
    writer = cv2.VideoWriter(str(folder / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    for i in range(8):
        frame = np.zeros((48, 64, 3), np.uint8)
        frame[10 + i:30 + i, 10:30] = 255
        writer.write(frame)
    writer.release()
    (folder / "gt.txt").write_text("".join(f"11,{11 + i},30,{30 + i}\n" for i in range(8)))
    env = {**os.environ, "PYTHONPATH": str(REPO), "FLYCAMD_CACHE_DIR": str(tmp_path / "facts")}
    args = [sys.executable, "-c", RUN, str(tmp_path / "clips"), "--trackers", "kcf", "--no-progress",
            "--out", str(tmp_path / "out"), "--jobs", "1"]
    first = subprocess.run(args, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert first.returncode == 0, first.stderr
    assert "CV2 True" in first.stdout
    trajectories = sorted((tmp_path / "out" / "trajectories").glob("*.csv"))
    assert trajectories
    before = [p.stat().st_mtime_ns for p in trajectories]
    again = subprocess.run(args, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert again.returncode == 0, again.stderr
    assert "1 from cache" in again.stdout and "CV2 False" in again.stdout
    assert [p.stat().st_mtime_ns for p in trajectories] == before
