"""`flycamd stop-motion` (the unit's ExecStopPost): the stop when nothing of the daemon is left to send it.

Real processes and real UDP on 127.0.0.1 against the fake autopilot (ArduPilot profile: a gimbal rate
never times out there, as on the real one; tests/test_sitl_ardupilot.py measures that on SITL)."""

from __future__ import annotations

import configparser
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import yaml
from sitl_helpers import daemon_config, start_daemon, stop_daemon, write_scene

from flycamd.control.settings import MavlinkSettings
from flycamd.mavlink.link import Link
from flycamd.sim.autopilot import FakeAutopilot, SimSettings

REPO = Path(__file__).resolve().parent.parent


def _turning(sim: FakeAutopilot) -> bool:
    with sim.lock:
        return sim.mode == "rate" and any(abs(v) > 1e-6 for v in sim.target)


def _yaw(sim: FakeAutopilot) -> float:
    with sim.lock:
        return sim.yaw


def _stop_motion(config: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "flycamd", "stop-motion", "--config", str(config), *extra],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
    )


def _config(tmp: Path, connection: str, enabled: bool = True) -> Path:
    path = tmp / "flycamd.yaml"
    cfg = {"control": {"enabled": enabled, "mode": "gimbal_rate"}, "mavlink": {"connection": connection}}
    path.write_text(yaml.safe_dump(cfg))
    return path


def _ours(sim: FakeAutopilot, since: float) -> list:
    return [m for _, m in sim.messages("GIMBAL_MANAGER_SET_PITCHYAW", since) if m.get_srcComponent() == 191]


def _leave_turning(sim: FakeAutopilot) -> None:
    """A controller that takes the gimbal, commands a rate and vanishes without a stop."""
    link = Link(MavlinkSettings(connection=sim.address))
    link.start()
    try:
        assert link.wait_link_up(5.0)
        link.configure(take=True)
        deadline = time.monotonic() + 3.0
        while sim.primary_control != (1, 191) and time.monotonic() < deadline:
            time.sleep(0.05)
        link.send_gimbal_rates(0.0, 0.3)
        time.sleep(0.3)
    finally:
        link.close()


def test_a_rate_left_running_is_stopped_and_control_released(tmp_path):
    sim = FakeAutopilot(SimSettings()).start()
    try:
        _leave_turning(sim)
        assert sim.primary_control == (1, 191)
        yaw0 = _yaw(sim)
        time.sleep(0.5)
        assert _turning(sim) and _yaw(sim) > yaw0 + 0.1  # 0.3 rad/s for 0.5 s: nothing else stops it
        t0 = time.monotonic()
        result = _stop_motion(_config(tmp_path, sim.address))
        assert result.returncode == 0, result.stderr
        assert "zero rates sent and gimbal control released" in result.stdout
        time.sleep(0.2)  # the fake autopilot's receive thread takes the last packets
        assert not _turning(sim)
        ours = _ours(sim, t0)
        assert ours and all(m.yaw_rate == 0.0 and m.pitch_rate == 0.0 for m in ours)
        assert sim.primary_control == (0, 0)  # released
        yaw1 = _yaw(sim)
        time.sleep(0.5)
        assert abs(_yaw(sim) - yaw1) < 1e-6
    finally:
        sim.stop()


def test_the_whole_daemon_killed_in_rate_mode_then_stop_motion(tmp_path):
    """The fault for real: SIGKILL of the supervisor takes its relay and every child with it."""
    sim = FakeAutopilot(SimSettings()).start()
    scene = write_scene(tmp_path / "scene.mp4")
    config = daemon_config(tmp_path, scene, "gimbal_rate", sim.address, "ardupilot")
    daemon = start_daemon(tmp_path, config)
    try:
        deadline = time.monotonic() + 20.0
        while not _turning(sim) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _turning(sim), daemon.log()[-3000:]
        daemon.proc.send_signal(signal.SIGKILL)
        daemon.proc.wait(5)
        time.sleep(1.0)
        assert _turning(sim)  # left turning: nobody of the daemon is left
        t0 = time.monotonic()
        result = _stop_motion(config)
        assert result.returncode == 0, result.stderr
        time.sleep(0.2)
        assert not _turning(sim)
        assert _ours(sim, t0) and sim.primary_control == (0, 0)
    finally:
        stop_daemon(daemon, signal.SIGKILL)
        sim.stop()


def test_control_off_sends_nothing(tmp_path):
    sim = FakeAutopilot(SimSettings()).start()
    try:
        t0 = time.monotonic()
        result = _stop_motion(_config(tmp_path, sim.address, enabled=False))
        assert result.returncode == 0, result.stderr
        assert "control.enabled is false" in result.stdout
        time.sleep(0.2)
        assert [m for _, m in sim.received if _ >= t0 and m.get_srcComponent() == 191] == []
    finally:
        sim.stop()


def test_no_vehicle_is_one_line_and_non_zero(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a port nobody answers on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        result = _stop_motion(_config(tmp_path, f"udpout:127.0.0.1:{port}"), "--wait", "0.5")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert f"udpout:127.0.0.1:{port}" in lines[0] and "no HEARTBEAT" in lines[0]


def test_the_unit_runs_it_after_every_exit_on_the_daemon_config():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read(REPO / "systemd" / "flycamd.service")
    service = unit["Service"]
    start = shlex.split(service["ExecStart"])
    post = service["ExecStopPost"]
    assert post.startswith("-")  # its failure (no vehicle) must not fail the unit or block a restart
    post_argv = shlex.split(post[1:])
    assert post_argv[0] == start[0] and post_argv[1] == "stop-motion"
    assert post_argv[post_argv.index("--config") + 1] == start[start.index("--config") + 1]


def test_a_bad_wait_is_one_line_and_non_zero(tmp_path):
    result = _stop_motion(_config(tmp_path, "udpout:127.0.0.1:9"), "--wait", "-1")
    assert result.returncode == 2
    expected = "flycamd stop-motion: error: --wait -1: expected 0 to 60 seconds"
    assert result.stderr.strip().splitlines() == [expected]
