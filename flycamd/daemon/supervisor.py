"""The supervisor (the daemon's main process): starts the children, restarts them, serves health, signals.

Children: `capture` (source -> ring), `tracker` (ring -> track records), `detector` (answers the tracker's
detection requests) and, when `control.enabled`, `control` (flycamd.control.process.control_main).
A child that dies, or whose progress beat is older than `supervisor.freeze_timeout_s`, is (killed and)
restarted after a doubling backoff; more than `max_restarts` within `restart_window_s` ends the daemon
with exit code 1 so systemd takes over. SIGTERM/SIGINT stop everything within `stop_timeout_s`;
SIGHUP reloads the config and restarts the pipeline without exiting.

The pieces live in their own modules: child lifecycle (flycamd.daemon.children), the track log /
overlay video (flycamd.daemon.recordsink), systemd notifications (flycamd.daemon.watchdog), the
MAVLink relay that owns the vehicle link and stops the gimbal when the control process cannot
(flycamd.mavlink.relay). This module wires them together: pipeline start / stop, reload, health.
"""

from __future__ import annotations

import logging
import math
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from flycamd.core import Box
from flycamd.daemon import metrics
from flycamd.daemon.children import Child, ChildSet, reader
from flycamd.daemon.process import MP
from flycamd.daemon.recordsink import RecordSink
from flycamd.daemon.ring import (
    FRAMES_READ,
    LOSSLESS,
    RESUME,
    SOURCE_STATE,
    TRACK_STATE,
    TRACKED,
    FrameRing,
    SourceState,
)
from flycamd.daemon.sdnotify import Notifier
from flycamd.daemon.settings import DaemonConfig
from flycamd.daemon.status import StatusView
from flycamd.daemon.tracker import LAST_BOX_MAILBOX
from flycamd.daemon.watchdog import WatchdogFeeder
from flycamd.errors import FlycamError
from flycamd.sources import SourceLost, check_preload, is_live_spec, open_source

logger = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED = 0, 1
RECORDS_QUEUE_SIZE = 256
SELECTIONS_QUEUE_SIZE = 8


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

    frame = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    tracker = trackers.create(cfg.tracker.name)
    try:
        tracker.init(frame, Box(140, 90, 40, 60))
        tracker.update(frame)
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
        detector.detect(frame)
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


