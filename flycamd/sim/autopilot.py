"""A fake autopilot with a gimbal, speaking real MAVLink 2 over UDP (pymavlink), for tests and demos.

It listens on a pymavlink connection (default `udpin:127.0.0.1:0`, an ephemeral port), sends HEARTBEAT
at 1 Hz as an ArduPilot or PX4 vehicle, answers commands with COMMAND_ACK following the chosen
profile's rules (see flycamd.mavlink.profiles), integrates commanded gimbal rates / angles into a
simulated attitude (rate and acceleration limits, a command delay, pitch/yaw range) and reports it with
GIMBAL_DEVICE_ATTITUDE_STATUS, GIMBAL_MANAGER_STATUS (who has primary control) and ATTITUDE (vehicle
yaw, integrated from SET_POSITION_TARGET_LOCAL_NED yaw rates while GUIDED / OFFBOARD), and answers
MAV_CMD_REQUEST_MESSAGE for GIMBAL_MANAGER_INFORMATION with its pitch / yaw range.

With `profile="px4"` it behaves as PX4 SITL was measured to: GIMBAL_MANAGER_SET_PITCHYAW is ignored,
GIMBAL_MANAGER_SET_ATTITUDE (quaternion, or NaN quaternion + angular velocity) is obeyed, and a rate
target stops by itself `PX4_RATE_TIMEOUT_S` after the last setpoint (the angle is held).

Extra `attitude_out` connections (e.g. `udpout:127.0.0.1:PORT`, for the virtual camera) receive
GIMBAL_DEVICE_ATTITUDE_STATUS and ATTITUDE at `camera_rate_hz`, whatever the link asked for.

Run as a process: `python -m flycamd.sim.autopilot --listen udpin:127.0.0.1:14550 [--profile px4]
[--attitude-out udpout:127.0.0.1:14600] [--guided]`; it prints `listening on HOST:PORT` when ready.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from flycamd.control.geometry import euler_to_quaternion, wrap_pi
from flycamd.mavlink import connect, mavlink
from flycamd.mavlink.profiles import get_profile

logger = logging.getLogger(__name__)

VEHICLE_SETPOINT_TIMEOUT_S = 3.0  # ArduPilot GUIDED stops a velocity / yaw-rate setpoint after 3 s
_PX4_MAIN_MODE_POSCTL = 3
PX4_RATE_TIMEOUT_S = 2.0


@dataclass
class SimSettings:
    """Parameters of the simulated vehicle and gimbal."""

    profile: str = "ardupilot"
    listen: str = "udpin:127.0.0.1:0"
    gcs_listen: str = ""  # a second link for a ground station; packets are routed between the two links
    sysid: int = 1
    attitude_out: list[str] = field(default_factory=list)
    max_rate_deg_s: float = 90.0
    max_accel_deg_s2: float = 720.0
    angle_time_constant_s: float = 0.1  # angle mode: rate = error / this, bounded
    delay_s: float = 0.03  # from a command's arrival to its effect
    pitch_range_deg: tuple[float, float] = (-90.0, 30.0)
    yaw_range_deg: tuple[float, float] = (-170.0, 170.0)
    attitude_rate_hz: float = 10.0  # until SET_MESSAGE_INTERVAL says otherwise
    manager_rate_hz: float = 2.0
    camera_rate_hz: float = 100.0
    guided: bool = False
    initial_pitch_deg: float = 0.0
    initial_yaw_deg: float = 0.0
    vehicle_type: int = mavlink.MAV_TYPE_QUADROTOR
    step_hz: float = 200.0


class FakeAutopilot:
    """The simulated vehicle + gimbal; `start()` runs it in a thread, `stop()` ends it."""

    def __init__(self, settings: SimSettings | None = None, **overrides: Any) -> None:
        s = settings or SimSettings()
        for key, value in overrides.items():
            setattr(s, key, value)
        self.s = s
        self.profile = get_profile(s.profile)
        self.conn = connect(s.listen, source_system=s.sysid, source_component=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.gcs = (
            connect(s.gcs_listen, source_system=s.sysid, source_component=mavlink.MAV_COMP_ID_AUTOPILOT1)
            if s.gcs_listen
            else None
        )
        self.outs = [
            connect(o, source_system=s.sysid, source_component=mavlink.MAV_COMP_ID_AUTOPILOT1)
            for o in s.attitude_out
        ]
        self.lock = threading.Lock()
        self.pitch = math.radians(s.initial_pitch_deg)  # gimbal, rad, vehicle frame
        self.yaw = math.radians(s.initial_yaw_deg)
        self.pitch_rate = 0.0  # actual rates
        self.yaw_rate = 0.0
        self.vehicle_yaw = 0.0
        self.vehicle_yaw_rate = 0.0
        self.mode: str | None = None  # "rate" | "angle"
        self.target = (0.0, 0.0)  # (pitch, yaw) angles or rates
        self.primary_control = (0, 0)
        self.guided = s.guided
        self.received: deque[tuple[float, Any]] = deque(maxlen=50000)
        self.ignored_pitchyaw = 0
        self._pending: deque[tuple[float, Any]] = deque()
        self._vehicle_setpoint_t = -math.inf
        self._rate_setpoint_t = -math.inf
        self._info_due = False
        self._yaw_goal: float | None = None  # CONDITION_YAW target
        self._yaw_goal_rate = 0.0
        self._intervals = {
            mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: 1.0 / s.attitude_rate_hz,
            mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS: 1.0 / s.manager_rate_hz,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 1.0 / s.attitude_rate_hz,
        }
        self._next_send: dict[Any, float] = {}
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- control of the simulation (used by tests) ----------------------------------------------------
    @property
    def port(self) -> int:
        """The UDP port the autopilot listens on."""
        return self.conn.port.getsockname()[1]

    @property
    def address(self) -> str:
        """udpout:HOST:PORT string a client uses to reach it."""
        host = self.conn.port.getsockname()[0]
        return f"udpout:{host}:{self.port}"

    @property
    def gcs_address(self) -> str:
        """udpout:HOST:PORT string a ground station uses to reach the GCS link (gcs_listen must be set)."""
        assert self.gcs is not None, "gcs_listen not configured"
        host, port = self.gcs.port.getsockname()[:2]
        return f"udpout:{host}:{port}"

    def set_pilot_control(self, sysid: int, compid: int) -> None:
        """Simulate someone else (e.g. the pilot's GCS or RC) taking primary gimbal control."""
        with self.lock:
            self.primary_control = (sysid, compid)
            self.mode, self.target = None, (0.0, 0.0)

    def set_guided(self, guided: bool) -> None:
        """Switch the vehicle's flight mode to GUIDED / OFFBOARD (True) or a manual one."""
        with self.lock:
            self.guided = guided

    def attitude(self) -> tuple[float, float]:
        """Current (pitch, yaw) of the gimbal, rad."""
        with self.lock:
            return self.pitch, self.yaw

    def messages(self, kind: str, since: float = -math.inf) -> list[tuple[float, Any]]:
        """Received messages of one type as (monotonic receive time, msg)."""
        return [(t, m) for t, m in list(self.received) if t >= since and m.get_type() == kind]

    def start(self) -> FakeAutopilot:
        """Run in a background thread."""
        self._thread = threading.Thread(target=self.run, name="fake-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for c in [self.conn, *self.outs, *([self.gcs] if self.gcs else [])]:
            c.close()

    def __enter__(self) -> FakeAutopilot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- main loop ------------------------------------------------------------------------------------
    def run(self) -> None:
        """Receive, integrate and report until stop()."""
        period = 1.0 / self.s.step_hz
        last = time.monotonic()
        while not self._stop.is_set():
            self._receive_all()
            now = time.monotonic()
            with self.lock:
                self._apply_pending(now)
                self._integrate(now - last)
            last = now
            self._send_periodic(now)
            self._stop.wait(period)

    def _receive_all(self) -> None:
        self._receive_from(self.conn, self.gcs)
        if self.gcs is not None:
            self._receive_from(self.gcs, self.conn)

    def _receive_from(self, link: Any, other: Any) -> None:
        """Handle what arrived on `link`; route every packet to the `other` link, unchanged (as
        ArduPilot's MAVLink routing does between its serial / UDP ports)."""
        while True:
            try:
                msg = link.recv_match(blocking=False)
            except OSError:
                return
            if msg is None:
                return
            if msg.get_type() == "BAD_DATA":
                continue
            now = time.monotonic()
            self.received.append((now, msg))
            if other is not None:
                with contextlib.suppress(OSError):
                    other.write(msg.get_msgbuf())
            self._handle(msg, now, link)

    def _handle(self, msg: Any, now: float, link: Any) -> None:
        kind = msg.get_type()
        if kind == "GIMBAL_MANAGER_SET_PITCHYAW":
            if self.profile.gimbal_message != "set_pitchyaw":
                self.ignored_pitchyaw += 1  # PX4 does not handle this message at all
            elif msg.target_system in (0, self.s.sysid):
                self._pending.append((now + self.s.delay_s, msg))
        elif kind == "GIMBAL_MANAGER_SET_ATTITUDE":
            if self.profile.gimbal_message == "set_attitude" and msg.target_system in (0, self.s.sysid):
                self._pending.append((now + self.s.delay_s, msg))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self.guided and msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED and msg.type_mask == 1479:
                self._pending.append((now + self.s.delay_s, msg))
        elif (
            kind in ("COMMAND_LONG", "COMMAND_INT")
            and msg.target_system in (0, self.s.sysid)
            and msg.target_component in (0, 1)
        ):
            result = self._command(msg)
            link.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _controller_allowed(self, sender: tuple[int, int]) -> bool:
        if self.profile.requires_configure:
            return self.primary_control == sender
        return self.primary_control in ((0, 0), sender)

    def _command(self, msg: Any) -> int:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        cmd = msg.command
        with self.lock:
            if cmd == mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
                p1, p2 = int(msg.param1), int(msg.param2)
                if not (-3 <= p1 <= 255 and -3 <= p2 <= 255):
                    return mavlink.MAV_RESULT_FAILED
                if p1 == -2:
                    self.primary_control = sender
                elif p1 == -3:
                    if self.primary_control == sender:
                        self.primary_control = (0, 0)
                        self.mode = None
                elif p1 != -1:
                    if (
                        self.profile.requires_configure
                        and self.primary_control not in ((0, 0), sender)
                        and (p1, p2) != self.primary_control
                    ):
                        return mavlink.MAV_RESULT_DENIED
                    self.primary_control = (p1, p2)
                return mavlink.MAV_RESULT_ACCEPTED
            if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                msg_id, interval_us = int(msg.param1), msg.param2
                if msg_id not in self._intervals:
                    return mavlink.MAV_RESULT_UNSUPPORTED
                if interval_us > 0:
                    self._intervals[msg_id] = interval_us / 1e6
                    if msg_id == mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS:
                        self._intervals[mavlink.MAVLINK_MSG_ID_ATTITUDE] = interval_us / 1e6
                return mavlink.MAV_RESULT_ACCEPTED
            if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
                if int(msg.param1) != mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION:
                    return mavlink.MAV_RESULT_UNSUPPORTED
                self._info_due = True
                return mavlink.MAV_RESULT_ACCEPTED
            if cmd == mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
                if not self._controller_allowed(sender):
                    return mavlink.MAV_RESULT_DENIED
                self.mode, self.target = "angle", (math.radians(msg.param1), math.radians(msg.param2))
                return mavlink.MAV_RESULT_ACCEPTED
            if cmd == mavlink.MAV_CMD_CONDITION_YAW:
                if not self.guided:
                    return mavlink.MAV_RESULT_FAILED
                direction = -1.0 if msg.param3 < 0 else 1.0
                base = self.vehicle_yaw if msg.param4 else 0.0
                self._yaw_goal = wrap_pi(base + direction * math.radians(msg.param1))
                self._yaw_goal_rate = math.radians(abs(msg.param2)) or math.radians(30.0)
                self._vehicle_setpoint_t = time.monotonic()
                return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _apply_pending(self, now: float) -> None:
        while self._pending and self._pending[0][0] <= now:
            _, msg = self._pending.popleft()
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                self.vehicle_yaw_rate = msg.yaw_rate
                self._yaw_goal = None
                self._vehicle_setpoint_t = now
            elif msg.get_type() == "GIMBAL_MANAGER_SET_ATTITUDE":
                self._apply_attitude(msg, now)
            else:
                self._apply_pitchyaw(msg)

    def _apply_attitude(self, msg: Any, now: float) -> None:
        """PX4: a finite quaternion is an angle target; a NaN one with angular velocity a rate target."""
        if not self._controller_allowed((msg.get_srcSystem(), msg.get_srcComponent())):
            self.ignored_pitchyaw += 1
            return
        if all(math.isfinite(v) for v in msg.q):
            from flycamd.control.geometry import quaternion_to_euler

            _, pitch, yaw = quaternion_to_euler(tuple(msg.q))
            self.mode, self.target = "angle", (pitch, yaw)
        elif math.isfinite(msg.angular_velocity_y) and math.isfinite(msg.angular_velocity_z):
            self.mode, self.target = "rate", (msg.angular_velocity_y, msg.angular_velocity_z)
            self._rate_setpoint_t = now
        else:
            self.ignored_pitchyaw += 1

    def _apply_pitchyaw(self, msg: Any) -> None:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if not self._controller_allowed(sender):
            self.ignored_pitchyaw += 1
            return
        angles = (msg.pitch, msg.yaw)
        rates = (msg.pitch_rate, msg.yaw_rate)
        angles_set = all(math.isfinite(a) for a in angles)
        rates_set = all(math.isfinite(r) for r in rates)
        mixed = (
            any(math.isfinite(a) for a in angles)
            and not angles_set
            or any(math.isfinite(r) for r in rates)
            and not rates_set
        )
        if mixed:
            self.ignored_pitchyaw += 1
        elif angles_set and rates_set:
            if self.profile.name == "ardupilot" and angles != (0.0, 0.0):
                self.ignored_pitchyaw += 1  # ArduPilot silently ignores all four set...
            else:
                self.mode, self.target = "angle", angles  # ...but rates with angles 0 mean "go to 0"
        elif angles_set:
            self.mode, self.target = "angle", angles
        elif rates_set:
            self.mode, self.target = "rate", rates
        else:
            self.ignored_pitchyaw += 1

    def _integrate(self, dt: float) -> None:
        s = self.s
        max_rate, max_step = math.radians(s.max_rate_deg_s), math.radians(s.max_accel_deg_s2) * dt
        if (
            self.mode == "rate"
            and self.profile.rate_timeout_s is not None
            and time.monotonic() - self._rate_setpoint_t > self.profile.rate_timeout_s
        ):
            self.mode = None  # PX4: a rate target times out, the angle is held
        if self.mode == "rate":
            want = self.target
        elif self.mode == "angle":
            want = (
                (self.target[0] - self.pitch) / s.angle_time_constant_s,
                wrap_pi(self.target[1] - self.yaw) / s.angle_time_constant_s,
            )
        else:
            want = (0.0, 0.0)
        rates = []
        for current, w in zip((self.pitch_rate, self.yaw_rate), want, strict=True):
            w = max(-max_rate, min(max_rate, w))
            rates.append(current + max(-max_step, min(max_step, w - current)))
        self.pitch_rate, self.yaw_rate = rates
        self.pitch, self.pitch_rate = _limited(
            self.pitch + self.pitch_rate * dt, self.pitch_rate, s.pitch_range_deg
        )
        self.yaw, self.yaw_rate = _limited(self.yaw + self.yaw_rate * dt, self.yaw_rate, s.yaw_range_deg)
        self._integrate_vehicle(dt)

    def _integrate_vehicle(self, dt: float) -> None:
        if not self.guided or time.monotonic() - self._vehicle_setpoint_t > VEHICLE_SETPOINT_TIMEOUT_S:
            self.vehicle_yaw_rate, self._yaw_goal = 0.0, None
        if self._yaw_goal is not None:
            err = wrap_pi(self._yaw_goal - self.vehicle_yaw)
            step = self._yaw_goal_rate * dt
            self.vehicle_yaw = wrap_pi(self.vehicle_yaw + max(-step, min(step, err)))
            self.vehicle_yaw_rate = math.copysign(self._yaw_goal_rate, err) if abs(err) > step else 0.0
        else:
            self.vehicle_yaw = wrap_pi(self.vehicle_yaw + self.vehicle_yaw_rate * dt)

    # --- reports --------------------------------------------------------------------------------------
    def _due(self, key: Any, interval: float, now: float) -> bool:
        if now >= self._next_send.get(key, 0.0):
            self._next_send[key] = now + interval
            return True
        return False

    def _send_periodic(self, now: float) -> None:
        boot_ms = int((now - self._t0) * 1000)
        with self.lock:
            pitch, yaw, prate, yrate = self.pitch, self.yaw, self.pitch_rate, self.yaw_rate
            vyaw, vrate, primary, guided = (
                self.vehicle_yaw,
                self.vehicle_yaw_rate,
                self.primary_control,
                self.guided,
            )
        try:
            if self._due("hb", 1.0, now):
                self._heartbeat(self.conn, guided)
                if self.gcs is not None:
                    self._heartbeat(self.gcs, guided)
            if self._due("att", self._intervals[mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS], now):
                _attitude_status(self.conn, boot_ms, pitch, yaw, prate, yrate)
            if self._due("vatt", self._intervals[mavlink.MAVLINK_MSG_ID_ATTITUDE], now):
                self.conn.mav.attitude_send(boot_ms, 0.0, 0.0, vyaw, 0.0, 0.0, vrate)
            if self._due("mgr", self._intervals[mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS], now):
                self.conn.mav.gimbal_manager_status_send(
                    boot_ms, 0, self.profile.gimbal_device_id or 1, primary[0], primary[1], 0, 0
                )
            if self._info_due:
                self._info_due = False
                lo, hi = (math.radians(v) for v in self.s.pitch_range_deg)
                ylo, yhi = (math.radians(v) for v in self.s.yaw_range_deg)
                self.conn.mav.gimbal_manager_information_send(
                    boot_ms, 0, self.profile.gimbal_device_id or 1, 0.0, 0.0, lo, hi, ylo, yhi
                )
            if self.outs and self._due("cam", 1.0 / self.s.camera_rate_hz, now):
                for out in self.outs:
                    _attitude_status(out, boot_ms, pitch, yaw, prate, yrate)
                    out.mav.attitude_send(boot_ms, 0.0, 0.0, vyaw, 0.0, 0.0, vrate)
        except OSError as exc:  # e.g. udpin before any peer: nothing to send to
            logger.debug("send failed: %s", exc)

    def _heartbeat(self, link: Any, guided: bool) -> None:
        prof = self.profile
        if guided:
            custom = prof.guided_custom_mode(self.s.vehicle_type)
        else:
            custom = _PX4_MAIN_MODE_POSCTL << 16 if prof.name == "px4" else 5  # POSCTL / LOITER
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        link.mav.heartbeat_send(self.s.vehicle_type, prof.autopilot, base, custom, mavlink.MAV_STATE_ACTIVE)


def _limited(angle: float, rate: float, range_deg: tuple[float, float]) -> tuple[float, float]:
    lo, hi = math.radians(range_deg[0]), math.radians(range_deg[1])
    if angle < lo:
        return lo, 0.0
    if angle > hi:
        return hi, 0.0
    return angle, rate


def _attitude_status(conn: Any, boot_ms: int, pitch: float, yaw: float, prate: float, yrate: float) -> None:
    q = euler_to_quaternion(0.0, pitch, yaw)
    conn.mav.gimbal_device_attitude_status_send(
        0, 0, boot_ms, mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, q, 0.0, prate, yrate, 0
    )


def main(argv: list[str] | None = None) -> int:
    """Run the fake autopilot as a process until SIGTERM / SIGINT."""
    parser = argparse.ArgumentParser(
        prog="python -m flycamd.sim.autopilot", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--listen", default="udpin:127.0.0.1:14550", help="pymavlink connection to listen on")
    parser.add_argument("--profile", default="ardupilot", choices=("ardupilot", "px4"))
    parser.add_argument("--sysid", type=int, default=1)
    parser.add_argument(
        "--attitude-out",
        action="append",
        default=[],
        help="extra connection receiving attitude reports (virtual camera); repeatable",
    )
    parser.add_argument("--guided", action="store_true", help="start in GUIDED / OFFBOARD mode")
    parser.add_argument("--delay-s", type=float, default=0.03, help="command-to-effect delay")
    parser.add_argument("--max-rate-deg-s", type=float, default=90.0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    sim = FakeAutopilot(
        SimSettings(
            profile=args.profile,
            listen=args.listen,
            sysid=args.sysid,
            attitude_out=args.attitude_out,
            guided=args.guided,
            delay_s=args.delay_s,
            max_rate_deg_s=args.max_rate_deg_s,
        )
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    sim.start()
    host = sim.conn.port.getsockname()[0]
    print(f"listening on {host}:{sim.port}", flush=True)
    stop.wait()
    sim.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
