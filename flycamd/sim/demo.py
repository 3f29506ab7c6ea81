"""The closed-loop rig: fake autopilot + virtual camera + tracker + controller, and how well it centres.

`run_closed_loop_demo(...)` starts the fake autopilot on loopback, a virtual camera whose viewport
follows the simulated gimbal over a wide clip (the synthetic scene by default, or a real clip), and
either the daemon pipeline (`flycamd run` as a subprocess with control enabled, `use_daemon=True`) or
an in-process pipeline (the daemon's tracker-run loop, `TrackRun`, without a detector, feeding the real
control loop; used by tests).
It returns, and with `echo=True` prints, the centring error: the distance between the ground-truth
target centre and the viewport centre, in pixels of the viewport (mean, p95), and the fraction of
frames where the target's centre stayed inside the viewport; through the daemon, on a clip with frames
where the target is absent, also the fraction of those on which the daemon published a box.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from flycamd import gt_formats, trackers
from flycamd.control.process import ControlLoop
from flycamd.control.settings import CameraModelSettings, ControlSettings, MavlinkSettings
from flycamd.core import Box, TrackRecord
from flycamd.sim.autopilot import FakeAutopilot, SimSettings
from flycamd.sim.virtual_camera import VirtualCamera

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CentringResult:
    """How well the target was kept in the middle of the viewport."""

    mode: str
    frames: int  # output frames with a visible ground-truth target
    inside_fraction: float  # of those, target centre inside the viewport
    mean_error_px: float
    p95_error_px: float
    mean_error_deg: float
    p95_error_deg: float
    absent_frames: int = 0  # output frames whose clip frame has no visible target
    absent_boxed: float | None = None  # of those, the fraction with a published box (None: not known)

    def summary(self) -> str:
        """One line for the console."""
        line = (
            f"closed loop ({self.mode}): {self.frames} frames, target inside the view on "
            f"{100 * self.inside_fraction:.1f}%, centring error mean {self.mean_error_px:.1f} px "
            f"({self.mean_error_deg:.2f} deg), p95 {self.p95_error_px:.1f} px ({self.p95_error_deg:.2f} deg)"
        )
        if self.absent_frames and self.absent_boxed is not None:
            line += (f"; a box on {100 * self.absent_boxed:.1f}% of the {self.absent_frames} frames "
                     "without the target")
        return line


def free_udp_port() -> int:
    """A UDP port that was free a moment ago on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read_otb_ground_truth(path: Path) -> list[Box | None]:
    """OTB groundtruth_rect.txt as 0-based boxes (None for NaN or zero size), by the one OTB reader."""
    return [r.box if r.box is not None and r.box.area > 0 else None for r in gt_formats.read_otb(path)]


def centring(
    mode: str,
    camera_log: list[tuple],
    gt: Sequence[Box | None],
    view: tuple[int, int],
    focal_px: float,
    boxed: dict[int, bool] | None = None,
) -> CentringResult:
    """Centring statistics from the virtual camera's per-frame log and the clip's ground truth.

    `boxed`: per output frame, whether the daemon published a box on it (its track log); frames it has
    no row for (dropped) are left out of the fraction of absent frames with a box."""
    w, h = view
    errors, inside = [], 0
    absent = absent_known = absent_boxed = 0
    for frame, _, clip_frame, x0, y0, _, _ in camera_log:
        if not 0 < clip_frame <= len(gt):
            continue
        box = gt[clip_frame - 1]
        if box is None:
            absent += 1
            if boxed is not None and frame in boxed:
                absent_known += 1
                absent_boxed += int(boxed[frame])
            continue
        cx, cy = box.centre()
        u, v = cx - x0, cy - y0
        inside += int(0 <= u < w and 0 <= v < h)
        errors.append(math.hypot(u - w / 2.0, v - h / 2.0))
    if not errors:
        raise ValueError("no frame with a visible ground-truth target")
    arr = np.asarray(errors)
    deg = np.degrees(np.arctan(arr / focal_px))
    return CentringResult(
        mode,
        len(errors),
        inside / len(errors),
        float(arr.mean()),
        float(np.percentile(arr, 95)),
        float(deg.mean()),
        float(np.percentile(deg, 95)),
        absent,
        absent_boxed / absent_known if absent_known else None,
    )