class Supervisor:
    """Runs the pipeline until the source ends, a stop signal arrives, or restarts exceed the cap."""

    def __init__(
        self,
        cfg: DaemonConfig,
        *,
        reload: Callable[[], DaemonConfig] | None = None,
        track_log: str | None = None,
        record: str | None = None,
        notifier: Notifier | None = None,
    ) -> None:
        from flycamd.daemon.defaults import resolve_auto

        self.cfg = resolve_auto(cfg)  # tracker / detector "auto": the measured defaults
        self._reload_config = reload
        self.notifier = notifier or Notifier()
        self.watchdog = WatchdogFeeder(self.notifier)
        self.sink = RecordSink(track_log, record)
        self.ring: FrameRing | None = None
        self.source: SourceInfo | None = None
        self.children: ChildSet | None = None
        self.relay: Any = None
        self.stop_flag = MP.RawValue("b", 0)
        self.http: Any = None
        self._stop_requested = False
        self._reload_requested = False
        self._status = "starting"
        self.exit_code = EXIT_OK
        self._log_level = logging.getLogger().getEffectiveLevel()
        self._carry: dict[str, Any] = {"frames_read": 0, "tracked": 0, "resume": False, "last_box": None}
        self.status = StatusView(self)

    # --- signals (handlers only set flags: nothing that takes a lock) --------------------------------
    def _install_signals(self) -> None:
        def on_stop(signum: int, frame: Any) -> None:
            self._stop_requested = True

        def on_hup(signum: int, frame: Any) -> None:
            self._reload_requested = True

        signal.signal(signal.SIGTERM, on_stop)
        signal.signal(signal.SIGINT, on_stop)
        signal.signal(signal.SIGHUP, on_hup)

    # --- health --------------------------------------------------------------------------------------
    @property
    def phase(self) -> str:
        """starting / running / stopping / waiting for source: ..."""
        return self._status

    def _start_http(self) -> None:
        if not self.cfg.metrics.enabled:
            return
        from flycamd.daemon.health import HealthServer

        try:
            m = self.cfg.metrics
            self.http = HealthServer(m.host, m.port, self.status.health, self.status.ready)
        except OSError as exc:
            raise FlycamError(
                f"metrics.port: cannot listen on {self.cfg.metrics.host}:{self.cfg.metrics.port}: "
                f"{exc.strerror}"
            ) from exc
        self.http.start()
        logger.warning(
            "metrics on http://%s:%d/metrics (health: /healthz, /readyz)", self.http.host, self.http.port
        )

    # --- children ------------------------------------------------------------------------------------
    def _define_children(self) -> ChildSet:
        cfg = self.cfg
        children = ChildSet(
            cfg.supervisor,
            self._child_args,
            stop_flag=self.stop_flag,
            log_level=self._log_level,
            on_death=self._on_child_death,
            is_finished=self._finished_normally,
        )
        children.add(Child("capture", "flycamd.daemon.capture:capture_main"))
        children.add(Child("tracker", "flycamd.daemon.tracker:tracker_main"))
        if cfg.reinit.auto_acquire or cfg.reinit.verify_interval_s > 0 or cfg.control.enabled:
            children.add(Child("detector", "flycamd.daemon.detector:detector_main"))
        if cfg.control.enabled:
            children.add(
                Child(
                    "control",
                    "flycamd.control.process:control_main",
                    freeze_timeout_s=cfg.supervisor.control_freeze_timeout_s,
                )
            )
        return children

    def _child_args(self, child: Child, retired: threading.Event) -> tuple:
        assert self.ring is not None
        spec = self.ring.spec
        if child.name == "tracker":
            records, selections = MP.Queue(RECORDS_QUEUE_SIZE), MP.Queue(SELECTIONS_QUEUE_SIZE)
            selections.cancel_join_thread()  # we write it; a dead reader must not hold up our exit
            child.channels = {"records": records, "selections": selections}
            reader(records, retired, self.sink)
            return (self.cfg, spec, records, selections)
        if child.name == "control":
            selections = MP.Queue(SELECTIONS_QUEUE_SIZE)
            child.channels = {"selections": selections}
            return (self.cfg, spec, selections, self.relay.endpoint)
        return (self.cfg, spec)

    def _on_child_death(self, child: Child) -> None:
        if child.name == "control" and self.relay is not None:
            self.relay.child_gone()  # at once, not only after the dead-man delay

    def _finished_normally(self, child: Child) -> bool:
        assert self.ring is not None
        ended = int(self.ring.meta[SOURCE_STATE]) == SourceState.ENDED
        return ended and child.name in ("capture", "tracker")

    def _relay_selections(self) -> None:
        children = self.children
        control = children.get("control") if children else None
        tracker = children.get("tracker") if children else None
        if control is None or "selections" not in control.channels:
            return
        for _ in range(SELECTIONS_QUEUE_SIZE):
            try:
                selection = control.channels["selections"].get_nowait()
            except (queue.Empty, OSError, EOFError, ValueError):
                return
            if tracker is not None and "selections" in tracker.channels:
                try:
                    tracker.channels["selections"].put_nowait(selection)
                except queue.Full:
                    logger.warning("tracker selection queue full; dropped %r", selection)

    # --- pipeline ------------------------------------------------------------------------------------
    def _wait_for_source(self) -> SourceInfo | None:
        """Probe the source; a live source that is not there yet is retried (with backoff) until stop,
        or until `source.give_up_s` (if set) has passed: then a FlycamError (exit code 2)."""
        backoff = self.cfg.source.reconnect_initial_s
        give_up_s = self.cfg.source.give_up_s
        deadline = time.monotonic() + give_up_s if give_up_s > 0 else math.inf
        while not self._stop_requested:
            try:
                return probe_source(self.cfg)
            except SourceLost as exc:
                if not is_live_spec(self.cfg.source.spec):
                    raise
                if time.monotonic() >= deadline:
                    raise FlycamError(f"source {self.cfg.source.spec}: not reachable for {give_up_s:g} s "
                                      f"(source.give_up_s): {exc}") from None
                self._status = f"waiting for source: {exc}"
                logger.warning("%s; retrying in %.1f s", exc, backoff)
                end = time.monotonic() + backoff
                while time.monotonic() < end and not self._stop_requested:
                    time.sleep(0.05)
                    self.watchdog.tick(time.monotonic(), 0, self.cfg.tracker.name)
                backoff = min(backoff * 2, self.cfg.source.reconnect_max_s)
        return None

    def _start_relay(self) -> None:
        if not self.cfg.control.enabled or self.relay is not None:
            return
        import flycamd.control.metrics  # noqa: F401  (declares the control metrics here)
        from flycamd.mavlink.relay import Relay

        self.relay = Relay(self.cfg.mavlink, self.cfg.control).start()

    def _start_pipeline(self, probed: SourceInfo | None = None) -> bool:
        info = probed or self._wait_for_source()
        if info is None:
            return False
        self.source = info
        self.stop_flag.value = 0
        carry = self._carry
        ring = FrameRing.create(self.cfg.ring.slots, info.width, info.height)
        ring.meta[FRAMES_READ] = carry["frames_read"]
        # After a reload the new tracker resumes like a restarted one: no initial box again, and the
        # gating of its first acquisition starts from the last box of the old pipeline.
        ring.meta[TRACKED] = carry["tracked"]
        if carry["last_box"] is not None:
            ring.mailbox(LAST_BOX_MAILBOX).post(carry["last_box"])
            ring.meta[RESUME] = int(carry["resume"])
        ring.meta[LOSSLESS] = int(not self.cfg.source.realtime and not info.is_live)
        self.ring = ring
        self.sink.attach(ring, info.fps)
        self.watchdog.reset_ready()
        self._start_relay()
        self.children = self._define_children()
        self.children.start_all()
        self._status = "running"
        metrics.TRACKER_INFO.labels(tracker=self.cfg.tracker.name).set(1)
        logger.info(
            "pipeline running: source %s (%dx%d), tracker %s, detector %s%s",
            self.cfg.source.spec,
            info.width,
            info.height,
            self.cfg.tracker.name,
            self.cfg.detector.name,
            ", control" if self.cfg.control.enabled else "",
        )
        return True

    def _stop_pipeline(self) -> None:
        if self.children is not None:
            self.children.stop_all(self.cfg.supervisor.stop_timeout_s, first="control")
        if self.ring is not None:
            ring = self.ring
            self._carry = {
                "frames_read": int(ring.meta[FRAMES_READ]),
                "tracked": int(ring.meta[TRACKED]),
                "resume": int(ring.meta[TRACK_STATE]) == 1,
                "last_box": self._carry["last_box"],
            }
            last_box = ring.mailbox(LAST_BOX_MAILBOX).peek()
            if last_box is not None and last_box[0]:
                self._carry["last_box"] = [float(v) for v in last_box[1][:4]]
            time.sleep(0.05)  # let the record readers finish the last records
            self.sink.attach(None)
            self.ring = None
            ring.close()
        self.children = None

    def _stop_relay(self) -> None:
        if self.relay is not None:
            self.relay.close()
            self.relay = None

    def _pipeline_done(self) -> bool:
        children = self.children.children.values() if self.children else ()
        return all(c.finished for c in children if c.name in ("capture", "tracker"))

    def _reload(self) -> None:
        self._reload_requested = False
        if self._reload_config is None:
            logger.warning("SIGHUP: no config file to reload; restarting the pipeline")
            new_cfg = self.cfg
        else:
            try:
                new_cfg = self._reload_config()
                preflight(new_cfg)
            except FlycamError as exc:
                logger.error("reload failed, keeping the running config: %s", exc)
                metrics.RELOADS.labels(result="error").inc()
                return
        self.notifier.reloading()
        if (new_cfg.metrics.host, new_cfg.metrics.port) != (self.cfg.metrics.host, self.cfg.metrics.port):
            logger.warning("metrics.host/port changes take effect at the next start")
        self._stop_pipeline()
        if (new_cfg.mavlink, new_cfg.control) != (self.cfg.mavlink, self.cfg.control):
            self._stop_relay()
        metrics.TRACKER_INFO.labels(tracker=self.cfg.tracker.name).set(0)
        self.cfg = new_cfg
        metrics.RELOADS.labels(result="ok").inc()
        logger.warning(
            "config reloaded: tracker %s, detector %s, source %s",
            new_cfg.tracker.name,
            new_cfg.detector.name,
            new_cfg.source.spec,
        )
        self._start_pipeline()

    def _loop(self) -> None:
        while not self._stop_requested:
            now = time.monotonic()
            if self._reload_requested:
                self._reload()
                continue
            if self.children is not None:
                self.children.check(now)
                if self.children.gave_up:
                    self.exit_code = EXIT_FAILED
                    self._stop_requested = True
                    break
            self._relay_selections()
            ring = self.ring
            self.watchdog.tick(now, int(ring.meta[TRACKED]) if ring else 0, self.cfg.tracker.name)
            if self._pipeline_done():
                logger.info("source ended: stopping")
                break
            time.sleep(0.02)

    def run(self) -> int:
        """Run until done; the exit code (0: source ended or stopped by signal, 1: gave up restarting)."""
        preflight(self.cfg)
        if self.cfg.source.preload and is_live_spec(self.cfg.source.spec):
            check_preload(self.cfg.source.spec, self.cfg.source.preload_max_mb)  # live: one line, exit now
        probed = (
            None if is_live_spec(self.cfg.source.spec) else probe_source(self.cfg)
        )  # a bad file: exit now
        self._install_signals()
        self._start_http()
        try:
            if self._start_pipeline(probed):
                self._loop()
        finally:
            if self._stop_requested:
                logger.info("stopping (signal or restart limit)")
            self.notifier.stopping()
            self._status = "stopping"
            self._stop_pipeline()
            self._stop_relay()
            self.sink.close()
            if self.http is not None:
                self.http.close()
            self.notifier.close()
        return self.exit_code
