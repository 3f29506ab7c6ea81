"""The supervisor (the daemon's main process): a short coordinator of small pieces.

Children: `capture` (source -> ring), `tracker` (ring -> track records), `detector` (answers the tracker's
detection requests) and, when `control.enabled`, `control` (flycamd.control.process.control_main).
A child that dies, or whose progress beat is older than `supervisor.freeze_timeout_s`, is (killed and)
restarted after a doubling backoff; more than `max_restarts` within `restart_window_s` ends the daemon
with exit code 1 so systemd takes over. SIGTERM/SIGINT stop everything within `stop_timeout_s`;
SIGHUP reloads the config and restarts the pipeline without exiting.

Each concern lives in its own module: preflight / source probe / waiting for a live source
(flycamd.daemon.startup), one pipeline generation with its ring, children and selection relay
(flycamd.daemon.pipeline), child lifecycle (flycamd.daemon.children), SIGHUP reload
(flycamd.daemon.reload), the track log / overlay video (flycamd.daemon.recordsink), health endpoints
(flycamd.daemon.health, bodies from flycamd.daemon.status), systemd notifications
(flycamd.daemon.watchdog), the MAVLink relay that owns the vehicle link and stops the gimbal when the
control process cannot (flycamd.mavlink.relay). This class only wires them and runs the loop.
"""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Callable
from typing import Any

from flycamd.daemon import reload as reloading
from flycamd.daemon.children import ChildSet
from flycamd.daemon.pipeline import Carry, Pipeline
from flycamd.daemon.process import MP
from flycamd.daemon.recordsink import RecordSink
from flycamd.daemon.ring import FrameRing
from flycamd.daemon.sdnotify import Notifier
from flycamd.daemon.settings import DaemonConfig
from flycamd.daemon.startup import SourceInfo, preflight, probe_source, wait_for_source
from flycamd.daemon.status import StatusView
from flycamd.daemon.watchdog import WatchdogFeeder
from flycamd.errors import FlycamError
from flycamd.sources import check_preload, is_live_spec

__all__ = ["EXIT_FAILED", "EXIT_OK", "SourceInfo", "Supervisor", "preflight", "probe_source"]

logger = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED = 0, 1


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
        self.pipeline: Pipeline | None = None
        self.source: SourceInfo | None = None
        self.relay: Any = None
        self.stop_flag = MP.RawValue("b", 0)
        self.http: Any = None
        self._stop_requested = False
        self._reload_requested = False
        self._status = "starting"
        self.exit_code = EXIT_OK
        self._log_level = logging.getLogger().getEffectiveLevel()
        self._carry = Carry()
        self.status = StatusView(self)

    # --- what the status view reads ------------------------------------------------------------------
    @property
    def phase(self) -> str:
        """starting / running / stopping / waiting for source: ..."""
        return self._status

    @property
    def ring(self) -> FrameRing | None:
        """The running pipeline's frame ring."""
        return self.pipeline.ring if self.pipeline else None

    @property
    def children(self) -> ChildSet | None:
        """The running pipeline's children."""
        return self.pipeline.children if self.pipeline else None

    # --- signals (handlers only set flags: nothing that takes a lock) --------------------------------
    def _install_signals(self) -> None:
        def on_stop(signum: int, frame: Any) -> None:
            self._stop_requested = True

        def on_hup(signum: int, frame: Any) -> None:
            self._reload_requested = True

        signal.signal(signal.SIGTERM, on_stop)
        signal.signal(signal.SIGINT, on_stop)
        signal.signal(signal.SIGHUP, on_hup)

    # --- health endpoints ----------------------------------------------------------------------------
    def _start_http(self) -> None:
        if not self.cfg.metrics.enabled:
            return
        from flycamd.daemon.health import HealthServer

        m = self.cfg.metrics
        try:
            self.http = HealthServer(m.host, m.port, self.status.health, self.status.ready)
        except OSError as exc:
            raise FlycamError(f"metrics.port: cannot listen on {m.host}:{m.port}: {exc.strerror}") from exc
        self.http.start()
        logger.warning(
            "metrics on http://%s:%d/metrics (health: /healthz, /readyz)", self.http.host, self.http.port
        )

    # --- the MAVLink relay (outlives pipelines: it must zero the gimbal when control cannot) ---------
    def _start_relay(self) -> None:
        if not self.cfg.control.enabled or self.relay is not None:
            return
        import flycamd.control.metrics  # noqa: F401  (declares the control metrics here)
        from flycamd.mavlink.relay import Relay

        self.relay = Relay(self.cfg.mavlink, self.cfg.control).start()

    def _stop_relay(self) -> None:
        if self.relay is not None:
            self.relay.close()
            self.relay = None

    # --- pipeline generations ------------------------------------------------------------------------
    def _start_pipeline(self, probed: SourceInfo | None = None) -> bool:
        info = probed or wait_for_source(
            self.cfg, lambda: self._stop_requested, self._set_status, self._feed_watchdog
        )
        if info is None:
            return False
        self.source = info
        self.watchdog.reset_ready()
        self._start_relay()
        self.pipeline = Pipeline(
            self.cfg,
            info,
            self._carry,
            sink=self.sink,
            relay=self.relay,
            stop_flag=self.stop_flag,
            log_level=self._log_level,
        )
        self.pipeline.start()
        self._status = "running"
        return True

    def _stop_pipeline(self) -> None:
        if self.pipeline is not None:
            self._carry = self.pipeline.stop()
            self.pipeline = None

    def _reload(self) -> None:
        self._reload_requested = False
        new_cfg = reloading.next_config(self._reload_config, self.cfg)
        if new_cfg is None:
            return
        self.notifier.reloading()
        self._stop_pipeline()
        if reloading.relay_changed(self.cfg, new_cfg):
            self._stop_relay()
        reloading.switched(self.cfg, new_cfg)
        self.cfg = new_cfg
        self._start_pipeline()

    def _set_status(self, status: str) -> None:
        self._status = status

    def _feed_watchdog(self) -> None:
        tracked = self.pipeline.tracked if self.pipeline else 0
        self.watchdog.tick(time.monotonic(), tracked, self.cfg.tracker.name)

    # --- the loop ------------------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop_requested:
            if self._reload_requested:
                self._reload()
                continue
            if self.pipeline is not None and not self.pipeline.check(time.monotonic()):
                self.exit_code = EXIT_FAILED
                self._stop_requested = True
                break
            self._feed_watchdog()  # on the supervisor's own liveness, whatever the source does
            if self.pipeline is not None and self.pipeline.done():
                logger.info("source ended: stopping")
                break
            time.sleep(0.02)

    def run(self) -> int:
        """Run until done; the exit code (0: source ended or stopped by signal, 1: gave up restarting)."""
        preflight(self.cfg)
        if self.cfg.source.preload and is_live_spec(self.cfg.source.spec):
            check_preload(self.cfg.source.spec, self.cfg.source.preload_max_mb)  # live: one line, exit now
        probed = None if is_live_spec(self.cfg.source.spec) else probe_source(self.cfg)  # a bad file: now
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
