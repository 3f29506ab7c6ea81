"""Config sections of the controller and the MAVLink link (see flycamd.config for the schema rules)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from flycamd.config import opt, section

MODES = ("gimbal_rate", "gimbal_angle", "vehicle_yaw")
PROFILES = ("ardupilot", "px4")
YAW_METHODS = ("position_target", "condition_yaw")


@dataclass(frozen=True)
class CameraModelSettings:
    """The camera's pinhole model: field of view, or intrinsics measured at a calibration size."""

    hfov_deg: float = opt(
        60.0, "horizontal field of view at the capture resolution, degrees", min=1.0, max=179.0
    )
    vfov_deg: float | None = opt(
        None, "vertical field of view, degrees (null: square pixels, from hfov)", min=1.0, max=179.0
    )
    fx: float | None = opt(
        None, "focal length x in pixels at calib_width (overrides the FOV when set)", min=1.0, max=100000.0
    )
    fy: float | None = opt(
        None, "focal length y in pixels at calib_height (null: same as fx)", min=1.0, max=100000.0
    )
    cx: float | None = opt(
        None, "principal point x in pixels at calib_width (null: image centre)", min=0.0, max=100000.0
    )
    cy: float | None = opt(
        None, "principal point y in pixels at calib_height (null: image centre)", min=0.0, max=100000.0
    )
    calib_width: int = opt(0, "image width the intrinsics refer to (0: the capture width)", min=0, max=20000)
    calib_height: int = opt(
        0, "image height the intrinsics refer to (0: the capture height)", min=0, max=20000
    )


@dataclass(frozen=True)
class PidSettings:
    """PID gains and limits of one axis loop (angular error in, angular rate out)."""

    kp: float = opt(2.0, "proportional gain, (rad/s) per rad of error", min=0.0, max=100.0)
    ki: float = opt(0.2, "integral gain, (rad/s) per rad*s of error", min=0.0, max=100.0)
    kd: float = opt(0.05, "derivative gain, (rad/s) per rad/s of error", min=0.0, max=100.0)
    i_limit_deg_s: float = opt(
        10.0, "anti-windup: the integral term's output is bounded by this, deg/s", min=0.0, max=720.0
    )
    deadband_deg: float = opt(0.5, "errors smaller than this are treated as zero, degrees", min=0.0, max=45.0)
    ff_gain: float = opt(
        1.0, "feed-forward gain on the target's estimated angular velocity", min=0.0, max=2.0
    )


@dataclass(frozen=True)
class SearchSettings:
    """The optional bounded search pattern after the target is lost."""

    enabled: bool = opt(False, "sweep the gimbal yaw around the last known direction after a loss")
    amplitude_deg: float = opt(20.0, "half-width of the yaw sweep, degrees", min=0.0, max=180.0)
    period_s: float = opt(6.0, "period of one full sweep, seconds", min=0.5, max=120.0)
    duration_s: float = opt(12.0, "search time before giving up (then idle), seconds", min=0.0, max=600.0)


@dataclass(frozen=True)
class ControlSettings:
    """How track records become gimbal / yaw commands."""

    enabled: bool = opt(False, "send control commands over MAVLink (starts the control process)")
    mode: str = opt(
        "gimbal_angle",
        "gimbal_angle: absolute angles from the attitude at capture time (a pose: a dead daemon "
        "leaves the gimbal still); gimbal_rate: PID on rates; vehicle_yaw: vehicle yaw rate, gimbal "
        "pitch rate",
        choices=MODES,
    )
    camera: CameraModelSettings = section(CameraModelSettings, "camera model used to turn pixels into angles")
    pid: PidSettings = section(PidSettings, "PID of the rate loops (both axes)")
    search: SearchSettings = section(SearchSettings, "bounded search after a loss")
    command_rate_hz: float = opt(
        20.0, "rate of the command stream, whatever the vision rate, Hz", min=1.0, max=200.0
    )
    max_rate_deg_s: float = opt(60.0, "maximum commanded angular rate per axis, deg/s", min=0.1, max=720.0)
    slew_deg_s2: float = opt(
        240.0, "maximum change of the commanded rate, deg/s per second", min=1.0, max=100000.0
    )
    stale_after_s: float = opt(0.5, "no fresh track record for this long -> zero rates", min=0.05, max=10.0)
    i_reset_gap_s: float = opt(
        0.5, "a gap between measurements longer than this resets the I and D terms", min=0.01, max=10.0
    )
    coast_s: float = opt(
        0.0,
        "after a loss, keep following the predicted motion this long, seconds (0: hold the pose at once; "
        "the re-acquisition gate is in the view's pixels, so a view that moves on after the loss moves "
        "away from where the target is looked for)",
        min=0.0,
        max=30.0,
    )
    coast_decay_s: float = opt(
        0.5, "time constant of the coasting rate's exponential decay, seconds", min=0.01, max=30.0
    )
    lost_hold_s: float = opt(
        2.0, "time in 'lost' (zero rates, hold) before search or idle, seconds", min=0.0, max=600.0
    )
    velocity_filter_s: float = opt(
        0.3, "time constant of the target angular-velocity estimate, seconds", min=0.0, max=10.0
    )
    max_ff_deg_s: float = opt(
        45.0, "bound of the feed-forward (estimated target velocity), deg/s", min=0.0, max=720.0
    )
    attitude_max_age_s: float = opt(
        0.5,
        "gimbal_angle: attitude reports older than this at capture time "
        "are not used (falls back to the rate PID)",
        min=0.01,
        max=10.0,
    )
    pitch_min_deg: float = opt(
        -90.0,
        "lowest commanded gimbal pitch, degrees (the mount's own limit from GIMBAL_MANAGER_INFORMATION "
        "applies too)",
        min=-180.0,
        max=180.0,
    )
    pitch_max_deg: float = opt(
        30.0, "highest commanded gimbal pitch, degrees (and the mount's own limit)", min=-180.0, max=180.0
    )
    yaw_min_deg: float = opt(
        -180.0, "lowest commanded gimbal yaw, degrees (and the mount's own limit)", min=-360.0, max=360.0
    )
    yaw_max_deg: float = opt(
        180.0, "highest commanded gimbal yaw, degrees (and the mount's own limit)", min=-360.0, max=360.0
    )
    deadman_s: float = opt(
        0.15,
        "rate modes: the supervisor's MAVLink relay sends zero rates when the control process sent no "
        "command for this long (dead or hung); must exceed 2 command periods",
        min=0.02,
        max=5.0,
    )
    point_box_size: float = opt(
        0.1,
        "size (fraction of the frame) of the box made from a TRACK_POINT command with radius 0",
        min=0.001,
        max=1.0,
    )
    backoff_on_takeover: bool = opt(
        True,
        "stop commanding while someone else has primary gimbal control "
        "(until a new track command re-enables)",
    )

    def validate(self) -> None:
        """Cross-field rules."""
        if self.pitch_min_deg >= self.pitch_max_deg:
            raise ValueError("pitch_min_deg must be < pitch_max_deg")
        if self.yaw_min_deg >= self.yaw_max_deg:
            raise ValueError("yaw_min_deg must be < yaw_max_deg")
        if self.deadman_s < 2.0 / self.command_rate_hz:
            raise ValueError(
                f"deadman_s {self.deadman_s:g} must be >= 2 command periods "
                f"({2.0 / self.command_rate_hz:g} s)"
            )
        cam = self.camera
        if (cam.cx is not None or cam.cy is not None or cam.fy is not None) and cam.fx is None:
            raise ValueError("camera.fy/cx/cy need camera.fx")


