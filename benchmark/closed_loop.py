"""The gimbal following the person, in closed loop: `python -m benchmark.closed_loop CLIPS...`.

For each clip and each control mode, the real `flycamd run` tracks a view cut from the clip where the
simulated gimbal points (`flycamd.sim`: a fake autopilot speaking real MAVLink on 127.0.0.1, a virtual
camera), played in real time at the clip's frame rate (a suite's `fps`), with the target selected on
its first frame as a ground station would. The view is 480x270 with a 30 deg horizontal field of view
where the clip holds it (`VIEW`), else `SMALL_VIEW` of the clip's size (a 320x240 clip: 192x144); the
gimbal's range ends where the view reaches the clip's edge (the camera never looks past what the
recording holds), and it starts at 0/0 unless the target's first box lies outside that centred view
(then as near the target as it goes). Each clip runs twice: with the tracker alone (the detector
neither checks nor re-acquires) and with the daemon's own policy (the default config: checks, absence,
re-acquisition).
Printed per run: the fraction of frames with a visible target whose centre lies inside the view, the
centring error (distance of the ground-truth centre from the view's centre) and, on clips where the
target is absent on some frames, the fraction of those on which the daemon published a box. Clips
whose frames the virtual camera cannot play (a subset of an image folder) are named and left out.
Timing is real: run it on an otherwise idle machine. `--repeat N` runs each clip N times in each mode
(a row per run: real time varies from run to run), `--track-logs DIR` keeps the daemon's track log of
every run (`flycamd run --track-log`: per camera frame the published box, the state and the policy's
event) as DIR/<clip>__<mode>__<alone|policy>__<run>.csv.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MODES = ("gimbal_angle", "gimbal_rate")
SETUP_S = 20.0  # on top of the clip's duration: the daemon's start-up (children, models) and its stop
VIEW = (480, 270)
HFOV_DEG = 30.0
SMALL_VIEW = 0.6  # of a clip's width and height, for a clip smaller than VIEW


@dataclass(frozen=True)
class LoopRow:
    """One clip in one mode: the tracker alone and the policy (each a `flycamd.sim.demo.CentringResult`)."""

    clip: str
    mode: str
    alone: Any
    policy: Any


def frames_path(clip: Any) -> Path | None:
    """What the virtual camera plays for `clip`: its video, or the folder of its images when they are
    all of the folder's images (None: it cannot play the clip)."""
    from flycamd.sim.virtual_camera import IMAGE_SUFFIXES

    if getattr(clip, "video", None) is not None:
        return Path(clip.video)
    images = tuple(getattr(clip, "images", ()))
    if not images:
        return None
    folder = images[0].parent
    in_folder = tuple(sorted(f for f in folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES))
    return folder if in_folder == images else None


def closed_loop_clips(clips: list[Any]) -> list[Any]:
    """The clips the virtual camera can play; the others are named and left out."""
    kept = []
    for clip in clips:
        if frames_path(clip) is not None:
            kept.append(clip)
        else:
            print(f"{clip.name}: its frames are not a whole image folder or a video; left out",
                  file=sys.stderr)
    return kept


def view_for(width: int, height: int) -> tuple[int, int]:
    """The view cut from a clip of `width` x `height`: `VIEW` where it fits, else `SMALL_VIEW` of it
    (even sizes)."""
    if width >= VIEW[0] and height >= VIEW[1]:
        return VIEW
    return 2 * round(SMALL_VIEW * width / 2), 2 * round(SMALL_VIEW * height / 2)


def starts_outside(box: Any, width: int, height: int, view: tuple[int, int]) -> bool:
    """`box` (clip pixels) is not wholly inside the view centred on the clip."""
    x0, y0 = (width - view[0]) / 2, (height - view[1]) / 2
    return box.x < x0 or box.y < y0 or box.x + box.w > x0 + view[0] or box.y + box.h > y0 + view[1]


def run_clip(clip: Any, mode: str, tracker: str, policy: bool, track_log: Path | None = None,
             control: Any = None) -> Any:
    """One closed-loop run of the real daemon on `clip` (`track_log`: where the daemon writes its track
    log, `flycamd run --track-log`: per camera frame its box, state and the policy's event; `control`:
    the daemon's control settings, default the defaults; the mode and camera are the rig's)."""
    from flycamd.sim.demo import run_closed_loop_demo

    gt = [g.box if g.has_object else None for g in clip.ground_truth]  # a visible frame has a box
    first = next((b for b in gt if b is not None), None)
    if first is None:
        raise ValueError("no frame with a visible ground-truth target")
    view = view_for(clip.width, clip.height)
    return run_closed_loop_demo(
        mode=mode,
        clip=frames_path(clip),
        ground_truth=gt,
        view=view,
        hfov_deg=HFOV_DEG,
        clip_fps=float(clip.fps),
        tracker="auto" if policy else tracker,
        use_daemon=True,
        control=control,
        policy=policy,
        max_s=clip.n_frames / float(clip.fps) + SETUP_S,
        start_centred=starts_outside(first, clip.width, clip.height, view),
        within_clip=True,
        echo=False,
        daemon_args=["--track-log", str(track_log)] if track_log is not None else [],
    )


def _absent(result: Any) -> str:
    known = result.absent_frames and result.absent_boxed is not None
    return f"{100 * result.absent_boxed:.1f} %" if known else ""


