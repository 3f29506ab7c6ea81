"""Fail-safe pieces in isolation: the relay's dead-man zeros (real sockets, pymavlink on both ends),
continuous yaw and mount limits, poses only in gimbal_angle, bounded transitions, the attitude-history
race, the newest-record board, the watchdog fed on liveness."""

from __future__ import annotations

import math
import queue
import socket
import threading
import time

import pytest
from test_control_state import cfg, rec

from flycamd.control.controller import CommandKind, Controller, ControlState, MountLimits, continuous_yaw
from flycamd.control.geometry import Attitude, AttitudeHistory
from flycamd.control.settings import ControlSettings, MavlinkSettings, SearchSettings
from flycamd.core import Box, TrackRecord, TrackState
from flycamd.daemon.records import RecordBoard, decode, encode
from flycamd.daemon.ring import FrameRing
from flycamd.daemon.sdnotify import Notifier
from flycamd.daemon.watchdog import WatchdogFeeder
from flycamd.mavlink import connect, mavlink
from flycamd.mavlink.relay import Relay, motion_of

D = math.radians


# --- continuous yaw and limits ------------------------------------------------------------------------
def test_continuous_yaw_takes_the_equivalent_nearest_the_reference_within_the_limits():
    full = MountLimits()
    assert continuous_yaw(D(-179), D(179), full) == pytest.approx(D(180))  # 181 clamped, not -179
    assert continuous_yaw(D(170), D(-175), full) == pytest.approx(D(-180))  # -190 clamped
    assert continuous_yaw(D(10), D(-20), full) == pytest.approx(D(10))
    wide = MountLimits(yaw_min=D(-270), yaw_max=D(270))
    assert continuous_yaw(D(-170), D(175), wide) == pytest.approx(D(190))  # the gimbal can go on
    narrow = MountLimits(D(-90), D(20), D(-45), D(45))
    assert continuous_yaw(D(60), 0.0, narrow) == pytest.approx(D(45))
    assert MountLimits(D(-90), D(30)).intersect(MountLimits(D(-45), D(20))) == MountLimits(D(-45), D(20))


def test_angle_mode_across_the_seam_never_jumps_and_pitch_stays_in_the_mount_limits():
    c = Controller(cfg(mode="gimbal_angle", pitch_max_deg=30.0))
    c.set_mount_limits(MountLimits(D(-90), D(20), D(-180), D(180)))  # as ArduPilot reports its servo mount
    t, yaws, pitches = 0.0, [], []
    for i in range(60):
        # The gimbal is where we commanded it; the attitude report flips sign at the seam (as SITL's).
        yaw_now = yaws[-1] if yaws else D(170)
        reported = -yaw_now if abs(abs(yaw_now) - math.pi) < 1e-6 else yaw_now
        c.gimbal.add(Attitude(t, pitches[-1] if pitches else 0.0, reported))
        cmd = c.step(rec(i + 1, t, 400.0, 140.0), t + 0.01)  # target right and above: runs away
        assert cmd.kind is CommandKind.ANGLES
        yaws.append(cmd.yaw_rad)
        pitches.append(cmd.pitch_rad)
        t += 0.05
    steps = [abs(b - a) for a, b in zip(yaws, yaws[1:], strict=False)]
    assert max(steps) < D(20) and max(yaws) == pytest.approx(math.pi) and min(yaws) > D(160)
    assert max(pitches) == pytest.approx(D(20))  # the mount's limit, not the configured 30


def test_gimbal_angle_mode_never_commands_a_rate_in_any_state():
    c = Controller(
        cfg(mode="gimbal_angle", search=SearchSettings(enabled=True, duration_s=2.0), lost_hold_s=0.5)
    )
    kinds, t = set(), 0.0
    for i in range(200):
        c.gimbal.add(Attitude(t, 0.0, 0.0))
        record = rec(i + 1, t, 500.0) if i < 20 or 120 < i < 130 else rec(i + 1, t, None)
        cmd = c.step(record if i < 150 else None, t)  # boxless records (loss), then no records (stale)
        kinds.add(cmd.kind)
        assert cmd.kind is not CommandKind.RATES or cmd.is_zero, (c.state, cmd)
        t += 0.05
    assert {CommandKind.ANGLES, CommandKind.RATES} <= kinds
    states = {new for _, _, new, _ in c.transitions}
    assert {ControlState.COASTING, ControlState.LOST, ControlState.SEARCH} <= states


def test_rate_mode_stops_pitch_at_the_mount_limit():
    c = Controller(cfg())
    c.set_mount_limits(MountLimits(D(-90), D(20)))
    c.gimbal.add(Attitude(0.0, D(20), 0.0))
    cmd = c.step(rec(1, 0.0, 320.0, 0.0), 0.0)  # target straight above: pitch up wanted
    assert cmd.pitch_rate_rad_s == 0.0


