"""Before a pipeline starts: the preflight check, the source probe, and waiting for a live source."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flycamd.daemon.settings import DaemonConfig
from flycamd.errors import FlycamError
from flycamd.sources import SourceLost, check_preload, is_live_spec, open_source

logger = logging.getLogger(__name__)


@dataclass
class SourceInfo:
    """What the probe found out about the source before the ring is sized."""

    width: int
    height: int
    fps: float | None
    is_live: bool


def preflight(cfg: DaemonConfig) -> None:
    """Fail fast, with one line, on an unknown tracker, a missing/corrupt model or a bad detector."""
    from flycamd import trackers

    tracker = trackers.create(cfg.tracker.name)
    try:
        trackers.exercise(tracker)
    except FlycamError:
        raise
    except Exception as exc:
        raise FlycamError(
            f"tracker {cfg.tracker.name}: cannot run ({_one_line(exc)}); check its model files "
            f"with `flycamd models`"
        ) from exc
    if not cfg.reinit.auto_acquire and cfg.reinit.verify_interval_s <= 0:
        return
    from flycamd.daemon.detector import make_detector

    try:
        detector = make_detector(cfg.detector)
        detector.detect(np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8))
    except FlycamError:
        raise
    except Exception as exc:
        raise FlycamError(
            f"detector {cfg.detector.name}: cannot load or run its model ({_one_line(exc)})"
        ) from exc


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text[:300] if text else type(exc).__name__


def probe_source(cfg: DaemonConfig) -> SourceInfo:
    """Open the source once to learn its frame size; FlycamError if a file cannot be opened."""
    source = open_source(cfg.source.spec, realtime=False, loop=False)
    try:
        frame, _ = next(iter(source))
    except StopIteration:
        raise FlycamError(f"source {cfg.source.spec}: has no frames") from None
    finally:
        source.close()
    height, width = frame.shape[:2]
    if cfg.source.preload:
        check_preload(cfg.source.spec, cfg.source.preload_max_mb)
    return SourceInfo(width, height, source.fps, bool(source.is_live))


def wait_for_source(
    cfg: DaemonConfig,
    stopping: Callable[[], bool],
    waiting: Callable[[str], None],
    idle: Callable[[], None],
) -> SourceInfo | None:
    """Probe the source; a live source that is not there yet is retried (with backoff) until `stopping()`,
    or until `source.give_up_s` (if set) has passed: then a FlycamError (exit code 2). `waiting(reason)`
    is told each failed try; `idle()` runs every 50 ms of the wait (the watchdog)."""
    backoff = cfg.source.reconnect_initial_s
    give_up_s = cfg.source.give_up_s
    deadline = time.monotonic() + give_up_s if give_up_s > 0 else math.inf
    while not stopping():
        try:
            return probe_source(cfg)
        except SourceLost as exc:
            if not is_live_spec(cfg.source.spec):
                raise
            if time.monotonic() >= deadline:
                raise FlycamError(
                    f"source {cfg.source.spec}: not reachable for {give_up_s:g} s (source.give_up_s): {exc}"
                ) from None
            waiting(f"waiting for source: {exc}")
            logger.warning("%s; retrying in %.1f s", exc, backoff)
            end = time.monotonic() + backoff
            while time.monotonic() < end and not stopping():
                time.sleep(0.05)
                idle()
            backoff = min(backoff * 2, cfg.source.reconnect_max_s)
    return None
