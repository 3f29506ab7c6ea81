"""Autopilot profiles: the known differences between ArduPilot and PX4 in the gimbal v2 protocol.

ArduPilot (measured on ArduCopter 4.7-dev SITL with a servo gimbal):
- GIMBAL_MANAGER_SET_PITCHYAW carries either both angles or both rates, never a mix; for rates the angle
  fields must be NaN (rates with angles 0 are taken as "go to angle 0", and still acknowledged); a
  message with all four fields set is silently ignored;
- gimbal_device_id 1 addresses the first gimbal;
- taking control with MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE is accepted but not required;
- rate targets never time out: the gimbal turns until told 0.
PX4 (measured on PX4 SITL main 2026-03, SIH quadrotor, gimbal manager with MNT_MODE_IN=4):
- GIMBAL_MANAGER_SET_PITCHYAW is not handled at all (silently dropped): angles and rates go as
  GIMBAL_MANAGER_SET_ATTITUDE (quaternion of (0, pitch, yaw), or a NaN quaternion with angular
  velocity y = pitch rate, z = yaw rate, rad/s);
- a sender must first take primary control with MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE (p1, p2 = its own
  sysid / compid), else commands are denied / ignored;
- rate targets time out by themselves (~2 s) and MNT_TAU (default 0.3 s) smooths rates heavily;
- gimbal_device_id 0 addresses all gimbals (the default one).
- vehicle yaw: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED with type mask 1479 (zero velocity =
  hold position, yaw rate) is flown as commanded in OFFBOARD; PX4 switches to OFFBOARD only while such a
  stream is already flowing, so the px4 profile streams it in every mode (PX4 ignores it outside
  OFFBOARD); when the stream stops for COM_OF_LOSS_T (1 s) PX4 leaves OFFBOARD for its failsafe (RTL
  in SITL without RC). The last setpoint holds until then: the relay's dead-man zero stops the turn.
Both: guided/offboard mode (for vehicle yaw) is read from the HEARTBEAT's custom mode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from flycamd.mavlink import mavlink

# ArduPilot GUIDED custom_mode per vehicle family (Copter 4, Plane 15, Rover 15).
_ARDUPILOT_GUIDED = {"copter": 4, "plane": 15, "rover": 15, "sub": 4}
_PX4_MAIN_MODE_OFFBOARD = 6
_FIXED_WING = {
    mavlink.MAV_TYPE_FIXED_WING,
    mavlink.MAV_TYPE_VTOL_DUOROTOR,
    mavlink.MAV_TYPE_VTOL_QUADROTOR,
    mavlink.MAV_TYPE_VTOL_TILTROTOR,
}
_GROUND = {mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_TYPE_SURFACE_BOAT}


@dataclass(frozen=True)
class Profile:
    """What differs between autopilots, as data."""

    name: str
    autopilot: int  # MAV_AUTOPILOT_* the profile expects in HEARTBEATs
    gimbal_device_id: int  # the first / default gimbal
    requires_configure: bool  # must take primary control before commanding
    set_pitchyaw_flags: int  # flags of the gimbal message (0: yaw follows the vehicle)
    gimbal_message: str = "set_pitchyaw"  # "set_pitchyaw" (GIMBAL_MANAGER_SET_PITCHYAW) or "set_attitude"
    rate_timeout_s: float | None = None  # the autopilot stops a rate target by itself after this
    # Vehicle yaw setpoints stream in any mode: PX4 enters OFFBOARD only while a setpoint stream (>2 Hz)
    # is already flowing, and ignores setpoints outside OFFBOARD. ArduPilot: sent only while GUIDED.
    stream_setpoints_before_mode: bool = False

    def is_guided(self, heartbeat: Any) -> bool:
        """True if the HEARTBEAT says the vehicle accepts external setpoints (GUIDED / OFFBOARD)."""
        if not heartbeat.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return False
        if self.name == "px4":
            return (heartbeat.custom_mode >> 16) & 0xFF == _PX4_MAIN_MODE_OFFBOARD
        if heartbeat.type in _FIXED_WING:
            family = "plane"
        elif heartbeat.type in _GROUND:
            family = "rover"
        elif heartbeat.type == mavlink.MAV_TYPE_SUBMARINE:
            family = "sub"
        else:
            family = "copter"
        return heartbeat.custom_mode == _ARDUPILOT_GUIDED[family]

    def guided_custom_mode(self, vehicle_type: int) -> int:
        """The custom_mode value of GUIDED / OFFBOARD (used by the simulator)."""
        if self.name == "px4":
            return _PX4_MAIN_MODE_OFFBOARD << 16
        return 15 if vehicle_type in _FIXED_WING | _GROUND else 4


PROFILES = {
    "ardupilot": Profile(
        "ardupilot",
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        gimbal_device_id=1,
        requires_configure=False,
        set_pitchyaw_flags=0,
    ),
    "px4": Profile(
        "px4",
        mavlink.MAV_AUTOPILOT_PX4,
        gimbal_device_id=0,
        requires_configure=True,
        set_pitchyaw_flags=0,
        gimbal_message="set_attitude",
        rate_timeout_s=2.0,
        stream_setpoints_before_mode=True,
    ),
}


def get_profile(name: str) -> Profile:
    """The profile called `name` (ValueError if unknown)."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown autopilot profile {name!r} (known: {', '.join(PROFILES)})") from None
