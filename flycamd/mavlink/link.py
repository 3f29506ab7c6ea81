"""The MAVLink link of the controller: connection, receiver thread, gimbal v2 / yaw / GCS messages.

One `Link` owns one pymavlink connection. A receiver thread timestamps and handles everything that
arrives (vehicle HEARTBEAT, gimbal attitude and manager status, ground-station commands, acks); the
control loop calls the `send_*` methods from its own thread (sends are serialised by a lock).
Every packet in and out can be recorded to a .tlog; outgoing packets are tapped where pymavlink writes
them, so the log and the sent-message counters see exactly the bytes on the wire.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from flycamd.control import metrics
from flycamd.control.controller import MountLimits
from flycamd.control.geometry import (
    Attitude,
    AttitudeHistory,
    euler_to_quaternion,
    quaternion_to_euler,
    wrap_pi,
)
from flycamd.control.settings import MavlinkSettings
from flycamd.errors import ConfigError
from flycamd.mavlink import connect, mavlink
from flycamd.mavlink.gcs import TRACK_COMMANDS, Selection, parse_track_command
from flycamd.mavlink.profiles import get_profile
from flycamd.mavlink.signing import load_key
from flycamd.mavlink.tlog import TlogWriter

logger = logging.getLogger(__name__)

NAN = float("nan")
BODY_NED_YAW_RATE_MASK = 1479  # use vx, vy, vz (all 0) and yaw_rate; ignore position, accel, yaw
RESULT_NAMES = {v.name: k for k, v in mavlink.enums["MAV_RESULT"].items()}
_COMMAND_MSGS = (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT)
INFO_RETRY_S = 0.25  # GIMBAL_MANAGER_INFORMATION is asked for again until it arrives (angles wait)


def result_name(result: int) -> str:
    """'MAV_RESULT_ACCEPTED' etc."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry else str(result)


