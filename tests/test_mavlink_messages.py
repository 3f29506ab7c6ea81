"""Each outgoing message, decoded by an independent pymavlink endpoint on a real UDP socket."""

from __future__ import annotations

import math
import time

import pytest

from flycamd.control.geometry import quaternion_to_euler
from flycamd.control.settings import MavlinkSettings
from flycamd.mavlink import connect, mavlink
from flycamd.mavlink.gcs import STOP_TRACKING, TRACK_POINT, TRACK_RECTANGLE, parse_track_command
from flycamd.mavlink.link import Link
from flycamd.mavlink.profiles import get_profile


@pytest.fixture()
def endpoint():
    """A plain pymavlink listener plus a Link sending to it."""
    rx = connect("udpin:127.0.0.1:0", source_system=1, source_component=1)
    port = rx.port.getsockname()[1]
    links: list[Link] = []

    def make(**kw) -> Link:
        link = Link(MavlinkSettings(connection=f"udpout:127.0.0.1:{port}", target_system=1, **kw))
        link.open()
        links.append(link)
        return link

    yield rx, make
    for link in links:
        link.close()
    rx.close()


def recv(rx, kind: str, timeout: float = 2.0):
    msg = rx.recv_match(type=kind, blocking=True, timeout=timeout)
    assert msg is not None, f"no {kind} received"
    return msg


def test_heartbeat_and_ids(endpoint):
    rx, make = endpoint
    link = make(source_system=7, source_component=191)
    link.send_heartbeat()
    hb = recv(rx, "HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (7, 191)
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing


def test_gimbal_rates_have_nan_angles(endpoint):
    rx, make = endpoint
    link = make(profile="ardupilot")
    link.send_gimbal_rates(0.1, -0.2)
    m = recv(rx, "GIMBAL_MANAGER_SET_PITCHYAW")
    assert math.isnan(m.pitch) and math.isnan(m.yaw)
    assert (m.pitch_rate, m.yaw_rate) == pytest.approx((0.1, -0.2))
    assert m.gimbal_device_id == 1  # ArduPilot: first gimbal
    assert (m.target_system, m.target_component) == (1, 1)
    link.send_gimbal_angles(-0.3, 0.4)
    m = recv(rx, "GIMBAL_MANAGER_SET_PITCHYAW")
    assert (m.pitch, m.yaw) == pytest.approx((-0.3, 0.4))
    assert math.isnan(m.pitch_rate) and math.isnan(m.yaw_rate)


def test_px4_profile_device_id_and_configure(endpoint):
    rx, make = endpoint
    link = make(profile="px4", source_system=1, source_component=191)
    link.send_gimbal_rates(0.1, -0.2)  # PX4 ignores SET_PITCHYAW: SET_ATTITUDE with a NaN quaternion
    m = recv(rx, "GIMBAL_MANAGER_SET_ATTITUDE")
    assert m.gimbal_device_id == 0 and all(math.isnan(v) for v in m.q)
    assert (m.angular_velocity_y, m.angular_velocity_z) == pytest.approx((0.1, -0.2))
    link.send_gimbal_angles(-0.3, 0.4)
    m = recv(rx, "GIMBAL_MANAGER_SET_ATTITUDE")
    _, pitch, yaw = quaternion_to_euler(tuple(m.q))
    assert (pitch, yaw) == pytest.approx((-0.3, 0.4), abs=1e-6)
    assert math.isnan(m.angular_velocity_y) and math.isnan(m.angular_velocity_z)
    link.configure(take=True)
    c = recv(rx, "COMMAND_LONG")
    assert c.command == mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
    assert (c.param1, c.param2, c.param3, c.param4) == (1.0, 191.0, -1.0, -1.0)
    link.configure(take=False)
    c = recv(rx, "COMMAND_LONG")
    assert (c.param1, c.param2) == (-3.0, -3.0)


def test_message_interval_requests(endpoint):
    rx, make = endpoint
    link = make(attitude_rate_hz=50.0, manager_status_rate_hz=5.0)
    link.request_message_intervals()
    got = {}
    for _ in range(2):
        c = recv(rx, "COMMAND_LONG")
        assert c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        got[int(c.param1)] = c.param2
    assert got == {
        mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: 20000.0,
        mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS: 200000.0,
    }


def _heartbeat(custom_mode: int, autopilot: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA):
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        autopilot,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode,
        mavlink.MAV_STATE_ACTIVE,
        3,
    )


