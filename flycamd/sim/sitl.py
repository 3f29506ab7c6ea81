"""Real autopilots for tests: ArduCopter SITL and PX4 SITL (from ../shared), a network namespace, a monitor.

The SITL binaries listen on all interfaces, so they run in a network namespace of their own with only
loopback (`netns()`: unshare(CLONE_NEWNET) for the calling thread, `ip link set lo up`, and setns back
afterwards; needs root). Children started inside inherit it.

`Monitor` is an independent pymavlink endpoint on another link of the autopilot: it measures where the
gimbal really is. With ArduPilot's servo gimbal it reads the pan / tilt servo outputs
(SERVO_OUTPUT_RAW, outputs 11 / 10), which are unambiguous across +-180 deg (the attitude report flips
sign at the seam); with PX4, GIMBAL_DEVICE_ATTITUDE_STATUS.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from flycamd.control.geometry import quaternion_to_euler
from flycamd.mavlink import connect, mavlink

logger = logging.getLogger(__name__)

CLONE_NEWNET = 0x40000000
SET_POSE_RETRY_S = 4.0  # Monitor.set_pose sends the pose again after this long without the gimbal there
ARDUPILOT_DAEMON_PORT, ARDUPILOT_MONITOR_PORT, ARDUPILOT_SPARE_PORT = 5762, 5763, 5760
PX4_ONBOARD = "udpin:127.0.0.1:14540"
PX4_GCS = "udpin:127.0.0.1:14550"
# Servo gimbal of gimbal-servo.parm: defaults SERVOn_MIN/MAX 1100/1900 us over MNT1 yaw -180..180 and
# pitch -90..20 deg.
PWM_MIN, PWM_MAX = 1100.0, 1900.0
PAN_RANGE, TILT_RANGE = (-180.0, 180.0), (-90.0, 20.0)


class SitlUnavailable(RuntimeError):
    """The autopilot binary, root or network namespaces are not available here."""


def shared_dir() -> Path:
    """../shared (or FLYCAMD_SHARED)."""
    here = Path(__file__).resolve().parents[2]
    return Path(os.environ.get("FLYCAMD_SHARED", here.parent / "shared"))


@contextlib.contextmanager
def netns() -> Iterator[None]:
    """Run the body (and every process it starts) in a new network namespace with loopback only."""
    if os.geteuid() != 0:
        raise SitlUnavailable("needs root for a network namespace (unshare -n)")
    if shutil.which("ip") is None:
        raise SitlUnavailable("needs the `ip` command (iproute2)")
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    old = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        if libc.unshare(CLONE_NEWNET) != 0:
            raise SitlUnavailable(f"unshare(CLONE_NEWNET) failed: {os.strerror(ctypes.get_errno())}")
        try:
            done = subprocess.run(["ip", "link", "set", "lo", "up"], capture_output=True, text=True)
            if done.returncode != 0:
                raise SitlUnavailable(f"cannot bring up loopback in the namespace: {done.stderr.strip()}")
            yield
        finally:
            libc.setns(old, CLONE_NEWNET)
    finally:
        os.close(old)


class Autopilot:
    """A started SITL process; `stop()` kills it (and reaps it)."""

    def __init__(self, proc: subprocess.Popen, workdir: Path, log: Path) -> None:
        self.proc, self.workdir, self.log = proc, workdir, log

    def stop(self) -> None:
        """Stop the autopilot by its pid."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(3.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(3.0)

    def tail(self, n: int = 20) -> str:
        """The last lines of its log."""
        with contextlib.suppress(OSError):
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        return ""


def start_arducopter(workdir: Path, *extra: str) -> Autopilot:
    """ArduCopter SITL (servo gimbal) as ../shared/sitl/start-sitl runs it, but as our own child."""
    sitl = shared_dir() / "sitl"
    binary = sitl / "arducopter"
    if not binary.is_file():
        raise SitlUnavailable(f"ArduCopter SITL not found at {binary}")
    workdir.mkdir(parents=True, exist_ok=True)
    log = workdir / "sitl.log"
    defaults = f"{sitl / 'copter.parm'},{sitl / 'gimbal-servo.parm'}"
    cmd = [str(binary), "--model", "+", "--speedup", "1", "-I0", "-w", "--home", "47.397742,8.545594,488,0"]
    cmd += ["--serial0", "tcp:0", "--defaults", defaults, *extra]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=workdir, stdout=out, stderr=subprocess.STDOUT)
    return Autopilot(proc, workdir, log)


