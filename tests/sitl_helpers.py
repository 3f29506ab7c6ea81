"""Shared parts of the SITL tests: a static off-centre scene, the daemon config, measurements."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml
from test_control_process import feed, start_control
from test_daemon_run import Daemon

from flycamd.core import Box
from flycamd.mavlink import connect

W, H = 320, 240
HFOV_DEG = 60.0
TARGET = (224.0, 100.0, 40.0, 60.0)  # centre x, centre y, w, h: right of and above the centre
FX = (W / 2) / math.tan(math.radians(HFOV_DEG / 2))
TARGET_YAW_DEG = math.degrees(math.atan((TARGET[0] - W / 2) / FX))  # +13.0: right
TARGET_PITCH_DEG = -math.degrees(math.atan((TARGET[1] - H / 2) / FX))  # +4.1: above


def write_scene(path: Path) -> Path:
    """A looping clip of one still frame: a textured background and a checkered target off-centre."""
    rng = np.random.default_rng(7)
    bg = cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), (0, 0), 3)
    frame = cv2.normalize(bg, None, 40, 200, cv2.NORM_MINMAX)
    cx, cy, w, h = TARGET
    x0, y0 = int(cx - w / 2), int(cy - h / 2)
    yy, xx = np.mgrid[0 : int(h), 0 : int(w)]
    checker = (((yy // 8) + (xx // 8)) % 2 * 200 + 30).astype(np.uint8)
    frame[y0 : y0 + int(h), x0 : x0 + int(w)] = checker[..., None]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (W, H))
    for _ in range(20):
        writer.write(frame)
    writer.release()
    return path


def daemon_config(
    tmp: Path, scene: Path, mode: str, connection: str, profile: str, **sections: dict
) -> Path:
    """A daemon config: the scene looping, KCF on the target, control in `mode` on `connection`."""
    cx, cy, w, h = TARGET
    cfg: dict = {
        "source": {"spec": str(scene), "loop": True},
        "tracker": {"name": "kcf", "initial_box": [(cx - w / 2) / W, (cy - h / 2) / H, w / W, h / H]},
        "reinit": {"auto_acquire": False, "verify_interval_s": 0.0},
        "control": {"enabled": True, "mode": mode, "camera": {"hfov_deg": HFOV_DEG}},
        "mavlink": {"connection": connection, "profile": profile, "tlog": str(tmp / f"{mode}.tlog")},
        "metrics": {"port": 0},
    }
    for name, values in sections.items():
        cfg.setdefault(name, {}).update(values)
    path = tmp / f"daemon-{mode}-{time.monotonic_ns()}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def start_daemon(tmp: Path, config: Path) -> Daemon:
    """`flycamd run --config` in the current network namespace; waits for the metrics port."""
    daemon = Daemon(tmp, ["--config", str(config)])
    daemon.wait_port()
    return daemon


def control_pid(daemon: Daemon, timeout_s: float = 20.0) -> int:
    """The pid of the daemon's running control child."""
    data = daemon.wait_health(lambda d: d["children"].get("control", {}).get("alive"), timeout_s)
    return int(data["children"]["control"]["pid"])


def stop_daemon(daemon: Daemon, sig: int = signal.SIGTERM, timeout_s: float = 5.0) -> int | None:
    """Signal the daemon, wait for its exit, reap leftover children; its exit code."""
    if daemon.proc.poll() is None:
        os.kill(daemon.proc.pid, sig)
    try:
        code = daemon.proc.wait(timeout_s)
    except Exception:  # noqa: BLE001
        daemon.proc.kill()
        code = daemon.proc.wait(5)
    return code


def alive(pids: set[int]) -> list[int]:
    """Those of `pids` that still exist (zombies count as gone)."""
    out = []
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(") ", 1)[1].startswith("Z"):
                    continue
            out.append(pid)
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
    return out


def settle_time(samples: list[tuple[float, float, float]], t0: float, tol_deg: float = 0.3) -> float | None:
    """Seconds after t0 until the gimbal stays within tol of its final position (None: no samples)."""
    after = [s for s in samples if s[0] >= t0]
    if not after:
        return None
    _, pf, qf = after[-1]
    last_moving = t0
    for t, p, q in after:
        if abs(p - pf) > tol_deg or abs(q - qf) > tol_deg:
            last_moving = t
    return last_moving - t0


def commands(tlog: Path, kinds: tuple[str, ...]) -> list[tuple[float, object]]:
    """(time, message) of our outgoing gimbal commands in a control tlog."""
    if not tlog.exists():
        return []
    log = connect(str(tlog))
    out = []
    while True:
        msg = log.recv_match(type=list(kinds))
        if msg is None:
            break
        if msg.get_srcComponent() == 191:
            out.append((msg._timestamp, msg))
    return out


def figure(name: str, value: float | str, unit: str = "") -> None:
    """Print one measured figure (collected for the README table: pytest -s)."""
    text = f"{value:.3f}" if isinstance(value, float) else str(value)
    print(f"\nFIGURE {name}: {text}{(' ' + unit) if unit else ''}", flush=True)


