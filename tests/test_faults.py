"""Fault injection against the real daemon (`flycamd run` subprocess) and the fake autopilot (real MAVLink
over UDP): seeded random moments, N trials each. Each fault: the daemon keeps running (or exits as
documented), the gimbal is never left turning, and the log holds no traceback.

"Left turning" is read at the autopilot: its gimbal's active target is a non-zero rate while no
controller is commanding (the control process is dead, stopped, or has no fresh track)."""

from __future__ import annotations

import math
import os
import random
import signal
import time
from pathlib import Path

import pytest
from sitl_helpers import alive, control_pid, daemon_config, start_daemon, stop_daemon, write_scene
from test_daemon_run import Daemon

from flycamd.mavlink import connect, mavlink
from flycamd.sim.autopilot import FakeAutopilot, SimSettings

SEED = int(os.environ.get("FLYCAMD_FAULT_SEED", "9"))
STOP_WITHIN_S = 0.3  # control gone -> the relay's zeros
STALE_WITHIN_S = 0.5 + 0.3  # track stream gone -> control's stale rule (stale_after_s 0.5) + margin


def _turning(sim: FakeAutopilot) -> bool:
    with sim.lock:
        return sim.mode == "rate" and any(abs(v) > 1e-6 for v in sim.target)


def _left_turning(sim: FakeAutopilot, seconds: float) -> float | None:
    """Watch for `seconds`: the first moment the gimbal turns with no fresh command from us (None: never)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        now = time.monotonic()
        if _turning(sim):
            ours = [
                t
                for t, m in sim.messages("GIMBAL_MANAGER_SET_PITCHYAW", now - 1.0)
                if m.get_srcComponent() == 191
            ]
            if not ours or now - ours[-1] > STOP_WITHIN_S:
                return now
        time.sleep(0.02)
    return None


def _no_traceback(daemon) -> None:
    assert "Traceback" not in daemon.log(), daemon.log()[-4000:]


def _config(tmp: Path, sim: FakeAutopilot, mode: str = "gimbal_rate", **sections) -> Path:
    scene = tmp / "scene.mp4"
    if not scene.exists():
        write_scene(scene)
    sections.setdefault("supervisor", {}).update(
        {"freeze_timeout_s": 1.5, "startup_grace_s": 10.0, "restart_backoff_s": 0.5, "max_restarts": 50}
    )
    return daemon_config(tmp, scene, mode, sim.address, "ardupilot", **sections)


def _wait_turning(sim: FakeAutopilot, timeout_s: float = 20.0) -> bool:
    with sim.lock:  # back to the centre: the open-loop scene drives the gimbal into its limits
        sim.pitch = sim.yaw = 0.0
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if _turning(sim):
            return True
        time.sleep(0.05)
    return False


def test_sigkill_and_sigstop_of_each_child_at_random_moments(tmp_path):
    rng = random.Random(SEED)
    with FakeAutopilot(SimSettings()) as sim:
        daemon = start_daemon(tmp_path, _config(tmp_path, sim))
        try:
            assert _wait_turning(sim), daemon.log()[-3000:]
            trials = 2
            faults = [("control", sig) for sig in (signal.SIGKILL, signal.SIGSTOP) for _ in range(trials)]
            faults += [
                (name, rng.choice((signal.SIGKILL, signal.SIGSTOP))) for name in ("capture", "detector")
            ]
            faults += [("tracker", signal.SIGKILL)]  # last: without auto-acquire nothing is tracked after it
            for name, sig in faults:
                control_pid(daemon, 30.0)
                assert _wait_turning(sim, 20.0), f"not commanding before {name}:\n{daemon.log()[-3000:]}"
                time.sleep(rng.uniform(0.0, 1.0))  # a random moment of the command stream
                pid = daemon.health()["children"][name]["pid"]
                os.kill(pid, sig)
                t_fault = time.monotonic()
                if name == "control":  # dead or stopped: nothing commands until it is replaced
                    time.sleep(STOP_WITHIN_S)
                    assert not _turning(sim), (
                        f"control {sig.name}: gimbal left turning after {STOP_WITHIN_S} s"
                    )
                # Whatever happens next (stale stream, coasting, restart, re-tracking), the gimbal never
                # turns without a fresh command from a live controller.
                orphan = _left_turning(sim, 3.0 - (time.monotonic() - t_fault))
                assert orphan is None, (
                    f"{name} {sig.name}: turning uncommanded {orphan - t_fault:.2f} s after"
                )
                if sig is signal.SIGSTOP:
                    assert alive({pid}) == [], f"frozen {name} (pid {pid}) was not killed"  # then restarted
                assert daemon.proc.poll() is None, f"daemon exited after {name} {sig.name}"
            _no_traceback(daemon)
            assert stop_daemon(daemon) == 0
        finally:
            stop_daemon(daemon, signal.SIGKILL)


def test_garbage_bytes_and_malformed_commands_on_the_link(tmp_path):
    rng = random.Random(SEED)
    with FakeAutopilot(SimSettings(gcs_listen="udpin:127.0.0.1:0")) as sim:
        daemon = start_daemon(tmp_path, _config(tmp_path, sim))
        gcs = connect(sim.gcs_address, source_system=255, source_component=190)
        try:
            assert _wait_turning(sim), daemon.log()[-3000:]
            gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            for trial in range(200):  # a flood of garbage straight at the daemon's link
                junk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
                sim.conn.write(junk if trial % 3 else b"\xfd" + junk)  # some with a MAVLink 2 start marker
            time.sleep(0.5)
            answered, denied_nan = 0, 0
            for _ in range(30):  # malformed commands: bad parameters, unknown command numbers
                bad = [rng.choice([math.nan, math.inf, -1.0, 2.0, 1e30, rng.random()]) for _ in range(7)]
                command = rng.choice(
                    [mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, mavlink.MAV_CMD_CAMERA_TRACK_POINT, 31000, 0]
                )
                gcs.mav.command_long_send(1, 191, command, 0, *bad)
                ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                if ack is None or ack.command != command:
                    continue
                answered += 1
                if command in (31000, 0):
                    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
                elif any(not math.isfinite(v) for v in bad[:4]):
                    assert ack.result == mavlink.MAV_RESULT_DENIED
                    denied_nan += 1
            assert answered >= 27, f"only {answered}/30 malformed commands were answered"
            assert denied_nan > 0
            assert daemon.proc.poll() is None
            assert _wait_turning(sim, 5.0), "control stopped commanding after the garbage"
            _no_traceback(daemon)
            assert stop_daemon(daemon) == 0
            time.sleep(0.1)
            assert not _turning(sim)
        finally:
            gcs.close()
            stop_daemon(daemon, signal.SIGKILL)


def test_mavlink_link_drop_and_return(tmp_path):
    sim = FakeAutopilot(SimSettings()).start()
    port = sim.port
    daemon = start_daemon(tmp_path, _config(tmp_path, sim))
    try:
        assert _wait_turning(sim), daemon.log()[-3000:]
        for i in range(2):
            daemon.wait_log(r"(?s)" + r"link to system 1 up.*" * (i + 1), 10.0)
            sim.stop()  # the autopilot goes away (no heartbeats, nothing answers)
            daemon.wait_log(r"(?s)" + r"link to system 1 down.*" * (i + 1), 10.0)
            sim = FakeAutopilot(SimSettings(listen=f"udpin:127.0.0.1:{port}")).start()
            assert _wait_turning(sim, 10.0), f"commands did not resume:\n{daemon.log()[-3000:]}"
            assert daemon.proc.poll() is None
        daemon.wait_log(r"(?s)" + r"link to system 1 up.*" * 3, 10.0)
        _no_traceback(daemon)
        assert stop_daemon(daemon) == 0
        time.sleep(0.1)
        assert not _turning(sim)
    finally:
        stop_daemon(daemon, signal.SIGKILL)
        sim.stop()


@pytest.mark.parametrize("damage", ["truncated", "corrupt"])
def test_damaged_stream_ends_as_documented_with_zeros(tmp_path, damage):
    scene = write_scene(tmp_path / "scene.mp4")
    data = bytearray(scene.read_bytes())
    rng = random.Random(SEED)
    if damage == "truncated":
        data = data[: len(data) * 2 // 3]  # the file ends early, mid-frame
    else:
        for _ in range(40):  # flip bytes past the header
            i = rng.randrange(len(data) // 4, len(data))
            data[i] ^= 0xFF
    bad = tmp_path / f"{damage}.mp4"
    bad.write_bytes(bytes(data))
    with FakeAutopilot(SimSettings()) as sim:
        cfg = _config(tmp_path, sim)
        text = cfg.read_text().replace(str(scene), str(bad)).replace("loop: true", "loop: false")
        cfg.write_text(text)
        daemon = Daemon(tmp_path, ["--config", str(cfg)])
        try:
            code = daemon.proc.wait(30)
            assert code in (0, 2), daemon.log()[-3000:]  # ended (0), or refused with one line (2)
            if code == 2:  # e.g. a truncated MP4 without its index: one line naming the file
                last = daemon.log().strip().splitlines()[-1]
                assert last.startswith("flycamd run: error:") and str(bad) in last, last
            time.sleep(0.1)
            assert not _turning(sim)
            _no_traceback(daemon)
        finally:
            stop_daemon(daemon, signal.SIGKILL)


def test_a_detector_that_finds_nothing_for_a_long_time(tmp_path):
    # Scaled down: 15 s of a scene with no person (auto-acquire on, HOG finds nothing, asked every frame).
    with FakeAutopilot(SimSettings()) as sim:
        cfg = _config(
            tmp_path,
            sim,
            reinit={"auto_acquire": True, "verify_interval_s": 1.0},
            tracker={"initial_box": None},
        )
        daemon = start_daemon(tmp_path, cfg)
        try:
            end_t = time.monotonic() + 15.0
            while time.monotonic() < end_t:
                assert not _turning(sim)
                assert daemon.proc.poll() is None
                time.sleep(0.25)
            health = daemon.health()
            assert health["state"] == "searching" and health["frames_tracked"] > 50
            ours = [m for _, m in sim.messages("GIMBAL_MANAGER_SET_PITCHYAW") if m.get_srcComponent() == 191]
            assert all(m.yaw_rate == 0.0 or math.isnan(m.yaw_rate) for m in ours)
            _no_traceback(daemon)
            assert stop_daemon(daemon) == 0
        finally:
            stop_daemon(daemon, signal.SIGKILL)
