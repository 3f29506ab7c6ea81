"""`flycamd run`: the onboard tracking daemon (supervisor + capture, tracker, detector, control processes)."""

from __future__ import annotations

import argparse
import logging
import math
import tempfile
from pathlib import Path

from flycamd.config import load_file, replace_path
from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)

DEMO_SECONDS = 4.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `flycamd run`."""
    parser.add_argument("--config", metavar="FILE.yaml", help="daemon config (default: built-in defaults)")
    parser.add_argument(
        "--source",
        metavar="SRC",
        help="camera index, /dev/videoN, URL, video file or demo: (overrides source.spec)",
    )
    parser.add_argument("--tracker", metavar="NAME", help="tracker name (overrides tracker.name)")
    parser.add_argument("--track-log", metavar="FILE.csv", help="write every track record as CSV")
    parser.add_argument("--record", metavar="FILE.mp4", help="write an overlay video of the track")
    parser.add_argument(
        "--metrics-port",
        type=int,
        metavar="PORT",
        help="port of /metrics, /healthz and /readyz (overrides metrics.port; 0: any free port)",
    )
    parser.add_argument(
        "--mavlink",
        metavar="CONNECTION",
        help="pymavlink connection string to the autopilot, e.g. udpout:127.0.0.1:14550, "
        "tcp:HOST:PORT, /dev/ttyAMA0 (overrides mavlink.connection and enables control)",
    )
    parser.add_argument(
        "--demo",
        action="store_true",
        help="closed loop on the built-in synthetic world with a fake autopilot + gimbal on 127.0.0.1 "
        "(~15 s): prints what was tracked and how well the target was kept centred",
    )
    parser.add_argument(
        "--demo-mode",
        default="gimbal_rate",
        choices=("gimbal_rate", "gimbal_angle", "vehicle_yaw", "none"),
        help=f"control mode of --demo; none: the pipeline alone on the synthetic scene "
        f"(~{DEMO_SECONDS:.0f} s)",
    )


def effective_config(args: argparse.Namespace):  # noqa: ANN201 - DaemonConfig
    """The config file (or defaults) with the command-line overrides applied."""
    from flycamd.daemon.settings import DaemonConfig

    cfg = load_file(DaemonConfig, args.config) if args.config else DaemonConfig()
    if args.source:
        cfg = replace_path(cfg, "source.spec", args.source)
    if args.tracker:
        cfg = replace_path(cfg, "tracker.name", args.tracker)
    if args.track_log:
        cfg = replace_path(cfg, "logging.track_log", args.track_log)
    if args.mavlink:
        cfg = replace_path(cfg, "mavlink.connection", args.mavlink)
        cfg = replace_path(cfg, "control.enabled", True)
    if args.metrics_port is not None:
        if not 0 <= args.metrics_port <= 65535:
            raise FlycamError(f"--metrics-port must be 0..65535, got {args.metrics_port}")
        cfg = replace_path(cfg, "metrics.port", args.metrics_port)
    from flycamd.daemon.defaults import resolve_auto

    return resolve_auto(cfg)


def _set_log_level(cfg, args: argparse.Namespace) -> None:  # noqa: ANN001
    if not args.debug:
        logging.getLogger().setLevel(cfg.logging.level.upper())


def main(args: argparse.Namespace) -> int:
    """Run the daemon; exit code 0 when the source ended or a stop signal arrived."""
    if args.demo:
        return demo_main(args) if args.demo_mode == "none" else closed_loop_demo_main(args)
    from flycamd.daemon.supervisor import Supervisor

    cfg = effective_config(args)
    _set_log_level(cfg, args)
    if not args.debug:  # the DNN trackers' OpenCV warnings would break one-line errors
        import contextlib

        import cv2

        with contextlib.suppress(AttributeError):
            cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    if not cfg.source.spec:
        raise FlycamError("no source: set source.spec in the config, or give --source SRC or --demo")
    reload = (lambda: effective_config(args)) if args.config else None
    supervisor = Supervisor(cfg, reload=reload, track_log=cfg.logging.track_log or None, record=args.record)
    return supervisor.run()


def closed_loop_demo_main(args: argparse.Namespace) -> int:
    """The daemon with control enabled against the fake autopilot and virtual camera (flycamd.sim)."""
    from flycamd.daemon.tracklog import read_track_log
    from flycamd.sim.demo import run_closed_loop_demo

    if args.config or args.source or args.mavlink:
        raise FlycamError("--demo runs its own source, config and autopilot: "
                          "drop --config/--source/--mavlink")
    with tempfile.TemporaryDirectory(prefix="flycamd-demo-") as tmp:
        log_path = Path(args.track_log) if args.track_log else Path(tmp) / "track.csv"
        extra = ["--track-log", str(log_path)] + (["--record", args.record] if args.record else [])
        result = run_closed_loop_demo(mode=args.demo_mode, tracker=args.tracker or "kcf", use_daemon=True,
                                      echo=False, daemon_args=extra)
        rows = read_track_log(log_path) if log_path.exists() else []
    states: dict[str, int] = {}
    for row in rows:
        states[row["state"]] = states.get(row["state"], 0) + 1
    latencies = sorted(float(r["latency_s"]) for r in rows)
    p50 = latencies[len(latencies) // 2] * 1e3 if latencies else math.nan
    print(f"demo: the daemon tracked {len(rows)} frames of the synthetic world with {args.tracker or 'kcf'} "
          f"(states: {', '.join(f'{k} {v}' for k, v in sorted(states.items())) or 'none'}; "
          f"median frame-to-track latency {p50:.1f} ms)")
    print(result.summary())
    if not rows or not result.frames:
        raise FlycamError("the closed-loop demo tracked nothing; rerun with --debug to see the daemon's log")
    return 0


def demo_main(args: argparse.Namespace) -> int:
    """Run the whole pipeline on the synthetic scene and print frames, states and IoU against its truth."""
    from flycamd.daemon.supervisor import Supervisor
    from flycamd.daemon.tracklog import read_track_log
    from flycamd.sources import SyntheticSource

    cfg = effective_config(args)
    if not (args.verbose or args.debug):
        cfg = replace_path(cfg, "logging.level", "warning")  # the demo prints its own summary
    _set_log_level(cfg, args)
    spec = "demo:width=640,height=360,frames=120,fps=30"
    source = SyntheticSource(spec)
    scene = source.scene
    gt0 = scene.ground_truth(0).box
    assert gt0 is not None
    cfg = replace_path(cfg, "source.spec", spec)
    cfg = replace_path(cfg, "source.realtime", True)
    cfg = replace_path(cfg, "source.loop", False)
    # The synthetic target is not a person: start from its box, as a ground-station selection would.
    cfg = replace_path(cfg, "tracker.initial_box", list(gt0.to_relative(scene.width, scene.height)))
    cfg = replace_path(cfg, "reinit.verify_interval_s", 0.0)
    if args.metrics_port is None:
        cfg = replace_path(cfg, "metrics.port", 0)  # never collide with a running daemon
    if not args.tracker and not args.config:
        cfg = replace_path(cfg, "tracker.name", "csrt")  # follows the synthetic target best of the built-ins
    with tempfile.TemporaryDirectory(prefix="flycamd-demo-") as tmp:
        log_path = Path(args.track_log) if args.track_log else Path(tmp) / "track.csv"
        code = Supervisor(cfg, track_log=str(log_path), record=args.record).run()
        rows = read_track_log(log_path)
    print(
        f"demo: {len(rows)} frames of the synthetic scene ({scene.width}x{scene.height}, "
        f"{scene.n_frames / scene.fps:.1f} s) tracked with {cfg.tracker.name}"
    )
    states: dict[str, int] = {}
    for row in rows:
        states[row["state"]] = states.get(row["state"], 0) + 1
    print("states: " + ", ".join(f"{k} {v}" for k, v in sorted(states.items())))
    ious = []
    for row in rows:
        gt = scene.ground_truth(int(row["frame"]) - 1)
        if not gt.has_object:
            continue
        from flycamd.core import Box

        box = Box(*(float(row[k]) for k in "xywh")) if row["x"] else None
        ious.append(box.iou(gt.box) if box is not None and gt.box is not None else 0.0)
    mean_iou = sum(ious) / len(ious) if ious else math.nan
    latencies = sorted(float(r["latency_s"]) for r in rows)
    p50 = latencies[len(latencies) // 2] * 1e3 if latencies else math.nan
    print(
        f"mean IoU vs ground truth on {len(ious)} visible frames: {mean_iou:.3f}; "
        f"median frame-to-track latency {p50:.1f} ms"
    )
    return code