def _px4_bin(px4: Path) -> Path:
    """PX4's bin folder with working module links: the shared copy may hold them as 3-byte text files."""
    bin_dir = px4 / "bin"
    probe = bin_dir / "px4-param"
    if probe.is_symlink() or os.access(probe, os.X_OK):
        return bin_dir
    shadow = Path(tempfile.mkdtemp(prefix="flycamd-px4bin-"))
    for entry in bin_dir.iterdir():
        if entry.name == "px4":
            (shadow / "px4").symlink_to(entry)
        elif entry.read_bytes()[:8].strip() == b"px4":
            (shadow / entry.name).symlink_to("px4")
        else:
            shutil.copy(entry, shadow / entry.name)
    return shadow


def start_px4(workdir: Path, params: dict[str, str] | None = None) -> Autopilot:
    """PX4 SITL (SIH quadrotor, gimbal manager) as ../shared/px4-sitl/start-px4 runs it."""
    px4 = shared_dir() / "px4-sitl"
    if not (px4 / "bin" / "px4").is_file():
        raise SitlUnavailable(f"PX4 SITL not found at {px4}")
    workdir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.update(
        PATH=f"{_px4_bin(px4)}:{env.get('PATH', '')}",
        PX4_SIM_MODEL="sihsim_quadx",
        PX4_SIMULATOR="sihsim",
        HEADLESS="1",
        PX4_PARAM_MNT_MODE_IN="4",
        PX4_PARAM_MNT_MODE_OUT="0",
        PX4_PARAM_SDLOG_MODE="-1",
    )
    env.update({f"PX4_PARAM_{k}": str(v) for k, v in (params or {}).items()})
    log = workdir / "px4.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            ["px4", "-d", "-w", str(workdir), str(px4 / "etc")],
            cwd=workdir,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    return Autopilot(proc, workdir, log)