def test_transitions_are_bounded_and_counted():
    c = Controller(cfg())
    t = 0.0
    for i in range(2000):
        c.observe(rec(i, t, 500.0 if i % 2 else None), t)
        t += 0.01
    assert len(c.transitions) <= 256 and c.n_transitions == 1999
    assert len(c.recent_transitions(c.n_transitions - 3)) == 3


# --- attitude history race ------------------------------------------------------------------------------
def test_attitude_history_reads_while_another_thread_appends():
    hist = AttitudeHistory(maxlen=512)
    stop = threading.Event()

    def writer() -> None:
        t = 0.0
        while not stop.is_set():
            t += 1e-4
            hist.add(Attitude(t, 0.0, 0.0))

    thread = threading.Thread(target=writer)
    thread.start()
    try:
        end = time.monotonic() + 0.5
        n = 0
        while time.monotonic() < end:
            latest = hist.latest()
            if latest is not None:
                hist.at(latest.t - 0.01, 0.5)  # raised "deque mutated during iteration" before the lock
                n += 1
        assert n > 100
    finally:
        stop.set()
        thread.join()


# --- newest record board -----------------------------------------------------------------------------------
def test_record_board_round_trip_and_take_once():
    r1 = TrackRecord(7, 12.5, Box(1, 2, 3, 4), True, 0.8, TrackState.TRACKING, 0.01, 640, 360)
    r2 = TrackRecord(8, 12.6, None, False, None, TrackState.LOST, 0.02, 640, 360)
    assert decode(encode(r1)) == r1 and decode(encode(r2)) == r2
    ring = FrameRing.create(4, 8, 8)
    try:
        board = RecordBoard(ring)
        assert board.newest() is None
        board.post(r1)
        reader = RecordBoard(ring)
        assert reader.get_nowait() == r1
        with pytest.raises(queue.Empty):  # taken once
            reader.get_nowait()
        board.post(r2)
        assert reader.get_nowait() == r2
    finally:
        ring.close()


# --- watchdog -----------------------------------------------------------------------------------------------
def test_watchdog_is_fed_on_liveness_even_without_frames(tmp_path):
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(1.0)
    feeder = WatchdogFeeder(Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "300000"}))
    for now in (0.0, 0.05, 0.11, 0.15, 0.22):  # a camera outage: no frame processed at all
        feeder.tick(now, 0, "kcf")
    assert [sock.recv(64) for _ in range(3)] == [b"WATCHDOG=1"] * 3
    feeder.tick(0.23, 1, "kcf")
    assert sock.recv(64).startswith(b"READY=1")
    sock.close()


