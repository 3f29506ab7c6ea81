"""`python -m benchmark.daemon_check`: scoring the real daemon's track log, the table, the command line.

The real daemon's runs (minutes of real time) are in the README; here the pieces that turn a track log
into the figures, worked out by hand, and the command's handling of its inputs.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from benchmark import daemon_check
from benchmark.daemon_check import format_table, lock_on_s, read_track_log, run_daemon, score
from flycamd.core import Box, GroundTruthFrame, TrackResult
from flycamd.daemon.settings import DaemonConfig

REPO = Path(__file__).resolve().parent.parent
A = Box(10, 10, 20, 40)  # the target
FAR = Box(100, 100, 20, 40)  # IoU 0 with it
NEAR = Box(14, 10, 20, 40)  # IoU 16x40 / (2 x 800 - 640) = 640 / 960 = 0.667 with it
SHIFTED = Box(22, 10, 20, 40)  # IoU 8x40 / (1600 - 320) = 320 / 1280 = 0.25 with it


def _seen(box: Box | None) -> TrackResult:
    return TrackResult(box, box is not None)


def test_lock_on_is_the_first_covered_frame_after_the_first_visible_one_in_seconds():
    gt = [GroundTruthFrame.absent(), GroundTruthFrame(A), GroundTruthFrame(A), GroundTruthFrame(A)]
    # Frame 1 absent, frame 2 the first visible one: a box far off (not covered), frame 3 a box at IoU
    # 0.25 (not at 0.4), frame 4 at 0.667: locked on 2 frames after the first visible one, 0.2 s at 10 fps.
    results = [_seen(NEAR), _seen(FAR), _seen(SHIFTED), _seen(NEAR)]
    assert lock_on_s(gt, results, 10.0, 0.4) == pytest.approx(0.2)
    assert lock_on_s(gt, results, 10.0, 0.2) == pytest.approx(0.1)  # 0.25 counts at T_iou 0.2
    assert math.isnan(lock_on_s(gt, [_seen(None)] * 4, 10.0, 0.4))  # never
    assert math.isnan(lock_on_s([GroundTruthFrame.absent()] * 2, [_seen(A)] * 2, 10.0, 0.4))  # no target


def test_coverage_and_absence_honesty_count_only_the_frames_with_a_result():
    gt = [GroundTruthFrame(A), GroundTruthFrame(A), GroundTruthFrame(A), GroundTruthFrame(A),
          GroundTruthFrame.absent(), GroundTruthFrame.absent(), GroundTruthFrame.absent()]
    # Visible: covered, not covered (0.25), covered, left out (None); absent: no box, a box, left out.
    results = [_seen(NEAR), _seen(SHIFTED), _seen(A), None, _seen(None), _seen(FAR), None]
    coverage, absence = score(gt, results, 0.4)
    assert coverage == pytest.approx(2 / 3)
    assert absence == pytest.approx(1 / 2)


def test_a_frame_without_its_own_record_shows_the_one_before_it(tmp_path):
    log = tmp_path / "track.csv"
    log.write_text(
        "frame,capture_ts,x,y,w,h,ok,confidence,state,latency_s,event\n"
        "1,0.0,10.00,10.00,20.00,40.00,1,0.99,tracking,0.005,init:initial_box\n"
        "3,0.1,,,,,0,,lost,0.005,verify:absent\n"
        "4,0.2,12.00,11.00,20.00,40.00,1,0.98,tracking,0.005,init:lost\n"
    )
    results = read_track_log(log, 6)
    assert [r.box for r in results] == [A, A, None, Box(12, 11, 20, 40), Box(12, 11, 20, 40),
                                        Box(12, 11, 20, 40)]
    assert [r.has_hypothesis for r in results] == [True, True, False, True, True, True]
    # Nothing logged yet for the first frames (the tracker taking its first frame later): no box there.
    late = tmp_path / "late.csv"
    late.write_text("frame,capture_ts,x,y,w,h,ok,confidence,state,latency_s,event\n"
                    "3,0.1,10.00,10.00,20.00,40.00,1,0.99,tracking,0.005,init:initial_box\n")
    assert [r.box for r in read_track_log(late, 4)] == [None, None, A, A]


def test_the_table_by_hand():
    rows = [
        {"clip": "a", "frames": 10, "fps": 25.0, "daemon_cov": 0.9, "pipeline_cov": 1.0,
         "daemon_abs": math.nan, "pipeline_abs": math.nan, "daemon_lock_s": 0.04, "pipeline_lock_s": 0.08},
        {"clip": "b", "frames": 20, "fps": 10.0, "daemon_cov": 0.5, "pipeline_cov": 0.6, "daemon_abs": 0.75,
         "pipeline_abs": 1.0, "daemon_lock_s": math.nan, "pipeline_lock_s": 1.5},
        {"clip": "c", "note": "first visible frame is not frame 1 (initial_box refers to it)"},
    ]
    lines = format_table(rows, select=False).splitlines()
    assert lines[2] == "| a | 10 | 25 | 0.900 | 1.000 | -0.100 |  |  | 0.04 | 0.08 |"
    assert lines[3] == "| b | 20 | 10 | 0.500 | 0.600 | -0.100 | 0.750 | 1.000 |  | 1.50 |"
    assert lines[4] == "| c | first visible frame is not frame 1 (initial_box refers to it) |"
    assert lines[5] == "| mean | | | 0.700 | 0.800 | -0.100 | | |"  # (0.9 + 0.5) / 2, (1.0 + 0.6) / 2
    assert "lock-on" not in format_table(rows[:1], select=True)


def test_the_daemon_writes_its_track_log_where_it_is_to_be_kept(tmp_path, monkeypatch):
    calls = []

    def fake_run(cmd, **kwargs):  # noqa: ANN001, ANN003, ANN202 - the real one plays the clip in real time
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 0, "", "")

    monkeypatch.setattr(daemon_check.subprocess, "run", fake_run)
    kept = tmp_path / "logs" / "clip.csv"
    assert run_daemon(DaemonConfig(), tmp_path / "clip.avi", A, (320, 240), tmp_path, 10.0, kept) == kept
    assert run_daemon(DaemonConfig(), tmp_path / "clip.avi", None, (320, 240), tmp_path, 10.0) == (
        tmp_path / "track.csv")
    assert calls[0][calls[0].index("--track-log") + 1] == str(kept)
    assert calls[1][calls[1].index("--track-log") + 1] == str(tmp_path / "track.csv")


def test_every_clip_keeps_its_track_log_under_the_folder_given(tmp_path, monkeypatch, capsys):
    clip = tmp_path / "good"
    (clip / "img").mkdir(parents=True)
    import cv2
    import numpy as np

    for k in (1, 2):
        cv2.imwrite(str(clip / "img" / f"{k:04d}.jpg"), np.full((90, 160, 3), 40 * k, np.uint8))
    (clip / "groundtruth_rect.txt").write_text("10,10,20,30\n12,10,20,30\n")
    seen = []

    def fake_check(clip, cfg, costs, select, t_iou, track_log=None):  # noqa: ANN001, ANN202 - runs the daemon
        seen.append((clip.name, select, track_log))
        return {"clip": clip.name, "note": "checked"}

    monkeypatch.setattr(daemon_check, "check_clip", fake_check)
    logs = tmp_path / "logs"
    levels = cv2.utils.logging
    before = levels.getLogLevel()
    levels.setLogLevel(levels.LOG_LEVEL_WARNING)
    try:
        assert daemon_check.main([str(clip), "--no-select", "--track-logs", str(logs)]) == 0
        # The prediction runs in this process: NanoTrack's OpenCV warnings on every init are silenced.
        assert levels.getLogLevel() == levels.LOG_LEVEL_ERROR
    finally:
        levels.setLogLevel(before)
    assert seen == [("good", False, logs / "good.csv")] and logs.is_dir()
    assert "| good | checked |" in capsys.readouterr().out


@pytest.mark.parametrize(("args", "message"), [
    (["/nonexistent/clip"], "/nonexistent/clip: no such file or folder"),
    (["x", "--cost", "bogus"], "--cost 'bogus': expected measured, table"),
])
def test_bad_inputs_are_one_line_and_exit_2(args, message):
    proc = subprocess.run([sys.executable, "-m", "benchmark.daemon_check", *args],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("error: ") and message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


def test_a_bad_config_key_is_one_line_naming_the_file_and_exit_2(tmp_path):
    config = tmp_path / "daemon.yaml"
    config.write_text("tracker:\n  nmae: nano\n")
    proc = subprocess.run([sys.executable, "-m", "benchmark.daemon_check", "x", "--config", str(config)],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2
    assert f"{config}:2: unknown key 'tracker.nmae'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
