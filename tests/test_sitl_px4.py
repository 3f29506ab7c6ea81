"""The daemon against a real PX4 (PX4 SITL, SIH quadrotor, gimbal manager) with `mavlink.profile: px4`.

One PX4 instance serves the module, in a network namespace of its own (MNT_TAU=0 so rates are applied
as commanded; with the default 0.3 s PX4 applies about 1/16 of them; COM_OBL_RC_ACT=5: Hold on
offboard loss). The daemon's relay takes the
onboard link (udpin 14540); the monitor reads GIMBAL_DEVICE_ATTITUDE_STATUS on the GCS link (14550).
PX4 ignores GIMBAL_MANAGER_SET_PITCHYAW: these tests fail if the profile sent it. The vehicle_yaw test
flies (arm, AUTO.TAKEOFF, then OFFBOARD: refused before the daemon runs, accepted once its setpoint
stream flows); it runs last, as the copter is left in its failsafe. Run with `-s` for the figures.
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

from flycamd.control.geometry import quaternion_to_euler
from flycamd.mavlink import mavlink
from flycamd.sim.sitl import PX4_GCS, PX4_ONBOARD, Monitor, SitlUnavailable, netns, shared_dir, start_px4

pytestmark = pytest.mark.skipif(
    not (shared_dir() / "px4-sitl" / "bin" / "px4").is_file(), reason="PX4 SITL not in ../shared/px4-sitl"
)


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("px4")
    try:
        ns = netns()
        ns.__enter__()
    except SitlUnavailable as exc:
        pytest.skip(str(exc))
    # COM_OBL_RC_ACT=5: on offboard loss PX4 holds (its default fell back to RTL here, which yawed on).
    ap = start_px4(tmp / "px4", {"MNT_TAU": "0", "COM_OBL_RC_ACT": "5"})
    try:
        mon = Monitor(PX4_GCS, servo=False)
        assert mon.wait_for(lambda: len(mon.gimbal()) > 5, 20.0), f"no gimbal attitude from PX4\n{ap.tail()}"
        yield {"tmp": tmp, "monitor": mon, "scene": write_scene(tmp / "scene.mp4")}
        mon.close()
    finally:
        ap.stop()
        ns.__exit__(None, None, None)


def _run(px4, mode: str, **sections):
    mon = px4["monitor"]
    mon.set_pose(0.0, 0.0, px4=True)
    cfg = daemon_config(px4["tmp"], px4["scene"], mode, PX4_ONBOARD, "px4", **sections)
    daemon = start_daemon(px4["tmp"], cfg)
    t_start = time.monotonic()
    moved = mon.wait_for(lambda: (mon.pan_now() or 0.0) > 4.0, 25.0)
    assert moved, f"the gimbal never turned toward the target:\n{daemon.log()[-3000:]}"
    return daemon, t_start


@pytest.mark.parametrize("mode", ["gimbal_rate", "gimbal_angle"])
def test_turns_toward_the_target_and_stops_on_sigterm(px4, mode):
    mon = px4["monitor"]
    daemon, t_start = _run(px4, mode)
    try:
        check_turns_then_stops_on_sigterm(mon, daemon, t_start, f"px4 {mode}")
    finally:
        stop_daemon(daemon, signal.SIGKILL)


@pytest.mark.parametrize("mode", ["gimbal_rate", "gimbal_angle"])
def test_a_lost_target_is_held_where_it_was_lost(px4, mode):
    """The control process alone on the onboard link: after tracking, a loss stops the gimbal at once."""
    mon = px4["monitor"]
    mon.set_pose(0.0, 0.0, px4=True)
    check_holds_on_loss(mon, PX4_ONBOARD, "px4", mode, f"px4 {mode}")


def test_rate_mode_sigkill_of_control_stops_the_gimbal_within_300ms(px4):
    mon = px4["monitor"]
    daemon, _ = _run(px4, "gimbal_rate", supervisor={"restart_backoff_s": 4.0})
    try:
        pid = control_pid(daemon)
        time.sleep(0.3)
        t_kill = time.monotonic()
        got = mon.gimbal(t_kill - 0.5, t_kill)
        rate_before = (got[-1][1] - got[0][1]) / (got[-1][0] - got[0][0])
        os.kill(pid, signal.SIGKILL)
        time.sleep(2.5)
        after = mon.motion(t_kill + 0.3, t_kill + 2.5)
        figure("px4 gimbal_rate SIGKILL control: rate before", rate_before, "deg/s")
        figure(
            "px4 gimbal_rate SIGKILL control: stopped after",
            settle_time(mon.gimbal(t_kill - 0.1, t_kill + 2.5), t_kill),
            "s",
        )
        figure("px4 gimbal_rate SIGKILL control: motion 0.3-2.5 s after", after, "deg")
        assert rate_before > 5.0
        assert after < 0.5, f"still turning {after:.2f} deg after the kill + 0.3 s"
        no_traceback(daemon)
    finally:
        stop_daemon(daemon, signal.SIGTERM)


def test_rate_mode_sigkill_of_the_whole_daemon_is_stopped_by_stop_motion(px4):
    """PX4 times a rate target out by itself (~2 s); the unit's ExecStopPost stops it sooner."""
    mon = px4["monitor"]
    mon.set_pose(0.0, 0.0, px4=True)
    cfg = daemon_config(px4["tmp"], px4["scene"], "gimbal_rate", PX4_ONBOARD, "px4")
    daemon = start_daemon(px4["tmp"], cfg)
    try:
        assert mon.wait_for(lambda: (mon.pan_now() or 0.0) > 4.0, 25.0), daemon.log()[-3000:]
        check_stop_motion_after_the_whole_daemon_is_killed(mon, daemon, cfg, "px4 gimbal_rate")
    finally:
        stop_daemon(daemon, signal.SIGKILL)


