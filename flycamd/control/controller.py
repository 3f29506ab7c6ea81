"""The controller core: track records in, one command per tick out (no I/O, no threads, no clock).

`Controller.step(record | None, now) -> Command` is called at the fixed command rate by the control loop;
`now` and every `TrackRecord.capture_ts` are on the same monotonic clock.

Target-loss state machine::

    idle --good record--> tracking --record without box--> coasting --coast_s--> lost
                                   (coast_s 0, the default: tracking --record without box--> lost)
    lost --lost_hold_s--> search (if enabled, bounded: duration_s) --> idle      (else lost -> idle)
    any state --good record--> tracking;  tracking/coasting/search --stale stream--> lost (zero rates)
    any state --pilot takeover--> backoff (send nothing) --enable()--> idle
    any state --disable() (ground-station stop)--> idle, and stays idle until enable()

In `gimbal_angle` mode every command is a pose (or zero rates): tracking, coasting and search all
command angles, so a controller that dies leaves the gimbal holding its last pose. Yaw is continuous:
the equivalent angle nearest the previous command (or the attitude), clamped to the mount's limits,
so a target path across +-180 deg never swings the gimbal through its travel.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

from flycamd.control.geometry import Attitude, AttitudeHistory, CameraModel, wrap_pi
from flycamd.control.pid import Pid, SlewLimiter, clamp
from flycamd.control.settings import ControlSettings
from flycamd.core import TrackRecord

NAN = float("nan")
IDLE_ZERO_S = 1.0  # zero rates keep being sent this long after entering idle, then nothing
MAX_TRANSITIONS = 256  # transitions kept (the total is counted in `n_transitions`)
LIMIT_MARGIN_RAD = math.radians(0.5)  # rate modes: no rate further into a limit closer than this


class ControlState(enum.StrEnum):
    """State of the target-loss state machine."""

    IDLE = "idle"
    TRACKING = "tracking"
    COASTING = "coasting"
    LOST = "lost"
    SEARCH = "search"
    BACKOFF = "backoff"


STATE_CODES = {s: i for i, s in enumerate(ControlState)}


class CommandKind(enum.StrEnum):
    """What a command asks of the link."""

    RATES = "rates"  # gimbal pitch/yaw rates (angles NaN)
    ANGLES = "angles"  # gimbal pitch/yaw angles (rates NaN)
    NONE = "none"  # send nothing (someone else has control, or idle for long)


@dataclass(frozen=True, slots=True)
class Command:
    """One tick's output. Angles in rad (vehicle frame, pitch up / yaw right positive), rates in rad/s."""

    kind: CommandKind
    state: ControlState
    pitch_rad: float = NAN
    yaw_rad: float = NAN
    pitch_rate_rad_s: float = NAN
    yaw_rate_rad_s: float = NAN
    vehicle_yaw_rate_rad_s: float | None = None  # vehicle_yaw mode only
    error_rad: tuple[float, float] | None = None  # (yaw, pitch) error of the newest good record

    @classmethod
    def zero(cls, state: ControlState, vehicle_yaw: bool = False) -> Command:
        """Zero rates (the safe command)."""
        return cls(
            CommandKind.RATES,
            state,
            pitch_rate_rad_s=0.0,
            yaw_rate_rad_s=0.0,
            vehicle_yaw_rate_rad_s=0.0 if vehicle_yaw else None,
        )

    @property
    def is_zero(self) -> bool:
        """True for a zero-rate command."""
        return (
            self.kind is CommandKind.RATES
            and self.pitch_rate_rad_s == 0.0
            and self.yaw_rate_rad_s == 0.0
            and not self.vehicle_yaw_rate_rad_s
        )


@dataclass(frozen=True, slots=True)
class MountLimits:
    """The gimbal's travel, rad (vehicle frame; pitch up / yaw right positive)."""

    pitch_min: float = -math.pi / 2
    pitch_max: float = math.pi / 2
    yaw_min: float = -math.pi
    yaw_max: float = math.pi

    def intersect(self, other: MountLimits) -> MountLimits:
        """The limits that satisfy both (an empty range keeps ours)."""
        pmin, pmax = max(self.pitch_min, other.pitch_min), min(self.pitch_max, other.pitch_max)
        ymin, ymax = max(self.yaw_min, other.yaw_min), min(self.yaw_max, other.yaw_max)
        if pmin >= pmax:
            pmin, pmax = self.pitch_min, self.pitch_max
        if ymin >= ymax:
            ymin, ymax = self.yaw_min, self.yaw_max
        return MountLimits(pmin, pmax, ymin, ymax)

    def clamp_pitch(self, pitch: float) -> float:
        """Pitch inside the limits."""
        return min(self.pitch_max, max(self.pitch_min, pitch))

    def clamp_yaw(self, yaw: float) -> float:
        """Yaw inside the limits."""
        return min(self.yaw_max, max(self.yaw_min, yaw))


