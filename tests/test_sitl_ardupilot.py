"""The daemon against a real ArduPilot (ArduCopter SITL, servo gimbal): direction, stops, kills, the seam.

One SITL instance serves the module, in a network namespace of its own; each test starts and stops its
own daemon (on tcp 5762) and measures the gimbal on another link (5763) from the servo outputs. The
scene is a still off-centre target (open loop: the camera is not simulated), so the gimbal keeps
turning toward it while the daemon commands, which makes any motion after a stop visible.
Run with `-s` to see the measured figures (lines starting FIGURE).
"""

from __future__ import annotations

import math
import os
import signal
import time

import pytest
from sitl_helpers import (
    alive,
    check_holds_on_loss,
    check_stop_motion_after_the_whole_daemon_is_killed,
    check_turns_then_stops_on_sigterm,
    commands,
    control_pid,
    daemon_config,
    figure,
    no_traceback,
    settle_time,
    start_daemon,
    stop_daemon,
    write_scene,
)

from flycamd.sim.sitl import Monitor, SitlUnavailable, netns, shared_dir, start_arducopter

CONN = "tcp:127.0.0.1:5762"

pytestmark = pytest.mark.skipif(
    not (shared_dir() / "sitl" / "arducopter").is_file(), reason="ArduCopter SITL not in ../shared/sitl"
)


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sitl")
    try:
        ns = netns()
        ns.__enter__()
    except SitlUnavailable as exc:
        pytest.skip(str(exc))
    ap = start_arducopter(tmp / "ardupilot")
    try:
        mon = Monitor("tcp:127.0.0.1:5763", servo=True)
        assert mon.wait_for(lambda: len(mon.gimbal()) > 5, 15.0), "no servo outputs from SITL"
        time.sleep(2.0)  # the mount accepts commands a few seconds after boot
        yield {"tmp": tmp, "monitor": mon, "scene": write_scene(tmp / "scene.mp4")}
        mon.close()
    finally:
        ap.stop()
        ns.__exit__(None, None, None)


def _run(sitl, mode: str, **sections):
    mon = sitl["monitor"]
    mon.set_pose(0.0, 0.0)
    cfg = daemon_config(sitl["tmp"], sitl["scene"], mode, CONN, "ardupilot", **sections)
    daemon = start_daemon(sitl["tmp"], cfg)
    t_start = time.monotonic()
    moved = mon.wait_for(lambda: (mon.pan_now() or 0.0) > 4.0, 20.0)
    assert moved, f"the gimbal never turned toward the target:\n{daemon.log()[-3000:]}"
    return daemon, t_start


@pytest.mark.parametrize("mode", ["gimbal_rate", "gimbal_angle"])
def test_turns_toward_the_target_and_stops_on_sigterm(sitl, mode):
    mon = sitl["monitor"]
    daemon, t_start = _run(sitl, mode)
    try:
        check_turns_then_stops_on_sigterm(mon, daemon, t_start, f"ardupilot {mode}")
    finally:
        stop_daemon(daemon, signal.SIGKILL)


@pytest.mark.parametrize("mode", ["gimbal_rate", "gimbal_angle"])
def test_a_lost_target_is_held_where_it_was_lost(sitl, mode):
    """The control process alone on the link: after tracking, a loss stops the gimbal at once."""
    mon = sitl["monitor"]
    mon.set_pose(0.0, 0.0)
    check_holds_on_loss(mon, CONN, "ardupilot", mode, f"ardupilot {mode}")


def test_rate_mode_sigkill_of_control_stops_the_gimbal_within_300ms(sitl):
    mon = sitl["monitor"]
    # A long restart backoff keeps the restarted controller out of the measuring window.
    daemon, _ = _run(sitl, "gimbal_rate", supervisor={"restart_backoff_s": 4.0})
    try:
        pid = control_pid(daemon)
        time.sleep(0.3)
        rate_before = _rate(mon, time.monotonic() - 0.5, time.monotonic())
        assert rate_before > 5.0, f"the gimbal was not turning before the kill ({rate_before:.1f} deg/s)"
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        time.sleep(2.5)
        after = mon.motion(t_kill + 0.3, t_kill + 2.5)
        settled = settle_time(mon.gimbal(t_kill - 0.1, t_kill + 2.5), t_kill)
        figure("ardupilot gimbal_rate SIGKILL control: rate before", rate_before, "deg/s")
        figure("ardupilot gimbal_rate SIGKILL control: stopped after", settled, "s")
        figure("ardupilot gimbal_rate SIGKILL control: motion 0.3-2.5 s after", after, "deg")
        assert after < 0.5, f"still turning {after:.2f} deg after the kill + 0.3 s"
        assert "zero gimbal rate sent" in daemon.log()
        no_traceback(daemon)
    finally:
        stop_daemon(daemon, signal.SIGTERM)