def test_angle_mode_sigkill_of_control_then_of_the_whole_daemon_leaves_the_gimbal_still(px4):
    mon = px4["monitor"]
    daemon, _ = _run(px4, "gimbal_angle", supervisor={"restart_backoff_s": 3.0})
    try:
        t_kill = time.monotonic()
        os.kill(control_pid(daemon), signal.SIGKILL)
        time.sleep(2.5)
        after = mon.motion(t_kill + 0.3, t_kill + 2.5)
        figure("px4 gimbal_angle SIGKILL control: motion 0.3-2.5 s after", after, "deg")
        assert after < 0.5
        control_pid(daemon)  # the restarted controller
        time.sleep(1.5)
        pids = {c["pid"] for c in daemon.health()["children"].values() if c["pid"]}
        t_kill = time.monotonic()
        os.kill(daemon.proc.pid, signal.SIGKILL)
        daemon.proc.wait(5)
        time.sleep(3.0)
        after = mon.motion(t_kill + 0.3, t_kill + 3.0)
        figure("px4 gimbal_angle SIGKILL daemon: motion 0.3-3.0 s after", after, "deg")
        assert after < 0.5
        assert alive(pids) == []
    finally:
        stop_daemon(daemon, signal.SIGKILL)


def test_angle_mode_commands_stay_continuous_across_the_yaw_seam(px4):
    mon = px4["monitor"]
    mon.set_pose(0.0, 165.0, px4=True)
    tlog = px4["tmp"] / "gimbal_angle.tlog"
    tlog.unlink(missing_ok=True)
    daemon = start_daemon(
        px4["tmp"], daemon_config(px4["tmp"], px4["scene"], "gimbal_angle", PX4_ONBOARD, "px4")
    )
    t_start = time.monotonic()
    try:
        assert mon.wait_for(lambda: abs(mon.pan_now() or 0.0) > 178.0, 25.0), daemon.log()[-3000:]
        time.sleep(3.0)
        got = mon.gimbal(t_start)
        assert min(abs(p) for _, p, _ in got) > 160.0, "the gimbal swung away from the seam"
        assert stop_daemon(daemon) == 0
        cmds = commands(tlog, ("GIMBAL_MANAGER_SET_ATTITUDE",))
        yaws = [math.degrees(quaternion_to_euler(tuple(m.q))[2]) for _, m in cmds if math.isfinite(m.q[0])]
        assert len(yaws) > 20
        steps = [abs((b - a + 180.0) % 360.0 - 180.0) for a, b in zip(yaws, yaws[1:], strict=False)]
        figure("px4 seam: largest step between yaw commands", max(steps), "deg")
        assert max(steps) < 5.0
        assert not commands(tlog, ("GIMBAL_MANAGER_SET_PITCHYAW",)), "PX4 ignores SET_PITCHYAW"
        no_traceback(daemon)
    finally:
        stop_daemon(daemon, signal.SIGKILL)


