"""Soak benchmark: the whole daemon for a long run (scaled down), resource use sampled, growth printed.

`python -m flycamd.daemon.soak [--minutes 3] [--speed 4] [--sample-s 10] [--mode gimbal_rate]
[--tracker NAME] [--detector NAME]`

Runs `flycamd run` on the looping synthetic clip played at `--speed` times its 30 fps (one hour of
flight in 15 minutes at 4x), with the daemon's default tracker and detector (`tracker.name` /
`detector.name` `auto`, or the ones named), the detector verifying every 0.5 s and control enabled
against the fake autopilot (real MAVLink over UDP, through the supervisor's relay). Every `--sample-s`
it reads, for the supervisor and each child, the resident memory, open file descriptors and threads
from /proc, and at the end prints a table: first sample after the warm-up, last sample, growth, and
growth per hour of run time. Also what ran, and the number of control state transitions and restarts
seen in the run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import yaml

WARMUP_S = 20.0


def proc_stats(pid: int) -> tuple[float, int, int] | None:
    """(RSS MB, open fds, threads) of a process from /proc, or None if it is gone."""
    try:
        rss_pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
        fds = len(os.listdir(f"/proc/{pid}/fd"))
        threads = int(re.search(r"^Threads:\s+(\d+)", Path(f"/proc/{pid}/status").read_text(), re.M).group(1))
    except (OSError, AttributeError, IndexError, ValueError):
        return None
    return rss_pages * os.sysconf("SC_PAGE_SIZE") / 1e6, fds, threads


def _health(port: int) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=5) as resp:
        return json.loads(resp.read())


def _metrics(port: int) -> str:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as resp:
        return resp.read().decode()


def run_soak(minutes: float, speed: float, sample_s: float, mode: str, tracker: str = "auto",
             detector: str = "auto") -> int:
    """Run the soak; prints the table; exit code 0 (1 if the daemon died)."""
    from flycamd.sim.autopilot import FakeAutopilot, SimSettings

    tmp = Path(tempfile.mkdtemp(prefix="flycamd-soak-"))
    fps = 30.0 * speed
    with FakeAutopilot(SimSettings()) as sim:
        cfg = {
            "source": {"spec": f"demo:width=640,height=360,frames=300,fps={fps:g}", "loop": True},
            "tracker": {"name": tracker},
            "detector": {"name": detector},
            "reinit": {"verify_interval_s": 0.5},
            "control": {"enabled": True, "mode": mode, "camera": {"hfov_deg": 60.0}},
            "mavlink": {"connection": sim.address},
            "metrics": {"port": 0},
        }
        (tmp / "soak.yaml").write_text(yaml.safe_dump(cfg))
        log = open(tmp / "daemon.log", "w")  # noqa: SIM115 - closed below
        proc = subprocess.Popen(
            [sys.executable, "-m", "flycamd", "run", "-v", "--config", str(tmp / "soak.yaml")],
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            port = None
            while port is None and proc.poll() is None:
                m = re.search(r"metrics on http://127\.0\.0\.1:(\d+)/", (tmp / "daemon.log").read_text())
                port = int(m.group(1)) if m else None
                time.sleep(0.1)
            if port is None:
                print((tmp / "daemon.log").read_text()[-2000:])
                return 1
            samples: list[tuple[float, dict[str, tuple[float, int, int]]]] = []
            t0 = time.monotonic()
            end = t0 + minutes * 60.0
            while time.monotonic() < end and proc.poll() is None:
                pids = {"supervisor": proc.pid}
                pids.update({n: c["pid"] for n, c in _health(port)["children"].items() if c["pid"]})
                snap = {n: s for n, pid in pids.items() if (s := proc_stats(pid)) is not None}
                samples.append((time.monotonic() - t0, snap))
                time.sleep(sample_s)
            metrics_text = _metrics(port)
            health = _health(port)
        finally:
            proc.terminate()
            code = proc.wait(10)
            log.close()
    print(_resolved(tmp / "daemon.log"))
    _report(samples, health, metrics_text, minutes, speed)
    return 0 if code == 0 else 1


def _resolved(log: Path) -> str:
    """What the daemon ran (what `auto` chose), from its start-up line."""
    m = re.search(r"pipeline running: (.*)$", log.read_text(errors="replace"), re.M)
    return f"ran: {m.group(1)}" if m else f"(no 'pipeline running' line in {log})"


def _report(samples: list, health: dict, metrics_text: str, minutes: float, speed: float) -> None:
    warm = [s for s in samples if s[0] >= WARMUP_S] or samples
    first_t, first = warm[0]
    last_t, last = samples[-1]
    hours = max(1e-9, (last_t - first_t) / 3600.0)
    print(f"soak: {minutes:g} min at {speed:g}x ({minutes * speed:g} min of footage), {len(samples)} samples")
    print("| process | RSS MB first -> last | growth MB/h | fds first -> last | threads first -> last |")
    print("|---|---|---|---|---|")
    for name in sorted(last):
        if name not in first:
            continue
        (r0, f0, t0), (r1, f1, t1) = first[name], last[name]
        print(f"| {name} | {r0:.1f} -> {r1:.1f} | {(r1 - r0) / hours:+.1f} | {f0} -> {f1} | {t0} -> {t1} |")
    changes = sum(
        float(v)
        for v in re.findall(r"^flycamd_control_state_changes_total\{[^}]*\} (\S+)$", metrics_text, re.M)
    )
    tracked = health.get("frames_tracked", 0)
    restarts = {n: c["restarts"] for n, c in health["children"].items()}
    print(f"frames tracked {tracked}, control state changes {changes:.0f}, restarts {restarts}")


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    ap = argparse.ArgumentParser(prog="python -m flycamd.daemon.soak", description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=3.0, help="wall-clock length of the run")
    ap.add_argument("--speed", type=float, default=4.0, help="playback speed of the 30 fps clip")
    ap.add_argument("--sample-s", type=float, default=10.0, help="sampling interval")
    ap.add_argument("--mode", default="gimbal_angle", choices=("gimbal_angle", "gimbal_rate", "vehicle_yaw"))
    ap.add_argument("--tracker", default="auto", help="tracker.name (default: auto, the daemon's default)")
    ap.add_argument("--detector", default="auto", help="detector.name (default: auto, the daemon's default)")
    args = ap.parse_args(argv)
    return run_soak(args.minutes, args.speed, args.sample_s, args.mode, args.tracker, args.detector)


if __name__ == "__main__":
    raise SystemExit(main())
