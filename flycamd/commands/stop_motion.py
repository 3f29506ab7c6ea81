"""`flycamd stop-motion --config FILE`: zero gimbal / yaw rates and release gimbal control, from a fresh
process (the systemd unit's ExecStopPost, after every exit of the daemon, a SIGKILL included)."""

from __future__ import annotations

import argparse

from flycamd.errors import FlycamError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The daemon's config (its control and mavlink sections) and how long to wait for the vehicle."""
    parser.add_argument("--config", required=True, help="the YAML config of `flycamd run`")
    parser.add_argument(
        "--wait",
        type=float,
        default=None,
        metavar="S",
        help="seconds to wait for the vehicle's HEARTBEAT (default 3)",
    )


def main(args: argparse.Namespace) -> int:
    """0 once the zeros went to a live vehicle link (or control is off); a one-line error otherwise."""
    from flycamd.config import load_file
    from flycamd.control.process import STOP_WAIT_S, stop_motion
    from flycamd.daemon.settings import DaemonConfig

    if args.wait is not None and not 0.0 <= args.wait <= 60.0:
        raise FlycamError(f"--wait {args.wait:g}: expected 0 to 60 seconds")
    cfg = load_file(DaemonConfig, args.config)
    if not cfg.control.enabled:
        print(f"{args.config}: control.enabled is false: nothing to stop")
        return 0
    wait_s = STOP_WAIT_S if args.wait is None else args.wait
    if not stop_motion(cfg.control, cfg.mavlink, wait_s):
        raise FlycamError(
            f"mavlink.connection {cfg.mavlink.connection!r}: no HEARTBEAT from the vehicle within "
            f"{wait_s:g} s; zero rates were sent unconfirmed"
        )
    print(f"zero rates sent and gimbal control released on {cfg.mavlink.connection}")
    return 0