def _px4_mode(mon) -> tuple[bool, int, int]:
    """(armed, PX4 main mode, sub mode) from the newest HEARTBEAT."""
    hb = mon.heartbeat
    armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    return armed, (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def _take_off(mon, timeout_s: float = 60.0) -> float:
    """Arm (once the health checks pass), AUTO.TAKEOFF (2.5 m); seconds it took."""
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    assert mon.wait_for(lambda: mon.heartbeat is not None, 10.0), "no HEARTBEAT from PX4"
    while time.monotonic() < deadline and not _px4_mode(mon)[0]:
        mon.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        mon.wait_for(lambda: _px4_mode(mon)[0], 1.0)
    assert _px4_mode(mon)[0], "PX4 never armed"
    mon.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    time.sleep(6.0)  # climb to 2.5 m
    return time.monotonic() - t0


def _offboard(mon, timeout_s: float) -> bool:
    """Ask for OFFBOARD (custom main mode 6) once a second; True once the HEARTBEAT says so."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and _px4_mode(mon)[1] != 6:
        mon.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
        mon.wait_for(lambda: _px4_mode(mon)[1] == 6, 1.0)
    return _px4_mode(mon)[1] == 6


def _unwrap(samples):
    out = [samples[0][1]]
    for _, y in samples[1:]:
        out.append(out[-1] + (y - out[-1] + 180.0) % 360.0 - 180.0)
    return out


def test_vehicle_yaw_in_offboard_flight_turns_toward_the_target_and_stops_when_control_dies(px4):
    mon = px4["monitor"]
    mon.set_pose(0.0, 0.0, px4=True)
    mon.request_streams()
    cfg = daemon_config(
        px4["tmp"], px4["scene"], "vehicle_yaw", PX4_ONBOARD, "px4", supervisor={"restart_backoff_s": 4.0}
    )
    figure("px4 vehicle_yaw: arm + take-off", _take_off(mon), "s")
    assert not _offboard(mon, 2.0), "PX4 took OFFBOARD without a setpoint stream"
    daemon = start_daemon(px4["tmp"], cfg)
    try:
        control_pid(daemon)  # the controller is up: its setpoint stream is what lets OFFBOARD in
        t_offboard = time.monotonic()
        assert _offboard(mon, 15.0), f"PX4 refused OFFBOARD (mode {_px4_mode(mon)})\n{daemon.log()[-2000:]}"
        figure("px4 vehicle_yaw: OFFBOARD after the controller started", time.monotonic() - t_offboard, "s")
        yaw0 = mon.vehicle_yaw()[-1][1]
        turned = mon.wait_for(lambda: (mon.vehicle_yaw()[-1][1] - yaw0 + 180.0) % 360.0 - 180.0 > 10.0, 20.0)
        assert turned, f"the vehicle never turned right:\n{daemon.log()[-3000:]}"
        pid = control_pid(daemon)
        time.sleep(0.5)
        t_kill = time.monotonic()
        got = mon.vehicle_yaw(t_kill - 0.5, t_kill)
        rate = ((got[-1][1] - got[0][1] + 180) % 360 - 180) / (got[-1][0] - got[0][0])
        os.kill(pid, signal.SIGKILL)
        modes = []  # (t, PX4 mode) while PX4 loses the setpoint stream
        while time.monotonic() < t_kill + 3.5:
            modes.append((time.monotonic(), _px4_mode(mon)))
            time.sleep(0.02)
        left = next((t - t_kill for t, m in modes if m[1] != 6), None)
        after = mon.vehicle_yaw(t_kill, t_kill + 3.5)
        unwrapped = _unwrap(after)
        # The turn has stopped at the first 0.2 s window turning under 5 deg/s.
        stopped = next(
            t - t_kill
            for (t, _), y, (t2, _), y2 in zip(after, unwrapped, after[2:], unwrapped[2:], strict=False)
            if (y2 - y) / (t2 - t) < 5.0
        )
        track = [(t - t_kill, y) for (t, _), y in zip(after, unwrapped, strict=True)]

        def mean_rate(t0: float, t1: float) -> float:
            got = [(t, y) for t, y in track if t0 <= t <= t1]
            return abs(got[-1][1] - got[0][1]) / (got[-1][0] - got[0][0])

        late = [(t, y) for t, y in track if t >= 1.0]
        late_rate, settled_rate = mean_rate(1.0, 2.5), mean_rate(2.0, 3.5)
        figure("px4 vehicle_yaw: yaw rate before the kill", rate, "deg/s")
        figure("px4 vehicle_yaw SIGKILL control: turning < 5 deg/s after", stopped, "s")
        figure("px4 vehicle_yaw SIGKILL control: yaw overshoot 0-1 s after", late[0][1] - unwrapped[0], "deg")
        figure("px4 vehicle_yaw SIGKILL control: mean yaw rate 1.0-2.5 s after", late_rate, "deg/s")
        figure("px4 vehicle_yaw SIGKILL control: mean yaw rate 2.0-3.5 s after", settled_rate, "deg/s")
        figure(
            "px4 vehicle_yaw SIGKILL control: PX4 left OFFBOARD after",
            left if left is not None else "never",
            "s",
        )
        figure("px4 vehicle_yaw SIGKILL control: PX4 (armed, main, sub mode) 3.5 s after", str(modes[-1][1]))
        assert rate > 5.0
        # PX4 flies the dead-man zero until its offboard-loss failsafe (COM_OBL_RC_ACT: Hold) takes over.
        # The copter's own deceleration has a tail (0.3-2.2 deg/s mean over 1.0-2.5 s), and Hold settles
        # the heading it took over (0.004-0.88 deg/s over 2.0-3.5 s in 16 runs, once 1.17): left moving
        # would be the turn going on, 24-50 deg/s.
        assert stopped < 1.5 and settled_rate < 2.5, [round(y, 1) for y in unwrapped[::3]]
        assert "zero vehicle yaw rate sent" in daemon.log()
        no_traceback(daemon)
    finally:
        stop_daemon(daemon, signal.SIGTERM)
