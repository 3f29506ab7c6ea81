"""SIGHUP reload: read and check the new config, keep the running one if it is bad, log the switch."""

from __future__ import annotations

import logging
from collections.abc import Callable

from flycamd.daemon import metrics
from flycamd.daemon.settings import DaemonConfig
from flycamd.daemon.startup import preflight
from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)


def next_config(load: Callable[[], DaemonConfig] | None, running: DaemonConfig) -> DaemonConfig | None:
    """The config to restart the pipeline with, or None to keep the running pipeline as it is."""
    if load is None:
        logger.warning("SIGHUP: no config file to reload; restarting the pipeline")
        return running
    try:
        new_cfg = load()
        preflight(new_cfg)
    except FlycamError as exc:
        logger.error("reload failed, keeping the running config: %s", exc)
        metrics.RELOADS.labels(result="error").inc()
        return None
    if (new_cfg.metrics.host, new_cfg.metrics.port) != (running.metrics.host, running.metrics.port):
        logger.warning("metrics.host/port changes take effect at the next start")
    return new_cfg


def relay_changed(old: DaemonConfig, new: DaemonConfig) -> bool:
    """True when the MAVLink relay must be reopened (its link or the dead-man settings changed)."""
    return (new.mavlink, new.control) != (old.mavlink, old.control)


def switched(old: DaemonConfig, new: DaemonConfig) -> None:
    """Metrics and log line for a completed switch from `old` to `new`."""
    metrics.TRACKER_INFO.labels(tracker=old.tracker.name).set(0)
    metrics.RELOADS.labels(result="ok").inc()
    logger.warning(
        "config reloaded: tracker %s, detector %s, source %s",
        new.tracker.name,
        new.detector.name,
        new.source.spec,
    )
