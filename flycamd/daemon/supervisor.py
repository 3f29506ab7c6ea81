"""The supervisor (the daemon's main process): starts the children, restarts them, serves health, signals.

Children: `capture` (source -> ring), `tracker` (ring -> track records), `detector` (answers the tracker's
detection requests) and, when `control.enabled`, `control` (flycamd.control.process.control_main).
A child that dies, or whose progress beat is older than `supervisor.freeze_timeout_s`, is (killed and)
restarted after a doubling backoff; more than `max_restarts` within `restart_window_s` ends the daemon
with exit code 1 so systemd takes over. SIGTERM/SIGINT stop everything within `stop_timeout_s`;
SIGHUP reloads the config and restarts the pipeline without exiting.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flycamd.core import Box, TrackRecord
from flycamd.daemon import metrics, telemetry
from flycamd.daemon.process import MP, spawn_child
from flycamd.daemon.ring import (
    FRAMES_READ,
    LAST_TRACK_NS,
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
from flycamd.daemon.tracker import LAST_BOX_MAILBOX
from flycamd.daemon.tracklog import OverlayRecorder, TrackLog
from flycamd.errors import FlycamError
from flycamd.sources import SourceLost, check_preload, is_live_spec, open_source

logger = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED = 0, 1
RECORDS_QUEUE_SIZE = 256
CONTROL_QUEUE_SIZE = 8
SELECTIONS_QUEUE_SIZE = 8
TELEMETRY_QUEUE_SIZE = 64
STATE_NAMES = {0: "searching", 1: "tracking", 2: "lost"}


@dataclass
class SourceInfo:
    """What the probe found out about the source before the ring is sized."""

    width: int
    height: int
    fps: float | None
    is_live: bool


@dataclass
class Child:
    """One supervised child and its current generation's private channels."""

    name: str
    target: str
    with_context: bool = True
    proc: Any = None
    progress: Any = None
    telemetry_q: Any = None
    channels: dict[str, Any] = field(default_factory=dict)
    started_at: float = 0.0
    restarts: deque = field(default_factory=deque)
    restart_due: float | None = None
    finished: bool = False
    retired: list[threading.Event] = field(default_factory=list)

    @property
    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc is not None and self.proc.is_alive()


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
        self.cfg = cfg
        self._reload_config = reload
        self.notifier = notifier or Notifier()
        self.track_log = TrackLog(track_log) if track_log else None
        self._record_path = record
        self.recorder: OverlayRecorder | None = None
        self.ring: FrameRing | None = None
        self.source: SourceInfo | None = None
        self.children: dict[str, Child] = {}
        self.stop_flag = MP.RawValue("b", 0)
        self.http: Any = None
        self._stop_requested = False
        self._reload_requested = False
        self._ready_sent = False
        self._last_watchdog = 0.0
        self._status = "starting"
        self._sink_lock = threading.Lock()
        self._control_event: Any = None
        self.records_seen = 0
        self.exit_code = EXIT_OK
        self._log_level = logging.getLogger().getEffectiveLevel()
        self._frames_read_carry = 0
        self._tracked_carry = 0
        self._resume_tracking = False
        self._last_box_carry: list[float] | None = None

    # --- signals -------------------------------------------------------------------------------
    def _install_signals(self) -> None:
        def on_stop(signum: int, frame: Any) -> None:
            self._stop_requested = True

        def on_hup(signum: int, frame: Any) -> None:
            self._reload_requested = True

        signal.signal(signal.SIGTERM, on_stop)
        signal.signal(signal.SIGINT, on_stop)
        signal.signal(signal.SIGHUP, on_hup)

    # --- health --------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """Body of /healthz: the supervisor is alive; children, state and counters."""
        ring = self.ring
        return {
            "status": "alive",
            "pid": os.getpid(),
            "phase": self._status,
            "tracker": self.cfg.tracker.name,
            "detector": self.cfg.detector.name,
            "source": self.cfg.source.spec,
            "source_state": SourceState.NAMES.get(int(ring.meta[SOURCE_STATE]), "?") if ring else "starting",
            "state": STATE_NAMES.get(int(ring.meta[TRACK_STATE]), "?") if ring else None,
            "frames_tracked": int(ring.meta[TRACKED]) if ring else 0,
            "children": {
                c.name: {"pid": c.proc.pid if c.proc else None, "alive": c.alive, "restarts": len(c.restarts)}
                for c in self.children.values()
            },
        }

    def ready(self) -> tuple[bool, dict[str, Any]]:
        """Body of /readyz: ready iff frames are fresh and the pipeline is in a known state."""
        ring = self.ring
        if ring is None:
            return False, {"ready": False, "reason": self._status}
        source_state = int(ring.meta[SOURCE_STATE])
        if source_state != SourceState.STREAMING:
            name = SourceState.NAMES.get(source_state, "?")
            return False, {"ready": False, "reason": f"source {name}"}
        last_ns = int(ring.meta[LAST_TRACK_NS])
        age_s = (time.monotonic_ns() - last_ns) / 1e9 if last_ns else None
        if age_s is None or age_s > self.cfg.metrics.ready_stale_s:
            return False, {"ready": False, "reason": "no fresh tracked frame", "frame_age_s": age_s}
        down = [c.name for c in self.children.values() if not c.alive and not c.finished]
        if down:
            return False, {"ready": False, "reason": f"restarting {', '.join(down)}"}
        return True, {
            "ready": True,
            "state": STATE_NAMES.get(int(ring.meta[TRACK_STATE]), "?"),
            "frame_age_s": round(age_s, 4),
        }

    def _start_http(self) -> None:
        if not self.cfg.metrics.enabled:
            return
        from flycamd.daemon.health import HealthServer

        try:
            self.http = HealthServer(self.cfg.metrics.host, self.cfg.metrics.port, self.health, self.ready)
        except OSError as exc:
            raise FlycamError(
                f"metrics.port: cannot listen on {self.cfg.metrics.host}:{self.cfg.metrics.port}: "
                f"{exc.strerror}"
            ) from exc
        self.http.start()
        logger.warning(
            "metrics on http://%s:%d/metrics (health: /healthz, /readyz)", self.http.host, self.http.port
        )

    # --- track records -------------------------------------------------------------------------
    def _on_record(self, record: TrackRecord) -> None:
        with self._sink_lock:
            self.records_seen += 1
            if self.track_log is not None:
                self.track_log.write(record)
            if self._record_path and self.ring is not None:
                got = self.ring.read(record.frame_index)
                if got is not None:
                    if self.recorder is None:
                        fps = self.source.fps if self.source else None
                        self.recorder = OverlayRecorder(self._record_path, fps or 25.0)
                    self.recorder.write(record, got[0])
        control = self.children.get("control")
        if control is not None and "records" in control.channels:
            q = control.channels["records"]
            try:
                q.put_nowait(record)
            except queue.Full:
                metrics.RECORDS_DROPPED.labels(consumer="control").inc()
                try:
                    q.get_nowait()  # drop the oldest: the controller wants the newest
                    q.put_nowait(record)
                except (queue.Empty, queue.Full):
                    pass

    @staticmethod
    def _reader(q: Any, retired: threading.Event, handle: Callable[[Any], None]) -> threading.Thread:
        """A thread that applies items from one child generation's queue until it is retired and empty."""

        def run() -> None:
            while True:
                try:
                    item = q.get(timeout=0.1)
                except queue.Empty:
                    if retired.is_set():
                        return
                    continue
                except (OSError, EOFError, ValueError):
                    return
                try:
                    handle(item)
                except Exception:  # noqa: BLE001 - a bad item must not stop the reader
                    logger.exception("failed to handle %r", type(item))

        thread = threading.Thread(target=run, daemon=True, name="reader")
        thread.start()
        return thread

    # --- children ------------------------------------------------------------------------------
    def _define_children(self) -> None:
        self.children = {
            "capture": Child("capture", "flycamd.daemon.capture:capture_main"),
            "tracker": Child("tracker", "flycamd.daemon.tracker:tracker_main"),
        }
        if self.cfg.reinit.auto_acquire or self.cfg.reinit.verify_interval_s > 0 or self.cfg.control.enabled:
            self.children["detector"] = Child("detector", "flycamd.daemon.detector:detector_main")
        if self.cfg.control.enabled:
            self.children["control"] = Child(
                "control", "flycamd.control.process:control_main", with_context=False
            )

    def _start_child(self, child: Child) -> None:
        assert self.ring is not None
        retired = threading.Event()
        child.retired.append(retired)
        child.progress = MP.Value("d", time.monotonic(), lock=False)
        child.telemetry_q = MP.Queue(TELEMETRY_QUEUE_SIZE)
        self._reader(child.telemetry_q, retired, telemetry.apply)
        spec = self.ring.spec
        if child.name == "tracker":
            records, selections = MP.Queue(RECORDS_QUEUE_SIZE), MP.Queue(SELECTIONS_QUEUE_SIZE)
            selections.cancel_join_thread()  # we write it; a dead reader must not hold up our exit
            child.channels = {"records": records, "selections": selections}
            self._reader(records, retired, self._on_record)
            args: tuple = (self.cfg, spec, records, selections)
        elif child.name == "control":
            records, selections = MP.Queue(CONTROL_QUEUE_SIZE), MP.Queue(SELECTIONS_QUEUE_SIZE)
            records.cancel_join_thread()  # we write it; a dead reader must not hold up our exit
            self._control_event = MP.Event()
            child.channels = {"records": records, "selections": selections}
            args = (self.cfg, records, selections, self._control_event, child.progress)
        else:
            args = (self.cfg, spec)
        child.proc = spawn_child(
            child.name,
            child.target,
            args,
            stop_flag=self.stop_flag,
            telemetry_q=child.telemetry_q,
            progress=child.progress,
            with_context=child.with_context,
            log_level=self._log_level,
        )
        child.started_at = time.monotonic()
        child.restart_due = None
        metrics.PROCESS_UP.labels(process=child.name).set(1)
        logger.info("started %s (pid %d)", child.name, child.proc.pid)

    def _retire(self, child: Child) -> None:
        for ev in child.retired:
            ev.set()
        child.retired.clear()
        child.channels = {}
        metrics.PROCESS_UP.labels(process=child.name).set(0)

    def _relay_selections(self) -> None:
        control, tracker = self.children.get("control"), self.children.get("tracker")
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

    def _check_children(self, now: float) -> None:
        sup = self.cfg.supervisor
        for child in self.children.values():
            if child.finished:
                continue
            if child.restart_due is not None:
                if now >= child.restart_due:
                    self._start_child(child)
                continue
            if child.proc is None:
                continue
            if child.proc.is_alive():
                grace = (
                    sup.startup_grace_s
                    if now - child.started_at < sup.startup_grace_s + sup.freeze_timeout_s
                    else 0.0
                )
                if now - child.progress.value > sup.freeze_timeout_s + grace:
                    logger.error(
                        "%s (pid %d) made no progress for %.1f s: killing it",
                        child.name,
                        child.proc.pid,
                        now - child.progress.value,
                    )
                    os.kill(child.proc.pid, signal.SIGKILL)
                    child.proc.join(1.0)
                else:
                    continue
            code = child.proc.exitcode
            child.proc.join(0.1)
            if code == 0 and self._finished_normally(child):
                logger.info("%s finished", child.name)
                child.finished = True
                self._retire(child)
                continue
            self._schedule_restart(child, code, now)

    def _finished_normally(self, child: Child) -> bool:
        assert self.ring is not None
        ended = int(self.ring.meta[SOURCE_STATE]) == SourceState.ENDED
        return ended and child.name in ("capture", "tracker")

    def _schedule_restart(self, child: Child, code: int | None, now: float) -> None:
        sup = self.cfg.supervisor
        self._retire(child)
        while child.restarts and now - child.restarts[0] > sup.restart_window_s:
            child.restarts.popleft()
        if len(child.restarts) >= sup.max_restarts:
            logger.error(
                "%s died (exit %s) %d times within %.0f s: giving up",
                child.name,
                code,
                len(child.restarts) + 1,
                sup.restart_window_s,
            )
            self.exit_code = EXIT_FAILED
            self._stop_requested = True
            return
        child.restarts.append(now)
        delay = min(sup.restart_backoff_s * 2 ** (len(child.restarts) - 1), sup.restart_backoff_max_s)
        logger.warning("%s died (exit %s); restarting in %.2f s", child.name, code, delay)
        metrics.RESTARTS.labels(process=child.name).inc()
        child.restart_due = now + delay

    # --- pipeline ------------------------------------------------------------------------------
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
                backoff = min(backoff * 2, self.cfg.source.reconnect_max_s)
        return None

    def _start_pipeline(self, probed: SourceInfo | None = None) -> bool:
        info = probed or self._wait_for_source()
        if info is None:
            return False
        self.source = info
        self.stop_flag.value = 0
        ring = FrameRing.create(self.cfg.ring.slots, info.width, info.height)
        ring.meta[FRAMES_READ] = self._frames_read_carry
        # After a reload the new tracker resumes like a restarted one: no initial box again, and the
        # gating of its first acquisition starts from the last box of the old pipeline.
        ring.meta[TRACKED] = self._tracked_carry
        if self._last_box_carry is not None:
            ring.mailbox(LAST_BOX_MAILBOX).post(self._last_box_carry)
            ring.meta[RESUME] = int(self._resume_tracking)
        ring.meta[LOSSLESS] = int(not self.cfg.source.realtime and not info.is_live)
        self.ring = ring
        self._ready_sent = False
        self._define_children()
        if self.cfg.control.enabled:
            import flycamd.control.metrics  # noqa: F401  (declares the control metrics here)
        for child in self.children.values():
            self._start_child(child)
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
        deadline = time.monotonic() + self.cfg.supervisor.stop_timeout_s
        self.stop_flag.value = 1
        if self._control_event is not None:
            self._control_event.set()
        for child in self.children.values():
            if child.proc is not None:
                child.proc.join(max(0.0, deadline - time.monotonic()))
        for child in self.children.values():
            if child.proc is not None and child.proc.is_alive():
                logger.warning("%s did not stop in time: killing it", child.name)
                os.kill(child.proc.pid, signal.SIGKILL)
                child.proc.join(0.5)
            self._retire(child)
        if self.ring is not None:
            self._frames_read_carry = int(self.ring.meta[FRAMES_READ])
            self._tracked_carry = int(self.ring.meta[TRACKED])
            self._resume_tracking = int(self.ring.meta[TRACK_STATE]) == 1
            last_box = self.ring.mailbox(LAST_BOX_MAILBOX).peek()
            if last_box is not None and last_box[0]:
                self._last_box_carry = [float(v) for v in last_box[1][:4]]
            time.sleep(0.05)  # let the record readers finish the last records
            with self._sink_lock:
                ring, self.ring = self.ring, None
            ring.close()
        self.children = {}
        self._control_event = None

    def _pipeline_done(self) -> bool:
        return all(c.finished for c in self.children.values() if c.name in ("capture", "tracker"))

    def _notify(self, now: float) -> None:
        ring = self.ring
        if ring is None:
            return
        if not self._ready_sent and int(ring.meta[TRACKED]) > 0:
            self._ready_sent = True
            self.notifier.ready(f"tracking with {self.cfg.tracker.name}")
            logger.info("ready: first frame processed")
        wd = self.notifier.watchdog_s
        if not self._ready_sent or wd is None or now - self._last_watchdog < wd / 3:
            return
        last_ns = int(ring.meta[LAST_TRACK_NS])
        fresh = last_ns and (time.monotonic_ns() - last_ns) / 1e9 < self.cfg.supervisor.watchdog_stale_s
        tracker = self.children.get("tracker")
        if fresh and tracker is not None and tracker.alive:
            self.notifier.watchdog()
            self._last_watchdog = now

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
            if not self._start_pipeline(probed):
                return self.exit_code
            while not self._stop_requested:
                now = time.monotonic()
                if self._reload_requested:
                    self._reload()
                    continue
                self._check_children(now)
                self._relay_selections()
                self._notify(now)
                if self._pipeline_done():
                    logger.info("source ended: stopping")
                    break
                time.sleep(0.02)
        finally:
            if self._stop_requested:
                logger.info("stopping (signal or restart limit)")
            self.notifier.stopping()
            self._status = "stopping"
            self._stop_pipeline()
            with self._sink_lock:
                if self.track_log is not None:
                    self.track_log.close()
                if self.recorder is not None:
                    self.recorder.close()
            if self.http is not None:
                self.http.close()
            self.notifier.close()
        return self.exit_code