def command_name(command: int) -> str:
    """'MAV_CMD_...' or the number."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry else str(command)


def packet_type(packet: bytes) -> str:
    """The message name of a raw MAVLink 1 or 2 packet."""
    if len(packet) >= 10 and packet[0] == 0xFD:
        msgid = packet[7] | (packet[8] << 8) | (packet[9] << 16)
    elif len(packet) >= 6 and packet[0] == 0xFE:
        msgid = packet[5]
    else:
        return "UNKNOWN"
    cls = mavlink.mavlink_map.get(msgid)
    return cls.msgname if cls else str(msgid)


class _Tap:
    """Sits where pymavlink writes packets: forwards to the connection, records and counts them."""

    def __init__(self, conn: Any, link: Link) -> None:
        self._conn = conn
        self._link = link

    def write(self, buf: bytes) -> None:
        self._conn.write(buf)
        self._link._record_out(bytes(buf))


class Link:
    """A MAVLink 2 link to the vehicle (gimbal manager) and the ground station."""

    def __init__(
        self,
        settings: MavlinkSettings,
        *,
        point_box_size: float = 0.1,
        on_selection: Callable[[Selection], int] | None = None,
    ) -> None:
        self.settings = settings
        self.profile = get_profile(settings.profile)
        self.point_box_size = point_box_size
        self.on_selection = on_selection
        self.gimbal = AttitudeHistory()
        self.vehicle = AttitudeHistory()
        self.frame_size: tuple[int, int] | None = None  # of the camera, for TRACK_POINT boxes
        self.conn: Any = None
        self.vehicle_sysid: int | None = settings.target_system or None
        self.last_heartbeat: float | None = None
        self.vehicle_heartbeat: Any = None
        self.primary_control: tuple[int, int] | None = None
        self.acks: deque[tuple[float, int, int]] = deque(maxlen=200)  # (t, command, result) received
        self.sent_counts: dict[str, int] = {}
        self.rejected_commands = 0
        self.want_control = False
        self._primary_t = -math.inf  # when the last GIMBAL_MANAGER_STATUS arrived
        self._take_t: float | None = None  # when we last asked for control
        self._take_ack_t = -math.inf  # when the last configure ack arrived
        self._key = load_key(settings.signing_key_file) if settings.signing_key_file else None
        self._tlog = TlogWriter(settings.tlog) if settings.tlog else None
        self._send_lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._link_up = False
        self._link_up_event = threading.Event()
        self.on_link_up: Callable[[], None] | None = None  # called (receiver thread) on every link up
        self.mount_limits: MountLimits | None = None  # from GIMBAL_MANAGER_INFORMATION
        self._info_asked = -math.inf

    # --- ids ------------------------------------------------------------------------------------------
    @property
    def sysid(self) -> int:
        """Our system id: configured, else the vehicle's, else 1."""
        return self.settings.source_system or self.vehicle_sysid or 1

    @property
    def compid(self) -> int:
        """Our component id."""
        return self.settings.source_component

    @property
    def target_system(self) -> int:
        """The vehicle's system id (configured, else from its HEARTBEAT, else 1)."""
        return self.settings.target_system or self.vehicle_sysid or 1

    @property
    def gimbal_device_id(self) -> int:
        """gimbal_device_id for gimbal manager messages (config, else the profile's default)."""
        return self.settings.gimbal_device_id or self.profile.gimbal_device_id

    # --- lifecycle ------------------------------------------------------------------------------------
    def open(self) -> None:
        """Open the connection (ConfigError for a connection string pymavlink cannot open)."""
        s = self.settings
        try:
            conn = connect(
                s.connection,
                baud=s.baud,
                source_system=self.sysid,
                source_component=self.compid,
                autoreconnect=True,
            )
        except Exception as exc:  # pymavlink raises bare Exceptions / OSErrors / SerialExceptions
            raise ConfigError(f"mavlink.connection {s.connection!r}: cannot open: {exc}") from exc
        if self._key is not None:
            conn.setup_signing(self._key, sign_outgoing=True, allow_unsigned_callback=self._allow_unsigned)
        conn.mav.file = _Tap(conn, self)
        self.conn = conn
        logger.info(
            "MAVLink connection %s open (sys %d comp %d, profile %s, signing %s)",
            s.connection,
            self.sysid,
            self.compid,
            self.profile.name,
            "on" if self._key else "off",
        )

    def start(self) -> None:
        """Open (if needed) and start the receiver thread, which keeps retrying a connection that cannot
        be opened yet (e.g. a serial adapter not plugged in)."""
        if self.conn is None:
            try:
                self.open()
            except ConfigError as exc:
                logger.warning("%s; retrying every %.1f s", exc, self.settings.reconnect_s)
        self._thread = threading.Thread(target=self._run, name="mavlink-rx", daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        """True while the receiver thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        """Stop the receiver thread, close the connection and the tlog."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._send_lock:
            if self.conn is not None:
                with contextlib.suppress(OSError):
                    self.conn.close()
                self.conn = None
        if self._tlog is not None:
            self._tlog.close()

    def wait_link_up(self, timeout: float) -> bool:
        """Block until the vehicle's first HEARTBEAT (True) or the timeout (False)."""
        return self._link_up_event.wait(timeout)

    # --- receiving ------------------------------------------------------------------------------------
    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        """pymavlink's callback for unsigned / badly signed packets: commands never pass."""
        if msg_id in _COMMAND_MSGS:
            self.rejected_commands += 1
            metrics.SIGNING_REJECTED.inc()
            logger.warning(
                "rejected an unsigned or wrongly signed command (%d so far)", self.rejected_commands
            )
            return False
        return self.settings.signing_allow_unsigned_telemetry

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                if self.conn is None:
                    self.open()
                    metrics.RECONNECTS.inc()
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except ConfigError as exc:
                logger.warning("%s; retrying in %.1f s", exc, self.settings.reconnect_s)
                self._stop.wait(self.settings.reconnect_s)
                continue
            except (OSError, ValueError, AttributeError) as exc:
                if self._stop.is_set():
                    return
                logger.warning(
                    "MAVLink connection failed (%s); reopening in %.1f s", exc, self.settings.reconnect_s
                )
                with self._send_lock:
                    with contextlib.suppress(OSError, AttributeError):
                        self.conn.close()
                    self.conn = None
                self._stop.wait(self.settings.reconnect_s)
                continue
            now = time.monotonic()
            if msg is not None and msg.get_type() != "BAD_DATA":
                try:
                    self._handle(msg, now)
                except Exception:  # one bad message must not kill the link
                    logger.warning("error handling %s", msg.get_type(), exc_info=logger.isEnabledFor(10))
            self.update_link_state(now)
            if self.mount_limits is None and now - self._info_asked > INFO_RETRY_S:  # before link up too
                self._info_asked = now
                self.request_gimbal_information()

    def update_link_state(self, now: float) -> bool:
        """Recompute link up/down from the heartbeat age (also exports the gauges); True if up."""
        age = math.inf if self.last_heartbeat is None else now - self.last_heartbeat
        up = age <= self.settings.link_timeout_s
        if self.last_heartbeat is not None:
            metrics.HEARTBEAT_AGE.set(age)
        if up != self._link_up:
            self._link_up = up
            metrics.LINK_UP.set(1.0 if up else 0.0)
            logger.info("MAVLink link to system %d %s", self.target_system, "up" if up else "down")
            if up:
                self._on_link_up()
        return up

    @property
    def link_up(self) -> bool:
        """Whether the vehicle's HEARTBEAT is fresh."""
        return self._link_up

    def _on_link_up(self) -> None:
        if self.on_link_up is not None:
            self.on_link_up()
        self.request_message_intervals()
        if self.want_control:
            self.configure(take=True)
        self._link_up_event.set()

    def _record_in(self, msg: Any) -> None:
        if self._tlog is not None:
            self._tlog.write(msg.get_msgbuf())
        metrics.MESSAGES_RECEIVED.labels(type=msg.get_type()).inc()

    def _record_out(self, packet: bytes) -> None:
        kind = packet_type(packet)
        self.sent_counts[kind] = self.sent_counts.get(kind, 0) + 1
        metrics.MESSAGES_SENT.labels(type=kind).inc()
        if self._tlog is not None:
            self._tlog.write(packet)

    def _is_vehicle(self, msg: Any) -> bool:
        if msg.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return False
        return not self.settings.target_system or msg.get_srcSystem() == self.settings.target_system

    def _handle(self, msg: Any, now: float) -> None:
        self._record_in(msg)
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if (
                self._is_vehicle(msg)
                and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                and msg.type != mavlink.MAV_TYPE_GCS
            ):
                if self.vehicle_sysid is None:
                    self.vehicle_sysid = msg.get_srcSystem()
                    if not self.settings.source_system:
                        self.conn.mav.srcSystem = self.vehicle_sysid
                self.vehicle_heartbeat = msg
                self.last_heartbeat = now
        elif kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            self._on_attitude(msg, now)
        elif kind == "ATTITUDE" and self._is_vehicle(msg):
            self.vehicle.add(Attitude(now - self.settings.attitude_latency_s, msg.pitch, msg.yaw))
        elif kind == "GIMBAL_MANAGER_INFORMATION":
            self._on_information(msg)
        elif kind == "GIMBAL_MANAGER_STATUS":
            self.primary_control = (msg.primary_control_sysid, msg.primary_control_compid)
            self._primary_t = now
        elif kind == "COMMAND_ACK":
            if msg.target_system in (0, self.sysid) and msg.target_component in (0, self.compid):
                self.acks.append((now, msg.command, msg.result))
                if msg.command == mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
                    self._take_ack_t = now
                metrics.COMMAND_ACKS.labels(
                    direction="received", command=command_name(msg.command), result=result_name(msg.result)
                ).inc()
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)

    def _on_attitude(self, msg: Any, now: float) -> None:
        _, pitch, yaw = quaternion_to_euler(tuple(msg.q))
        flags = msg.flags
        earth = bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) or (
            not flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
            and bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK)
        )
        if earth:
            veh = self.vehicle.latest()
            if veh is None:
                return
            yaw = wrap_pi(yaw - veh.yaw_rad)
        self.gimbal.add(Attitude(now - self.settings.attitude_latency_s, pitch, yaw))

    def _on_information(self, msg: Any) -> None:
        values = (msg.pitch_min, msg.pitch_max, msg.yaw_min, msg.yaw_max)
        if not all(math.isfinite(v) for v in values) or msg.pitch_min >= msg.pitch_max:
            return
        limits = MountLimits(*values)
        if msg.yaw_min >= msg.yaw_max:  # no yaw range reported: keep the full circle
            limits = MountLimits(msg.pitch_min, msg.pitch_max)
        if limits != self.mount_limits:
            logger.info(
                "gimbal limits: pitch %.1f..%.1f deg, yaw %.1f..%.1f deg",
                *(math.degrees(v) for v in values),
            )
            self.mount_limits = limits

    def _on_command(self, msg: Any) -> None:
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            return
        command = msg.command
        if command not in TRACK_COMMANDS:
            if msg.target_component == self.compid:
                self.send_ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        width, height = self.frame_size or (16, 9)
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        try:
            selection = parse_track_command(
                command, params, point_box_size=self.point_box_size, aspect=width / height
            )
        except ValueError as exc:
            logger.warning(
                "rejected %s from %d/%d: %s",
                command_name(command),
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                exc,
            )
            self.send_ack(msg, mavlink.MAV_RESULT_DENIED)
            return
        result = self.on_selection(selection) if self.on_selection else mavlink.MAV_RESULT_FAILED
        self.send_ack(msg, result)

    # --- state queries --------------------------------------------------------------------------------
    def in_control(self) -> bool:
        """True if the gimbal manager reports us as primary controller."""
        return self.primary_control == (self.sysid, self.compid)

    def taken_by_other(self) -> bool:
        """True if the gimbal manager reports someone else as primary controller.

        After we ask for control, only a status that arrived after the answer counts (the status in
        between still names the previous controller); without an answer, we wait up to 1 s."""
        pc = self.primary_control
        if pc is None or pc in ((0, 0), (self.sysid, self.compid)):
            return False
        if self._take_t is None:
            return True
        if self._take_ack_t < self._take_t:
            return time.monotonic() - self._take_t > 1.0 and self._primary_t > self._take_t
        return self._primary_t > self._take_ack_t

    def control_acknowledged(self) -> bool:
        """True if our latest request for control was answered ACCEPTED."""
        if self._take_t is None:
            return False
        return (
            self.last_ack(mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, self._take_t)
            == mavlink.MAV_RESULT_ACCEPTED
        )

    def is_guided(self) -> bool:
        """True if the vehicle's last HEARTBEAT says GUIDED / OFFBOARD (per the profile)."""
        hb = self.vehicle_heartbeat
        return hb is not None and self.profile.is_guided(hb)

    def last_ack(self, command: int, since: float = -math.inf) -> int | None:
        """The result of the newest ack received for `command` after `since`, or None."""
        for t, cmd, result in reversed(self.acks):
            if cmd == command and t >= since:
                return result
        return None

    # --- sending --------------------------------------------------------------------------------------
    def _send(self, name: str, *args: Any, **kwargs: Any) -> bool:
        with self._send_lock:
            if self.conn is None:
                return False
            try:
                getattr(self.conn.mav, f"{name}_send")(*args, **kwargs)
            except OSError as exc:
                logger.debug("send %s failed: %s", name, exc)
                return False
        return True

    def send_heartbeat(self) -> bool:
        """HEARTBEAT as an onboard controller."""
        return self._send(
            "heartbeat",
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
        )

    def send_gimbal_rates(self, pitch_rate_rad_s: float, yaw_rate_rad_s: float) -> bool:
        """Both rates, both angles NaN: GIMBAL_MANAGER_SET_PITCHYAW (ArduPilot) or GIMBAL_MANAGER_SET_ATTITUDE
        with a NaN quaternion (PX4, which ignores SET_PITCHYAW)."""
        if self.profile.gimbal_message == "set_attitude":
            return self._send(
                "gimbal_manager_set_attitude",
                self.target_system,
                self.settings.target_component,
                self.profile.set_pitchyaw_flags,
                self.gimbal_device_id,
                [NAN, NAN, NAN, NAN],
                NAN,
                float(pitch_rate_rad_s),
                float(yaw_rate_rad_s),
            )
        return self._send(
            "gimbal_manager_set_pitchyaw",
            self.target_system,
            self.settings.target_component,
            self.profile.set_pitchyaw_flags,
            self.gimbal_device_id,
            NAN,
            NAN,
            float(pitch_rate_rad_s),
            float(yaw_rate_rad_s),
        )

    def send_gimbal_angles(self, pitch_rad: float, yaw_rad: float) -> bool:
        """Both angles, both rates NaN: GIMBAL_MANAGER_SET_PITCHYAW (ArduPilot) or GIMBAL_MANAGER_SET_ATTITUDE
        with the quaternion of (0, pitch, yaw) (PX4)."""
        if self.profile.gimbal_message == "set_attitude":
            return self._send(
                "gimbal_manager_set_attitude",
                self.target_system,
                self.settings.target_component,
                self.profile.set_pitchyaw_flags,
                self.gimbal_device_id,
                list(euler_to_quaternion(0.0, float(pitch_rad), float(yaw_rad))),
                NAN,
                NAN,
                NAN,
            )
        return self._send(
            "gimbal_manager_set_pitchyaw",
            self.target_system,
            self.settings.target_component,
            self.profile.set_pitchyaw_flags,
            self.gimbal_device_id,
            float(pitch_rad),
            float(yaw_rad),
            NAN,
            NAN,
        )

    def send_vehicle_yaw_rate(self, yaw_rate_rad_s: float, command_period_s: float = 0.05) -> bool:
        """Vehicle yaw rate, only while GUIDED / OFFBOARD: SET_POSITION_TARGET_LOCAL_NED (BODY_NED, zero
        velocity, type mask 1479) or MAV_CMD_CONDITION_YAW (a relative turn covering one command period,
        at |rate|). Returns False when not sent. PX4: the setpoint streams in every mode (it is what lets
        the pilot switch to OFFBOARD; PX4 ignores it in other modes)."""
        stream = self.profile.stream_setpoints_before_mode and self.settings.yaw_method != "condition_yaw"
        if not stream and not self.is_guided():
            return False
        if self.settings.yaw_method == "condition_yaw":
            rate_deg_s = math.degrees(abs(yaw_rate_rad_s))
            return self.command_long(
                mavlink.MAV_CMD_CONDITION_YAW,
                rate_deg_s * command_period_s * 2.0,
                rate_deg_s,
                1.0 if yaw_rate_rad_s >= 0 else -1.0,
                1.0,
                target_component=mavlink.MAV_COMP_ID_AUTOPILOT1,
            )
        boot_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        return self._send(
            "set_position_target_local_ned",
            boot_ms,
            self.target_system,
            mavlink.MAV_COMP_ID_AUTOPILOT1,
            mavlink.MAV_FRAME_BODY_NED,
            BODY_NED_YAW_RATE_MASK,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            float(yaw_rate_rad_s),
        )

    def command_long(self, command: int, *params: float, target_component: int | None = None) -> bool:
        """COMMAND_LONG to the vehicle (params padded with 0 to 7)."""
        p = list(params) + [0.0] * (7 - len(params))
        comp = self.settings.target_component if target_component is None else target_component
        return self._send("command_long", self.target_system, comp, command, 0, *p)

    def configure(self, take: bool) -> bool:
        """MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: take primary control (our ids) or release it (-3)."""
        self.want_control = take
        if take:
            self._take_t = time.monotonic()
        p1, p2 = (float(self.sysid), float(self.compid)) if take else (-3.0, -3.0)
        return self.command_long(
            mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
            p1,
            p2,
            -1.0,
            -1.0,
            0.0,
            0.0,
            float(self.gimbal_device_id),
        )

    def request_gimbal_information(self) -> bool:
        """MAV_CMD_REQUEST_MESSAGE for GIMBAL_MANAGER_INFORMATION (the mount's limits)."""
        return self.command_long(
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            float(mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION),
            target_component=mavlink.MAV_COMP_ID_AUTOPILOT1,
        )

    def request_message_intervals(self) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for the gimbal attitude and manager status."""
        s = self.settings
        for msg_id, rate in (
            (mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, s.attitude_rate_hz),
            (mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS, s.manager_status_rate_hz),
        ):
            self.command_long(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                float(msg_id),
                1e6 / rate,
                target_component=mavlink.MAV_COMP_ID_AUTOPILOT1,
            )

    def send_ack(self, request: Any, result: int) -> bool:
        """COMMAND_ACK for a received COMMAND_LONG / COMMAND_INT."""
        metrics.COMMAND_ACKS.labels(
            direction="sent", command=command_name(request.command), result=result_name(result)
        ).inc()
        return self._send(
            "command_ack", request.command, result, 0, 0, request.get_srcSystem(), request.get_srcComponent()
        )

    def send_statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> bool:
        """STATUSTEXT (at most 50 characters)."""
        return self._send("statustext", severity, text.encode("utf-8")[:50])

    def send_tracking_status(self, status_flags: int, rect: tuple[float, float, float, float] | None) -> bool:
        """CAMERA_TRACKING_IMAGE_STATUS; rect = (x1, y1, x2, y2) normalised, or None (fields NaN)."""
        if rect is None:
            return self._send(
                "camera_tracking_image_status",
                status_flags,
                mavlink.CAMERA_TRACKING_MODE_NONE,
                0,
                NAN,
                NAN,
                NAN,
                NAN,
                NAN,
                NAN,
                NAN,
            )
        x1, y1, x2, y2 = rect
        return self._send(
            "camera_tracking_image_status",
            status_flags,
            mavlink.CAMERA_TRACKING_MODE_RECTANGLE,
            mavlink.CAMERA_TRACKING_TARGET_DATA_IN_STATUS,
            (x1 + x2) / 2,
            (y1 + y2) / 2,
            (x2 - x1) / 2,
            x1,
            y1,
            x2,
            y2,
        )