def _cells(result: Any) -> str:
    return (f"{100 * result.inside_fraction:.1f} % | {result.mean_error_deg:.2f} / "
            f"{result.p95_error_deg:.2f} | {_absent(result)}")


def _mean_absent(results: list[Any]) -> str:
    known = [r.absent_boxed for r in results if r.absent_frames and r.absent_boxed is not None]
    return f"{100 * sum(known) / len(known):.1f} %" if known else ""


def format_table(rows: list[LoopRow], tracker: str) -> str:
    """The runs as a Markdown table, with the mean fraction inside the view per column and the mean
    fraction of absent frames with a box over the runs that had such frames."""
    lines = [
        f"| clip | mode | {tracker} alone: inside | error mean / p95 (deg) | box while absent "
        "| policy: inside | error mean / p95 (deg) | box while absent |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [f"| {r.clip} | {r.mode} | {_cells(r.alone)} | {_cells(r.policy)} |" for r in rows]
    if rows:
        alone = sum(r.alone.inside_fraction for r in rows) / len(rows)
        policy = sum(r.policy.inside_fraction for r in rows) / len(rows)
        lines.append(f"| **mean** | | {100 * alone:.1f} % | | {_mean_absent([r.alone for r in rows])} "
                     f"| {100 * policy:.1f} % | | {_mean_absent([r.policy for r in rows])} |")
    return "\n".join(lines) + "\n"


RIG_KEYS = ("control.enabled", "control.mode")  # with control.camera.*: what the rig itself sets


def control_settings(items: list[str]) -> Any:
    """The daemon's control settings with `--param control.KEY=VALUE` overrides, validated as the daemon's
    config is (FlycamError naming the item for a key of another section or a bad value)."""
    from benchmark.cli import split_daemon_params
    from benchmark.pipeline import daemon_config
    from flycamd.errors import FlycamError

    for item in items:
        if not item.startswith("control.") or "=" not in item:
            raise FlycamError(f"--param {item!r}: expected control.KEY=VALUE, e.g. control.coast_s=0")
        if item.partition("=")[0] in RIG_KEYS or item.startswith("control.camera."):
            raise FlycamError(f"--param {item!r}: the rig sets control.enabled, the mode (--modes) and "
                              "the camera (its view)")
    return daemon_config(None, split_daemon_params(items)[1]).control


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run every clip in every mode both ways, print the table."""
    from benchmark.datasets import resolve_inputs
    from flycamd.daemon.defaults import resolve_auto
    from flycamd.daemon.settings import DaemonConfig
    from flycamd.errors import FlycamError
    from flycamd.fileio import make_folder

    parser = argparse.ArgumentParser(prog="python -m benchmark.closed_loop",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("inputs", nargs="+", help="clips, suite files or folders of clips")
    parser.add_argument("--modes", default=",".join(MODES),
                        help=f"comma-separated control modes (default: {','.join(MODES)})")
    parser.add_argument("--repeat", type=int, default=1,
                        help="runs of each clip in each mode, both ways (real time varies: a rare drop shows "
                             "in some runs only); a table row per run")
    parser.add_argument("--track-logs", metavar="DIR", type=Path,
                        help="keep the daemon's track log of every run: "
                             "DIR/<clip>__<mode>__<alone|policy>__<run>.csv")
    parser.add_argument("--param", action="append", default=[], metavar="control.KEY=VALUE",
                        help="a control setting of the daemon in both ways (e.g. control.coast_s=1, "
                             "control.pid.kp=2.5); repeatable")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat: {args.repeat}: must be at least 1")
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in (*MODES, "vehicle_yaw")]
    if bad or not modes:
        parser.error(f"--modes: unknown mode(s) {', '.join(bad) or '(none)'}; choose from "
                     f"{', '.join((*MODES, 'vehicle_yaw'))}")
    try:
        control = control_settings(args.param)
        clips = closed_loop_clips(resolve_inputs(args.inputs))
        if args.track_logs is not None:
            make_folder(args.track_logs, "--track-logs")
    except FlycamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    tracker = resolve_auto(DaemonConfig()).tracker.name  # the tracker the policy runs, for the baseline

    def log_path(clip: Any, mode: str, way: str, run: int) -> Path | None:
        if args.track_logs is None:
            return None
        return args.track_logs / f"{clip.name}__{mode}__{way}__{run}.csv"

    rows, failed = [], 0
    for clip in clips:
        for mode in modes:
            for run in range(1, args.repeat + 1):
                name = clip.name if args.repeat == 1 else f"{clip.name} #{run}"
                try:  # a clip that cannot run (no visible target, a daemon that would not start) is named
                    alone = run_clip(clip, mode, tracker, False, log_path(clip, mode, "alone", run), control)
                    policy = run_clip(clip, mode, tracker, True, log_path(clip, mode, "policy", run), control)
                    rows.append(LoopRow(name, mode, alone, policy))
                except (FlycamError, OSError, ValueError) as exc:
                    failed += 1
                    print(f"{name} {mode}: failed: {exc}", file=sys.stderr, flush=True)
                    continue
                print(f"{name} {mode}: done", file=sys.stderr, flush=True)
    print(format_table(rows, tracker), end="")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
