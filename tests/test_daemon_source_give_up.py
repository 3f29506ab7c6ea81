"""An unreachable live stream: retried forever by default, or one line and exit 2 after source.give_up_s."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _closed_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (connections are refused)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _daemon(tmp_path: Path, give_up_s: float) -> subprocess.Popen:
    config = tmp_path / "flycamd.yaml"
    config.write_text(f"source:\n  spec: rtsp://127.0.0.1:{_closed_port()}/stream\n  give_up_s: {give_up_s}\n"
                      "  reconnect_initial_s: 0.2\n  reconnect_max_s: 0.5\n")
    argv = [sys.executable, "-m", "flycamd", "run", "--config", str(config), "--metrics-port", "0"]
    return subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


def test_give_up_ends_with_one_line_and_exit_2(tmp_path: Path) -> None:
    proc = _daemon(tmp_path, 1.0)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    errors = [line for line in err.splitlines() if line.startswith("flycamd run: error:")]
    assert len(errors) == 1 and "not reachable for 1 s (source.give_up_s)" in errors[0]


def test_default_keeps_retrying_until_stopped(tmp_path: Path) -> None:
    proc = _daemon(tmp_path, 0)
    time.sleep(3.0)
    assert proc.poll() is None  # still retrying
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=15)
    assert proc.returncode == 0
    assert "retrying" in err