def test_rate_mode_sigkill_of_the_whole_daemon_is_stopped_by_stop_motion(sitl):
    """ArduPilot keeps a rate target forever: the unit's ExecStopPost sends the stop."""
    mon = sitl["monitor"]
    mon.set_pose(0.0, 0.0)
    cfg = daemon_config(sitl["tmp"], sitl["scene"], "gimbal_rate", CONN, "ardupilot")
    daemon = start_daemon(sitl["tmp"], cfg)
    try:
        assert mon.wait_for(lambda: (mon.pan_now() or 0.0) > 4.0, 20.0), daemon.log()[-3000:]
        check_stop_motion_after_the_whole_daemon_is_killed(mon, daemon, cfg, "ardupilot gimbal_rate")
    finally:
        stop_daemon(daemon, signal.SIGKILL)


def test_angle_mode_sigkill_of_control_then_of_the_whole_daemon_leaves_the_gimbal_still(sitl):
    mon = sitl["monitor"]
    daemon, _ = _run(sitl, "gimbal_angle", supervisor={"restart_backoff_s": 4.0})
    try:
        pid = control_pid(daemon)
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        time.sleep(2.5)
        after = mon.motion(t_kill + 0.3, t_kill + 2.5)
        figure("ardupilot gimbal_angle SIGKILL control: motion 0.3-2.5 s after", after, "deg")
        assert after < 0.5
        # Controller back (after the backoff): kill the whole daemon, children included.
        mon.wait_for(lambda: (mon.pan_now() or 0) > mon.gimbal()[-20][1] + 1.0, 10.0)
        pids = {c["pid"] for c in daemon.health()["children"].values() if c["pid"]}
        t_kill = time.monotonic()
        os.kill(daemon.proc.pid, signal.SIGKILL)
        daemon.proc.wait(5)
        time.sleep(3.0)
        after = mon.motion(t_kill + 0.3, t_kill + 3.0)
        figure("ardupilot gimbal_angle SIGKILL daemon: motion 0.3-3.0 s after", after, "deg")
        assert after < 0.5, f"the gimbal moved {after:.2f} deg after the daemon was killed"
        assert alive(pids) == [], "children outlived the killed supervisor"
    finally:
        stop_daemon(daemon, signal.SIGKILL)


def test_angle_mode_across_the_yaw_seam_holds_at_the_limit(sitl):
    mon = sitl["monitor"]
    mon.set_pose(0.0, 165.0)
    cfg = daemon_config(sitl["tmp"], sitl["scene"], "gimbal_angle", CONN, "ardupilot")
    tlog = sitl["tmp"] / "gimbal_angle.tlog"
    tlog.unlink(missing_ok=True)
    daemon = start_daemon(sitl["tmp"], cfg)
    t_start = time.monotonic()
    try:
        assert mon.wait_for(lambda: (mon.pan_now() or 0.0) > 178.0, 20.0), daemon.log()[-3000:]
        time.sleep(3.0)  # the target keeps running away past +180
        got = mon.gimbal(t_start)
        assert min(p for _, p, _ in got) > 160.0, "the gimbal swung away from the seam"
        assert stop_daemon(daemon) == 0
        cmds = commands(tlog, ("GIMBAL_MANAGER_SET_PITCHYAW",))
        yaws = [math.degrees(m.yaw) for _, m in cmds if math.isfinite(m.yaw)]
        pitches = [math.degrees(m.pitch) for _, m in cmds if math.isfinite(m.pitch)]
        assert len(yaws) > 20
        steps = [abs(b - a) for a, b in zip(yaws, yaws[1:], strict=False)]
        figure("ardupilot seam: largest step between yaw commands", max(steps), "deg")
        figure("ardupilot seam: highest commanded pitch", max(pitches), "deg")
        assert max(steps) < 5.0 and max(yaws) <= 180.0 + 1e-3  # float32 on the wire
        # Pitch: the target stays above the centre, the command stops at the mount's +20 deg limit.
        assert 19.0 < max(pitches) <= 20.0 + 1e-3
        no_traceback(daemon)
    finally:
        stop_daemon(daemon, signal.SIGKILL)


