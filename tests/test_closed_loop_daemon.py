"""The real daemon (`flycamd run` subprocess) with control enabled against the fake autopilot."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from flycamd.mavlink import connect, mavlink
from flycamd.sim.autopilot import FakeAutopilot, SimSettings
from flycamd.sim.demo import free_udp_port, run_closed_loop_demo
from flycamd.sim.world import SimWorld

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _ours(sim, kind="GIMBAL_MANAGER_SET_PITCHYAW", since=-math.inf):
    return [(t, m) for t, m in sim.messages(kind, since) if m.get_srcComponent() == 191]


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _command(gcs, command: int, *params: float):
    while gcs.recv_match(blocking=False) is not None:
        pass
    gcs.mav.command_long_send(1, 191, command, 0, *(list(params) + [0.0] * (7 - len(params))))
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        m = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
        if m is not None and m.command == command and m.target_component == 190:
            return m
    return None


def test_daemon_controls_the_gimbal_acks_the_gcs_and_zeroes_on_sigterm(tmp_path):
    cam_port = free_udp_port()
    cx, cy = SimWorld().box(0).centre()
    focal = 240 / math.tan(math.radians(15.0))  # hfov 30 on a 480-wide view
    pitch0, yaw0 = -math.degrees(math.atan((cy - 360) / focal)), math.degrees(math.atan((cx - 640) / focal))
    with FakeAutopilot(
        SimSettings(
            attitude_out=[f"udpout:127.0.0.1:{cam_port}"],
            gcs_listen="udpin:127.0.0.1:0",
            initial_pitch_deg=pitch0,
            initial_yaw_deg=yaw0,
        )
    ) as sim:
        view = (480, 270)
        attitude = f"udpin:127.0.0.1:{cam_port}"
        spec = f"virtualcam:world?view={view[0]}x{view[1]}&hfov_deg=30&fps=30&attitude={attitude}"
        # The gimbal starts pointed at the world's target, so it starts in the middle of the view.
        cfg = {
            "source": {"spec": spec, "loop": True},
            "tracker": {
                "name": "kcf",
                "initial_box": [(240 - 20) / 480, (135 - 45) / 270, 40 / 480, 90 / 270],
            },
            "reinit": {"auto_acquire": False, "verify_interval_s": 0.0},
            "control": {"enabled": True, "mode": "gimbal_rate", "camera": {"hfov_deg": 30.0}},
            "mavlink": {"connection": sim.address, "profile": "ardupilot", "tracking_status_rate_hz": 5.0},
            "metrics": {"port": 0},
        }
        cfg_path = tmp_path / "daemon.yaml"
        cfg_path.write_text(yaml.safe_dump(cfg))
        proc = subprocess.Popen(
            [sys.executable, "-m", "flycamd", "run", "--config", str(cfg_path)],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        gcs = connect(sim.gcs_address, source_system=255, source_component=190)
        try:
            gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert _wait(lambda: len(_ours(sim)) > 20, 30.0), "no gimbal commands from the daemon"
            assert _ours(sim, "HEARTBEAT")
            assert sim.primary_control == (1, 191)
            time.sleep(2.0)  # the target moves right (world path): the gimbal follows it
            assert math.degrees(sim.attitude()[1]) > 3.0
            ack = _command(gcs, mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.458, 0.333, 0.542, 0.667)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            ack = _command(gcs, mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.6, 0.3, 0.5, 0.7)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
            status = gcs.recv_match(type="CAMERA_TRACKING_IMAGE_STATUS", blocking=True, timeout=2.0)
            assert (
                status is not None and status.tracking_status == mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
            )
            assert any(m.yaw_rate != 0.0 for _, m in _ours(sim, since=time.monotonic() - 0.5))
            t_term = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=10)
            assert proc.returncode == 0, err[-2000:]
            zeros = [t for t, m in _ours(sim, since=t_term) if m.yaw_rate == 0.0 and m.pitch_rate == 0.0]
            assert zeros and zeros[0] - t_term < 0.1, (zeros[:1], t_term)
            assert _ours(sim, since=t_term)[-1][1].yaw_rate == 0.0
            time.sleep(0.1)
            assert sim.primary_control == (0, 0)
        finally:
            gcs.close()
            if proc.poll() is None:
                proc.kill()
                proc.communicate()


def _up_to_two_runs(capsys, label: str, min_frames: int, min_inside: float, **demo):  # noqa: ANN001, ANN003
    """Real time on a shared machine: a second run is allowed, and both runs are printed, so a rare loss
    stays visible; the last run is returned."""
    for attempt in range(2):
        result = run_closed_loop_demo(use_daemon=True, echo=False, **demo)
        with capsys.disabled():
            print(f"\n({label}, run {attempt + 1}) " + result.summary())
        if result.frames > min_frames and result.inside_fraction >= min_inside:
            break
    return result


def test_daemon_closed_loop_on_a_real_clip(data_dir, capsys):
    seq = data_dir / "uav123" / "person12_1"
    if not seq.is_dir():
        pytest.skip(f"{seq} not found")
    # Once in ~20 CI runs CSRT lost the person for a while (inside 0.73): hence the second run.
    result = _up_to_two_runs(
        capsys, "daemon", 100, 0.95,
        mode="gimbal_rate",
        clip=seq,
        view=(480, 270),
        hfov_deg=30.0,
        fps=30.0,
        clip_fps=10.0,  # real speed: the daemon has more stages (and latency) than the in-process rig
        tracker="csrt",
        max_s=45.0,
    )
    assert result.frames > 100
    assert result.inside_fraction >= 0.95


def test_daemon_policy_keeps_the_person_in_view_through_occlusions(data_dir, models_dir, capsys):
    """group3: the customer walks under trees twice, beside look-alikes. With the tracker alone the gimbal
    follows NanoTrack's drift (47-57 % of frames inside the view, README); the daemon's default policy
    (YOLOX checks, absence, re-acquisition) keeps the customer in view."""
    seq = data_dir / "uav123" / "group3_2_f523-782"
    if not seq.is_dir():
        pytest.skip(f"{seq} not found")
    result = _up_to_two_runs(capsys, "daemon policy", 300, 0.9, mode="gimbal_angle", clip=seq, clip_fps=10.0,
                             tracker="auto", policy=True, max_s=26.0 + 20.0)
    assert result.frames > 300
    assert result.inside_fraction >= 0.9


def test_closed_loop_on_a_video_clip_counts_the_boxes_shown_while_the_person_is_gone(data_dir, models_dir,
                                                                                    capsys):
    """04_pedestrian2 (TLD: a 320x240 video, the walker out of the frame on 72 of its 338 frames), through
    `benchmark.closed_loop`: a 192x144 view, the clip played at its 25 fps into a 30 fps camera, so 72 x
    30 / 25 = 86 camera frames without the person. NanoTrack alone never reports failure (a box on all
    of them); the daemon's policy leaves most of them without a box (8-21 % with one, README)."""
    from benchmark.closed_loop import run_clip, view_for
    from benchmark.datasets import resolve_inputs

    seq = data_dir / "tld" / "04_pedestrian2"
    if not seq.is_dir():
        pytest.skip(f"{seq} not found")
    (clip,) = resolve_inputs([seq])
    assert view_for(clip.width, clip.height) == (192, 144)
    alone = run_clip(clip, "gimbal_angle", "nano", policy=False)
    policy = run_clip(clip, "gimbal_angle", "nano", policy=True)
    with capsys.disabled():
        print(f"\n(alone) {alone.summary()}\n(policy) {policy.summary()}")
    for result in (alone, policy):
        assert 80 <= result.absent_frames <= 92
    assert alone.absent_boxed is not None and alone.absent_boxed >= 0.9
    assert policy.absent_boxed is not None and policy.absent_boxed <= 0.5
