"""One pipeline generation: the frame ring, the children on it, the selection relay between them, and
what the next generation (after a reload) carries over from it."""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

from flycamd.daemon import metrics
from flycamd.daemon.children import Child, ChildSet, reader
from flycamd.daemon.process import MP
from flycamd.daemon.records import resume_selection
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
from flycamd.daemon.settings import DaemonConfig
from flycamd.daemon.startup import SourceInfo
from flycamd.daemon.tracker import LAST_BOX_MAILBOX

logger = logging.getLogger(__name__)

RECORDS_QUEUE_SIZE = 256
SELECTIONS_QUEUE_SIZE = 8


@dataclass
class Carry:
    """What a new pipeline takes over from the stopped one (a reload is not a fresh start)."""

    frames_read: int = 0  # resume a file source where it was
    tracked: int = 0  # nonzero: the new tracker resumes like a restarted one (no initial box again)
    resume: bool = False  # the old one was tracking: start from its last box
    last_box: list[float] | None = None


class Pipeline:
    """The ring and the children for one config; `start()`, then `check()` from the loop, then `stop()`."""

    def __init__(
        self,
        cfg: DaemonConfig,
        info: SourceInfo,
        carry: Carry,
        *,
        sink: RecordSink,
        relay: Any,
        stop_flag: Any,
        log_level: int,
    ) -> None:
        self.cfg, self.info, self.carry = cfg, info, carry
        self.sink, self.relay, self.stop_flag, self.log_level = sink, relay, stop_flag, log_level
        self.ring: FrameRing | None = None
        self.children: ChildSet | None = None
        self._resume: tuple | None = None  # the dead tracker's last good track, for its successor

    # --- start / stop --------------------------------------------------------------------------------
    def start(self) -> None:
        """Create the ring (with the carried-over counters) and start every child on it."""
        cfg, info, carry = self.cfg, self.info, self.carry
        self.stop_flag.value = 0
        ring = FrameRing.create(cfg.ring.slots, info.width, info.height)
        ring.meta[FRAMES_READ] = carry.frames_read
        # After a reload the new tracker resumes like a restarted one: no initial box again, and the
        # gating of its first acquisition starts from the last box of the old pipeline.
        ring.meta[TRACKED] = carry.tracked
        if carry.last_box is not None:
            ring.mailbox(LAST_BOX_MAILBOX).post(carry.last_box)
            ring.meta[RESUME] = int(carry.resume)
        ring.meta[LOSSLESS] = int(not cfg.source.realtime and not info.is_live)
        self.ring = ring
        self.sink.attach(ring, info.fps)
        self.children = self._define_children()
        self.children.start_all()
        metrics.TRACKER_INFO.labels(tracker=cfg.tracker.name).set(1)
        logger.info(
            "pipeline running: source %s (%dx%d), tracker %s, detector %s%s",
            cfg.source.spec,
            info.width,
            info.height,
            cfg.tracker.name,
            cfg.detector.name,
            ", control" if cfg.control.enabled else "",
        )

    def stop(self) -> Carry:
        """Stop and reap every child (control first), close the ring; what the next pipeline carries."""
        if self.children is not None:
            self.children.stop_all(self.cfg.supervisor.stop_timeout_s, first="control")
            self.children = None
        ring, self.ring = self.ring, None
        if ring is None:
            return self.carry
        carry = Carry(
            int(ring.meta[FRAMES_READ]),
            int(ring.meta[TRACKED]),
            int(ring.meta[TRACK_STATE]) == 1,
            self.carry.last_box,
        )
        last_box = ring.mailbox(LAST_BOX_MAILBOX).peek()
        if last_box is not None and last_box[0]:
            carry.last_box = [float(v) for v in last_box[1][:4]]
        time.sleep(0.05)  # let the record readers finish the last records
        self.sink.attach(None)
        ring.close()
        self.carry = carry
        return carry

    # --- while running -------------------------------------------------------------------------------
    def check(self, now: float) -> bool:
        """Restart dead / frozen children and relay selections; False once restarts exceed the cap."""
        if self.children is not None:
            self.children.check(now)
            if self.children.gave_up:
                return False
        self._relay_selections()
        return True

    @property
    def tracked(self) -> int:
        """Frames processed by the tracker so far (0 before the ring exists)."""
        return int(self.ring.meta[TRACKED]) if self.ring is not None else 0

    def done(self) -> bool:
        """True once the capture and the tracker have both finished (a file source used up)."""
        children = self.children.children.values() if self.children else ()
        return all(c.finished for c in children if c.name in ("capture", "tracker"))

    # --- children ------------------------------------------------------------------------------------
    def _define_children(self) -> ChildSet:
        cfg = self.cfg
        children = ChildSet(
            cfg.supervisor,
            self._child_args,
            stop_flag=self.stop_flag,
            log_level=self.log_level,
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
            if self._resume is not None:  # a restart: the new tracker resumes the customer first
                selections.put_nowait(self._resume)
                self._resume = None
            return (self.cfg, spec, records, selections)
        if child.name == "control":
            selections = MP.Queue(SELECTIONS_QUEUE_SIZE)
            child.channels = {"selections": selections}
            return (self.cfg, spec, selections, self.relay.endpoint)
        return (self.cfg, spec)

    def _on_child_death(self, child: Child) -> None:
        if child.name == "control" and self.relay is not None:
            self.relay.child_gone()  # at once, not only after the dead-man delay
        if child.name == "tracker" and self.ring is not None:
            self._resume = resume_selection(self.ring, time.monotonic())

    def _finished_normally(self, child: Child) -> bool:
        assert self.ring is not None
        ended = int(self.ring.meta[SOURCE_STATE]) == SourceState.ENDED
        return ended and child.name in ("capture", "tracker")

    def _relay_selections(self) -> None:
        """Ground-station selections from the control process to the tracker."""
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
