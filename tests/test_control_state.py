"""The controller core with a fake clock: modes, limits and the target-loss state machine."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from flycamd.control.controller import CommandKind, Controller, ControlState
from flycamd.control.geometry import Attitude
from flycamd.control.settings import CameraModelSettings, ControlSettings, PidSettings, SearchSettings
from flycamd.core import Box, TrackRecord, TrackState

W, H = 640, 480  # hfov 90 -> fx = fy = 320


def cfg(**kw) -> ControlSettings:
    base = ControlSettings(
        enabled=True,
        mode="gimbal_rate",
        camera=CameraModelSettings(hfov_deg=90.0),
        pid=PidSettings(kp=1.0, ki=0.0, kd=0.0, deadband_deg=0.0, ff_gain=0.0),
        max_rate_deg_s=720.0,
        slew_deg_s2=100000.0,
        stale_after_s=0.5,
        coast_s=1.0,
        coast_decay_s=0.5,
        lost_hold_s=2.0,
    )
    return replace(base, **kw)


def rec(i: int, t: float, cx: float | None, cy: float = 240.0) -> TrackRecord:
    box = None if cx is None else Box.from_centre(cx, cy, 20, 20)
    return TrackRecord(
        i, t, box, box is not None, None, TrackState.TRACKING if box else TrackState.LOST, 0.01, W, H
    )


def test_rate_mode_signs_and_magnitude():
    c = Controller(cfg())
    cmd = c.step(rec(1, 0.0, 640.0, 80.0), 0.0)  # right edge, above centre: 45 deg yaw, 26.57 deg pitch
    assert c.state is ControlState.TRACKING
    assert cmd.kind is CommandKind.RATES
    assert cmd.yaw_rate_rad_s == pytest.approx(math.radians(45.0))
    assert cmd.pitch_rate_rad_s == pytest.approx(math.atan(160 / 320))
    assert math.isnan(cmd.pitch_rad) and math.isnan(cmd.yaw_rad)
    cmd = c.step(rec(2, 0.05, 0.0), 0.05)  # left edge: turn left
    assert cmd.yaw_rate_rad_s == pytest.approx(-math.radians(45.0))


def test_max_rate_and_slew_limits():
    c = Controller(cfg(max_rate_deg_s=10.0, slew_deg_s2=100.0))
    cmd = c.step(rec(1, 0.0, 640.0), 0.0)  # first tick counts as one period (1/20 s): 100 * 0.05 = 5
    assert math.degrees(cmd.yaw_rate_rad_s) == pytest.approx(5.0)
    cmd = c.step(None, 0.02)  # +100 deg/s^2 * 0.02 s
    assert math.degrees(cmd.yaw_rate_rad_s) == pytest.approx(7.0)
    cmd = c.step(None, 0.05)
    assert math.degrees(cmd.yaw_rate_rad_s) == pytest.approx(10.0)
    cmd = c.step(None, 0.10)  # capped at max rate 10 deg/s
    assert math.degrees(cmd.yaw_rate_rad_s) == pytest.approx(10.0)


def test_loss_state_machine_with_fake_clock():
    c = Controller(cfg(search=SearchSettings(enabled=True, amplitude_deg=10.0, period_s=4.0, duration_s=3.0)))
    assert c.state is ControlState.IDLE
    c.step(rec(1, 0.0, 400.0), 0.0)
    assert c.state is ControlState.TRACKING
    c.step(rec(2, 0.1, None), 0.1)
    assert c.state is ControlState.COASTING
    c.step(rec(3, 0.6, None), 0.6)
    assert c.state is ControlState.COASTING
    cmd = c.step(rec(4, 1.15, None), 1.15)  # coast_s = 1.0 elapsed
    assert c.state is ControlState.LOST and cmd.is_zero
    c.step(rec(5, 2.0, None), 2.0)
    cmd = c.step(rec(6, 3.2, None), 3.2)  # lost_hold_s = 2.0 elapsed -> search
    assert c.state is ControlState.SEARCH
    # Search: yaw rate A * w * cos(w t); at t = 0: 10 deg * 2pi/4 = 15.708 deg/s
    assert math.degrees(cmd.yaw_rate_rad_s) == pytest.approx(10.0 * 2 * math.pi / 4.0)
    cmd = c.step(rec(7, 4.2, None), 4.2)  # t = 1 s: cos(pi/2) = 0
    assert cmd.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-9)
    c.step(rec(8, 6.3, None), 6.3)  # duration 3 s elapsed
    assert c.state is ControlState.IDLE
    cmd = c.step(rec(9, 6.4, None), 6.4)
    assert cmd.is_zero  # zeros for a moment after entering idle...
    assert c.step(rec(10, 7.5, None), 7.5).kind is CommandKind.NONE  # ...then nothing
    c.step(rec(11, 7.6, 320.0), 7.6)
    assert c.state is ControlState.TRACKING
    names = [(a.value, b.value) for _, a, b, _ in c.transitions]
    assert names == [
        ("idle", "tracking"),
        ("tracking", "coasting"),
        ("coasting", "lost"),
        ("lost", "search"),
        ("search", "idle"),
        ("idle", "tracking"),
    ]


@pytest.mark.parametrize("mode", ["gimbal_angle", "gimbal_rate"])
def test_by_default_a_loss_holds_at_once_whatever_the_target_was_doing(mode):
    c = Controller(ControlSettings(enabled=True, mode=mode, camera=CameraModelSettings(hfov_deg=90.0)))
    # The target moving right at 28.6 deg/s (error 0 -> atan(16/320) in 0.1 s), the gimbal still.
    for t in (0.0, 0.05, 0.1, 0.15, 0.2):
        c.gimbal.add(Attitude(t, 0.0, 0.0))
    c.step(rec(1, 0.0, 320.0), 0.0)
    assert not c.step(rec(2, 0.1, 336.0), 0.1).is_zero
    cmd = c.step(rec(3, 0.15, None), 0.15)
    assert c.state is ControlState.LOST and cmd.is_zero  # zero rates: hold (a pose stays where it is)
    assert [(a.value, b.value) for _, a, b, _ in c.transitions] == [("idle", "tracking"),
                                                                    ("tracking", "lost")]


def test_coasting_follows_the_estimated_motion_and_decays():
    c = Controller(
        cfg(pid=PidSettings(kp=0.0, ki=0.0, kd=0.0, deadband_deg=0.0, ff_gain=1.0), velocity_filter_s=0.0)
    )
    # Gimbal still (attitude reports at 0); the target moves right: error 0 -> atan(16/320) in 0.1 s.
    for t in (0.0, 0.05, 0.1, 0.15, 0.2):
        c.gimbal.add(Attitude(t, 0.0, 0.0))
    c.step(rec(1, 0.0, 320.0), 0.0)
    c.step(rec(2, 0.1, 336.0), 0.1)
    v = math.atan(16 / 320) / 0.1  # 28.6 deg/s, under max_ff_deg_s
    cmd = c.step(rec(3, 0.2, None), 0.2)
    assert c.state is ControlState.COASTING
    assert cmd.yaw_rate_rad_s == pytest.approx(v)  # decay exp(0) at entry
    cmd = c.step(None, 0.7)  # 0.5 s later: exp(-0.5 / 0.5)
    assert cmd.yaw_rate_rad_s == pytest.approx(v * math.exp(-1.0))


def test_stale_stream_zeroes_rates_on_its_own():
    c = Controller(cfg())
    cmd = c.step(rec(1, 0.0, 600.0), 0.0)
    assert cmd.yaw_rate_rad_s > 0
    assert c.step(None, 0.3).yaw_rate_rad_s > 0  # still fresh
    cmd = c.step(None, 0.55)  # no record for > stale_after_s
    assert c.state is ControlState.LOST and cmd.is_zero
    assert c.transitions[-1][3] == "track stream stale"


def test_gimbal_angle_mode_uses_attitude_at_capture_time():
    c = Controller(cfg(mode="gimbal_angle"))
    c.gimbal.add(Attitude(0.0, math.radians(-10.0), math.radians(20.0)))
    c.gimbal.add(Attitude(0.1, math.radians(-12.0), math.radians(30.0)))
    # Frame captured at 0.05: attitude -11 pitch, 25 yaw; target 45 deg right on the centre row.
    cmd = c.step(rec(1, 0.05, 640.0), 0.12)
    assert cmd.kind is CommandKind.ANGLES
    assert math.degrees(cmd.yaw_rad) == pytest.approx(70.0)
    assert math.degrees(cmd.pitch_rad) == pytest.approx(-11.0)
    assert math.isnan(cmd.pitch_rate_rad_s) and math.isnan(cmd.yaw_rate_rad_s)
    # Without attitude reports (nor own poses) near the capture time it holds: zero rates, no motion.
    c2 = Controller(cfg(mode="gimbal_angle"))
    assert c2.step(rec(1, 0.0, 640.0), 0.0).is_zero


def test_vehicle_yaw_mode_splits_axes():
    c = Controller(cfg(mode="vehicle_yaw"))
    cmd = c.step(rec(1, 0.0, 640.0, 80.0), 0.0)
    assert cmd.vehicle_yaw_rate_rad_s == pytest.approx(math.radians(45.0))
    assert cmd.yaw_rate_rad_s == 0.0
    assert cmd.pitch_rate_rad_s == pytest.approx(math.atan(0.5))


def test_takeover_backoff_and_ground_station_stop():
    c = Controller(cfg())
    c.step(rec(1, 0.0, 600.0), 0.0)
    c.set_takeover(True, 0.05)
    assert c.state is ControlState.BACKOFF
    assert c.step(rec(2, 0.1, 600.0), 0.1).kind is CommandKind.NONE  # records ignored while backed off
    c.enable(0.2)
    assert c.state is ControlState.IDLE
    c.step(rec(3, 0.25, 600.0), 0.25)
    assert c.state is ControlState.TRACKING
    c.disable(0.3)
    cmd = c.step(rec(4, 0.35, 600.0), 0.35)
    assert c.state is ControlState.IDLE and cmd.is_zero
    c.enable(0.4)
    c.step(rec(5, 0.45, 600.0), 0.45)
    assert c.state is ControlState.TRACKING


def test_rate_loop_acts_on_the_error_now_not_at_capture():
    c = Controller(cfg())
    # The camera turned 5 deg right between the capture (t=0) and now (t=0.1): a target seen 45 deg right
    # at capture is now 40 deg right, and the P-only loop (kp 1) commands 40 deg/s.
    c.gimbal.add(Attitude(0.0, 0.0, 0.0))
    c.gimbal.add(Attitude(0.1, 0.0, math.radians(5.0)))
    cmd = c.step(rec(1, 0.0, 640.0), 0.1)
    assert math.degrees(cmd.yaw_rate_rad_s) == pytest.approx(40.0)
    assert math.degrees(c.last_error[0]) == pytest.approx(45.0)  # the measured error is reported as is
