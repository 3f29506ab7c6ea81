"""Child lifecycle: start, freeze detection, restart with a doubling backoff and a cap, stop and reap.

`ChildSet` knows nothing about what a child does; the supervisor gives it a factory for each
generation's arguments and private channels. A stopped child is always reaped: asked to stop, then
SIGKILLed after the stop timeout and joined, so no child outlives the supervisor.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flycamd.daemon import metrics, telemetry
from flycamd.daemon.process import MP, spawn_child
from flycamd.daemon.settings import SupervisorSettings

logger = logging.getLogger(__name__)

TELEMETRY_QUEUE_SIZE = 64
REAP_TIMEOUT_S = 5.0  # a SIGKILLed child is gone long before this


@dataclass
class Child:
    """One supervised child and its current generation's private channels."""

    name: str
    target: str
    freeze_timeout_s: float | None = None  # None: supervisor.freeze_timeout_s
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

    def beat_age(self, now: float) -> float:
        """Seconds since the child's loop last reported progress (or since its start)."""
        return now - self.progress.value

    def loop_started(self) -> bool:
        """True once the child's loop beat at least once (its start-up is over)."""
        return self.progress is not None and self.progress.value > self.started_at


def reader(q: Any, retired: threading.Event, handle: Callable[[Any], None]) -> threading.Thread:
    """A thread that applies items from one child generation's queue until it is retired and empty."""

    def run() -> None:
        while True:
            try:
                item = q.get(timeout=0.1)
            except Exception as exc:  # noqa: BLE001 - queue.Empty, or a queue broken by a killed writer
                if isinstance(exc, (OSError, EOFError, ValueError)) or retired.is_set():
                    return
                continue
            try:
                handle(item)
            except Exception:  # noqa: BLE001 - a bad item must not stop the reader
                logger.exception("failed to handle %r", type(item))

    thread = threading.Thread(target=run, daemon=True, name="reader")
    thread.start()
    return thread


class ChildSet:
    """The supervised children of one pipeline."""

    def __init__(
        self,
        sup: SupervisorSettings,
        make_args: Callable[[Child, threading.Event], tuple],
        *,
        stop_flag: Any,
        log_level: int,
        on_death: Callable[[Child], None] | None = None,
        is_finished: Callable[[Child], bool] | None = None,
    ) -> None:
        self.sup = sup
        self.children: dict[str, Child] = {}
        self._make_args = make_args
        self._stop_flag = stop_flag
        self._log_level = log_level
        self._on_death = on_death
        self._is_finished = is_finished or (lambda child: False)
        self.gave_up = False

    def add(self, child: Child) -> None:
        """Register a child (started by `start_all`)."""
        self.children[child.name] = child

    def get(self, name: str) -> Child | None:
        """The child called `name`, if any."""
        return self.children.get(name)

    def start_all(self) -> None:
        """Start every registered child."""
        for child in self.children.values():
            self.start(child)

    def start(self, child: Child) -> None:
        """Start one generation of `child` with fresh channels."""
        retired = threading.Event()
        child.retired.append(retired)
        child.started_at = time.monotonic()
        child.progress = MP.Value("d", child.started_at, lock=False)
        child.telemetry_q = MP.Queue(TELEMETRY_QUEUE_SIZE)
        reader(child.telemetry_q, retired, telemetry.apply)
        args = self._make_args(child, retired)
        child.proc = spawn_child(
            child.name,
            child.target,
            args,
            stop_flag=self._stop_flag,
            telemetry_q=child.telemetry_q,
            progress=child.progress,
            log_level=self._log_level,
        )
        child.restart_due = None
        metrics.PROCESS_UP.labels(process=child.name).set(1)
        logger.info("started %s (pid %d)", child.name, child.proc.pid)

    def retire(self, child: Child) -> None:
        """Retire the current generation's channels."""
        for ev in child.retired:
            ev.set()
        child.retired.clear()
        child.channels = {}
        metrics.PROCESS_UP.labels(process=child.name).set(0)

    # --- supervision ----------------------------------------------------------------------------------
    def _frozen(self, child: Child, now: float) -> bool:
        sup = self.sup
        if child.freeze_timeout_s is not None:
            limit = (
                child.freeze_timeout_s
                if child.loop_started()
                else sup.startup_grace_s + child.freeze_timeout_s
            )
        else:
            grace = (
                sup.startup_grace_s
                if now - child.started_at < sup.startup_grace_s + sup.freeze_timeout_s
                else 0.0
            )
            limit = sup.freeze_timeout_s + grace
        return child.beat_age(now) > limit

    def check(self, now: float) -> None:
        """Restart due children, kill frozen ones, schedule restarts of dead ones."""
        for child in self.children.values():
            if child.finished:
                continue
            if child.restart_due is not None:
                if now >= child.restart_due:
                    self.start(child)
                continue
            if child.proc is None:
                continue
            if child.proc.is_alive():
                if not self._frozen(child, now):
                    continue
                logger.error(
                    "%s (pid %d) made no progress for %.2f s: killing it",
                    child.name,
                    child.proc.pid,
                    child.beat_age(now),
                )
                self._kill(child)
            code = child.proc.exitcode
            child.proc.join(0.1)
            if self._on_death is not None:
                self._on_death(child)
            if code == 0 and self._is_finished(child):
                logger.info("%s finished", child.name)
                child.finished = True
                self.retire(child)
                continue
            self._schedule_restart(child, code, now)

    def _schedule_restart(self, child: Child, code: int | None, now: float) -> None:
        sup = self.sup
        self.retire(child)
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
            self.gave_up = True
            return
        child.restarts.append(now)
        delay = min(sup.restart_backoff_s * 2 ** (len(child.restarts) - 1), sup.restart_backoff_max_s)
        logger.warning("%s died (exit %s); restarting in %.2f s", child.name, code, delay)
        metrics.RESTARTS.labels(process=child.name).inc()
        child.restart_due = now + delay

    @staticmethod
    def _kill(child: Child) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(child.proc.pid, signal.SIGKILL)
        child.proc.join(REAP_TIMEOUT_S)

    # --- stop -----------------------------------------------------------------------------------------
    def stop_all(self, timeout_s: float, first: str | None = None) -> None:
        """Ask every child to stop (the stop flag), wait up to `timeout_s`, SIGKILL and reap the rest.

        `first` (the control process) is waited for before the others, so its zero commands go out
        while the rest of the pipeline still runs."""
        deadline = time.monotonic() + timeout_s
        self._stop_flag.value = 1
        order = sorted(self.children.values(), key=lambda c: c.name != first)
        for child in order:
            if child.proc is not None:
                child.proc.join(max(0.0, deadline - time.monotonic()))
        for child in order:
            if child.proc is not None and child.proc.is_alive():
                logger.warning("%s did not stop in time: killing it", child.name)
                self._kill(child)
            if child.proc is not None and self._on_death is not None:
                self._on_death(child)
            self.retire(child)

    def down(self) -> list[str]:
        """Names of children that are neither running nor finished."""
        return [c.name for c in self.children.values() if not c.alive and not c.finished]

    def summary(self) -> dict[str, dict[str, Any]]:
        """pid / alive / restarts per child (for /healthz)."""
        return {
            c.name: {"pid": c.proc.pid if c.proc else None, "alive": c.alive, "restarts": len(c.restarts)}
            for c in self.children.values()
        }
