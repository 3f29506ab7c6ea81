"""The PNG plots drawn in a child process, off the command's critical path.

matplotlib takes about a second to import and one to three to draw the metric grid. A `PlotWorker` is
started when the benchmark has runs to compute, so it imports matplotlib while the trackers run; once
the results are scored it draws the PNGs while the main process writes every other output, and the
command waits for it only at the end. A worker that is never given a job exits when closed.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)


def draw_plots(out_dir: Path, rows: list[dict[str, Any]], curves: Any, stamp: tuple[str, str] | None) -> None:
    """metrics.png, success.png, precision.png in `out_dir`; then the stamp file (name, text), if any."""
    from benchmark import plots
    from flycamd import fileio

    plots.plot_metric_grid(rows, out_dir / "metrics.png")
    plots.plot_curves(curves, out_dir / "success.png", out_dir / "precision.png")
    if stamp is not None:
        fileio.write_atomic(out_dir / stamp[0], stamp[1])


def _serve(conn: Connection) -> None:
    import benchmark.plots  # noqa: F401  (imports matplotlib while the benchmark runs)

    try:
        job = conn.recv()
    except EOFError:
        return
    if job is None:
        return
    try:
        draw_plots(*job)
    except Exception as exc:  # reported by the main process
        conn.send(f"{type(exc).__name__}: {exc}")
    else:
        conn.send("")


class PlotWorker:
    """A spawned process that draws the plots of one benchmark when given its results."""

    def __init__(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child,), name="flycamd-plots", daemon=True)
        self._proc.start()
        child.close()
        self._busy = False

    def draw(self, out_dir: Path, rows: list[dict[str, Any]], curves: Any, stamp: tuple[str, str]) -> None:
        """Start drawing; `wait` for the outcome."""
        self._conn.send((out_dir, rows, curves, stamp))
        self._busy = True

    def wait(self) -> None:
        """Wait for the plots; FlycamError if drawing failed. Closes the worker."""
        try:
            if self._busy:
                try:
                    error = self._conn.recv()
                except EOFError:
                    error = f"the plot process exited with code {self._proc.exitcode}"
                self._busy = False
                if error:
                    raise FlycamError(f"plots: {error}")
        finally:
            self.close()

    def close(self) -> None:
        """Stop the worker: told to exit if idle, terminated if still drawing (e.g. on Ctrl-C)."""
        if self._busy:
            self._proc.terminate()
        elif self._proc.is_alive():
            with contextlib.suppress(OSError):
                self._conn.send(None)
        self._busy = False
        self._proc.join(timeout=30)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join()
        self._conn.close()
