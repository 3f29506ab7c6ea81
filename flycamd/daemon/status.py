"""What the supervisor's /healthz and /readyz say: read-only views of its current state."""

from __future__ import annotations

import os
import time
from typing import Any, Protocol

from flycamd.daemon.ring import LAST_TRACK_NS, SOURCE_STATE, TRACK_STATE, TRACKED, FrameRing, SourceState

STATE_NAMES = {0: "searching", 1: "tracking", 2: "lost"}


class SupervisorState(Protocol):
    """The parts of the supervisor a status view reads."""

    cfg: Any
    ring: FrameRing | None
    children: Any
    phase: str
    watchdog: Any


class StatusView:
    """Bodies of /healthz (alive, children, counters) and /readyz (fresh frames, source state)."""

    def __init__(self, sup: SupervisorState) -> None:
        self._sup = sup

    def source_state(self) -> str:
        """The source's state as a word ("starting" before the pipeline exists)."""
        ring = self._sup.ring
        return SourceState.NAMES.get(int(ring.meta[SOURCE_STATE]), "?") if ring else "starting"

    def health(self) -> dict[str, Any]:
        """Body of /healthz: the supervisor is alive; children, state and counters."""
        sup, ring = self._sup, self._sup.ring
        return {
            "status": "alive",
            "pid": os.getpid(),
            "phase": sup.phase,
            "tracker": sup.cfg.tracker.name,
            "detector": sup.cfg.detector.name,
            "source": sup.cfg.source.spec,
            "source_state": self.source_state(),
            "state": STATE_NAMES.get(int(ring.meta[TRACK_STATE]), "?") if ring else None,
            "frames_tracked": int(ring.meta[TRACKED]) if ring else 0,
            "children": sup.children.summary() if sup.children else {},
            "watchdog_fed": sup.watchdog.fed,
        }

    def ready(self) -> tuple[bool, dict[str, Any]]:
        """Body of /readyz: ready iff frames are fresh and the pipeline is in a known state."""
        sup, ring = self._sup, self._sup.ring
        if ring is None:
            return False, {"ready": False, "reason": sup.phase, "source_state": "starting"}
        source_state = self.source_state()
        if int(ring.meta[SOURCE_STATE]) != SourceState.STREAMING:
            return False, {"ready": False, "reason": f"source {source_state}", "source_state": source_state}
        last_ns = int(ring.meta[LAST_TRACK_NS])
        age_s = (time.monotonic_ns() - last_ns) / 1e9 if last_ns else None
        if age_s is None or age_s > sup.cfg.metrics.ready_stale_s:
            reason = "no fresh tracked frame"
            return False, {
                "ready": False,
                "reason": reason,
                "frame_age_s": age_s,
                "source_state": source_state,
            }
        down = sup.children.down() if sup.children else []
        if down:
            reason = f"restarting {', '.join(down)}"
            return False, {"ready": False, "reason": reason, "source_state": source_state}
        return True, {
            "ready": True,
            "state": STATE_NAMES.get(int(ring.meta[TRACK_STATE]), "?"),
            "frame_age_s": round(age_s, 4),
            "source_state": source_state,
        }