def test_guided_detection_per_profile():
    ap, px4 = get_profile("ardupilot"), get_profile("px4")
    assert ap.is_guided(_heartbeat(4))  # Copter GUIDED
    assert not ap.is_guided(_heartbeat(5))  # LOITER
    assert px4.is_guided(_heartbeat(6 << 16, mavlink.MAV_AUTOPILOT_PX4))  # OFFBOARD main mode
    assert not px4.is_guided(_heartbeat(3 << 16, mavlink.MAV_AUTOPILOT_PX4))  # POSCTL


def test_vehicle_yaw_only_in_guided(endpoint):
    rx, make = endpoint
    link = make()
    link.vehicle_heartbeat = _heartbeat(5)
    assert not link.send_vehicle_yaw_rate(0.3)
    link.vehicle_heartbeat = _heartbeat(4)
    assert link.send_vehicle_yaw_rate(0.3)
    m = recv(rx, "SET_POSITION_TARGET_LOCAL_NED")
    assert m.coordinate_frame == mavlink.MAV_FRAME_BODY_NED
    assert m.type_mask == 1479
    assert (m.vx, m.vy, m.vz) == (0.0, 0.0, 0.0)
    assert m.yaw_rate == pytest.approx(0.3)
    alt = make(yaw_method="condition_yaw")
    alt.vehicle_heartbeat = _heartbeat(4)
    assert alt.send_vehicle_yaw_rate(-math.radians(20.0), 0.05)
    c = recv(rx, "COMMAND_LONG")
    assert c.command == mavlink.MAV_CMD_CONDITION_YAW
    # a relative turn of 2 periods at 20 deg/s, counter-clockwise
    assert (c.param1, c.param2, c.param3, c.param4) == pytest.approx((2.0, 20.0, -1.0, 1.0))


def test_px4_streams_the_vehicle_yaw_setpoint_before_offboard(endpoint):
    """PX4 switches to OFFBOARD only while setpoints already stream (and ignores them in other modes)."""
    rx, make = endpoint
    link = make(profile="px4")
    link.vehicle_heartbeat = _heartbeat(3 << 16, mavlink.MAV_AUTOPILOT_PX4)  # POSCTL, not OFFBOARD
    assert link.send_vehicle_yaw_rate(0.0)
    m = recv(rx, "SET_POSITION_TARGET_LOCAL_NED")
    assert (m.coordinate_frame, m.type_mask, m.target_component) == (mavlink.MAV_FRAME_BODY_NED, 1479, 1)


def test_tracking_status_and_statustext(endpoint):
    rx, make = endpoint
    link = make()
    link.send_tracking_status(mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, (0.1, 0.2, 0.3, 0.6))
    m = recv(rx, "CAMERA_TRACKING_IMAGE_STATUS")
    assert m.tracking_status == mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert m.tracking_mode == mavlink.CAMERA_TRACKING_MODE_RECTANGLE
    assert (m.rec_top_x, m.rec_top_y, m.rec_bottom_x, m.rec_bottom_y) == pytest.approx((0.1, 0.2, 0.3, 0.6))
    assert (m.point_x, m.point_y, m.radius) == pytest.approx((0.2, 0.4, 0.1))
    link.send_tracking_status(mavlink.CAMERA_TRACKING_STATUS_FLAGS_IDLE, None)
    m = recv(rx, "CAMERA_TRACKING_IMAGE_STATUS")
    assert m.tracking_status == 0 and m.tracking_mode == 0 and math.isnan(m.rec_top_x)
    link.send_statustext("flycamd: tracking", mavlink.MAV_SEVERITY_INFO)
    t = recv(rx, "STATUSTEXT")
    assert t.text == "flycamd: tracking" and t.severity == mavlink.MAV_SEVERITY_INFO