class InProcessPipeline:
    """Virtual camera -> the daemon's tracker-run loop (`TrackRun`, no detector) -> records queue; the
    real ControlLoop in a thread."""

    def __init__(
        self,
        camera: VirtualCamera,
        tracker_name: str,
        init_box: Box,
        control: ControlSettings,
        mav: MavlinkSettings,
    ) -> None:
        self.camera, self.tracker_name, self.init_box = camera, tracker_name, init_box
        self.records: queue.Queue[TrackRecord] = queue.Queue(maxsize=64)
        self.selections: queue.Queue[Any] = queue.Queue(maxsize=16)
        self.stop_event = threading.Event()
        self.loop = ControlLoop(control, mav, self.records, self.selections, self.stop_event)
        self.n_frames = 0

    def run(self, max_s: float) -> None:
        """Track every camera frame until the clip ends or max_s passes; then stop the controller."""
        from flycamd.daemon.settings import DaemonConfig
        from flycamd.daemon.trackrun import NoDetector, TrackRun, tracker_only

        control_thread = threading.Thread(target=self.loop.run, name="control", daemon=True)
        control_thread.start()
        # Every camera frame is taken (no frame store is needed: a catch-up never happens without a
        # detector); the selection is the ground-truth box on the first frame.
        run = TrackRun(tracker_only(DaemonConfig()), lambda k: None, NoDetector(),
                       make_tracker=lambda: trackers.create(self.tracker_name))
        deadline = time.monotonic() + max_s
        try:
            for frame, capture_ts in self.camera:
                self.n_frames += 1
                index = self.n_frames
                step = run.start(index, frame, self.init_box) if index == 1 else run.process(index, frame)
                box = run.finish(index, step.result)
                result = step.result
                rec = TrackRecord(
                    index,
                    capture_ts,
                    box,
                    box is not None,
                    result.confidence if result is not None else None,
                    step.state,
                    time.monotonic() - capture_ts,
                    self.camera.width,
                    self.camera.height,
                    step.event,
                )
                with contextlib.suppress(queue.Full):
                    self.records.put_nowait(rec)
                if time.monotonic() > deadline or not control_thread.is_alive():
                    break
        finally:
            self.stop_event.set()
            control_thread.join(timeout=3.0)


