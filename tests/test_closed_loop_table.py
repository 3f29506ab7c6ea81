"""`python -m benchmark.closed_loop`: which clips it plays, the daemon config of each run, the table."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from benchmark.closed_loop import (
    LoopRow,
    closed_loop_clips,
    format_table,
    frames_path,
    starts_outside,
    view_for,
)
from flycamd.config import load
from flycamd.control.settings import (
    CameraModelSettings,
    ControlSettings,
    MavlinkSettings,
    PidSettings,
    SearchSettings,
)
from flycamd.core import Box
from flycamd.daemon.settings import DaemonConfig
from flycamd.sim.demo import CentringResult, demo_config, run_closed_loop_demo

REPO = Path(__file__).resolve().parent.parent


def _result(inside: float, mean_deg: float, p95_deg: float) -> CentringResult:
    return CentringResult("gimbal_angle", 100, inside, 0.0, 0.0, mean_deg, p95_deg)


def test_table_by_hand():
    rows = [LoopRow("a", "gimbal_angle", _result(0.5, 1.0, 2.0), _result(1.0, 0.5, 1.25)),
            LoopRow("b", "gimbal_rate", _result(0.25, 3.0, 9.5), _result(0.75, 1.5, 4.0))]
    assert format_table(rows, "nano") == (
        "| clip | mode | nano alone: inside | error mean / p95 (deg) | box while absent "
        "| policy: inside | error mean / p95 (deg) | box while absent |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|\n"
        "| a | gimbal_angle | 50.0 % | 1.00 / 2.00 |  | 100.0 % | 0.50 / 1.25 |  |\n"
        "| b | gimbal_rate | 25.0 % | 3.00 / 9.50 |  | 75.0 % | 1.50 / 4.00 |  |\n"
        "| **mean** | | 37.5 % | |  | 87.5 % | |  |\n"  # (0.5 + 0.25) / 2, (1.0 + 0.75) / 2
    )


def test_table_absence_columns_by_hand():
    absent = CentringResult("gimbal_rate", 100, 1.0, 0.0, 0.0, 1.0, 2.0, absent_frames=40, absent_boxed=0.25)
    unknown = CentringResult("gimbal_rate", 100, 1.0, 0.0, 0.0, 1.0, 2.0, absent_frames=40)
    boxed_all = CentringResult("gimbal_rate", 100, 1.0, 0.0, 0.0, 1.0, 2.0, absent_frames=8, absent_boxed=1.0)
    rows = [LoopRow("a", "gimbal_rate", boxed_all, absent),
            LoopRow("b", "gimbal_rate", _result(1.0, 1.0, 2.0), unknown)]
    table = format_table(rows, "nano").splitlines()
    assert table[2] == ("| a | gimbal_rate | 100.0 % | 1.00 / 2.00 | 100.0 % "
                        "| 100.0 % | 1.00 / 2.00 | 25.0 % |")
    assert table[3] == "| b | gimbal_rate | 100.0 % | 1.00 / 2.00 |  | 100.0 % | 1.00 / 2.00 |  |"
    # The absence means count only the runs that had (known) absent frames: a's alone; a's policy.
    assert table[4] == "| **mean** | | 100.0 % | | 100.0 % | 100.0 % | | 25.0 % |"


def test_clips_play_from_their_video_or_a_whole_image_folder(tmp_path, capsys):
    folder = tmp_path / "seq" / "img"
    folder.mkdir(parents=True)
    images = tuple(folder / f"{k:04d}.jpg" for k in (1, 2, 3))
    for image in images:
        image.write_bytes(b"")
    (folder / "notes.txt").write_text("not an image")
    video = tmp_path / "clip.mp4"
    whole = SimpleNamespace(name="whole", video=None, images=images)
    part = SimpleNamespace(name="part", video=None, images=images[1:])  # a frame range of the folder
    film = SimpleNamespace(name="film", video=video, images=())
    assert frames_path(whole) == folder and frames_path(film) == video and frames_path(part) is None
    assert [c.name for c in closed_loop_clips([whole, part, film])] == ["whole", "film"]
    assert "part: its frames are not a whole image folder or a video; left out" in capsys.readouterr().err


def test_the_view_and_where_the_gimbal_starts():
    assert view_for(1280, 720) == (480, 270) and view_for(480, 640) == (480, 270)
    assert view_for(320, 240) == (192, 144)  # 0.6 of each side
    assert view_for(352, 288) == (212, 172)  # 211.2 -> 212, 172.8 -> 172: even sizes
    # The view centred on a 320x240 clip spans x 64..256, y 48..192.
    assert not starts_outside(Box(64, 48, 192, 144), 320, 240, (192, 144))
    assert starts_outside(Box(47, 45, 17, 66), 320, 240, (192, 144))  # 03_pedestrian1's first box
    assert starts_outside(Box(240, 100, 17, 20), 320, 240, (192, 144))  # its right side at 257


def test_the_policy_run_keeps_the_daemon_defaults_and_the_other_turns_the_detector_off():
    control = ControlSettings(mode="gimbal_angle", camera=CameraModelSettings(hfov_deg=30.0))
    mav = MavlinkSettings(connection="udpout:127.0.0.1:1")
    alone = demo_config("virtualcam:x", "nano", [0.1, 0.2, 0.3, 0.4], control, mav, policy=False)
    policy = demo_config("virtualcam:x", "auto", [0.1, 0.2, 0.3, 0.4], control, mav, policy=True)
    assert alone["reinit"] == {"auto_acquire": False, "verify_interval_s": 0.0}
    assert "reinit" not in policy and "detector" not in policy  # the defaults: checks, absence, search
    assert policy["tracker"] == {"name": "auto", "initial_box": [0.1, 0.2, 0.3, 0.4]}
    assert alone["control"] == policy["control"] == {"enabled": True, "mode": "gimbal_angle",
                                                      "camera": {"hfov_deg": 30.0}}
    yaml.safe_dump(policy)  # what the demo writes for `flycamd run --config`


def test_the_control_settings_given_to_the_rig_reach_the_daemon():
    control = ControlSettings(mode="gimbal_rate", coast_s=0.5, camera=CameraModelSettings(hfov_deg=30.0),
                              pid=PidSettings(kp=2.5), search=SearchSettings(enabled=True))
    cfg = demo_config("virtualcam:x", "auto", [0.1, 0.2, 0.3, 0.4], control,
                      MavlinkSettings(connection="udpout:127.0.0.1:1"), policy=True)
    assert cfg["control"] == {"enabled": True, "mode": "gimbal_rate", "coast_s": 0.5, "pid": {"kp": 2.5},
                              "search": {"enabled": True}, "camera": {"hfov_deg": 30.0}}
    loaded = load(DaemonConfig, yaml.safe_dump(cfg), "demo.yaml")  # what `flycamd run --config` reads
    assert loaded.control == replace(control, enabled=True)


def test_bad_modes_are_one_line_and_exit_2():
    proc = subprocess.run([sys.executable, "-m", "benchmark.closed_loop", "x", "--modes", "gimbal_spin"],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2 and "unknown mode(s) gimbal_spin" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_control_params_are_checked_as_the_daemon_config_is():
    from benchmark.closed_loop import control_settings
    from flycamd.errors import FlycamError

    got = control_settings(["control.coast_s=1", "control.pid.kp=2.5"])
    assert got == replace(ControlSettings(), coast_s=1.0, pid=PidSettings(kp=2.5))
    with pytest.raises(FlycamError, match="expected control.KEY=VALUE"):
        control_settings(["reinit.appearance_max_distance=0.5"])
    for rig in ("control.mode=gimbal_rate", "control.enabled=false", "control.camera.hfov_deg=60"):
        with pytest.raises(FlycamError, match="the rig sets"):
            control_settings([rig])
    with pytest.raises(FlycamError, match="control.coast_s: must be >= 0.0"):
        control_settings(["control.coast_s=-1"])
    proc = subprocess.run([sys.executable, "-m", "benchmark.closed_loop", "x", "--param", "control.nope=1"],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2 and "unknown key 'control.nope'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_demo_policy_needs_the_daemon():
    proc = subprocess.run([sys.executable, "-m", "flycamd.sim.demo", "--policy", "--in-process"],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2 and "--policy needs the daemon" in proc.stderr
    with pytest.raises(ValueError, match="needs use_daemon"):
        run_closed_loop_demo(policy=True, use_daemon=False, echo=False)


def _two_frame_clip(folder: Path) -> Path:
    """An OTB-style folder of two 160x90 frames, the target at 10,10,20,30 then 12,10,20,30."""
    import cv2
    import numpy as np

    (folder / "img").mkdir(parents=True)
    for k in (1, 2):
        cv2.imwrite(str(folder / "img" / f"{k:04d}.jpg"), np.full((90, 160, 3), 40 * k, np.uint8))
    (folder / "groundtruth_rect.txt").write_text("10,10,20,30\n12,10,20,30\n")
    return folder


def test_a_clip_that_cannot_run_is_named_and_the_others_are_kept(tmp_path, monkeypatch, capsys):
    from benchmark import closed_loop

    for name in ("good", "bad"):
        _two_frame_clip(tmp_path / name)

    def fake_run(clip, mode, tracker, policy, track_log=None, control=None):  # noqa: ANN001, ANN202 - the daemon
        if clip.name == "bad":
            raise ValueError("no frame with a visible ground-truth target")
        return _result(1.0 if policy else 0.5, 1.0, 2.0)

    monkeypatch.setattr(closed_loop, "run_clip", fake_run)
    code = closed_loop.main([str(tmp_path / "bad"), str(tmp_path / "good"), "--modes", "gimbal_angle"])
    out, err = capsys.readouterr()
    assert code == 1
    assert "bad gimbal_angle: failed: no frame with a visible ground-truth target" in err
    assert "| good | gimbal_angle | 50.0 % | 1.00 / 2.00 |  | 100.0 % | 1.00 / 2.00 |  |" in out
    assert "| bad |" not in out


def test_repeats_are_a_row_each_and_every_run_keeps_its_track_log(tmp_path, monkeypatch, capsys):
    from benchmark import closed_loop

    clip = _two_frame_clip(tmp_path / "good")
    calls = []

    def fake_run(clip, mode, tracker, policy, track_log=None, control=None):  # noqa: ANN001, ANN202 - the daemon
        calls.append((mode, policy, track_log, control.coast_s))
        return _result(0.25 * len(calls), 1.0, 2.0)

    monkeypatch.setattr(closed_loop, "run_clip", fake_run)
    logs = tmp_path / "logs" / "deeper"
    code = closed_loop.main([str(clip), "--modes", "gimbal_angle", "--repeat", "2",
                             "--track-logs", str(logs), "--param", "control.coast_s=0.25"])
    out, err = capsys.readouterr()
    assert code == 0 and logs.is_dir()
    assert calls == [("gimbal_angle", False, logs / "good__gimbal_angle__alone__1.csv", 0.25),
                     ("gimbal_angle", True, logs / "good__gimbal_angle__policy__1.csv", 0.25),
                     ("gimbal_angle", False, logs / "good__gimbal_angle__alone__2.csv", 0.25),
                     ("gimbal_angle", True, logs / "good__gimbal_angle__policy__2.csv", 0.25)]
    # Runs 1 and 2 inside 25 / 50 % and 75 / 100 %: the means 50 % alone and 75 % with the policy.
    assert "| good #1 | gimbal_angle | 25.0 % | 1.00 / 2.00 |  | 50.0 % | 1.00 / 2.00 |  |" in out
    assert "| good #2 | gimbal_angle | 75.0 % | 1.00 / 2.00 |  | 100.0 % | 1.00 / 2.00 |  |" in out
    assert "| **mean** | | 50.0 % | |  | 75.0 % | |  |" in out
    assert "good #2 gimbal_angle: done" in err


def test_a_run_hands_its_track_log_path_to_the_daemon(tmp_path, monkeypatch):
    import flycamd.sim.demo
    from benchmark.closed_loop import run_clip
    from benchmark.datasets import resolve_inputs

    (clip,) = resolve_inputs([_two_frame_clip(tmp_path / "good")])
    seen = []
    monkeypatch.setattr(flycamd.sim.demo, "run_closed_loop_demo", lambda **kw: seen.append(kw) or "ran")
    assert run_clip(clip, "gimbal_rate", "nano", True, tmp_path / "run.csv") == "ran"
    assert run_clip(clip, "gimbal_rate", "nano", False) == "ran"
    assert seen[0]["daemon_args"] == ["--track-log", str(tmp_path / "run.csv")]
    assert seen[1]["daemon_args"] == []
    assert (seen[0]["policy"], seen[0]["tracker"], seen[1]["policy"], seen[1]["tracker"]) == (True, "auto",
                                                                                           False, "nano")


def test_a_repeat_below_one_is_one_line_and_exit_2():
    proc = subprocess.run([sys.executable, "-m", "benchmark.closed_loop", "x", "--repeat", "0"],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2 and "--repeat: 0: must be at least 1" in proc.stderr
    assert "Traceback" not in proc.stderr
