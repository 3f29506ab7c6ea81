"""Loopback: the real control loop + MAVLink link against the fake autopilot, pymavlink on both ends.

A target fixed in the world at (TARGET_YAW, TARGET_PITCH) is "seen" through a pinhole camera on the
simulated gimbal: each track record's box is where the target appears given the gimbal's current
attitude, so the loop is closed through real UDP messages.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from dataclasses import replace

import pytest

from flycamd.control.controller import ControlState
from flycamd.control.geometry import CameraModel
from flycamd.control.process import ControlLoop
from flycamd.control.settings import CameraModelSettings, ControlSettings, MavlinkSettings
from flycamd.core import Box, TrackRecord, TrackState
from flycamd.mavlink import connect, mavlink
from flycamd.mavlink.tlog import read_tlog, replay
from flycamd.sim.autopilot import FakeAutopilot, SimSettings

W, H = 640, 360
HFOV = 60.0
TARGET_YAW, TARGET_PITCH = math.radians(12.0), math.radians(-6.0)
CAM = CameraModel.from_fov(W, H, HFOV)


class Rig:
    """Fake autopilot (+ GCS link) and the control loop in a thread, fed by a simulated camera."""

    def __init__(
        self,
        profile: str = "ardupilot",
        control: dict | None = None,
        mav: dict | None = None,
        sim: dict | None = None,
    ) -> None:
        self.sim = FakeAutopilot(SimSettings(profile=profile, gcs_listen="udpin:127.0.0.1:0", **(sim or {})))
        self.sim.start()
        self.control = replace(
            ControlSettings(enabled=True, mode="gimbal_rate", camera=CameraModelSettings(hfov_deg=HFOV)),
            **(control or {}),
        )
        self.mav = MavlinkSettings(connection=self.sim.address, profile=profile, **(mav or {}))
        self.records: queue.Queue = queue.Queue(maxsize=64)
        self.selections: queue.Queue = queue.Queue(maxsize=16)
        self.stop_event = threading.Event()
        self.loop = ControlLoop(self.control, self.mav, self.records, self.selections, self.stop_event)
        self.thread = threading.Thread(target=self.loop.run, daemon=True)
        self.feeding = threading.Event()
        self.feeder = threading.Thread(target=self._feed, daemon=True)
        self.target_visible = True

    def start(self) -> Rig:
        self.t_start = time.monotonic()
        self.thread.start()
        assert self.loop.link.wait_link_up(3.0), "no HEARTBEAT from the fake autopilot"
        self.feeding.set()
        self.feeder.start()
        return self

    def _feed(self) -> None:
        i = 0
        while not self.stop_event.is_set():
            if not self.feeding.is_set():
                time.sleep(0.01)
                continue
            i += 1
            pitch, yaw = self.sim.attitude()
            u, v = CAM.pixel(TARGET_YAW - yaw, TARGET_PITCH - pitch)
            box = Box.from_centre(u, v, 30, 60) if self.target_visible else None
            rec = TrackRecord(
                i,
                time.monotonic(),
                box,
                box is not None,
                None,
                TrackState.TRACKING if box else TrackState.LOST,
                0.005,
                W,
                H,
            )
            with contextlib.suppress(queue.Full):
                self.records.put_nowait(rec)
            time.sleep(1 / 30)

    def pitchyaw_from_us(self, since: float = -math.inf) -> list:
        return [
            (t, m)
            for t, m in self.sim.messages("GIMBAL_MANAGER_SET_PITCHYAW", since)
            if m.get_srcComponent() == 191
        ]

    def stop(self) -> float:
        t = time.monotonic()
        self.stop_event.set()
        self.thread.join(timeout=3.0)
        return t

    def close(self) -> None:
        if not self.stop_event.is_set():
            self.stop()
        self.sim.stop()


@pytest.fixture()
def make_rig():
    rigs: list[Rig] = []

    def make(**kw) -> Rig:
        rig = Rig(**kw)
        rigs.append(rig)
        return rig.start()

    yield make
    for rig in rigs:
        rig.close()


def gcs_client(rig: Rig, key: bytes | None = None):
    gcs = connect(rig.sim.gcs_address, source_system=255, source_component=190)
    if key is not None:
        gcs.setup_signing(key, sign_outgoing=True)
    gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return gcs


def send_command(gcs, command: int, *params: float, timeout: float = 1.5):
    p = list(params) + [0.0] * (7 - len(params))
    while gcs.recv_match(blocking=False) is not None:  # the GCS port of the autopilot copies to every client
        pass
    gcs.mav.command_long_send(1, 191, command, 0, *p)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
        if m is not None and m.command == command and m.target_component == 190:
            return m
    return None


def test_heartbeat_rate_command_rate_and_signs_toward_target(make_rig):
    rig = make_rig(control={"command_rate_hz": 20.0})
    time.sleep(3.0)
    t_end = time.monotonic()
    hbs = [t for t, m in rig.sim.messages("HEARTBEAT") if m.get_srcComponent() == 191]
    assert all(
        m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        for t, m in rig.sim.messages("HEARTBEAT")
        if m.get_srcComponent() == 191
    )
    intervals = [b - a for a, b in zip(hbs, hbs[1:], strict=False)]
    assert len(hbs) >= 3 and 0.8 < sum(intervals) / len(intervals) < 1.2, intervals
    cmds = rig.pitchyaw_from_us(since=t_end - 2.0)
    assert 30 <= len(cmds) <= 50, len(cmds)  # 20 Hz over 2 s, with tolerance
    very_first = rig.pitchyaw_from_us()[0][1]
    assert (very_first.yaw_rate, very_first.pitch_rate) == (0.0, 0.0)  # a started controller: zeros first
    first = next(m for _, m in rig.pitchyaw_from_us() if m.yaw_rate != 0.0)
    assert first.yaw_rate > 0 and first.pitch_rate < 0  # target right and below -> turn right and down
    assert all(math.isnan(m.pitch) and math.isnan(m.yaw) for _, m in cmds)
    pitch, yaw = rig.sim.attitude()
    assert math.degrees(yaw) == pytest.approx(12.0, abs=1.5)
    assert math.degrees(pitch) == pytest.approx(-6.0, abs=1.5)
    assert rig.sim.primary_control == (1, 191)  # took control (accepted by ArduPilot too)


def test_gimbal_angle_mode_reaches_target(make_rig):
    rig = make_rig(control={"mode": "gimbal_angle"})
    time.sleep(2.0)
    cmds = [m for _, m in rig.pitchyaw_from_us()]
    assert any(math.isfinite(m.yaw) and math.isnan(m.yaw_rate) for m in cmds)
    pitch, yaw = rig.sim.attitude()
    assert math.degrees(yaw) == pytest.approx(12.0, abs=1.0)
    assert math.degrees(pitch) == pytest.approx(-6.0, abs=1.0)


def test_px4_denies_before_configure_then_control_is_taken_and_released(make_rig):
    sim = FakeAutopilot(SimSettings(profile="px4")).start()
    try:
        other = connect(sim.address, source_system=1, source_component=191)
        other.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, 0, 10, 0, 0, 0, 0, 0)
        ack = other.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
        assert ack.result == mavlink.MAV_RESULT_DENIED
        for _ in range(5):
            other.mav.gimbal_manager_set_attitude_send(1, 1, 0, 0, [math.nan] * 4, math.nan, 0.0, 0.5)
            other.mav.gimbal_manager_set_pitchyaw_send(1, 1, 0, 0, math.nan, math.nan, 0.0, 0.5)  # ignored
            time.sleep(0.02)
        time.sleep(0.1)
        assert sim.attitude() == (0.0, 0.0) and sim.ignored_pitchyaw >= 5
        other.close()
    finally:
        sim.stop()
    rig = make_rig(profile="px4")
    time.sleep(1.5)
    assert rig.loop.link.last_ack(mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.sim.primary_control == (1, 191)
    assert abs(rig.sim.attitude()[1]) > math.radians(3.0)  # it moves once in control
    rig.stop()
    time.sleep(0.2)
    assert rig.sim.primary_control == (0, 0)  # released on exit


def test_zero_rates_within_100ms_of_stop(make_rig):
    rig = make_rig()
    time.sleep(0.6)
    last = rig.pitchyaw_from_us()[-1][1]
    assert abs(last.yaw_rate) > 0.01  # still turning toward the target
    t_stop = rig.stop()
    # The fake autopilot stamps each message on arrival; give its receive thread time to take the last ones.
    deadline = time.monotonic() + 1.0
    while True:
        after = rig.pitchyaw_from_us(since=t_stop)
        zeros = [t for t, m in after if m.pitch_rate == 0.0 and m.yaw_rate == 0.0]
        if zeros or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert zeros, "no zero-rate command after stop"
    assert zeros[0] - t_stop < 0.1, zeros[0] - t_stop
    assert after[-1][1].yaw_rate == 0.0  # the last word is zero


def test_stale_track_stream_zeroes_rates(make_rig):
    rig = make_rig(control={"stale_after_s": 0.3})
    time.sleep(0.5)
    rig.feeding.clear()  # the tracker "hangs"
    t_hang = time.monotonic()
    time.sleep(0.8)
    after = [m for t, m in rig.pitchyaw_from_us(since=t_hang + 0.45)]
    assert after and all(m.yaw_rate == 0.0 and m.pitch_rate == 0.0 for m in after)
    assert rig.loop.controller.state in (ControlState.LOST, ControlState.IDLE)
    y1 = rig.sim.attitude()[1]
    time.sleep(0.2)
    assert rig.sim.attitude()[1] == pytest.approx(y1, abs=1e-6)  # the gimbal stopped


def test_ground_station_track_commands_acked_and_bad_ones_rejected(make_rig):
    rig = make_rig()
    gcs = gcs_client(rig)
    try:
        ack = send_command(gcs, mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.2, 0.4, 0.6)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        kind, box = rig.selections.get(timeout=1.0)
        assert kind == "select" and box == pytest.approx((0.1, 0.2, 0.3, 0.4), abs=1e-6)
        ack = send_command(gcs, mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.5, 0.2, 0.4, 0.6)  # x2 < x1
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        ack = send_command(gcs, mavlink.MAV_CMD_CAMERA_TRACK_POINT, 1.5, 0.5, 0.1)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        ack = send_command(gcs, mavlink.MAV_CMD_CAMERA_TRACK_POINT, 0.5, 0.5, 0.05)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert rig.selections.get(timeout=1.0)[0] == "select"
        gcs.mav.command_int_send(
            1, 191, 0, mavlink.MAV_CMD_CAMERA_TRACK_POINT, 0, 0, 0.3, 0.3, 0.0, 0, 0, 0, 0
        )
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.5)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED  # COMMAND_INT works too
        assert rig.selections.get(timeout=1.0)[0] == "select"
        ack = send_command(gcs, mavlink.MAV_CMD_CAMERA_STOP_TRACKING)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert rig.selections.get(timeout=1.0) == ("stop",)
        ack = send_command(gcs, mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        time.sleep(0.3)
        assert rig.loop.controller.state is ControlState.IDLE  # stopped by the ground station
        status = gcs.recv_match(type="CAMERA_TRACKING_IMAGE_STATUS", blocking=True, timeout=2.0)
        assert status is not None
    finally:
        gcs.close()


def test_signing_enforced(make_rig, tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    import hashlib

    key = hashlib.sha256(b"correct horse battery staple").digest()
    rig = make_rig(mav={"signing_key_file": str(key_file)})
    signed = gcs_client(rig, key)
    unsigned = gcs_client(rig)
    wrong = gcs_client(rig, hashlib.sha256(b"wrong").digest())
    try:
        ack = send_command(signed, mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.2, 0.4, 0.6)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert ack.get_signed()  # our replies are signed too
        assert (
            send_command(unsigned, mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.2, 0.4, 0.6, timeout=0.7)
            is None
        )
        assert (
            send_command(wrong, mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.2, 0.4, 0.6, timeout=0.7)
            is None
        )
        assert rig.loop.link.rejected_commands == 2
        assert rig.selections.qsize() == 1  # only the signed one got through
        assert rig.loop.link.link_up  # unsigned telemetry from the autopilot is still accepted
    finally:
        for c in (signed, unsigned, wrong):
            c.close()


def test_pilot_takeover_backs_off_until_reenabled(make_rig):
    rig = make_rig(mav={"manager_status_rate_hz": 10.0})
    time.sleep(0.5)
    rig.sim.set_pilot_control(255, 190)
    t_take = time.monotonic()
    time.sleep(0.8)
    assert rig.loop.controller.state is ControlState.BACKOFF
    assert not rig.pitchyaw_from_us(since=t_take + 0.4)  # silent while the pilot has control
    gcs = gcs_client(rig)
    try:
        ack = send_command(gcs, mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.4, 0.4, 0.6, 0.6)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()
    t_re = time.monotonic()
    time.sleep(0.6)
    assert rig.sim.primary_control == (1, 191)  # re-took control
    assert rig.pitchyaw_from_us(since=t_re)
    assert rig.loop.controller.state is ControlState.TRACKING


def test_vehicle_yaw_mode_turns_the_vehicle_in_guided(make_rig):
    rig = make_rig(control={"mode": "vehicle_yaw"}, sim={"guided": True})
    time.sleep(1.5)
    sp = [m for _, m in rig.sim.messages("SET_POSITION_TARGET_LOCAL_NED") if m.get_srcComponent() == 191]
    assert sp and all(m.type_mask == 1479 and m.coordinate_frame == mavlink.MAV_FRAME_BODY_NED for m in sp)
    assert sp[0].yaw_rate == 0.0  # a started controller: zeros first
    assert max(m.yaw_rate for m in sp) > 0
    assert math.degrees(rig.sim.vehicle_yaw) > 6.0  # the vehicle turned toward the target...
    assert rig.sim.attitude()[1] == 0.0  # ...while the gimbal's yaw stayed put


def test_tlog_written_and_replayable(make_rig, tmp_path):
    path = tmp_path / "flight.tlog"
    rig = make_rig(mav={"tlog": str(path)})
    time.sleep(1.2)
    rig.stop()
    msgs = list(read_tlog(path))
    ours = [m for m in msgs if m.get_srcComponent() == 191]
    theirs = [m for m in msgs if m.get_srcComponent() == 1]
    assert {"HEARTBEAT", "GIMBAL_MANAGER_SET_PITCHYAW", "COMMAND_LONG"} <= {m.get_type() for m in ours}
    assert {"HEARTBEAT", "GIMBAL_DEVICE_ATTITUDE_STATUS", "COMMAND_ACK"} <= {m.get_type() for m in theirs}
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps) and time.time() - 30 < stamps[0] <= stamps[-1] <= time.time()
    # Replay our own messages to a fresh listener: the same packets arrive.
    rx = connect("udpin:127.0.0.1:0")
    port = rx.port.getsockname()[1]
    try:
        n = replay(path, f"udpout:127.0.0.1:{port}", speed=20.0, from_sys=None)
        assert n == len(msgs)
        got = []
        while True:
            m = rx.recv_match(blocking=True, timeout=0.3)
            if m is None:
                break
            got.append(m)
        n_pitchyaw = sum(1 for m in ours if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW")
        assert sum(1 for m in got if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW") == n_pitchyaw
    finally:
        rx.close()


def test_link_goes_down_and_comes_back(make_rig):
    rig = make_rig(mav={"link_timeout_s": 0.5})
    port = rig.sim.port
    assert rig.loop.link.link_up
    rig.sim.stop()  # the autopilot "reboots"
    time.sleep(1.0)
    assert not rig.loop.link.link_up
    sim2 = FakeAutopilot(SimSettings(listen=f"udpin:127.0.0.1:{port}")).start()
    try:
        t_back = time.monotonic()
        deadline = t_back + 3.0
        while time.monotonic() < deadline and not rig.loop.link.link_up:
            time.sleep(0.05)
        assert rig.loop.link.link_up
        time.sleep(0.5)
        assert [m for t, m in sim2.messages("GIMBAL_MANAGER_SET_PITCHYAW") if m.get_srcComponent() == 191]
        assert sim2.messages("COMMAND_LONG")  # control re-requested after the link came back
    finally:
        sim2.stop()


def test_crash_in_the_loop_still_sends_zero_rates():
    sim = FakeAutopilot(SimSettings()).start()
    records: queue.Queue = queue.Queue()
    loop = ControlLoop(
        ControlSettings(enabled=True, mode="gimbal_rate", camera=CameraModelSettings(hfov_deg=HFOV)),
        MavlinkSettings(connection=sim.address),
        records,
        queue.Queue(),
        threading.Event(),
    )
    errors: list[BaseException] = []

    def run() -> None:
        try:
            loop.run()
        except BaseException as exc:  # noqa: BLE001 - the test inspects it
            errors.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    try:
        thread.start()
        assert loop.link.wait_link_up(3.0)
        for i in range(15):
            records.put(
                TrackRecord(
                    i + 1,
                    time.monotonic(),
                    Box.from_centre(600, 180, 30, 60),
                    True,
                    None,
                    TrackState.TRACKING,
                    0.0,
                    W,
                    H,
                )
            )
            time.sleep(1 / 30)
        assert loop.last_command is not None and loop.last_command.yaw_rate_rad_s > 0
        t_bad = time.monotonic()
        # A record of a 0x0 frame makes the pinhole model divide by zero inside the loop.
        records.put(
            TrackRecord(99, time.monotonic(), Box(1, 1, 2, 2), True, None, TrackState.TRACKING, 0.0, 0, 0)
        )
        thread.join(3.0)
        assert errors and isinstance(errors[0], ZeroDivisionError)
        # The fake autopilot stamps each message on arrival: give its receive thread time for the last ones.
        deadline = time.monotonic() + 1.0
        while True:
            after = [
                (t, m)
                for t, m in sim.messages("GIMBAL_MANAGER_SET_PITCHYAW", t_bad)
                if m.get_srcComponent() == 191
            ]
            if (after and after[-1][1].yaw_rate == 0.0) or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        assert after and after[-1][1].yaw_rate == 0.0 and after[-1][1].pitch_rate == 0.0
    finally:
        sim.stop()


def test_statustext_and_metrics(make_rig):
    from prometheus_client import generate_latest

    from flycamd.daemon import telemetry

    rig = make_rig()
    time.sleep(1.2)
    texts = [m.text for _, m in rig.sim.messages("STATUSTEXT") if m.get_srcComponent() == 191]
    assert "flycamd: tracking (target in view)" in texts
    exported = generate_latest(telemetry.REGISTRY).decode()
    reg = telemetry.REGISTRY
    assert reg.get_sample_value("flycamd_mavlink_messages_sent_total", {"type": "HEARTBEAT"}) >= 1
    assert reg.get_sample_value("flycamd_mavlink_link_up") == 1.0
    assert reg.get_sample_value("flycamd_control_state", {"state": "tracking"}) == 1.0
    assert reg.get_sample_value("flycamd_control_angular_error_radians_count") > 0
    assert "flycamd_mavlink_command_acks_total" in exported
    assert "flycamd_control_commanded_rate_radians_per_second" in exported
