"""The control process: the fixed-rate command loop around `Controller` and `Link`.

Entry point for the supervisor: `control_main(ctx, cfg, ring_spec, selections, connection)`: the
newest track record is read straight from the ring (flycamd.daemon.records), commands go to the
supervisor's MAVLink relay (flycamd.mavlink.relay), which owns the real link.

Fail-safe rules implemented here:
- the first command a (re)started loop sends is zero rates, before anything else;
- when the vehicle link comes (back) up, zero rates go out unless the loop is tracking;
- every exit path sends zero rates first (then releases gimbal control): a stop request, SIGTERM, a
  config reload, the end of the pipeline, and any exception in the loop;
- the loop beats `progress` at the command rate, so the supervisor's short control freeze timeout
  catches a hung loop.
What this process cannot cover (SIGKILL, a hang) the relay covers: it sends zero rates when the loop's
command stream stops while the last command was a motion (see flycamd.mavlink.relay). What the relay
cannot cover (the whole daemon killed) `stop_motion` covers from a fresh process: systemd runs it after
every exit of the service (`flycamd stop-motion`, the unit's ExecStopPost).
"""

from __future__ import annotations

import logging
import math
import queue
import signal
import threading
import time
from dataclasses import replace
from typing import Any

from flycamd.control import metrics
from flycamd.control.controller import Command, CommandKind, Controller, ControlState
from flycamd.control.settings import ControlSettings, MavlinkSettings
from flycamd.core import TrackRecord
from flycamd.mavlink import mavlink
from flycamd.mavlink.gcs import Selection
from flycamd.mavlink.link import Link

logger = logging.getLogger(__name__)

MAX_RECORDS_PER_TICK = 256
CONFIGURE_RETRY_S = 1.0
EXIT_ZERO_REPEATS = 3  # zero-rate commands sent on exit (UDP may drop one)
STOP_POLL_S = 0.02  # the loop notices a SIGTERM flag within this time even mid-period
LIMITS_WAIT_S = 3.0  # angle commands wait this long for the mount's limits, then use the configured ones
STOP_WAIT_S = 3.0  # stop_motion waits this long for the vehicle's HEARTBEAT (ArduPilot, PX4: 1 Hz)
STOP_RESEND_S = 0.05  # stop_motion repeats its zeros this often until then
STOP_HOLD_S = 0.3  # and on for this long after it, before releasing control (one zero may be lost)

TRACKING_FLAGS = {
    ControlState.TRACKING: mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
    ControlState.COASTING: mavlink.CAMERA_TRACKING_STATUS_FLAGS_COASTING,
    ControlState.LOST: mavlink.CAMERA_TRACKING_STATUS_FLAGS_ERROR,
    ControlState.SEARCH: mavlink.CAMERA_TRACKING_STATUS_FLAGS_ERROR,
    ControlState.IDLE: mavlink.CAMERA_TRACKING_STATUS_FLAGS_IDLE,
    ControlState.BACKOFF: mavlink.CAMERA_TRACKING_STATUS_FLAGS_IDLE,
}
_WARNING_STATES = (ControlState.LOST, ControlState.BACKOFF)