def no_traceback(daemon: Daemon) -> None:
    """The daemon's log holds no Python traceback."""
    assert "Traceback" not in daemon.log(), daemon.log()[-4000:]


def check_turns_then_stops_on_sigterm(mon, daemon: Daemon, t_start: float, label: str) -> None:
    """The gimbal turned right and up toward the target (right of and above the centre); after SIGTERM it
    moves no more than 0.5 deg from 0.1 s to 1.0 s later; FIGURE lines for the README table."""
    got = mon.gimbal(t_start)
    assert got[-1][1] > 4.0  # pan / yaw right: the target is right of centre
    assert max(s[2] for s in got) > 0.5  # tilt / pitch up: the target is above the centre
    time.sleep(0.5)
    t_term = time.monotonic()
    assert stop_daemon(daemon, signal.SIGTERM) == 0
    time.sleep(1.0)
    after = mon.motion(t_term + 0.1, t_term + 1.0)
    figure(f"{label} SIGTERM: motion 0.1-1.0 s after", after, "deg")
    figure(f"{label} SIGTERM: settled after", settle_time(mon.gimbal(t_term - 0.1), t_term), "s")
    assert after < 0.5, f"the gimbal moved {after:.2f} deg after SIGTERM + 0.1 s"
    no_traceback(daemon)


def check_stop_motion_after_the_whole_daemon_is_killed(mon, daemon: Daemon, config: Path, label: str) -> None:
    """SIGKILL of the supervisor (nothing of the daemon survives it) leaves a rate target running; the
    unit's ExecStopPost, `flycamd stop-motion` from a fresh process on the same link, stops it and moves
    the gimbal no more than 0.5 deg from 0.1 s to 1.5 s after it ends; FIGURE lines for the README."""
    pids = {c["pid"] for c in daemon.health()["children"].values() if c["pid"]}
    t_kill = time.monotonic()
    os.kill(daemon.proc.pid, signal.SIGKILL)
    daemon.proc.wait(5)
    time.sleep(0.8)
    left = mon.motion(t_kill + 0.3, t_kill + 0.8)
    figure(f"{label} SIGKILL daemon: motion 0.3-0.8 s after, nobody left", left, "deg")
    assert left > 2.0, f"the gimbal was not left turning ({left:.2f} deg)"
    assert alive(pids) == [], "children outlived the killed supervisor"
    t_post = time.monotonic()
    result = subprocess.run(
        [sys.executable, "-m", "flycamd", "stop-motion", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    t_done = time.monotonic()
    assert result.returncode == 0, result.stderr
    time.sleep(1.5)
    after = mon.motion(t_done + 0.1, t_done + 1.5)
    figure(f"{label} stop-motion after the kill: its run time", t_done - t_post, "s")
    settled = settle_time(mon.gimbal(t_post - 0.1), t_post)
    figure(f"{label} stop-motion after the kill: stopped after its start", settled, "s")
    figure(f"{label} stop-motion after the kill: motion 0.1-1.5 s after it", after, "deg")
    assert after < 0.5, f"still turning {after:.2f} deg after stop-motion: {result.stdout} {result.stderr}"


def check_holds_on_loss(mon, connection: str, profile: str, mode: str, label: str, **control: object) -> None:
    """The control process alone (a real child process on the autopilot's link), fed track records at
    30 fps: the target right of and above the centre until the gimbal has turned toward it, then none,
    the tracker having lost it. By default a lost target is held where it was lost: the gimbal moves no
    more than 0.5 deg from 0.3 s to 2.5 s after the loss. `control`: control settings to override
    (`coast_s=1.0`, coasting on after the loss, fails the check: 8-10 deg); FIGURE lines for the README."""
    proc, records, stop_event, _ = start_control(connection, mode, profile, HFOV_DEG, **control)
    target = Box.from_centre(TARGET[0], TARGET[1], TARGET[2], TARGET[3])
    try:
        start_pan = mon.pan_now() or 0.0
        i = feed(records, 25.0, target, size=(W, H), until=lambda: (mon.pan_now() or 0.0) > start_pan + 4.0)
        assert (mon.pan_now() or 0.0) > start_pan + 4.0, "the gimbal never turned toward the target"
        i = feed(records, 0.5, target, i, (W, H))  # turning steadily: the velocity estimate has the motion
        t_lost = time.monotonic()
        feed(records, 2.5, None, i, (W, H))
        after = mon.motion(t_lost + 0.3, t_lost + 2.5)
        figure(f"{label} target lost: motion 0.3-2.5 s after", after, "deg")
        figure(f"{label} target lost: settled after", settle_time(mon.gimbal(t_lost - 0.1), t_lost), "s")
        assert after < 0.5, f"the gimbal moved {after:.2f} deg after the target was lost"
    finally:
        stop_event.set()
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
