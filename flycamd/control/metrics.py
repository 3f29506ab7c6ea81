"""Prometheus metrics of the controller and the MAVLink link (declared at import, updated from any child)."""

from __future__ import annotations

from flycamd.daemon import telemetry

MESSAGES_SENT = telemetry.counter(
    "flycamd_mavlink_messages_sent_total", "MAVLink messages sent, by type", ("type",)
)
MESSAGES_RECEIVED = telemetry.counter(
    "flycamd_mavlink_messages_received_total", "MAVLink messages received, by type", ("type",)
)
COMMAND_ACKS = telemetry.counter(
    "flycamd_mavlink_command_acks_total",
    "COMMAND_ACKs, by direction (sent / received), command and result",
    ("direction", "command", "result"),
)
SIGNING_REJECTED = telemetry.counter(
    "flycamd_mavlink_signing_rejected_total", "incoming commands rejected because unsigned or wrongly signed"
)
LINK_UP = telemetry.gauge("flycamd_mavlink_link_up", "1 while the vehicle's HEARTBEAT is fresh, else 0")
HEARTBEAT_AGE = telemetry.gauge(
    "flycamd_mavlink_heartbeat_age_seconds", "seconds since the vehicle's last HEARTBEAT"
)
RELAY_ZEROS = telemetry.counter(
    "flycamd_mavlink_relay_zero_total",
    "zero-rate stops sent by the supervisor's relay because the control process stopped commanding",
    ("stream",),
)
RECONNECTS = telemetry.counter("flycamd_mavlink_reconnects_total", "MAVLink connection reopenings")
CONTROL_STATE = telemetry.gauge(
    "flycamd_control_state", "control state machine: 1 for the current state, 0 for the others", ("state",)
)
STATE_CHANGES = telemetry.counter(
    "flycamd_control_state_changes_total", "control state transitions, by new state", ("state",)
)
ANGULAR_ERROR = telemetry.histogram(
    "flycamd_control_angular_error_radians",
    "angular distance of the target from the optical axis, per good record",
    buckets=(0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0),
)
COMMANDED_RATE = telemetry.gauge(
    "flycamd_control_commanded_rate_radians_per_second",
    "last commanded angular rate, by axis (gimbal_pitch, gimbal_yaw, vehicle_yaw)",
    ("axis",),
)
COMMANDED_ANGLE = telemetry.gauge(
    "flycamd_control_commanded_angle_radians",
    "last commanded gimbal angle (gimbal_angle mode), by axis",
    ("axis",),
)
FRAME_TO_COMMAND = telemetry.histogram(
    "flycamd_frame_to_command_seconds", "from a frame's capture to the first command computed from it"
)
STALE_STREAM = telemetry.counter(
    "flycamd_control_stale_stream_total", "times the track stream went stale and rates were zeroed"
)
