"""The supervisor's MAVLink relay: it owns the vehicle link and stops the gimbal when control cannot.

A serial port can be opened by one process only, and the process that owns the link is the one that
survives the control process. So the supervisor opens `mavlink.connection` here and the control
process talks to a local UDP endpoint (`endpoint`, 127.0.0.1, ephemeral port); packets are forwarded
unchanged both ways (signatures included).

Dead-man rule: the relay decodes every command the control process sends. While the newest gimbal (or
vehicle yaw) command is a *motion* (a non-zero rate), it expects the next one within `deadman_s`
(a few command periods); when none comes (the control process was killed, hangs, is stopped, or lost
its socket) it sends the zero version of that same command itself (same ids, device, flags, message
type: the profile's own encoding), `ZERO_REPEATS` times. A pose (angles) or zero rates need nothing:
the gimbal holds. `child_gone()` (the supervisor saw the control process die) sends the zeros at once,
and for `DEAD_MUTE_S` drops what still arrives from the dead process's address (packets it sent before
it died, read after the zero), so its last motion cannot follow the stop. A restarted control process
sends from a new socket, a new address: it is forwarded at once.
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import socket
import threading
import time
from typing import Any

from flycamd.control import metrics
from flycamd.control.settings import ControlSettings, MavlinkSettings
from flycamd.errors import ConfigError
from flycamd.mavlink import connect, mavlink
from flycamd.mavlink.signing import load_key

logger = logging.getLogger(__name__)

ZERO_REPEATS = 3  # zero commands sent per stop (UDP or a busy serial link may lose one)
ZERO_SPACING_S = 0.02
TICK_S = 0.01  # how often the dead-man rule is checked
DEAD_MUTE_S = 1.0  # packets from a dead control process's address are dropped this long after its death
_GIMBAL, _VEHICLE = "gimbal", "vehicle_yaw"


def _finite_nonzero(*values: float) -> bool:
    return any(math.isfinite(v) and v != 0.0 for v in values)


def motion_of(msg: Any) -> tuple[str, Any, bool] | None:
    """(stream, zero version of `msg`, whether `msg` is a motion) for a gimbal / yaw command, else None.

    A motion is a command with a non-zero rate that a dead sender would leave running."""
    kind = msg.get_type()
    nan = math.nan
    if kind == "GIMBAL_MANAGER_SET_PITCHYAW":
        angles = math.isfinite(msg.pitch) or math.isfinite(msg.yaw)
        zero = mavlink.MAVLink_gimbal_manager_set_pitchyaw_message(
            msg.target_system, msg.target_component, msg.flags, msg.gimbal_device_id, nan, nan, 0.0, 0.0
        )
        return _GIMBAL, zero, not angles and _finite_nonzero(msg.pitch_rate, msg.yaw_rate)
    if kind == "GIMBAL_MANAGER_SET_ATTITUDE":
        angles = all(math.isfinite(v) for v in msg.q)
        zero = mavlink.MAVLink_gimbal_manager_set_attitude_message(
            msg.target_system, msg.target_component, msg.flags, msg.gimbal_device_id, [nan] * 4, 0.0, 0.0, 0.0
        )
        rates = (msg.angular_velocity_x, msg.angular_velocity_y, msg.angular_velocity_z)
        return _GIMBAL, zero, not angles and _finite_nonzero(*rates)
    if kind == "GIMBAL_MANAGER_SET_MANUAL_CONTROL":
        zero = mavlink.MAVLink_gimbal_manager_set_manual_control_message(
            msg.target_system, msg.target_component, msg.flags, msg.gimbal_device_id, nan, nan, 0.0, 0.0
        )
        return _GIMBAL, zero, _finite_nonzero(msg.pitch_rate, msg.yaw_rate)
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        zero = mavlink.MAVLink_set_position_target_local_ned_message(
            msg.time_boot_ms,
            msg.target_system,
            msg.target_component,
            msg.coordinate_frame,
            msg.type_mask,
            *([0.0] * 11),
        )
        return _VEHICLE, zero, _finite_nonzero(msg.yaw_rate)
    return None


class Relay:
    """Owns the vehicle connection; forwards to / from the control process; the dead-man zero rates."""

    def __init__(self, mav: MavlinkSettings, control: ControlSettings) -> None:
        self.settings = mav
        self.deadman_s = control.deadman_s
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.setblocking(False)
        self.port = self._sock.getsockname()[1]
        self._child_addr: tuple[str, int] | None = None
        self._dead: tuple[tuple[str, int] | None, float] = (None, -math.inf)  # (address, muted until)
        self._conn: Any = None
        self._conn_lock = threading.Lock()
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._encoder: Any = None
        self._key = load_key(mav.signing_key_file) if mav.signing_key_file else None
        self._motion: dict[str, tuple[Any, float]] = {}  # stream -> (zero command, time of last motion)
        self._lock = threading.Lock()
        self._forward_lock = threading.Lock()  # forwarding a packet / the stop of a dead control process
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.zeros_sent = 0  # zero commands the relay sent itself
        self.dropped_from_dead = 0  # packets from a dead control process dropped after its stop
        self.forwarded_up = self.forwarded_down = 0

    @property
    def endpoint(self) -> str:
        """The connection string the control process uses."""
        return f"udpout:127.0.0.1:{self.port}"

    @property
    def link_open(self) -> bool:
        """The vehicle connection is open: what the control process sends is forwarded (before, and
        while it is reopened, packets are dropped; the dead-man still watches their motion)."""
        return self._conn is not None

    # --- lifecycle ------------------------------------------------------------------------------------
    def start(self) -> Relay:
        """Start the two forwarding threads (the vehicle connection is opened, and reopened, by them)."""
        for target, name in ((self._up_loop, "relay-vehicle"), (self._down_loop, "relay-control")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def close(self) -> None:
        """Stop pending motions (zeros), stop the threads, close both ends."""
        self.child_gone()
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        with self._conn_lock:
            if self._conn is not None:
                with contextlib.suppress(OSError):
                    self._conn.close()
                self._conn = None
        self._sock.close()

    def child_gone(self) -> None:
        """The control process died: stop whatever motion it left running, now; mute its address."""
        with self._forward_lock:
            with self._lock:
                self._dead = (self._child_addr, time.monotonic() + DEAD_MUTE_S)
                pending = list(self._motion.items())
                self._motion.clear()
            for stream, (zero, _) in pending:
                self._send_zero(stream, zero, "control process gone")

    # --- vehicle side ---------------------------------------------------------------------------------
    def _open(self) -> Any:
        s = self.settings
        try:
            conn = connect(
                s.connection, baud=s.baud, source_system=255, source_component=190, autoreconnect=True
            )
        except Exception as exc:  # pymavlink raises bare Exceptions / OSErrors / SerialExceptions
            raise ConfigError(f"mavlink.connection {s.connection!r}: cannot open: {exc}") from exc
        if self._key is not None:  # parse signed packets; they are forwarded unchanged
            conn.setup_signing(self._key, sign_outgoing=False, allow_unsigned_callback=lambda *_: True)
        logger.info("MAVLink relay: vehicle link %s open, control endpoint %s", s.connection, self.endpoint)
        return conn

    def _up_loop(self) -> None:
        while not self._stop.is_set():
            conn = self._conn
            try:
                if conn is None:
                    conn = self._open()
                    with self._conn_lock:
                        self._conn = conn
                msg = conn.recv_match(blocking=True, timeout=0.05)
            except ConfigError as exc:
                logger.warning("%s; retrying in %.1f s", exc, self.settings.reconnect_s)
                self._stop.wait(self.settings.reconnect_s)
                continue
            except (OSError, ValueError, AttributeError) as exc:
                if self._stop.is_set():
                    return
                logger.warning("MAVLink relay: vehicle link failed (%s); reopening", exc)
                with self._conn_lock:
                    with contextlib.suppress(OSError, AttributeError):
                        conn.close()
                    self._conn = None
                self._stop.wait(self.settings.reconnect_s)
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            addr = self._child_addr
            if addr is not None:
                with contextlib.suppress(OSError):
                    self._sock.sendto(msg.get_msgbuf(), addr)
                    self.forwarded_down += 1

    def _write_up(self, data: bytes) -> bool:
        with self._conn_lock:
            conn = self._conn
            if conn is None:
                return False
            try:
                conn.write(data)
            except (OSError, ValueError, AttributeError) as exc:
                logger.debug("relay write failed: %s", exc)
                return False
        return True

    # --- control side ---------------------------------------------------------------------------------
    def _down_loop(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(OSError, ValueError):
                ready, _, _ = select.select([self._sock], [], [], TICK_S)
                if ready:
                    self._drain()
            self._check_deadman(time.monotonic())

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            with self._forward_lock:  # a packet goes up before or after a stop, never across it
                now = time.monotonic()
                dead, until = self._dead
                if addr == dead and now < until:
                    self.dropped_from_dead += 1
                    continue
                self._child_addr = addr
                try:
                    msgs = self._parser.parse_buffer(data) or []
                except Exception:  # noqa: BLE001 - a malformed packet from our own child is dropped
                    msgs = []
                for msg in msgs:
                    self._observe(msg, now)
                if self._write_up(data):
                    self.forwarded_up += 1

    def _observe(self, msg: Any, now: float) -> None:
        got = motion_of(msg)
        if got is None:
            return
        stream, zero, moving = got
        if self._encoder is None or self._encoder.srcSystem != msg.get_srcSystem():
            self._encoder = mavlink.MAVLink(
                None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent()
            )
            if self._key is not None:
                self._encoder.signing.secret_key = self._key
                self._encoder.signing.sign_outgoing = True
                self._encoder.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        with self._lock:
            if moving:
                self._motion[stream] = (zero, now)
            else:
                self._motion.pop(stream, None)

    def _check_deadman(self, now: float) -> None:
        with self._lock:
            due = [(s, z) for s, (z, t) in self._motion.items() if now - t > self.deadman_s]
            for stream, _ in due:
                del self._motion[stream]
        for stream, zero in due:
            self._send_zero(stream, zero, f"no command from the control process for {self.deadman_s:g} s")

    def _send_zero(self, stream: str, zero: Any, reason: str) -> None:
        encoder = self._encoder
        if encoder is None:
            return
        for i in range(ZERO_REPEATS):
            if i:
                time.sleep(ZERO_SPACING_S)
            try:
                packet = zero.pack(encoder)
            except Exception:  # noqa: BLE001 - never let the stop path raise
                logger.exception("relay: cannot encode the zero command")
                return
            if self._write_up(packet):
                self.zeros_sent += 1
        metrics.RELAY_ZEROS.labels(stream=stream).inc()
        logger.warning("MAVLink relay: %s: zero %s rate sent", reason, stream.replace("_", " "))