def test_track_command_validation():
    kind, box = parse_track_command(TRACK_RECTANGLE, (0.1, 0.2, 0.4, 0.8))
    assert kind == "select" and box == pytest.approx((0.1, 0.2, 0.3, 0.6))
    assert parse_track_command(STOP_TRACKING, (0, 0, 0, 0)) == ("stop",)
    # point, radius 0.05 of the width on a 16:9 frame: half-height 0.05 * 16/9
    kind, (rx, ry, rw, rh) = parse_track_command(TRACK_POINT, (0.5, 0.5, 0.05, 0), aspect=16 / 9)
    assert kind == "select"
    assert (rx, rw) == pytest.approx((0.45, 0.1))
    assert (ry, rh) == pytest.approx((0.5 - 0.05 * 16 / 9, 0.1 * 16 / 9))
    for bad in [
        (0.5, 0.2, 0.4, 0.8),  # x2 < x1
        (0.1, 0.2, 0.1, 0.8),  # zero width
        (-0.1, 0.2, 0.4, 0.8),  # outside 0..1
        (0.1, 0.2, 1.4, 0.8),
        (float("nan"), 0.2, 0.4, 0.8),
    ]:
        with pytest.raises(ValueError):
            parse_track_command(TRACK_RECTANGLE, bad)
    with pytest.raises(ValueError):
        parse_track_command(TRACK_POINT, (1.2, 0.5, 0.1, 0))
    with pytest.raises(ValueError):
        parse_track_command(TRACK_POINT, (0.5, 0.5, -0.1, 0))


def test_sent_messages_are_counted_by_type(endpoint):
    rx, make = endpoint
    link = make()
    for _ in range(3):
        link.send_heartbeat()
    link.send_gimbal_rates(0, 0)
    time.sleep(0.05)
    assert link.sent_counts == {"HEARTBEAT": 3, "GIMBAL_MANAGER_SET_PITCHYAW": 1}


def test_a_connection_that_cannot_open_yet_is_retried():
    link = Link(MavlinkSettings(connection="/dev/ttyFLYCAMD_ABSENT", reconnect_s=0.1))
    link.start()  # does not raise: the receiver thread keeps retrying
    try:
        time.sleep(0.3)
        assert link.alive and link.conn is None
        assert not link.send_heartbeat()
    finally:
        link.close()


def test_px4_vehicle_yaw_keeps_streaming_a_zero_setpoint_while_idle(endpoint):
    """Idle (no target yet, or a long loss) sends no gimbal command, but PX4's OFFBOARD needs the stream."""
    from flycamd.control.controller import Command, CommandKind, ControlState
    from flycamd.control.process import ControlLoop
    from flycamd.control.settings import ControlSettings

    rx, _ = endpoint
    port = rx.port.getsockname()[1]
    mav = MavlinkSettings(connection=f"udpout:127.0.0.1:{port}", target_system=1, profile="px4")
    loop = ControlLoop(ControlSettings(mode="vehicle_yaw"), mav, None, None, None)
    loop.link.open()
    try:
        loop.link.vehicle_heartbeat = _heartbeat(3 << 16, mavlink.MAV_AUTOPILOT_PX4)
        loop._send(Command(CommandKind.NONE, ControlState.IDLE))
        m = recv(rx, "SET_POSITION_TARGET_LOCAL_NED")
        assert (m.type_mask, m.yaw_rate) == (1479, 0.0)
        assert rx.recv_match(type="GIMBAL_MANAGER_SET_ATTITUDE", blocking=True, timeout=0.3) is None
    finally:
        loop.link.close()
