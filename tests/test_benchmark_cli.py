"""`flycamd benchmark` end to end: the demo in a child process, real data, and one-line errors."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from flycamd.cli import main

REPO = Path(__file__).resolve().parent.parent


def _error_line(capsys, argv: list[str]) -> str:
    assert main(["benchmark", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("flycamd benchmark: error: ")
    return err[0]


def test_bad_input_gives_one_line_errors(capsys, tmp_path):
    assert "unknown tracker 'nope'" in _error_line(capsys, ["--demo", "--trackers", "kcf,nope"])
    assert "--res: bad resolution 'wide'" in _error_line(capsys, ["--demo", "--res", "native,wide"])
    assert "no clips given" in _error_line(capsys, ["--trackers", "kcf"])
    assert "no clips found" in _error_line(capsys, [str(tmp_path), "--trackers", "kcf"])
    assert "no such file" in _error_line(capsys, [str(tmp_path / "missing.mp4"), "--trackers", "kcf"])
    bad = tmp_path / "clip"
    bad.mkdir()
    (bad / "broken.mp4").write_bytes(b"this is not a video")
    (bad / "broken.csv").write_text("frame;x1;y1;w;h\n1;0.1;0.1;0.2;0.2\n")
    assert "broken.mp4" in _error_line(capsys, [str(bad / "broken.mp4"), "--trackers", "kcf"])
    assert "unknown parameter 'nonsense'" in _error_line(
        capsys, ["--demo", "--trackers", "kcf", "--param", "kcf.nonsense=1"])
    assert "--jobs" in _error_line(capsys, ["--demo", "--jobs", "0"])
    assert "--t-dist" in _error_line(capsys, ["--demo", "--t-dist", "0"])
    assert "unknown protocol" in _error_line(capsys, ["--demo", "--protocol", "twice"])
    assert "--demo takes no clips" in _error_line(capsys, ["--demo", str(tmp_path)])


def _run(args: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "flycamd", "benchmark", *args], capture_output=True,
                          text=True, env=env, timeout=300, cwd=REPO)


def test_demo_runs_in_a_child_process_then_comes_from_cache(tmp_path):
    out = tmp_path / "demo"
    args = ["--demo", "--trackers", "kcf,mosse", "--jobs", "2", "--out", str(out), "--videos"]
    first = _run(args)
    assert first.returncode == 0, first.stderr
    assert "| kcf | native |" in first.stdout and "| mosse | native |" in first.stdout
    assert "2 runs (2 computed, 0 from cache)" in first.stdout
    results_text = (out / "results.csv").read_text()
    rows = list(csv.DictReader(results_text.splitlines()))
    assert [(r["clip"], r["res"], r["tracker"]) for r in rows] == [("synthetic0", "640", "kcf"),
                                                                  ("synthetic0", "640", "mosse")]
    assert all(r["n_frames"] == "199" for r in rows)  # 200 frames, the first is the init frame
    for name in ("summary_tracker.md", "summary_clip.csv", "results.json", "metrics.png", "success.png"):
        assert (out / name).is_file(), name
    video = cv2.VideoCapture(str(out / "videos" / "synthetic0__640__kcf__onepass__1.mp4"))
    n, size = 0, None
    while True:
        ok, frame = video.read()
        if not ok:
            break
        n, size = n + 1, frame.shape
    assert (n, size) == (200, (360, 640, 3))
    again = _run(args)
    assert again.returncode == 0, again.stderr
    assert "2 runs (0 computed, 2 from cache)" in again.stdout
    assert (out / "results.csv").read_text() == results_text


def test_real_tld_clip_two_resolutions(data_dir, tmp_path, capsys):
    clip = data_dir / "tld" / "03_pedestrian1"
    out = tmp_path / "real"
    assert main(["benchmark", str(clip), "--trackers", "kcf", "--res", "native,160", "--out", str(out),
                 "--jobs", "1", "--no-progress"]) == 0
    rows = list(csv.DictReader((out / "results.csv").read_text().splitlines()))
    # gt.txt: 140 rows of corners, none NaN; init on frame 1 -> 139 scored frames, all with object.
    gt_rows = [line.split(",") for line in (clip / "gt.txt").read_text().split()]
    visible = [not any(math.isnan(float(v)) for v in r) for r in gt_rows]
    assert len(gt_rows) == 140 and visible[0]
    assert [(r["res"], r["n_frames"], r["n_objects"]) for r in rows] == [
        ("320", "139", str(sum(visible[1:]))), ("160", "139", str(sum(visible[1:])))]
    for r in rows:
        tp, fp, fn, tn = (int(r[k]) for k in ("tp", "fp", "fn", "tn"))
        assert (tp + fp + fn, tn) == (139, 0)  # every scored frame has the object: no FPa, no TN
        assert float(r["recall"]) == pytest.approx(tp / int(r["n_objects"]))
    traj = (out / "trajectories" / "03_pedestrian1__160__kcf__onepass__1.csv").read_text().splitlines()
    assert traj[0] == "frame,x,y,w,h,ok,confidence,seconds,width,height"
    assert len(traj) == 141 and traj[1].endswith(",,,,160,120")  # init frame: box given, not scored
    out_text = capsys.readouterr().out
    # summaries group runs by the --res entry: the native 320 px run is in 'native', the other in '160'
    assert "| kcf | native |" in out_text and "| kcf | 160 |" in out_text


def test_pipeline_protocol_from_the_command_line(data_dir, models_dir, tmp_path, capsys):
    """The default config's tracker on a real clip: state / event columns, the coverage summary."""
    out = tmp_path / "out"
    clip = data_dir / "tld" / "03_pedestrian1"
    assert main(["benchmark", str(clip), "--protocol", "pipeline", "--cost", "tracker=6ms,detector=30ms",
                 "--param", "reinit.verify_interval_s=0.5", "--out", str(out), "--jobs", "1",
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| 03_pedestrian1 | 320 | nano | pipeline |" in printed  # the summary_coverage table
    (traj,) = (out / "trajectories").glob("*.csv")
    rows = list(csv.DictReader(traj.open()))
    assert rows[0]["state"] == "tracking" and rows[0]["event"] == "init:select"
    assert any(r["event"].startswith("verify:") for r in rows)
    bad = tmp_path / "bad.yaml"
    bad.write_text("reinit:\n  verify_interval_s: -1\n")
    line = _error_line(capsys, [str(clip), "--protocol", "pipeline", "--config", str(bad), "--out", str(out)])
    assert "bad.yaml:2" in line and "verify_interval_s" in line
    assert "--cost" in _error_line(capsys, [str(clip), "--protocol", "pipeline", "--cost", "fast"])
    assert "--protocol pipeline" in _error_line(capsys, [str(clip), "--config", str(bad)])
