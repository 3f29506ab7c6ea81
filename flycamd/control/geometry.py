"""Pinhole geometry: pixel offsets to angles, attitude history, quaternions.

Sign conventions follow the MAVLink gimbal protocol: yaw positive to the right, pitch positive up.
A target right of the image centre gives a positive yaw error; above the centre, a positive pitch error.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from dataclasses import dataclass

from flycamd.control.settings import CameraModelSettings


@dataclass(frozen=True, slots=True)
class CameraModel:
    """Pinhole intrinsics at one image size (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, vfov_deg: float | None = None) -> CameraModel:
        """Intrinsics from the field of view; square pixels when vfov_deg is None."""
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        fy = fx if vfov_deg is None else (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        return cls(width, height, fx, fy, width / 2.0, height / 2.0)

    @classmethod
    def from_settings(cls, cam: CameraModelSettings, width: int, height: int) -> CameraModel:
        """The model for a capture of width x height from the config (intrinsics scaled to that size)."""
        if cam.fx is None:
            return cls.from_fov(width, height, cam.hfov_deg, cam.vfov_deg)
        sx = width / cam.calib_width if cam.calib_width else 1.0
        sy = height / cam.calib_height if cam.calib_height else 1.0
        fy = cam.fx if cam.fy is None else cam.fy
        cx = width / 2.0 if cam.cx is None else cam.cx * sx
        cy = height / 2.0 if cam.cy is None else cam.cy * sy
        return cls(width, height, cam.fx * sx, fy * sy, cx, cy)

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view, degrees."""
        return math.degrees(2.0 * math.atan((self.width / 2.0) / self.fx))

    def angular_error(self, u: float, v: float) -> tuple[float, float]:
        """(yaw_error_rad, pitch_error_rad) of pixel (u, v) from the optical axis."""
        return math.atan((u - self.cx) / self.fx), -math.atan((v - self.cy) / self.fy)

    def pixel(self, yaw_rad: float, pitch_rad: float) -> tuple[float, float]:
        """The pixel (u, v) seen at the given angles off the optical axis (inverse of angular_error)."""
        return self.cx + self.fx * math.tan(yaw_rad), self.cy - self.fy * math.tan(pitch_rad)


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) from ZYX Euler angles in radians (MAVLink's convention)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quaternion_to_euler(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians from (w, x, y, z)."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass(frozen=True, slots=True)
class Attitude:
    """Gimbal attitude (vehicle frame) at a local monotonic time."""

    t: float
    pitch_rad: float
    yaw_rad: float


class AttitudeHistory:
    """Recent attitude reports, interpolated at a past time (e.g. a frame's capture time).

    Thread-safe: the MAVLink receive thread adds while the control thread reads (a lock guards the
    deque; readers work on a snapshot, so an append can never mutate it under their iteration)."""

    def __init__(self, maxlen: int = 512) -> None:
        self._samples: deque[Attitude] = deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, sample: Attitude) -> None:
        """Append a report; out-of-order reports are dropped."""
        with self._lock:
            if self._samples and sample.t <= self._samples[-1].t:
                return
            self._samples.append(sample)

    def latest(self) -> Attitude | None:
        """The newest report, or None."""
        with self._lock:
            return self._samples[-1] if self._samples else None

    def snapshot(self) -> tuple[Attitude, ...]:
        """The reports held now, oldest first (a private copy)."""
        with self._lock:
            return tuple(self._samples)

    def at(self, t: float, max_age_s: float) -> Attitude | None:
        """Attitude at time t: linear interpolation between reports, or the nearest report if it is within
        max_age_s of t (no extrapolation beyond that); None if no report is close enough."""
        samples = self.snapshot()
        if not samples:
            return None
        times = [s.t for s in samples]
        i = bisect.bisect_left(times, t)
        if i == 0:
            first = samples[0]
            return first if first.t - t <= max_age_s else None
        if i == len(samples):
            last = samples[-1]
            return last if t - last.t <= max_age_s else None
        a, b = samples[i - 1], samples[i]
        if b.t - a.t > 2 * max_age_s:
            return None
        f = (t - a.t) / (b.t - a.t)
        return Attitude(
            t, a.pitch_rad + f * (b.pitch_rad - a.pitch_rad), a.yaw_rad + f * wrap_pi(b.yaw_rad - a.yaw_rad)
        )