class ControlLoop:
    """Drains track records, steps the controller at the command rate, talks to the link."""

    def __init__(
        self,
        control: ControlSettings,
        mav: MavlinkSettings,
        records: Any,
        selections: Any,
        stop_event: Any,
        progress: Any = None,
    ) -> None:
        self.cfg = control
        self.records, self.selections = records, selections
        self.stop_event, self.progress = stop_event, progress
        self.terminated = False  # set by our SIGTERM handler when not run under the daemon's base class
        self._events: queue.Queue[Selection] = queue.Queue(maxsize=64)
        self.link = Link(mav, point_box_size=control.point_box_size, on_selection=self._on_selection)
        self.controller = Controller(control, gimbal=self.link.gimbal, vehicle=self.link.vehicle)
        self.last_command: Command | None = None
        self._last_record: TrackRecord | None = None
        self._reported = 0  # controller transitions already announced (of Controller.n_transitions)
        self._limits_seen: object = None  # the mount limits last given to the controller
        self._limits_deadline = math.inf  # until then, no angle command without the mount's limits
        self._commanded_from: int | None = None  # frame_index of the newest record behind a command

    # --- called from the link's receiver thread -------------------------------------------------------
    def _on_selection(self, selection: Selection) -> int:
        try:
            self.selections.put_nowait(selection)
            self._events.put_nowait(selection)
        except queue.Full:
            logger.warning("selection queue full: rejected %r", selection)
            return mavlink.MAV_RESULT_FAILED
        return mavlink.MAV_RESULT_ACCEPTED

    # --- loop -----------------------------------------------------------------------------------------
    def _stopping(self) -> bool:
        return self.terminated or self.stop_event.is_set()

    def run(self) -> int:
        """Run until stopped; zero rates and release control on every way out."""
        period = 1.0 / self.cfg.command_rate_hz
        hb_period = 1.0 / self.link.settings.heartbeat_rate_hz
        status_rate = self.link.settings.tracking_status_rate_hz
        self.link.want_control = True
        self.link.on_link_up = self._on_link_up
        self._limits_deadline = time.monotonic() + LIMITS_WAIT_S
        self.link.start()
        self._send(self._zero())  # a (re)started controller: zero rates before anything else
        self.link.send_heartbeat()
        next_tick = next_hb = next_status = last_configure = time.monotonic()
        next_hb += hb_period
        try:
            while not self._stopping():
                now = time.monotonic()
                if self.progress is not None:
                    self.progress.value = now
                if not self.link.alive:
                    raise RuntimeError("MAVLink receiver thread died")
                self._tick(now)
                if now >= next_hb:
                    self.link.send_heartbeat()
                    next_hb += hb_period * max(1, math.ceil((now - next_hb) / hb_period + 1e-9))
                if status_rate > 0 and now >= next_status:
                    self._send_tracking_status()
                    next_status = now + 1.0 / status_rate
                if (
                    self.link.link_up
                    and not self.link.in_control()
                    and not self.link.control_acknowledged()
                    and not self.link.taken_by_other()
                    and self.controller.state is not ControlState.BACKOFF
                    and now - last_configure > CONFIGURE_RETRY_S
                ):
                    self.link.configure(take=True)
                    last_configure = now
                next_tick += period
                if next_tick < now:  # fell behind (e.g. a stall): do not burst to catch up
                    next_tick = now + period
                self._sleep_until(next_tick)
        finally:
            self.shutdown()
        return 0

    def _zero(self) -> Command:
        return Command.zero(self.controller.state, self.cfg.mode == "vehicle_yaw")

    def _on_link_up(self) -> None:
        """Link (re-)established (called from the receiver thread): zero rates unless tracking."""
        if self.controller.state in (ControlState.TRACKING, ControlState.BACKOFF):
            return
        self.link.send_gimbal_rates(0.0, 0.0)
        if self.cfg.mode == "vehicle_yaw":
            self.link.send_vehicle_yaw_rate(0.0)

    def _sleep_until(self, t: float) -> None:
        while not self._stopping():
            remaining = t - time.monotonic()
            if remaining <= 0:
                return
            self.stop_event.wait(min(remaining, STOP_POLL_S))

    def _drain_records(self, now: float) -> None:
        for _ in range(MAX_RECORDS_PER_TICK):
            try:
                record = self.records.get_nowait()
            except (queue.Empty, OSError, EOFError, ValueError):
                return
            self._last_record = record
            self.link.frame_size = (record.width, record.height)
            self.controller.observe(record, now)
            if record.box is not None and record.ok and self.controller.state is ControlState.TRACKING:
                err = self.controller.last_error
                if err is not None:
                    metrics.ANGULAR_ERROR.observe(math.hypot(*err))

    def _drain_events(self, now: float) -> None:
        while True:
            try:
                selection = self._events.get_nowait()
            except queue.Empty:
                return
            if selection[0] == "stop":
                self.controller.disable(now)
            else:
                self.controller.enable(now)
                self.link.configure(take=True)

    def _tick(self, now: float) -> None:
        limits = self.link.mount_limits
        if limits is not self._limits_seen:
            self._limits_seen = limits
            self.controller.set_mount_limits(limits)
            if limits is not None:
                logger.info("mount limits from the gimbal manager: %s", limits)
        self._drain_events(now)
        self._drain_records(now)
        if self.link.taken_by_other() and self.controller.state is not ControlState.BACKOFF:
            self.controller.set_takeover(True, now)
            if self.controller.state is ControlState.BACKOFF:
                self.link.want_control = False  # do not grab control back when the link flaps
        n_before = self.controller.n_transitions
        cmd = self.controller.step(None, now)
        if any(t[3] == "track stream stale" for t in self.controller.recent_transitions(n_before)):
            metrics.STALE_STREAM.inc()
        self._send(cmd)
        self._announce()
        good = self.controller.last_good
        if (
            good is not None
            and cmd.state is ControlState.TRACKING
            and good.frame_index != self._commanded_from
        ):
            self._commanded_from = good.frame_index
            metrics.FRAME_TO_COMMAND.observe(max(0.0, now - good.capture_ts))

    def _send(self, cmd: Command) -> None:
        if cmd.kind is CommandKind.ANGLES and self._limits_seen is None:
            if time.monotonic() < self._limits_deadline:
                cmd = Command.zero(cmd.state)  # hold until the mount's limits are known
            elif self._limits_deadline != -math.inf:
                self._limits_deadline = -math.inf
                logger.warning("no GIMBAL_MANAGER_INFORMATION: using the configured gimbal limits")
        self.last_command = cmd
        if cmd.kind is CommandKind.NONE:
            if self.cfg.mode == "vehicle_yaw" and self.link.profile.stream_setpoints_before_mode:
                # PX4: a zero yaw rate (hold) keeps the setpoint stream that OFFBOARD needs, target or not.
                self.link.send_vehicle_yaw_rate(0.0, 1.0 / self.cfg.command_rate_hz)
            return
        if cmd.kind is CommandKind.ANGLES:
            self.link.send_gimbal_angles(cmd.pitch_rad, cmd.yaw_rad)
            metrics.COMMANDED_ANGLE.labels(axis="pitch").set(cmd.pitch_rad)
            metrics.COMMANDED_ANGLE.labels(axis="yaw").set(cmd.yaw_rad)
            return
        self.link.send_gimbal_rates(cmd.pitch_rate_rad_s, cmd.yaw_rate_rad_s)
        metrics.COMMANDED_RATE.labels(axis="gimbal_pitch").set(cmd.pitch_rate_rad_s)
        metrics.COMMANDED_RATE.labels(axis="gimbal_yaw").set(cmd.yaw_rate_rad_s)
        if cmd.vehicle_yaw_rate_rad_s is not None:
            self.link.send_vehicle_yaw_rate(cmd.vehicle_yaw_rate_rad_s, 1.0 / self.cfg.command_rate_hz)
            metrics.COMMANDED_RATE.labels(axis="vehicle_yaw").set(cmd.vehicle_yaw_rate_rad_s)

    def _announce(self) -> None:
        new_ones = self.controller.recent_transitions(self._reported)
        self._reported = self.controller.n_transitions
        for _, old, new, reason in new_ones:
            for state in ControlState:
                metrics.CONTROL_STATE.labels(state=state.value).set(1.0 if state is new else 0.0)
            metrics.STATE_CHANGES.labels(state=new.value).inc()
            severity = mavlink.MAV_SEVERITY_WARNING if new in _WARNING_STATES else mavlink.MAV_SEVERITY_INFO
            self.link.send_statustext(f"flycamd: {new.value} ({reason})", severity)
            logger.info("control %s -> %s (%s)", old.value, new.value, reason)

    def _send_tracking_status(self) -> None:
        state = self.controller.state
        flags = TRACKING_FLAGS[state]
        good = self.controller.last_good
        rect = None
        if (
            good is not None
            and good.box is not None
            and state in (ControlState.TRACKING, ControlState.COASTING)
        ):
            x1, y1, x2, y2 = good.box.corners()
            w, h = good.width, good.height
            rect = (max(0.0, x1 / w), max(0.0, y1 / h), min(1.0, x2 / w), min(1.0, y2 / h))
        self.link.send_tracking_status(flags, rect)

    def shutdown(self) -> None:
        """Zero rates (unless someone else has control), release control, close the link."""
        try:
            if self.controller.state is not ControlState.BACKOFF:
                zero = self._zero()
                for _ in range(EXIT_ZERO_REPEATS):
                    self._send(zero)
            self.link.configure(take=False)
            self.link.send_statustext("flycamd: control stopped", mavlink.MAV_SEVERITY_INFO)
        finally:
            self.link.close()
        logger.info("control stopped: zero rates sent, gimbal control released")


