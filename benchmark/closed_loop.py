"""The gimbal following the person, in closed loop: `python -m benchmark.closed_loop CLIPS...`.

For each clip in the OTB layout (img/ + groundtruth_rect.txt) and each control mode, the real
`flycamd run` tracks a view (480x270, 30 deg horizontal field of view) cut from the clip where the
simulated gimbal points (`flycamd.sim`: a fake autopilot speaking real MAVLink on 127.0.0.1, a virtual
camera), played in real time at the clip's frame rate (a suite's `fps`), with the target selected on
its first frame as a ground station would. Each clip runs twice: with the tracker alone (the detector
neither checks nor re-acquires) and with the daemon's own policy (the default config: checks, absence,
re-acquisition). Printed per run: the fraction of frames with a visible target whose centre lies
inside the view, and the centring error (distance of the ground-truth centre from the view's centre).
Timing is real: run it on an otherwise idle machine.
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


@dataclass(frozen=True)
class LoopRow:
    """One clip in one mode: the tracker alone and the policy (each a `flycamd.sim.demo.CentringResult`)."""

    clip: str
    mode: str
    alone: Any
    policy: Any


def closed_loop_clips(clips: list[Any]) -> list[Any]:
    """The clips the virtual camera can play (OTB layout); the others are named and left out."""
    kept = []
    for clip in clips:
        folder = Path(clip.path)
        if (folder / "groundtruth_rect.txt").is_file() and (folder / "img").is_dir():
            kept.append(clip)
        else:
            print(f"{clip.name}: not in the OTB layout (img/ + groundtruth_rect.txt); left out",
                  file=sys.stderr)
    return kept


def run_clip(clip: Any, mode: str, tracker: str, policy: bool) -> Any:
    """One closed-loop run of the real daemon on `clip`."""
    from flycamd.sim.demo import run_closed_loop_demo

    return run_closed_loop_demo(
        mode=mode,
        clip=clip.path,
        clip_fps=float(clip.fps),
        tracker="auto" if policy else tracker,
        use_daemon=True,
        policy=policy,
        max_s=clip.n_frames / float(clip.fps) + SETUP_S,
        echo=False,
    )


def _cells(result: Any) -> str:
    return (f"{100 * result.inside_fraction:.1f} % | {result.mean_error_deg:.2f} / "
            f"{result.p95_error_deg:.2f}")


def format_table(rows: list[LoopRow], tracker: str) -> str:
    """The runs as a Markdown table, with the mean fraction inside the view per column."""
    lines = [
        f"| clip | mode | {tracker} alone: inside | error mean / p95 (deg) | policy: inside "
        "| error mean / p95 (deg) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {r.clip} | {r.mode} | {_cells(r.alone)} | {_cells(r.policy)} |" for r in rows]
    if rows:
        alone = sum(r.alone.inside_fraction for r in rows) / len(rows)
        policy = sum(r.policy.inside_fraction for r in rows) / len(rows)
        lines.append(f"| **mean** | | {100 * alone:.1f} % | | {100 * policy:.1f} % | |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run every clip in every mode both ways, print the table."""
    from benchmark.datasets import resolve_inputs
    from flycamd.daemon.defaults import resolve_auto
    from flycamd.daemon.settings import DaemonConfig
    from flycamd.errors import FlycamError

    parser = argparse.ArgumentParser(prog="python -m benchmark.closed_loop",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("inputs", nargs="+", help="clips, suite files or folders of clips")
    parser.add_argument("--modes", default=",".join(MODES),
                        help=f"comma-separated control modes (default: {','.join(MODES)})")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in (*MODES, "vehicle_yaw")]
    if bad or not modes:
        parser.error(f"--modes: unknown mode(s) {', '.join(bad) or '(none)'}; choose from "
                     f"{', '.join((*MODES, 'vehicle_yaw'))}")
    try:
        clips = closed_loop_clips(resolve_inputs(args.inputs))
    except FlycamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    tracker = resolve_auto(DaemonConfig()).tracker.name  # the tracker the policy runs, for the baseline
    rows, failed = [], 0
    for clip in clips:
        for mode in modes:
            try:  # one clip that cannot run (no visible target, a daemon that would not start) is named
                rows.append(LoopRow(clip.name, mode, run_clip(clip, mode, tracker, False),
                                    run_clip(clip, mode, tracker, True)))
            except (FlycamError, OSError, ValueError) as exc:
                failed += 1
                print(f"{clip.name} {mode}: failed: {exc}", file=sys.stderr, flush=True)
                continue
            print(f"{clip.name} {mode}: done", file=sys.stderr, flush=True)
    print(format_table(rows, tracker), end="")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