def _rate(mon: Monitor, t0: float, t1: float) -> float:
    got = mon.gimbal(t0, t1)
    if len(got) < 2 or got[-1][0] - got[0][0] < 0.1:
        return 0.0
    return abs(got[-1][1] - got[0][1]) / (got[-1][0] - got[0][0])


def _fly(mon: Monitor, timeout_s: float = 90.0) -> float:
    """GUIDED, arm (as soon as the EKF allows), take off to 5 m; seconds it took."""
    from flycamd.mavlink import mavlink

    t0 = time.monotonic()
    deadline = t0 + timeout_s
    armed = False
    while time.monotonic() < deadline and not armed:
        mon.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        if mon.position_ok:
            mon.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        armed = mon.wait_for(
            lambda: (
                mon.heartbeat is not None
                and bool(mon.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            ),
            2.0,
        )
    assert armed, "the copter never armed (EKF position estimate?)"
    mon.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 5.0)
    time.sleep(6.0)  # climb to 5 m
    return time.monotonic() - t0


def test_vehicle_yaw_in_guided_flight_turns_toward_the_target_and_stops_when_control_dies(sitl):
    mon = sitl["monitor"]
    mon.set_pose(0.0, 0.0)
    figure("ardupilot vehicle_yaw: EKF wait + arm + take-off", _fly(mon), "s")
    cfg = daemon_config(
        sitl["tmp"], sitl["scene"], "vehicle_yaw", CONN, "ardupilot", supervisor={"restart_backoff_s": 4.0}
    )
    yaw0 = mon.vehicle_yaw()[-1][1]
    daemon = start_daemon(sitl["tmp"], cfg)
    try:
        turned = mon.wait_for(lambda: (mon.vehicle_yaw()[-1][1] - yaw0 + 180.0) % 360.0 - 180.0 > 10.0, 30.0)
        assert turned, f"the vehicle never turned right:\n{daemon.log()[-3000:]}"
        pid = control_pid(daemon)
        time.sleep(0.5)
        t_kill = time.monotonic()
        got = mon.vehicle_yaw(t_kill - 0.5, t_kill)
        rate = ((got[-1][1] - got[0][1] + 180) % 360 - 180) / (got[-1][0] - got[0][0])
        os.kill(pid, signal.SIGKILL)
        time.sleep(2.5)
        after = mon.vehicle_yaw(t_kill, t_kill + 2.5)
        unwrapped = [after[0][1]]
        for _, y in after[1:]:
            unwrapped.append(unwrapped[-1] + (y - unwrapped[-1] + 180.0) % 360.0 - 180.0)
        i_peak = max(range(len(unwrapped)), key=lambda i: unwrapped[i])
        late = [(t, y) for (t, _), y in zip(after, unwrapped, strict=True) if t >= t_kill + 1.0]
        late_rate = abs(late[-1][1] - late[0][1]) / (late[-1][0] - late[0][0])
        figure("ardupilot vehicle_yaw: yaw rate before the kill", rate, "deg/s")
        figure(
            "ardupilot vehicle_yaw SIGKILL control: turn stopped (yaw peak) after",
            after[i_peak][0] - t_kill,
            "s",
        )
        figure("ardupilot vehicle_yaw SIGKILL control: mean yaw rate 1.0-2.5 s after", late_rate, "deg/s")
        assert rate > 5.0
        # The copter decelerates (and settles back a few degrees) by itself; it must not keep turning.
        assert after[i_peak][0] - t_kill < 1.0 and late_rate < 2.0, [round(y, 1) for y in unwrapped[::3]]
        assert "zero vehicle yaw rate sent" in daemon.log()
        no_traceback(daemon)
    finally:
        stop_daemon(daemon, signal.SIGTERM)