def stop_motion(control: ControlSettings, mav: MavlinkSettings, wait_s: float = STOP_WAIT_S) -> bool:
    """From a fresh process, on the vehicle link itself: zero rates, then release gimbal control, as a
    loop's own exit does. For when nothing of the daemon is left to do it (SIGKILL of the supervisor,
    the OOM killer, systemd's watchdog).

    The zeros go out at once (on the configured or default ids) and every STOP_RESEND_S until the
    vehicle's HEARTBEAT arrives (a udpin link can only answer a packet), on for STOP_HOLD_S after it,
    then again on the vehicle's ids, with the release; not if the gimbal manager reports another
    controller by then.
    True when the HEARTBEAT came (the zeros reached a live vehicle link), False when it did not.
    ConfigError for a connection that cannot be opened."""
    loop = ControlLoop(control, replace(mav, tlog=""), queue.Queue(), queue.Queue(), threading.Event())
    link = loop.link
    link.open()
    link.start()
    try:
        zero, deadline = loop._zero(), time.monotonic() + wait_s
        up = False
        while not up and time.monotonic() < deadline:  # udpin: lost until the vehicle's first packet
            loop._send(zero)
            up = link.wait_link_up(min(STOP_RESEND_S, max(0.0, deadline - time.monotonic())))
        if up and link.taken_by_other():
            logger.info("stop-motion: another controller holds the gimbal: left to it")
            return True
        if up:
            hold = time.monotonic() + STOP_HOLD_S
            while time.monotonic() < hold:  # the vehicle is listening now: zeros before the release
                loop._send(zero)
                time.sleep(STOP_RESEND_S)
            loop.shutdown()  # zeros on the vehicle's own ids, release, STATUSTEXT
        return up
    finally:
        link.close()