def run_closed_loop_demo(
    *,
    mode: str = "gimbal_rate",
    clip: str | Path | None = None,
    ground_truth: str | Path | Sequence[Box | None] | None = None,
    init_box: Box | None = None,
    view: tuple[int, int] = (480, 270),
    hfov_deg: float = 30.0,
    fps: float = 30.0,
    clip_fps: float | None = None,
    tracker: str = "kcf",
    profile: str = "ardupilot",
    use_daemon: bool = False,
    max_s: float = 60.0,
    control: ControlSettings | None = None,
    start_centred: bool | None = None,
    echo: bool = True,
    daemon_args: Sequence[str] = (),
    policy: bool = False,
    within_clip: bool = False,
) -> CentringResult:
    """Close the loop on a clip (default: the synthetic scene) and measure the centring error.

    `clip` is an OTB-style sequence folder (with `img/` and `groundtruth_rect.txt`), a folder of images
    or a video file (with `ground_truth`), or None for the synthetic world (flycamd.sim.world).
    `ground_truth`: an OTB-format file, or the boxes themselves (0-based pixels of the clip, one per
    frame, None where the target is absent); default: the folder's `groundtruth_rect.txt`. The tracker
    starts on the ground-truth box of the first frame (or `init_box`).
    `start_centred` points the gimbal at the target at the start (default: only for the synthetic scene,
    whose target starts off-centre); otherwise the gimbal starts at 0/0 and must first pull it in.
    `daemon_args` are extra `flycamd run` options (e.g. --track-log, --record) when `use_daemon`.
    `policy` (with `use_daemon`): the daemon's own detector and re-initialisation policy, as configured
    by default (checks, absence, re-acquisition); otherwise the tracker alone follows the selection.
    `within_clip`: the fake gimbal's range ends where the view reaches the clip's edge (`clip_range`),
    so the camera never looks past what the recording holds (otherwise its edge pixels, stretched).
    """
    if policy and not use_daemon:
        raise ValueError("policy=True needs use_daemon=True: the in-process rig runs no detector")
    if clip is None:
        from flycamd.sim.world import SimWorld

        world = SimWorld()
        gt = [world.box(i) for i in range(world.n_frames)]
        path = "world"
    else:
        seq = Path(clip)
        path = str(seq / "img") if (seq / "img").is_dir() else str(seq)
        if ground_truth is None or isinstance(ground_truth, (str, Path)):
            gt = read_otb_ground_truth(Path(ground_truth or seq / "groundtruth_rect.txt"))
        else:
            gt = list(ground_truth)
    cam_port = free_udp_port()
    focal = (view[0] / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    pitch0 = yaw0 = 0.0
    boxed: dict[int, bool] | None = None
    ranges: dict[str, tuple[float, float]] = {}
    limited = within_clip and clip is not None
    centred = start_centred if start_centred is not None else clip is None
    src_w, src_h = _source_size(path) if limited or centred else (0, 0)  # one opening of the clip
    if limited:
        pitch_range, yaw_range = clip_range((src_w, src_h), view, focal)
        ranges = {"pitch_range_deg": pitch_range, "yaw_range_deg": yaw_range}
    if centred:
        cx, cy = next(b for b in gt if b is not None).centre()
        yaw0, pitch0 = math.atan((cx - src_w / 2) / focal), -math.atan((cy - src_h / 2) / focal)
        if ranges:  # as near the target as the gimbal goes
            pitch0 = _clamp(pitch0, ranges["pitch_range_deg"])
            yaw0 = _clamp(yaw0, ranges["yaw_range_deg"])
    base = control or ControlSettings()
    control_cfg = replace(base, enabled=True, mode=mode, camera=CameraModelSettings(hfov_deg=hfov_deg))
    with FakeAutopilot(
        SimSettings(
            profile=profile,
            attitude_out=[f"udpout:127.0.0.1:{cam_port}"],
            guided=True,
            initial_pitch_deg=math.degrees(pitch0),
            initial_yaw_deg=math.degrees(yaw0),
            **ranges,
        )
    ) as sim:
        mav = MavlinkSettings(connection=sim.address, profile=profile, tracking_status_rate_hz=2.0)
        if use_daemon:
            log, boxed = _run_daemon(
                path,
                cam_port,
                view,
                hfov_deg,
                fps,
                clip_fps,
                tracker,
                control_cfg,
                mav,
                gt,
                init_box,
                max_s,
                (pitch0, yaw0),
                daemon_args,
                policy,
            )
        else:
            camera = VirtualCamera(
                path,
                view=view,
                hfov_deg=hfov_deg,
                fps=fps,
                clip_fps=clip_fps,
                attitude=f"udpin:127.0.0.1:{cam_port}",
            )
            try:
                first_gt = next(b for b in gt if b is not None)
                box0 = init_box or _to_view(first_gt, camera, pitch0, yaw0)
                pipeline = InProcessPipeline(camera, tracker, box0, control_cfg, mav)
                pipeline.run(max_s)
                log, focal = camera.log, camera.focal_px
            finally:
                camera.close()
    result = centring(mode, log, gt, view, focal, boxed)
    if echo:
        print(result.summary())
    return result


def clip_range(
    source: tuple[int, int], view: tuple[int, int], focal_px: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """(pitch, yaw) ranges in degrees of a gimbal whose `view` (focal length `focal_px`) stays inside a
    `source`-sized clip: the view's edge meets the clip's at either end."""
    (src_w, src_h), (w, h) = source, view
    yaw = math.degrees(math.atan(max(0.0, src_w - w) / 2.0 / focal_px))
    pitch = math.degrees(math.atan(max(0.0, src_h - h) / 2.0 / focal_px))
    return (-pitch, pitch), (-yaw, yaw)


def _clamp(angle_rad: float, range_deg: tuple[float, float]) -> float:
    return min(max(angle_rad, math.radians(range_deg[0])), math.radians(range_deg[1]))


def _source_size(path: str) -> tuple[int, int]:
    cam = VirtualCamera(path)
    try:
        return cam.clip.width, cam.clip.height
    finally:
        cam.close()


def _to_view(box: Box, camera: VirtualCamera, pitch: float, yaw: float) -> Box:
    x0, y0 = camera.view_origin(pitch, yaw)
    return Box(box.x - x0, box.y - y0, box.w, box.h)


def _changed(settings: Any, default: Any) -> dict[str, Any]:
    """The fields of the settings dataclass `settings` that differ from `default`'s, nested as in a config
    file (sections as dicts, tuples as lists)."""
    out: dict[str, Any] = {}
    for f in fields(settings):
        value, base = getattr(settings, f.name), getattr(default, f.name)
        if is_dataclass(value):
            if sub := _changed(value, base):
                out[f.name] = sub
        elif value != base:
            out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def demo_config(
    spec: str,
    tracker: str,
    initial_box: list[float],
    control: ControlSettings,
    mav: MavlinkSettings,
    policy: bool = False,
) -> dict[str, Any]:
    """The `flycamd run` config of a closed-loop run: the virtual camera `spec`, the target selected at
    `initial_box` (normalised x, y, w, h, as a ground station gives it), control on, as `control` says
    (the settings that differ from the defaults are written).

    Without `policy` the detector neither acquires nor checks: the tracker alone follows the selection;
    with it, the daemon's defaults decide (checks, absence, re-acquisition)."""
    changed = _changed(control, ControlSettings())  # every other control setting reaches the daemon
    camera = {**changed.pop("camera", {}), "hfov_deg": control.camera.hfov_deg}
    cfg: dict[str, Any] = {
        "source": {"spec": spec},
        "tracker": {"name": tracker, "initial_box": initial_box},
        "control": {**changed, "enabled": True, "mode": control.mode, "camera": camera},
        "mavlink": {"connection": mav.connection, "profile": mav.profile},
        "metrics": {"port": 0},
    }
    if not policy:
        cfg["reinit"] = {"auto_acquire": False, "verify_interval_s": 0.0}
    return cfg


def _run_daemon(
    path: str,
    cam_port: int,
    view: tuple[int, int],
    hfov_deg: float,
    fps: float,
    clip_fps: float | None,
    tracker: str,
    control: ControlSettings,
    mav: MavlinkSettings,
    gt: list[Box | None],
    init_box: Box | None,
    max_s: float,
    pointing0: tuple[float, float],
    daemon_args: Sequence[str] = (),
    policy: bool = False,
) -> tuple[list[tuple], dict[int, bool]]:
    """Run `flycamd run` with a virtualcam source and control enabled (`demo_config`); the camera log it
    wrote, and per frame of its track log whether it published a box."""
    import yaml

    with tempfile.TemporaryDirectory(prefix="flycamd-demo-") as tmp:
        log_path = Path(tmp) / "camera.csv"
        args = list(daemon_args)
        if "--track-log" in args[:-1]:
            track_path = Path(args[args.index("--track-log") + 1])
        else:
            track_path = Path(tmp) / "track.csv"
            args += ["--track-log", str(track_path)]
        spec = (
            f"virtualcam:{path}?view={view[0]}x{view[1]}&hfov_deg={hfov_deg}&fps={fps}"
            f"&attitude=udpin:127.0.0.1:{cam_port}&log={log_path}"
        )
        if clip_fps:
            spec += f"&clip_fps={clip_fps}"
        first_gt = next(b for b in gt if b is not None)
        box = init_box
        if box is None:
            cam = VirtualCamera(path, view=view, hfov_deg=hfov_deg)
            box = _to_view(first_gt, cam, *pointing0)
            cam.close()
        rel = [box.x / view[0], box.y / view[1], box.w / view[0], box.h / view[1]]
        cfg = demo_config(spec, tracker, rel, control, mav, policy)
        cfg_path = Path(tmp) / "demo.yaml"
        cfg_path.write_text(yaml.safe_dump(cfg))
        cmd = [sys.executable, "-m", "flycamd", "run", "--config", str(cfg_path), *args]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            _, err = proc.communicate(timeout=max_s)
        except subprocess.TimeoutExpired:
            proc.terminate()
            _, err = proc.communicate(timeout=10)
        if proc.returncode not in (0, -15):
            logger.warning("flycamd run exited %s: %s", proc.returncode, err[-2000:])
        else:
            logger.debug("flycamd run: %s", err[-4000:])
        rows = []
        for line in log_path.read_text().splitlines()[1:]:
            f = line.split(",")
            rows.append(
                (int(f[0]), float(f[1]), int(f[2]), float(f[3]), float(f[4]), float(f[5]), float(f[6]))
            )
        starts = [i for i, r in enumerate(rows) if r[0] == 1]
        run = rows[starts[-1] :] if starts else rows  # the run itself, not the supervisor's probe
        return run, read_boxed(track_path)


def read_boxed(path: Path) -> dict[int, bool]:
    """Per frame of a daemon track log (`--track-log`), whether it published a box (an empty dict for a
    missing log: the daemon never got to track)."""
    from flycamd.daemon.tracklog import read_track_log, row_box

    if not path.is_file():
        return {}
    return {int(row["frame"]): row_box(row) is not None for row in read_track_log(path)}


def main(argv: list[str] | None = None) -> int:
    """CLI: `python -m flycamd.sim.demo [--mode MODE] [--clip OTB_FOLDER] [--in-process]`."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m flycamd.sim.demo", description=run_closed_loop_demo.__doc__
    )
    parser.add_argument(
        "--mode", default="gimbal_rate", choices=("gimbal_rate", "gimbal_angle", "vehicle_yaw")
    )
    parser.add_argument(
        "--clip", help="OTB-style sequence folder (img/ + groundtruth_rect.txt); default: synthetic"
    )
    parser.add_argument(
        "--tracker", default=None, help="tracker name (default: kcf, csrt for a clip, auto with --policy)"
    )
    parser.add_argument(
        "--policy",
        action="store_true",
        help="the daemon's detector and re-initialisation policy, as configured by default (not with "
        "--in-process); without it the tracker alone follows the selection",
    )
    parser.add_argument("--profile", default="ardupilot", choices=("ardupilot", "px4"))
    parser.add_argument("--clip-fps", type=float, default=None, help="world speed in clip frames per second")
    parser.add_argument(
        "--in-process", action="store_true", help="in-process pipeline instead of `flycamd run`"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.policy and args.in_process:
        parser.error("--policy needs the daemon (not --in-process)")
    tracker = args.tracker or ("auto" if args.policy else "csrt" if args.clip else "kcf")
    run_closed_loop_demo(
        mode=args.mode,
        clip=args.clip,
        tracker=tracker,
        profile=args.profile,
        clip_fps=args.clip_fps,
        use_daemon=not args.in_process,
        policy=args.policy,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