@dataclass(frozen=True)
class MavlinkSettings:
    """The MAVLink connection to the autopilot and ground station."""

    connection: str = opt(
        "udpout:127.0.0.1:14550",
        "pymavlink connection string: udpout:HOST:PORT, "
        "udpin:HOST:PORT, tcp:HOST:PORT or a serial device (/dev/ttyUSB0)",
    )
    baud: int = opt(921600, "baud rate of a serial connection", min=1200, max=12000000)
    profile: str = opt("ardupilot", "autopilot profile (gimbal protocol differences)", choices=PROFILES)
    source_system: int = opt(
        0, "our MAVLink system id (0: adopt the vehicle's from its HEARTBEAT)", min=0, max=255
    )
    source_component: int = opt(191, "our MAVLink component id (191 = onboard computer)", min=1, max=255)
    target_system: int = opt(0, "the vehicle's system id (0: from its HEARTBEAT)", min=0, max=255)
    target_component: int = opt(1, "component id of the gimbal manager (1 = autopilot)", min=0, max=255)
    gimbal_device_id: int = opt(
        0,
        "gimbal_device_id in gimbal commands (0: profile default: ardupilot 1 = first gimbal, px4 0 = all)",
        min=0,
        max=255,
    )
    yaw_method: str = opt(
        "position_target",
        "vehicle_yaw: SET_POSITION_TARGET_LOCAL_NED yaw rate or MAV_CMD_CONDITION_YAW",
        choices=YAW_METHODS,
    )
    heartbeat_rate_hz: float = opt(1.0, "our HEARTBEAT rate, Hz", min=0.1, max=10.0)
    attitude_rate_hz: float = opt(
        50.0, "requested GIMBAL_DEVICE_ATTITUDE_STATUS rate, Hz", min=1.0, max=200.0
    )
    manager_status_rate_hz: float = opt(5.0, "requested GIMBAL_MANAGER_STATUS rate, Hz", min=0.1, max=50.0)
    tracking_status_rate_hz: float = opt(
        5.0, "CAMERA_TRACKING_IMAGE_STATUS rate (0: never), Hz", min=0.0, max=50.0
    )
    link_timeout_s: float = opt(
        3.0, "no vehicle HEARTBEAT for this long -> link down, seconds", min=0.5, max=60.0
    )
    reconnect_s: float = opt(2.0, "delay before reopening a failed connection, seconds", min=0.1, max=60.0)
    signing_key_file: str = opt(
        "",
        "MAVLink 2 signing key file (64 hex chars, or a passphrase whose "
        "SHA-256 is the key); empty: no signing",
    )
    signing_allow_unsigned_telemetry: bool = opt(
        True, "with signing: accept unsigned non-command messages (commands must always be signed)"
    )
    tlog: str = opt("", "record every message in and out to this .tlog file (empty: off)")
    attitude_latency_s: float = opt(
        0.0, "transport delay subtracted from attitude report receive times, s", min=0.0, max=1.0
    )

    def validate(self) -> None:
        """The connection string must be one pymavlink opens; the signing key file must exist."""
        conn = self.connection
        network = re.fullmatch(r"(udpout|udpin|udp|udpbcast|tcp|tcpin):[^:]+:\d{1,5}", conn)
        if not network and not conn.startswith("/") and not re.fullmatch(r"COM\d+", conn):
            raise ValueError(
                f"connection {conn!r}: expected udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, "
                f"tcpin:HOST:PORT or a serial device path"
            )
        if self.signing_key_file and not Path(self.signing_key_file).is_file():
            raise ValueError(f"signing_key_file {self.signing_key_file!r}: no such file")