def _install_sigterm(loop: ControlLoop) -> None:
    """A SIGTERM handler for standalone use (the daemon's child base class installs its own)."""
    if threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, None):
        return

    def on_term(signum: int, frame: Any) -> None:
        loop.terminated = True

    signal.signal(signal.SIGTERM, on_term)


class _ContextStop:
    """The child context's lock-free stop flag, shaped like an Event for the loop (no Event in a handler)."""

    def __init__(self, ctx: Any) -> None:
        self._ctx = ctx

    def is_set(self) -> bool:
        return bool(self._ctx.should_stop())

    def wait(self, timeout_s: float) -> bool:
        time.sleep(max(0.0, timeout_s))
        return self.is_set()


def control_main(ctx: Any, cfg: Any, ring_spec: Any, selections: Any, connection: str) -> int:
    """Body of the control process under the supervisor (see the module docstring).

    `cfg` is the daemon's root config; `connection` the supervisor relay's local endpoint."""
    from flycamd.daemon.records import RecordBoard
    from flycamd.daemon.ring import FrameRing

    ring = FrameRing.attach(ring_spec)
    mav = replace(cfg.mavlink, connection=connection, tlog=cfg.mavlink.tlog)
    loop = ControlLoop(cfg.control, mav, RecordBoard(ring), selections, _ContextStop(ctx), ctx.progress)
    try:
        return loop.run()
    finally:
        ring.close()


def control_standalone(cfg: Any, records: Any, selections: Any, stop_event: Any, progress: Any) -> int:
    """The control loop in a process of its own on `cfg.mavlink.connection` (tests, tools): records from
    a queue, stop on `stop_event` or SIGTERM (the handler only sets a flag)."""
    loop = ControlLoop(cfg.control, cfg.mavlink, records, selections, stop_event, progress)
    _install_sigterm(loop)
    return loop.run()