def continuous_yaw(desired: float, reference: float, limits: MountLimits) -> float:
    """The equivalent of `desired` nearest `reference` (no jump across +-180), clamped to the limits."""
    return limits.clamp_yaw(reference + wrap_pi(desired - reference))


def is_good(record: TrackRecord) -> bool:
    """A record that measures the target: tracker ok with a box of positive area."""
    return record.ok and record.box is not None and record.box.area > 0


class Controller:
    """Track records -> gimbal / vehicle commands, with the target-loss state machine."""

    def __init__(
        self,
        cfg: ControlSettings,
        *,
        gimbal: AttitudeHistory | None = None,
        vehicle: AttitudeHistory | None = None,
    ) -> None:
        self.cfg = cfg
        self.gimbal = gimbal if gimbal is not None else AttitudeHistory()
        self.vehicle = vehicle if vehicle is not None else AttitudeHistory()
        max_rate = math.radians(cfg.max_rate_deg_s)
        p = cfg.pid
        self.pids = {
            axis: Pid(
                p.kp,
                p.ki,
                p.kd,
                i_limit=math.radians(p.i_limit_deg_s),
                deadband=math.radians(p.deadband_deg),
                max_output=max_rate,
                reset_gap_s=cfg.i_reset_gap_s,
            )
            for axis in ("yaw", "pitch")
        }
        self.slews = {axis: SlewLimiter(math.radians(cfg.slew_deg_s2)) for axis in ("yaw", "pitch")}
        self.state = ControlState.IDLE
        self.enabled = True
        self.takeover = False
        self._state_since = -math.inf
        self._last_tick: float | None = None
        self._last_rx: float | None = None  # local time of the newest record
        self._last_good: TrackRecord | None = None
        self._error: tuple[float, float] | None = None
        self._rate_cmd = (0.0, 0.0)  # (yaw, pitch) rad/s from the PID
        self._angle_cmd: tuple[float, float] | None = None  # (yaw, pitch) rad
        self._lead_from: float = 0.0
        self._velocity = (0.0, 0.0)  # target angular velocity estimate (yaw, pitch), rad/s
        self._last_world: tuple[float, float, float] | None = None  # (t, yaw, pitch) of the target
        self._error_prev: tuple[float, float] | None = None
        self._search_centre = 0.0
        self._stale = False
        self.transitions: deque[tuple[float, ControlState, ControlState, str]] = deque(maxlen=MAX_TRANSITIONS)
        self.n_transitions = 0  # every transition ever made (the deque keeps the newest)
        self.config_limits = MountLimits(
            math.radians(cfg.pitch_min_deg),
            math.radians(cfg.pitch_max_deg),
            math.radians(cfg.yaw_min_deg),
            math.radians(cfg.yaw_max_deg),
        )
        self.limits = self.config_limits
        self.commanded = AttitudeHistory(maxlen=64)  # our own angle commands (gimbal_angle without reports)
        self._yaw_ref: float | None = None  # the last commanded yaw (continuous)
        self._pose: tuple[float, float] | None = None  # (yaw, pitch) of the last angle command

    def set_mount_limits(self, reported: MountLimits | None) -> None:
        """The limits the gimbal reported (GIMBAL_MANAGER_INFORMATION), intersected with the config."""
        self.limits = self.config_limits if reported is None else self.config_limits.intersect(reported)

    def recent_transitions(self, since: int) -> list[tuple[float, ControlState, ControlState, str]]:
        """Transitions made after the first `since` ones (at most the newest MAX_TRANSITIONS)."""
        n_new = min(self.n_transitions - since, len(self.transitions))
        return list(self.transitions)[len(self.transitions) - n_new :] if n_new > 0 else []

    @property
    def last_error(self) -> tuple[float, float] | None:
        """(yaw, pitch) angular error of the newest good record, rad."""
        return self._error

    @property
    def last_good(self) -> TrackRecord | None:
        """The newest record that measured the target."""
        return self._last_good

    # --- inputs ---------------------------------------------------------------------------------------
    def enable(self, now: float) -> None:
        """Re-enable after a ground-station stop or a pilot takeover (a new track command)."""
        self.enabled = True
        self.takeover = False
        if self.state is ControlState.BACKOFF:
            self._set_state(ControlState.IDLE, now, "re-enabled")

    def disable(self, now: float) -> None:
        """Ground-station stop: zero rates, idle until enable()."""
        self.enabled = False
        self._set_state(ControlState.IDLE, now, "stopped by ground station")

    def set_takeover(self, taken: bool, now: float) -> None:
        """Someone else has primary control of the gimbal (True) or nobody / we do (False)."""
        if taken and not self.takeover and self.cfg.backoff_on_takeover:
            self.takeover = True
            self._set_state(ControlState.BACKOFF, now, "pilot took over")

    def observe(self, record: TrackRecord, now: float) -> None:
        """Take one track record (call for every record, oldest first)."""
        self._last_rx = now
        if self.state is ControlState.BACKOFF or not self.enabled:
            return
        if is_good(record):
            self._measure(record, now)
            if self.state is not ControlState.TRACKING:
                self._set_state(ControlState.TRACKING, now, "target in view")
        elif self.state is ControlState.TRACKING:  # coast_s 0 (the default): hold at once
            coasting = self.cfg.coast_s > 0
            self._set_state(ControlState.COASTING if coasting else ControlState.LOST, now,
                            "target lost by the tracker")

    # --- output ---------------------------------------------------------------------------------------
    def step(self, record: TrackRecord | None, now: float) -> Command:
        """Observe `record` (if any) and return the command for this tick."""
        if record is not None:
            self.observe(record, now)
        dt = 1.0 / self.cfg.command_rate_hz if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        self._advance(now)
        cmd = self._command(now, dt)
        if cmd.kind is not CommandKind.RATES or cmd.is_zero:
            for slew in self.slews.values():
                slew.reset(0.0)
        return cmd

    # --- internals ------------------------------------------------------------------------------------
    def _set_state(self, new: ControlState, now: float, reason: str) -> None:
        if new is self.state:
            return
        self.transitions.append((now, self.state, new, reason))
        self.n_transitions += 1
        self.state = new
        self._state_since = now
        if new is not ControlState.TRACKING:
            self._angle_cmd = None
        if new in (ControlState.IDLE, ControlState.BACKOFF):
            self._yaw_ref = None  # someone else may move the gimbal: re-read the attitude next time
            self._pose = None
        if new in (ControlState.LOST, ControlState.IDLE, ControlState.BACKOFF):
            for pid in self.pids.values():
                pid.reset()
            self._rate_cmd = (0.0, 0.0)
            if new is not ControlState.LOST:
                self._velocity = (0.0, 0.0)
                self._last_world = None
        if new is ControlState.SEARCH:
            latest = self.gimbal.latest()
            if self._pose is not None:
                self._search_centre = self._pose[0]
            else:
                self._search_centre = latest.yaw_rad if latest else 0.0

    def _is_stale(self, now: float) -> bool:
        if self._last_rx is None or now - self._last_rx > self.cfg.stale_after_s:
            return True
        good = self._last_good
        return (
            self.state is ControlState.TRACKING
            and good is not None
            and now - good.capture_ts > self.cfg.stale_after_s
        )

    def _advance(self, now: float) -> None:
        """Time-driven transitions."""
        cfg, state, since = self.cfg, self.state, now - self._state_since
        stale = self._is_stale(now)
        if stale and state in (ControlState.TRACKING, ControlState.COASTING, ControlState.SEARCH):
            self._set_state(ControlState.LOST, now, "track stream stale")
        elif state is ControlState.COASTING and since > cfg.coast_s:
            self._set_state(ControlState.LOST, now, "coasting timed out")
        elif state is ControlState.LOST and since > cfg.lost_hold_s:
            if cfg.search.enabled and not stale and cfg.search.duration_s > 0:
                self._set_state(ControlState.SEARCH, now, "searching")
            else:
                self._set_state(ControlState.IDLE, now, "gave up")
        elif state is ControlState.SEARCH and since > cfg.search.duration_s:
            self._set_state(ControlState.IDLE, now, "search finished")

    def _measure(self, record: TrackRecord, now: float) -> None:
        """Update errors, the velocity estimate and the loop outputs from a good record.

        The rate loops act on the error *now*: the measured error minus how far the camera turned
        between the frame's capture and now (from the attitude reports; without them, the measured
        error). This keeps the capture-to-command delay out of the loop, so the loop stays stable when
        the tracker lags."""
        assert record.box is not None
        cam = CameraModel.from_settings(self.cfg.camera, record.width, record.height)
        u, v = record.box.centre()
        ex, ey = cam.angular_error(u, v)
        tc = record.capture_ts
        self._error = (ex, ey)
        pan = self._pan_at(tc)
        self._update_velocity(tc, ex, ey, pan)
        ff_gain = self.cfg.pid.ff_gain
        ff = (ff_gain * self._velocity[0], ff_gain * self._velocity[1])
        ex_now, ey_now = ex, ey
        pan_now = self._pan_at(now) if pan is not None else None
        if pan is not None and pan_now is not None:
            ex_now = ex - wrap_pi(pan_now.yaw_rad - pan.yaw_rad)
            ey_now = ey - (pan_now.pitch_rad - pan.pitch_rad)
        yaw_out = self.pids["yaw"].update(ex_now, tc, ff[0])
        pitch_out = self.pids["pitch"].update(ey_now, tc, ff[1])
        self._rate_cmd = (yaw_out, pitch_out)
        self._last_good = record
        self._angle_cmd = None
        if self.cfg.mode == "gimbal_angle" and pan is None:
            pan = self.commanded.at(tc, self.cfg.attitude_max_age_s)  # our own poses stand in for reports
        if self.cfg.mode == "gimbal_angle" and pan is not None:
            db = math.radians(self.cfg.pid.deadband_deg)
            ex_d = 0.0 if abs(ex) < db else ex
            ey_d = 0.0 if abs(ey) < db else ey
            self._angle_cmd = (wrap_pi(pan.yaw_rad + ex_d), pan.pitch_rad + ey_d)
            self._lead_from = tc

    def _pan_at(self, t: float) -> Attitude | None:
        """Where the camera pointed at time t: gimbal (plus vehicle yaw in vehicle_yaw mode)."""
        max_age = self.cfg.attitude_max_age_s
        g = self.gimbal.at(t, max_age)
        if self.cfg.mode != "vehicle_yaw":
            return g
        veh = self.vehicle.at(t, max_age)
        if veh is None:
            return None
        pitch = g.pitch_rad if g else 0.0
        yaw = veh.yaw_rad + (g.yaw_rad if g else 0.0)
        return Attitude(t, pitch, yaw)

    def _update_velocity(self, tc: float, ex: float, ey: float, pan: Attitude | None) -> None:
        """Low-pass estimate of the target's angular velocity (world = camera pointing + error).

        Without attitude reports the pointing change is taken from our own commanded rates."""
        if pan is not None:
            world = (tc, pan.yaw_rad + ex, pan.pitch_rad + ey)
        elif self._last_world is not None and self._error_prev is not None:
            t0, y0, p0 = self._last_world
            dt = tc - t0
            old_err = self._error_prev
            world = (
                tc,
                y0 + (ex - old_err[0]) + self._rate_cmd[0] * dt,
                p0 + (ey - old_err[1]) + self._rate_cmd[1] * dt,
            )
        else:
            world = (tc, ex, ey)
        self._error_prev = (ex, ey)
        prev, self._last_world = self._last_world, world
        if prev is None or not (0.0 < tc - prev[0] <= self.cfg.i_reset_gap_s):
            self._velocity = (0.0, 0.0)
            return
        dt = tc - prev[0]
        meas = (wrap_pi(world[1] - prev[1]) / dt, (world[2] - prev[2]) / dt)
        alpha = dt / (self.cfg.velocity_filter_s + dt)
        bound = math.radians(self.cfg.max_ff_deg_s)
        self._velocity = tuple(
            clamp(v + alpha * (m - v), bound)  # type: ignore[assignment]
            for v, m in zip(self._velocity, meas, strict=True)
        )

    def _rates(self, yaw_rate: float, pitch_rate: float, dt: float) -> tuple[float, float]:
        limit = math.radians(self.cfg.max_rate_deg_s)
        return (
            self.slews["yaw"].step(clamp(yaw_rate, limit), dt),
            self.slews["pitch"].step(clamp(pitch_rate, limit), dt),
        )

    def _into_limits(self, yaw_rate: float, pitch_rate: float) -> tuple[float, float]:
        """Rate modes: no rate that drives the gimbal further into a limit it is at."""
        at = self.gimbal.latest()
        if at is None:
            return yaw_rate, pitch_rate
        lim, m = self.limits, LIMIT_MARGIN_RAD
        if (pitch_rate > 0 and at.pitch_rad >= lim.pitch_max - m) or (
            pitch_rate < 0 and at.pitch_rad <= lim.pitch_min + m
        ):
            pitch_rate = 0.0
        full_circle = lim.yaw_max - lim.yaw_min >= 2 * math.pi - 1e-6
        if (
            self.cfg.mode == "gimbal_rate"
            and not full_circle
            and (
                (yaw_rate > 0 and at.yaw_rad >= lim.yaw_max - m)
                or (yaw_rate < 0 and at.yaw_rad <= lim.yaw_min + m)
            )
        ):
            yaw_rate = 0.0
        return yaw_rate, pitch_rate

    def _rate_command(self, yaw_rate: float, pitch_rate: float, dt: float) -> Command:
        yaw_rate, pitch_rate = self._rates(yaw_rate, pitch_rate, dt)
        yaw_rate, pitch_rate = self._into_limits(yaw_rate, pitch_rate)
        if self.cfg.mode == "vehicle_yaw":
            return Command(
                CommandKind.RATES,
                self.state,
                pitch_rate_rad_s=pitch_rate,
                yaw_rate_rad_s=0.0,
                vehicle_yaw_rate_rad_s=yaw_rate,
                error_rad=self._error,
            )
        return Command(
            CommandKind.RATES,
            self.state,
            pitch_rate_rad_s=pitch_rate,
            yaw_rate_rad_s=yaw_rate,
            error_rad=self._error,
        )

    def _command(self, now: float, dt: float) -> Command:
        state, cfg = self.state, self.cfg
        vehicle = cfg.mode == "vehicle_yaw"
        if state is ControlState.BACKOFF:
            return Command(CommandKind.NONE, state)
        if state is ControlState.IDLE:
            if now - self._state_since > IDLE_ZERO_S:
                return Command(CommandKind.NONE, state)
            return Command.zero(state, vehicle)
        if state is ControlState.LOST:
            return Command.zero(state, vehicle)
        if cfg.mode == "gimbal_angle":
            return self._pose_command(now, dt)
        if state is ControlState.TRACKING:
            return self._rate_command(*self._rate_cmd, dt)
        if state is ControlState.COASTING:
            decay = math.exp(-(now - self._state_since) / cfg.coast_decay_s)
            return self._rate_command(self._velocity[0] * decay, self._velocity[1] * decay, dt)
        # SEARCH: yaw sweeps sinusoidally +-amplitude around the direction at the start of the search.
        s = cfg.search
        omega = 2.0 * math.pi / s.period_s
        t = now - self._state_since
        yaw_rate = math.radians(s.amplitude_deg) * omega * math.cos(omega * t)
        return self._rate_command(yaw_rate, 0.0, dt)

    def _angles(self, yaw: float, pitch: float, now: float) -> Command:
        """An angle command: continuous yaw within the limits, pitch clamped; remembered as our pose."""
        ref = self._yaw_ref
        if ref is None:
            latest = self.gimbal.latest()
            ref = latest.yaw_rad if latest is not None else 0.0
        yaw = continuous_yaw(yaw, ref, self.limits)
        pitch = self.limits.clamp_pitch(pitch)
        self._yaw_ref = yaw
        self._pose = (yaw, pitch)
        self.commanded.add(Attitude(now, pitch, yaw))
        return Command(CommandKind.ANGLES, self.state, pitch_rad=pitch, yaw_rad=yaw, error_rad=self._error)

    def _pose_command(self, now: float, dt: float) -> Command:
        """gimbal_angle: a pose in every state that moves the gimbal (never a rate: safe if we die)."""
        cfg, state = self.cfg, self.state
        if state is ControlState.TRACKING:
            if self._angle_cmd is None:  # no attitude (nor own pose) near the capture time yet
                return Command.zero(state)
            lead = min(max(0.0, now - self._lead_from), cfg.stale_after_s)
            yaw = self._angle_cmd[0] + cfg.pid.ff_gain * self._velocity[0] * lead
            pitch = self._angle_cmd[1] + cfg.pid.ff_gain * self._velocity[1] * lead
            return self._angles(yaw, pitch, now)
        if self._pose is None:
            return Command.zero(state)
        if state is ControlState.COASTING:
            # Follow the predicted motion as a pose: the decaying velocity integrated since the loss.
            gain = math.exp(-(now - self._state_since) / cfg.coast_decay_s)
            yaw0, pitch0 = self._pose
            return self._angles(
                yaw0 + self._velocity[0] * gain * dt, pitch0 + self._velocity[1] * gain * dt, now
            )
        s = cfg.search  # SEARCH: the yaw pose sweeps +-amplitude around the direction at the start
        omega = 2.0 * math.pi / s.period_s
        yaw = self._search_centre + math.radians(s.amplitude_deg) * math.sin(
            omega * (now - self._state_since)
        )
        return self._angles(yaw, self._pose[1], now)
