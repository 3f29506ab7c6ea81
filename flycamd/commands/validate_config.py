"""`flycamd validate-config FILE`: check a daemon config file strictly; prints OK or the one-line error."""

from __future__ import annotations

import argparse

from flycamd.config import load_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The config file to check."""
    parser.add_argument("config", help="YAML config file of `flycamd run`")


def main(args: argparse.Namespace) -> int:
    """Print OK, or raise the ConfigError (the CLI prints it as one line and exits non-zero)."""
    from flycamd.daemon.settings import DaemonConfig

    cfg = load_file(DaemonConfig, args.config)
    from flycamd import trackers

    if cfg.tracker.name != "auto":  # auto: the measured default (flycamd.daemon.defaults)
        trackers.get_spec(cfg.tracker.name)  # an unknown tracker name is a config error too
    print(f"{args.config}: OK")
    return 0