# --- the relay's dead-man rule -----------------------------------------------------------------------------
class _Vehicle:
    """A pymavlink endpoint standing in for the autopilot: records what the relay writes."""

    def __init__(self) -> None:
        self.conn = connect("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.port = self.conn.port.getsockname()[1]
        self.got: list[tuple[float, object]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is not None:
                self.got.append((time.monotonic(), msg))

    def commands(self, kind: str) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.got if m.get_type() == kind]

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.conn.close()


@pytest.fixture
def relay_rig():
    vehicle = _Vehicle()
    relay = Relay(
        MavlinkSettings(connection=f"udpout:127.0.0.1:{vehicle.port}"), ControlSettings(deadman_s=0.15)
    ).start()
    child = connect(relay.endpoint, source_system=1, source_component=191)
    deadline = time.monotonic() + 5.0  # the relay's thread opens the vehicle link; a loaded machine is slow
    while not relay.link_open and time.monotonic() < deadline:
        time.sleep(0.01)
    assert relay.link_open, "the relay never opened the vehicle link"
    yield vehicle, relay, child
    child.close()
    relay.close()
    vehicle.close()


def _stream(child, n: int, rate: float, *, angles: bool = False) -> float:
    for _ in range(n):
        if angles:
            child.mav.gimbal_manager_set_pitchyaw_send(1, 1, 0, 1, 0.1, 0.2, math.nan, math.nan)
        else:
            child.mav.gimbal_manager_set_pitchyaw_send(1, 1, 0, 1, math.nan, math.nan, 0.0, rate)
        time.sleep(0.05)
    return time.monotonic()


def test_relay_sends_zero_rates_when_the_rate_stream_stops(relay_rig):
    vehicle, relay, child = relay_rig
    t_last = _stream(child, 10, 0.3)
    time.sleep(0.6)
    cmds = vehicle.commands("GIMBAL_MANAGER_SET_PITCHYAW")
    moving = [t for t, m in cmds if m.yaw_rate == pytest.approx(0.3)]
    zeros = [(t, m) for t, m in cmds if m.yaw_rate == 0.0 and m.pitch_rate == 0.0]
    assert len(moving) == 10, "every command is forwarded"
    assert zeros and zeros[0][0] > moving[-1], "zeros came after the last motion"
    z = zeros[0][1]
    assert (z.target_system, z.target_component, z.gimbal_device_id) == (1, 1, 1)
    assert (z.get_srcSystem(), z.get_srcComponent()) == (1, 191) and math.isnan(z.yaw)
    print(f"\nrelay zero {zeros[0][0] - t_last:.3f} s after the last command (dead-man 0.15 s)")
    assert relay.zeros_sent == 3


def test_relay_leaves_a_pose_alone_and_stops_at_once_when_told_the_child_is_gone(relay_rig):
    vehicle, relay, child = relay_rig
    _stream(child, 5, 0.0, angles=True)
    time.sleep(0.4)
    assert relay.zeros_sent == 0  # a pose needs no stop
    _stream(child, 3, -0.2)
    relay.child_gone()
    time.sleep(0.1)
    assert relay.zeros_sent >= 3  # (more if a loaded machine delayed a send beyond the dead-man time)
    cmds = [m for _, m in vehicle.commands("GIMBAL_MANAGER_SET_PITCHYAW")]
    assert cmds[-1].yaw_rate == 0.0 and cmds[-1].pitch_rate == 0.0  # the last word is zero
    assert len([m for m in cmds if m.yaw_rate == 0.0]) == relay.zeros_sent


def test_relay_drops_what_a_dead_control_process_sent_and_forwards_its_successor(relay_rig):
    vehicle, relay, child = relay_rig
    _stream(child, 3, 0.3)
    relay.child_gone()
    # Packets the dead process sent before it died but the relay reads after the stop: same address.
    _stream(child, 2, 0.3)
    time.sleep(0.3)
    cmds = [m for _, m in vehicle.commands("GIMBAL_MANAGER_SET_PITCHYAW")]
    first_zero = next(i for i, m in enumerate(cmds) if m.yaw_rate == 0.0)
    assert [m.yaw_rate for m in cmds[:first_zero]] == pytest.approx([0.3] * 3)
    assert all(m.yaw_rate == 0.0 for m in cmds[first_zero:]), "a dead process's motion followed the stop"
    assert relay.dropped_from_dead == 2 and relay.zeros_sent == 3
    successor = connect(relay.endpoint, source_system=1, source_component=191)  # a new socket
    try:
        _stream(successor, 2, -0.2)
        time.sleep(0.05)
    finally:
        successor.close()
    after = [m.yaw_rate for _, m in vehicle.commands("GIMBAL_MANAGER_SET_PITCHYAW")][len(cmds) :]
    assert after[:2] == pytest.approx([-0.2, -0.2])  # the restarted control process is forwarded at once


def test_motion_of_px4_and_vehicle_yaw_messages():
    nan = math.nan
    att = mavlink.MAVLink_gimbal_manager_set_attitude_message(1, 1, 0, 0, [nan] * 4, nan, 0.1, 0.0)
    stream, zero, moving = motion_of(att)
    assert (stream, moving) == ("gimbal", True) and zero.angular_velocity_y == 0.0 and math.isnan(zero.q[0])
    pose = mavlink.MAVLink_gimbal_manager_set_attitude_message(1, 1, 0, 0, [1, 0, 0, 0], nan, nan, nan)
    assert motion_of(pose)[2] is False
    sp = mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 8, 1479, *([0.0] * 10), 0.4)
    stream, zero, moving = motion_of(sp)
    assert (stream, moving, zero.yaw_rate, zero.type_mask) == ("vehicle_yaw", True, 0.0, 1479)
    assert motion_of(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)) is None


# --- link re-establishment -------------------------------------------------------------------------------
def test_link_coming_back_gets_zero_rates_when_not_tracking():
    from flycamd.control.process import ControlLoop
    from flycamd.sim.autopilot import FakeAutopilot, SimSettings

    sim = FakeAutopilot(SimSettings()).start()
    port = sim.port
    stop = threading.Event()
    loop = ControlLoop(
        ControlSettings(enabled=True, mode="gimbal_rate"),
        MavlinkSettings(connection=sim.address, link_timeout_s=1.0),
        queue.Queue(),  # no track records: the controller is idle
        queue.Queue(),
        stop,
    )
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    try:
        assert loop.link.wait_link_up(5.0)
        sim.stop()
        end = time.monotonic() + 5.0
        while loop.link.link_up and time.monotonic() < end:
            time.sleep(0.05)
        assert not loop.link.link_up
        sim = FakeAutopilot(SimSettings(listen=f"udpin:127.0.0.1:{port}")).start()
        end = time.monotonic() + 5.0
        while not loop.link.link_up and time.monotonic() < end:
            time.sleep(0.05)
        assert loop.link.link_up
        time.sleep(0.3)
        ours = [m for _, m in sim.messages("GIMBAL_MANAGER_SET_PITCHYAW") if m.get_srcComponent() == 191]
        assert ours and all(m.yaw_rate == 0.0 and m.pitch_rate == 0.0 for m in ours)
    finally:
        stop.set()
        thread.join(5.0)
        sim.stop()
