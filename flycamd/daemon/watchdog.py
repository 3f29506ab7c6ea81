"""systemd notifications of the supervisor: READY once, WATCHDOG on the supervisor's own liveness.

The watchdog is fed from the supervisor's main loop every third of `WATCHDOG_USEC` for as long as that
loop runs: a camera outage, a restarting child or a lost target are the daemon's own business (it
reconnects, restarts, re-acquires; `/readyz` tells the source state), while a supervisor that stops
looping (hung, deadlocked) stops feeding and systemd restarts it.
"""

from __future__ import annotations

import logging

from flycamd.daemon.sdnotify import Notifier

logger = logging.getLogger(__name__)


class WatchdogFeeder:
    """READY=1 after the first processed frame; WATCHDOG=1 whenever `tick` runs and is due."""

    def __init__(self, notifier: Notifier) -> None:
        self.notifier = notifier
        self.ready_sent = False
        self._last = -1e18
        self.fed = 0

    def reset_ready(self) -> None:
        """A new pipeline: READY=1 again after its first frame."""
        self.ready_sent = False

    def tick(self, now: float, frames_processed: int, tracker_name: str) -> None:
        """Call from the supervisor's loop."""
        if not self.ready_sent and frames_processed > 0:
            self.ready_sent = True
            self.notifier.ready(f"tracking with {tracker_name}")
            logger.info("ready: first frame processed")
        wd = self.notifier.watchdog_s
        if wd is not None and now - self._last >= wd / 3:
            self.notifier.watchdog()
            self._last = now
            self.fed += 1
