"""One base for every child process: name, signals, logging, faulthandler, telemetry, progress, stop.

The supervisor starts each child with `spawn_child(...)`; the child runs `child_entry`, which sets the
process name (visible in ps / /proc/PID/comm as `flycamd-NAME`), asks the kernel to SIGKILL it if the
supervisor dies, routes its metrics to the supervisor, and calls the target function.

Shared state a child touches is lock-free (`RawValue`s, the ring, mailboxes) or private to one child
generation (its queues), so a child killed at any instant cannot block the others.
"""

from __future__ import annotations

import ctypes
import faulthandler
import importlib
import logging
import multiprocessing as mp
import os
import signal
import sys
import time
from dataclasses import dataclass
from typing import Any

logger = logging.getLogger(__name__)

MP = mp.get_context("spawn")  # no inherited threads or locks from the supervisor
LOG_FORMAT = "%(asctime)s %(levelname)s %(processName)s %(name)s: %(message)s"
_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15


@dataclass
class ChildContext:
    """What every child loop uses: `should_stop()` and `beat()` (progress for freeze detection)."""

    name: str
    stop_flag: Any  # RawValue('b') shared by the pipeline; 1 = stop
    progress: Any  # Value('d', lock=False): time.monotonic() of the last loop iteration
    parent_pid: int
    _terminated: bool = False

    def should_stop(self) -> bool:
        """True once the supervisor asked the pipeline to stop, SIGTERM arrived, or the parent is gone."""
        return bool(self.stop_flag.value) or self._terminated or os.getppid() != self.parent_pid

    def beat(self) -> None:
        """Record progress (the supervisor restarts a child whose beat is older than the freeze timeout)."""
        self.progress.value = time.monotonic()


def _set_process_name(name: str) -> None:
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_NAME, ctypes.c_char_p(name[:15].encode()), 0, 0, 0)
        # SIGKILL, not SIGTERM: a child must never outlive the supervisor, even a hung one.
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except OSError:  # not glibc Linux: names are cosmetic, parent-death is also caught by should_stop()
        pass


def child_entry(
    name: str,
    target: str,
    with_context: bool,
    stop_flag: Any,
    progress: Any,
    parent_pid: int,
    telemetry_q: Any,
    log_level: int,
    args: tuple,
) -> None:
    """Body of every child process: set up, then run `target` ("module:function")."""
    _set_process_name(f"flycamd-{name}")
    mp.current_process().name = name
    logging.basicConfig(level=log_level, format=LOG_FORMAT, stream=sys.stderr)
    faulthandler.enable()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the supervisor, which stops us
    ctx = ChildContext(name, stop_flag, progress, parent_pid)

    def on_term(signum: int, frame: Any) -> None:
        ctx._terminated = True  # only a flag: no lock may be taken in a signal handler

    signal.signal(signal.SIGTERM, on_term)
    if os.getppid() != parent_pid:
        return
    from flycamd.daemon import telemetry

    telemetry.install_child_sink(telemetry_q)
    # No beat here: the first beat comes from the child's own loop, which ends its start-up grace.
    module_name, _, func_name = target.partition(":")
    func = getattr(importlib.import_module(module_name), func_name)
    code = 0
    try:
        code = func(ctx, *args) if with_context else func(*args)
    except Exception:
        logging.getLogger(module_name).exception("process %s failed", name)
        code = 1
    finally:
        telemetry.close_child_sink()
    sys.exit(int(code or 0))


def spawn_child(
    name: str,
    target: str,
    args: tuple,
    *,
    stop_flag: Any,
    telemetry_q: Any,
    progress: Any,
    with_context: bool = True,
    log_level: int = logging.INFO,
) -> Any:
    """Start a child process running `target(ctx, *args)` (or `target(*args)` without context)."""
    proc = MP.Process(
        target=child_entry,
        name=f"flycamd-{name}",
        args=(name, target, with_context, stop_flag, progress, os.getpid(), telemetry_q, log_level, args),
        daemon=False,
    )
    proc.start()
    return proc
