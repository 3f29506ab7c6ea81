"""`python -m flycamd.daemon.bench`: bad arguments are named before a clip is read (exit 2, no traceback)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize(("args", "message"), [
    (["--trackers", "nano,bogus"], "--trackers: unknown tracker 'bogus'; known trackers:"),
    (["--trackers", ","], "--trackers: give at least one tracker"),
    (["--clip", "/nonexistent/clip.mp4"], "--clip /nonexistent/clip.mp4: no such video file"),
    (["--box", "1,2,3"], "--box '1,2,3': expected x,y,w,h in pixels, w and h > 0"),
    (["--box", "1,2,0,4"], "--box '1,2,0,4': expected x,y,w,h in pixels, w and h > 0"),
])
def test_bad_arguments_are_named_and_exit_2(tmp_path, args, message):
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"")  # a file, so that only the argument under test is wrong
    if "--clip" not in args:
        args = ["--clip", str(clip), *args]
    proc = subprocess.run([sys.executable, "-m", "flycamd.daemon.bench", *args],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