class Monitor:
    """An independent MAVLink endpoint that samples where the gimbal (and the vehicle) points."""

    def __init__(self, connection: str, *, servo: bool, timeout_s: float = 40.0) -> None:
        self.servo = servo
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.conn = connect(connection, source_system=250, source_component=190)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        if self.conn.wait_heartbeat(timeout=max(1.0, deadline - time.monotonic())) is None:
            raise SitlUnavailable(f"no HEARTBEAT from the autopilot on {connection}")
        self.samples: list[tuple[float, float, float]] = []  # (t, pan_deg, tilt_deg)
        self.vehicle: list[tuple[float, float]] = []  # (t, vehicle yaw deg)
        self.heartbeat: Any = None
        self.position_ok = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.request_streams()
        self._thread = threading.Thread(target=self._run, name="sitl-monitor", daemon=True)
        self._thread.start()

    def command(self, command: int, *params: float, component: int = 1) -> None:
        """COMMAND_LONG to the autopilot (no wait for the ack)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, component, command, 0, *p)

    def request_streams(self) -> None:
        """Gimbal attitude / servo outputs / vehicle attitude at 20 Hz on this link."""
        for msg_id in (
            mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
            mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS,
            mavlink.MAVLINK_MSG_ID_ATTITUDE,
            mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        ):
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 50000.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except OSError:
                return
            if msg is None:
                continue
            now, kind = time.monotonic(), msg.get_type()
            if kind == "SERVO_OUTPUT_RAW" and self.servo and msg.port == 0:
                pan = _pwm_to_deg(msg.servo11_raw, PAN_RANGE)
                tilt = _pwm_to_deg(msg.servo10_raw, TILT_RANGE)
                with self._lock:
                    self.samples.append((now, pan, tilt))
            elif kind == "GIMBAL_DEVICE_ATTITUDE_STATUS" and not self.servo:
                _, pitch, yaw = quaternion_to_euler(tuple(msg.q))
                with self._lock:
                    self.samples.append((now, math.degrees(yaw), math.degrees(pitch)))
            elif kind == "ATTITUDE":
                with self._lock:
                    self.vehicle.append((now, math.degrees(msg.yaw)))
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.heartbeat = msg
            elif kind == "EKF_STATUS_REPORT":
                self.position_ok = bool(msg.flags & mavlink.EKF_PRED_POS_HORIZ_ABS)
            elif kind == "GPS_RAW_INT":
                pass

    def gimbal(self, t0: float = -math.inf, t1: float = math.inf) -> list[tuple[float, float, float]]:
        """Samples (t, pan_deg, tilt_deg) taken in [t0, t1]."""
        with self._lock:
            return [s for s in self.samples if t0 <= s[0] <= t1]

    def vehicle_yaw(self, t0: float = -math.inf, t1: float = math.inf) -> list[tuple[float, float]]:
        """Vehicle yaw samples (t, deg) in [t0, t1]."""
        with self._lock:
            return [s for s in self.vehicle if t0 <= s[0] <= t1]

    def pan_now(self) -> float | None:
        """The newest pan angle, deg."""
        with self._lock:
            return self.samples[-1][1] if self.samples else None

    def motion(self, t0: float, t1: float) -> float:
        """Largest pan / tilt distance (deg) from the first sample at or after t0 within [t0, t1]."""
        got = self.gimbal(t0, t1)
        if not got:
            return 0.0
        _, p0, q0 = got[0]
        # Servo pan is unambiguous (a swing through the travel shows as such); attitude yaw wraps.
        dist = (lambda a, b: abs(a - b)) if self.servo else (lambda a, b: abs(_wrap_deg(a - b)))
        return max(max(dist(p, p0), abs(q - q0)) for _, p, q in got)

    def wait_for(self, pred: Any, timeout_s: float) -> bool:
        """Poll `pred()` until it is true or the timeout passes."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if pred():
                return True
            time.sleep(0.05)
        return False

    def set_pose(
        self, pitch_deg: float, yaw_deg: float, *, px4: bool = False, timeout_s: float = 20.0
    ) -> None:
        """Point the gimbal (as this endpoint) and wait until it is there, sending the pose again every
        `SET_POSE_RETRY_S` (a busy autopilot may drop a command); AssertionError if it never gets there."""
        deadline = time.monotonic() + timeout_s
        reached = False
        while not reached and time.monotonic() < deadline:
            if px4:
                self.command(mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 250, 190, -1, -1)
                time.sleep(0.2)
                self.command(
                    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, pitch_deg, yaw_deg, math.nan, math.nan
                )
            else:
                for _ in range(3):
                    self.conn.mav.gimbal_manager_set_pitchyaw_send(
                        1, 1, 0, 1, math.radians(pitch_deg), math.radians(yaw_deg), math.nan, math.nan
                    )
                    time.sleep(0.05)
            reached = self.wait_for(
                lambda: self.pan_now() is not None and abs(_wrap_deg(self.pan_now() - yaw_deg)) < 1.0,
                max(0.0, min(SET_POSE_RETRY_S, deadline - time.monotonic())),
            )
        if px4:
            self.command(mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -3, -3, -1, -1)
        if not reached:
            raise AssertionError(f"the gimbal did not reach pan {yaw_deg:.1f} deg within {timeout_s:.0f} s "
                                 f"(pan now {self.pan_now()})")
        time.sleep(0.3)

    def close(self) -> None:
        """Stop sampling and close the connection."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        with contextlib.suppress(OSError):
            self.conn.close()


def _pwm_to_deg(pwm: float, span: tuple[float, float]) -> float:
    lo, hi = span
    return lo + (float(pwm) - PWM_MIN) / (PWM_MAX - PWM_MIN) * (hi - lo)


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0
