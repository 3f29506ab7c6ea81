"""The real daemon as a subprocess (`python -m flycamd run`) on the real clips in ../shared/data.

Ground truth is read here independently of the daemon (a few lines parsing the FlyCam CSV format) and
compared with flycamd's own Box.iou. Child pids come from /healthz; leftovers are killed in teardown.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from flycamd.core import Box

REPO = Path(__file__).resolve().parent.parent


def read_seedfmt_gt(path: Path, width: int, height: int) -> dict[int, Box]:
    """FlyCam CSV ground truth (frame;x1;y1;w;h relative, header row) -> {frame: Box in pixels}."""
    boxes = {}
    lines = path.read_text().splitlines()
    assert lines[0].lower().startswith("frame")
    for line in lines[1:]:
        f, x, y, w, h = line.split(";")
        boxes[int(f)] = Box(float(x) * width, float(y) * height, float(w) * width, float(h) * height)
    return boxes


def read_track_log(path: Path) -> list[dict[str, str]]:
    """Rows of the daemon's CSV track log."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def row_box(row: dict[str, str]) -> Box | None:
    """The box of a track-log row, or None."""
    return Box(*(float(row[k]) for k in "xywh")) if row["x"] else None


class Daemon:
    """A `flycamd run` subprocess with its stderr in a file, its port parsed from the log."""

    def __init__(self, tmp: Path, args: list[str], env: dict[str, str] | None = None) -> None:
        self.tmp = tmp
        self.log_path = tmp / f"daemon-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in close()
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "flycamd", "run", "-v", *args],
            cwd=REPO,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=full_env,
        )
        self.port: int | None = None
        self.child_pids: set[int] = set()

    def log(self) -> str:
        """Everything the daemon logged so far."""
        return self.log_path.read_text()

    def wait_log(self, pattern: str, timeout_s: float = 30.0) -> re.Match:
        """Wait until the log matches `pattern`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = re.search(pattern, self.log())
            if m:
                return m
            if self.proc.poll() is not None:
                m = re.search(pattern, self.log())
                if m:
                    return m
                raise AssertionError(
                    f"daemon exited ({self.proc.returncode}) before {pattern!r}:\n{self.log()}"
                )
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {pattern!r} in the log:\n{self.log()[-3000:]}")

    def wait_port(self) -> int:
        """The metrics port from the 'metrics on http://HOST:PORT' line."""
        self.port = int(self.wait_log(r"metrics on http://127\.0\.0\.1:(\d+)/metrics").group(1))
        return self.port

    def get(self, path: str) -> tuple[int, str]:
        """HTTP GET on the daemon; (status, body)."""
        assert self.port is not None
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.port}{path}", timeout=5) as resp:
                return resp.status, resp.read().decode()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read().decode()

    def health(self) -> dict:
        """/healthz as JSON (and remember the child pids for cleanup)."""
        code, body = self.get("/healthz")
        assert code == 200, body
        data = json.loads(body)
        self.child_pids |= {c["pid"] for c in data["children"].values() if c["pid"]}
        return data

    def wait_health(self, pred, timeout_s: float = 30.0) -> dict:  # noqa: ANN001
        """Poll /healthz until `pred(data)` holds."""
        deadline = time.monotonic() + timeout_s
        data: dict = {}
        while time.monotonic() < deadline:
            data = self.health()
            if pred(data):
                return data
            time.sleep(0.1)
        raise AssertionError(f"health never satisfied the condition; last: {data}\n{self.log()[-3000:]}")

    def metric(self, text: str, name: str, labels: str = "") -> float | None:
        """Value of one sample in a /metrics body."""
        pattern = re.escape(name + (("{" + labels + "}") if labels else "")) + r" ([0-9.e+-]+)"
        m = re.search(r"^" + pattern + r"$", text, re.M)
        return float(m.group(1)) if m else None

    def wait_exit(self, timeout_s: float) -> int:
        """Exit code (raises on timeout)."""
        return self.proc.wait(timeout_s)

    def close(self) -> None:
        """Kill the daemon and any child it left."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for pid in self.child_pids:
            if pid_alive(pid):
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
        self._log.close()


def pid_alive(pid: int) -> bool:
    """True iff a process with this pid exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


class NotifyListener:
    """An AF_UNIX datagram socket standing in for systemd's notification socket, read by a thread."""

    def __init__(self, tmp: Path) -> None:
        self.path = str(tmp / "notify.sock")
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(self.path)
        self._sock.settimeout(0.1)
        self.messages: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.messages.append(self._sock.recv(4096).decode())
            except TimeoutError:
                continue

    def close(self) -> list[str]:
        """Stop listening; every message received."""
        self._stop.set()
        self._thread.join(2)
        self._sock.close()
        return self.messages


# --- fixtures ----------------------------------------------------------------------------------------


@pytest.fixture
def daemons(tmp_path):  # noqa: ANN001, ANN201
    """Factory of Daemon subprocesses; all are killed (with their children) at teardown."""
    started: list[Daemon] = []

    def start(args: list[str], env: dict[str, str] | None = None) -> Daemon:
        d = Daemon(tmp_path, args, env)
        started.append(d)
        return d

    yield start
    for d in started:
        d.close()


def write_config(tmp: Path, text: str, name: str = "flycamd.yaml") -> Path:
    """A config file in the test's folder."""
    path = tmp / name
    path.write_text(text)
    return path


def relative_box(box: Box, width: int, height: int) -> str:
    """A YAML flow list [rx, ry, rw, rh]."""
    return "[" + ", ".join(f"{v:.5f}" for v in box.to_relative(width, height)) + "]"


NAMED_METRICS = (
    "flycamd_frames_captured_total",
    "flycamd_frames_dropped_total",
    "flycamd_tracker_fps",
    "flycamd_frame_to_track_seconds_bucket",
    "flycamd_detector_inference_seconds_bucket",
    "flycamd_detection_latency_seconds_bucket",
    "flycamd_catchup_seconds_bucket",
    "flycamd_reinitialisations_total",
    "flycamd_tracker_state",
    "flycamd_detections_total",
)


def test_tracks_pedestrian2_and_reacquires_after_it_left(daemons, tmp_path, data_dir, models_dir):
    """TLD pedestrian2 at its frame rate: tracked, lost while absent (98-163), tracked again after 163.

    Also checks the metrics endpoint and the systemd notifications on a socket we provide.
    """
    clip = data_dir / "seedfmt" / "Pedestrian2.mp4"
    gt = read_seedfmt_gt(data_dir / "seedfmt" / "Pedestrian2.csv", 320, 240)
    config = write_config(
        tmp_path,
        f"""
tracker:
  name: csrt
  initial_box: {relative_box(gt[1], 320, 240)}
detector:
  name: yolox
metrics:
  port: 0
""",
    )
    listener = NotifyListener(tmp_path)
    log = tmp_path / "track.csv"
    d = daemons(
        ["--config", str(config), "--source", str(clip), "--track-log", str(log)],
        env={"NOTIFY_SOCKET": listener.path, "WATCHDOG_USEC": "500000"},
    )
    d.wait_port()
    d.wait_health(lambda h: h["frames_tracked"] >= 60)
    code, body = d.get("/metrics")
    assert code == 200
    for name in NAMED_METRICS:
        assert re.search(rf"^{name}(\{{.*\}})? ", body, re.M), f"{name} missing from /metrics"
    assert d.metric(body, "flycamd_frames_captured_total") >= 30  # metrics lag by a flush interval
    assert d.metric(body, "flycamd_tracker_state", 'state="tracking"') == 1.0
    assert d.metric(body, "flycamd_reinitialisations_total", 'reason="initial_box"') == 1.0
    assert re.search(r"^# TYPE flycamd_process_restarts_total counter", body, re.M) or re.search(
        r"^# TYPE flycamd_process_restarts counter", body, re.M
    )
    code, ready = d.get("/readyz")
    assert code == 200 and json.loads(ready)["ready"] is True
    assert d.wait_exit(60) == 0, d.log()
    messages = listener.close()
    assert messages.count("READY=1\nSTATUS=tracking with csrt") == 1, messages
    assert messages.count("WATCHDOG=1") >= 3, messages
    assert messages[-1] == "STOPPING=1"

    rows = read_track_log(log)
    assert list(rows[0]) == [
        "frame",
        "capture_ts",
        "x",
        "y",
        "w",
        "h",
        "ok",
        "confidence",
        "state",
        "latency_s",
        "event",
    ]
    frames = [int(r["frame"]) for r in rows]
    assert frames == sorted(set(frames)) and frames[0] >= 1 and frames[-1] <= 338
    ious = {
        int(r["frame"]): (
            row_box(r).iou(gt[int(r["frame"])]) if row_box(r) and int(r["frame"]) in gt else 0.0
        )
        for r in rows
    }
    before = [ious[f] for f in frames if 2 <= f <= 33]
    assert sum(before) / len(before) > 0.5, before
    # While the person is away the track must be given up (lost), and taken up again once they are back.
    assert any(r["state"] == "lost" and 98 <= int(r["frame"]) <= 175 for r in rows)
    assert "re-initialised (lost)" in d.log()
    # The rows say what the policy did: the configured box on the first, the re-acquisition after 163.
    events = {int(r["frame"]): r["event"] for r in rows}
    assert events[frames[0]] == "init:initial_box", rows[0]
    assert any(e == "init:lost" and f > 163 for f, e in events.items()), events
    after = [f for f in frames if f > 163 and f in gt]
    good_after = [f for f in after if ious[f] >= 0.3]
    assert good_after, "never tracking the person again after frame 163"
    assert len(good_after) >= 0.3 * len(after), (len(good_after), len(after))


def _wait_new_pid(d: Daemon, name: str, old_pid: int) -> dict:
    return d.wait_health(
        lambda h: (
            h["children"][name]["alive"]
            and h["children"][name]["pid"] != old_pid
            and h["children"][name]["restarts"] == 1
        )
    )


def test_sigkill_of_tracker_and_detector_is_survived(daemons, tmp_path, data_dir, models_dir):
    """UAV123 person12 (1280x720, 10 fps): kill the tracker, then the detector; both come back, the new
    tracker resumes the customer from its predecessor's last record (not "the most confident person"),
    and the person stays tracked from the restart until the clip ends with exit code 0."""
    clip = data_dir / "seedfmt" / "Person12.mp4"
    gt = read_seedfmt_gt(data_dir / "seedfmt" / "Person12.csv", 1280, 720)
    config = write_config(
        tmp_path,
        f"""
tracker:
  name: csrt
  initial_box: {relative_box(gt[1], 1280, 720)}
detector:
  name: yolox
metrics:
  port: 0
""",
    )
    log = tmp_path / "track.csv"
    d = daemons(["--config", str(config), "--source", str(clip), "--track-log", str(log)])
    d.wait_port()
    health = d.wait_health(lambda h: h["frames_tracked"] >= 30)
    tracker_pid = health["children"]["tracker"]["pid"]
    killed_ts = time.monotonic()  # the capture stamps frames with the same clock
    os.kill(tracker_pid, signal.SIGKILL)
    health = _wait_new_pid(d, "tracker", tracker_pid)
    killed_at = health["frames_tracked"]
    d.wait_health(lambda h: h["state"] == "tracking" and h["frames_tracked"] > killed_at + 5)
    detector_pid = health["children"]["detector"]["pid"]
    os.kill(detector_pid, signal.SIGKILL)
    _wait_new_pid(d, "detector", detector_pid)
    code, body = d.get("/metrics")
    assert d.metric(body, "flycamd_process_restarts_total", 'process="tracker"') == 1.0
    assert d.metric(body, "flycamd_process_restarts_total", 'process="detector"') == 1.0
    resumes = d.metric(body, "flycamd_reinitialisations_total", 'reason="resume"')
    assert d.wait_exit(60) == 0, d.log()
    assert not pid_alive(tracker_pid) and not pid_alive(detector_pid)
    log_text = d.log()
    assert "tracker died" in log_text and "detector died" in log_text
    rows = read_track_log(log)
    # Every frame the new tracker took (captured after the kill) is on the customer, from the first.
    after = [r for r in rows if float(r["capture_ts"]) > killed_ts and int(r["frame"]) in gt]
    on_target = [r for r in after if row_box(r) is not None and row_box(r).iou(gt[int(r["frame"])]) >= 0.3]
    assert len(after) >= 20 and len(on_target) >= 0.8 * len(after), (len(on_target), len(after))
    first = after[:5]
    assert all(row_box(r) is not None and row_box(r).iou(gt[int(r["frame"])]) >= 0.3 for r in first), first
    assert re.search(r"tracker restarted: resuming the target from frame \d+", log_text), log_text
    assert resumes == 1.0
    late = [r for r in rows if int(r["frame"]) >= 120 and int(r["frame"]) in gt]
    good = [r for r in late if row_box(r) is not None and row_box(r).iou(gt[int(r["frame"])]) >= 0.3]
    assert len(good) >= 0.5 * len(late), (len(good), len(late))


def test_sighup_reloads_and_sigterm_stops_within_2_s(daemons, tmp_path):
    """A synthetic source: SIGHUP after editing the config switches the tracker without exiting and the
    new tracker resumes on the old one's box; SIGTERM then ends the daemon and all its children within
    2 s with exit code 0."""
    text = """
source:
  spec: "demo:width=320,height=240,frames=900"
  loop: true
tracker:
  name: csrt
  initial_box: [0.05, 0.45, 0.15, 0.2]
reinit:
  auto_acquire: false
  verify_interval_s: 0
metrics:
  port: 0
"""
    config = write_config(tmp_path, text)
    log = tmp_path / "track.csv"
    d = daemons(["--config", str(config), "--track-log", str(log)])
    d.wait_port()
    # The synthetic target is in plain view for its first ~6 s (900 frames at 30 fps, occluded at 22%).
    health = d.wait_health(lambda h: h["frames_tracked"] >= 10 and h["state"] == "tracking")
    assert health["tracker"] == "csrt" and set(health["children"]) == {"capture", "tracker"}
    old_pids = {c["pid"] for c in health["children"].values()}
    config.write_text(text.replace("name: csrt", "name: kcf"))
    os.kill(d.proc.pid, signal.SIGHUP)
    d.wait_log(r"config reloaded: tracker kcf")
    before = health["frames_tracked"]
    health = d.wait_health(
        lambda h: (
            h["tracker"] == "kcf"
            and h["frames_tracked"] >= before + 5
            and all(c["alive"] for c in h["children"].values())
        )
    )
    assert d.proc.poll() is None
    assert not {c["pid"] for c in health["children"].values()} & old_pids
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:  # child metrics arrive within a flush interval
        code, body = d.get("/metrics")
        if d.metric(body, "flycamd_reinitialisations_total", 'reason="reload"') == 1.0:
            break
        time.sleep(0.1)
    assert d.metric(body, "flycamd_reinitialisations_total", 'reason="reload"') == 1.0  # resumed on its box
    assert d.metric(body, "flycamd_config_reloads_total", 'result="ok"') == 1.0
    assert d.metric(body, "flycamd_tracker_info", 'tracker="kcf"') == 1.0
    assert d.metric(body, "flycamd_tracker_info", 'tracker="csrt"') == 0.0
    # A broken config on SIGHUP is reported and the running pipeline is kept.
    config.write_text(text.replace("name: csrt", "name: nosuchtracker"))
    os.kill(d.proc.pid, signal.SIGHUP)
    d.wait_log(r"reload failed, keeping the running config: unknown tracker 'nosuchtracker'")
    assert d.health()["tracker"] == "kcf"
    pids = {c["pid"] for c in d.health()["children"].values()}
    start = time.monotonic()
    os.kill(d.proc.pid, signal.SIGTERM)
    assert d.wait_exit(5) == 0
    elapsed_s = time.monotonic() - start
    assert elapsed_s < 2.0, elapsed_s
    assert not any(pid_alive(p) for p in pids)
    events = [r["event"] for r in read_track_log(log)]
    assert events[0] == "init:initial_box" and events.count("init:reload") == 1, set(events)


def _run_once(
    args: list[str], env: dict[str, str] | None = None, timeout_s: float = 60
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "flycamd", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env={**os.environ, **(env or {})},
    )


@pytest.mark.parametrize(
    "text, expected",
    [
        (
            "tracker:\n  nmae: kcf\n",
            r"flycamd\.yaml:2: unknown key 'tracker\.nmae' \(known keys here: name, ",
        ),
        ("source:\n  loop: 3\n", r"flycamd\.yaml:2: source\.loop: expected bool, got 3"),
        ("ring:\n  slots: 2\n", r"flycamd\.yaml:2: ring\.slots: must be >= 4, got 2"),
        ("detector:\n  name: yolo\n", r"flycamd\.yaml:2: detector\.name: must be one of auto, hog, yolox"),
        ("tracker:\n  name: nosuch\n", r"unknown tracker 'nosuch'; known trackers: "),
        (
            "tracker:\n  initial_box: [0.5, 0.5, 0.9, 0.1]\n",
            r"flycamd\.yaml:2: tracker: initial_box must lie inside",
        ),
    ],
)
def test_validate_config_gives_one_line_errors(tmp_path, text, expected):
    """validate-config prints the one-line error (file:line: key: problem) and exits non-zero."""
    config = write_config(tmp_path, text)
    result = _run_once(["validate-config", str(config)])
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and re.search(expected, lines[0]), result.stderr


def test_validate_config_accepts_the_example(tmp_path):
    """The committed example config is valid."""
    result = _run_once(["validate-config", str(REPO / "systemd" / "flycamd.example.yaml")])
    assert result.returncode == 0 and result.stdout.strip().endswith(": OK"), result.stderr


def test_run_errors_are_one_line(tmp_path, data_dir):
    """Unknown tracker, a file that is not there, and a corrupt model file: one line, non-zero exit."""
    clip = str(data_dir / "seedfmt" / "Pedestrian2.mp4")
    cases = [
        (["run", "--source", clip, "--tracker", "nosuch"], None, r"unknown tracker 'nosuch'"),
        (["run", "--source", str(tmp_path / "missing.mp4")], None, r"video file .*missing\.mp4: not found"),
        (["run"], None, r"no source"),
    ]
    models = tmp_path / "models" / "yolox_nano"
    models.mkdir(parents=True)
    (models / "yolox_nano.onnx").write_bytes(b"this is not an onnx model")
    # (tracker named: the default one's model files are not in that folder, which would add a warning)
    bad = write_config(tmp_path, "tracker:\n  name: csrt\ndetector:\n  name: yolox\nmetrics:\n  port: 0\n",
                       "bad.yaml")
    cases.append(
        (
            ["run", "--config", str(bad), "--source", clip],
            {"FLYCAMD_MODELS": str(tmp_path / "models")},
            r"yolox_nano\.onnx: (cannot|corrupt)",
        )
    )
    for args, env, expected in cases:
        result = _run_once(args, env)
        lines = result.stderr.strip().splitlines()
        assert result.returncode != 0, (args, result.stderr)
        assert len(lines) == 1 and re.search(expected, lines[0]), (args, result.stderr)


def test_live_source_that_is_not_there_is_retried(daemons, tmp_path):
    """An RTSP camera that refuses connections: the daemon keeps retrying and /readyz says so."""
    config = write_config(tmp_path, "metrics:\n  port: 0\nsource:\n  reconnect_max_s: 0.5\n")
    d = daemons(["--config", str(config), "--source", "rtsp://127.0.0.1:9/none"])
    d.wait_port()
    d.wait_log(r"rtsp://127\.0\.0\.1:9/none.*retrying")
    code, body = d.get("/readyz")
    assert code == 503 and "waiting for source" in json.loads(body)["reason"]
    assert d.proc.poll() is None
    os.kill(d.proc.pid, signal.SIGTERM)
    assert d.wait_exit(5) == 0


SYNTHETIC = """
source:
  spec: "demo:width=320,height=240,frames=60"
  loop: true
tracker:
  name: kcf
  initial_box: [0.05, 0.45, 0.15, 0.2]
metrics:
  port: 0
"""


def test_frozen_child_is_killed_and_restarted(daemons, tmp_path):
    """A detector that stops making progress (SIGSTOP) is SIGKILLed and replaced."""
    config = write_config(
        tmp_path, SYNTHETIC + "supervisor:\n  freeze_timeout_s: 1.0\n  startup_grace_s: 0.5\n"
    )
    d = daemons(["--config", str(config)])
    d.wait_port()
    health = d.wait_health(lambda h: h["frames_tracked"] >= 10 and h["children"]["detector"]["alive"])
    frozen = health["children"]["detector"]["pid"]
    os.kill(frozen, signal.SIGSTOP)
    _wait_new_pid(d, "detector", frozen)
    assert re.search(rf"detector \(pid {frozen}\) made no progress for [0-9.]+ s: killing it", d.log())
    assert not pid_alive(frozen)
    assert d.proc.poll() is None


def test_too_many_restarts_end_the_daemon_with_an_error(daemons, tmp_path):
    """With max_restarts 1, the second death of the tracker within the window ends the daemon (exit 1)."""
    config = write_config(tmp_path, SYNTHETIC + "supervisor:\n  max_restarts: 1\n")
    d = daemons(["--config", str(config)])
    d.wait_port()
    health = d.wait_health(lambda h: h["frames_tracked"] >= 5)
    first = health["children"]["tracker"]["pid"]
    os.kill(first, signal.SIGKILL)
    health = _wait_new_pid(d, "tracker", first)
    os.kill(health["children"]["tracker"]["pid"], signal.SIGKILL)
    assert d.wait_exit(10) == 1
    assert "tracker died (exit -9) 2 times within 60 s: giving up" in d.log()
    assert not any(pid_alive(c["pid"]) for c in health["children"].values())


def test_demo_prints_what_it_tracked_and_records_the_overlay(tmp_path):
    """`flycamd run --demo --demo-mode none`: the synthetic scene through the pipeline; log and video."""
    import cv2

    log, video = tmp_path / "demo.csv", tmp_path / "demo.mp4"
    args = ["run", "--demo", "--demo-mode", "none", "--track-log", str(log), "--record", str(video)]
    result = _run_once(args)
    assert result.returncode == 0, result.stderr
    m = re.search(r"^demo: (\d+) frames of the synthetic scene", result.stdout, re.M)
    assert m, result.stdout
    rows = read_track_log(log)
    assert int(m.group(1)) == len(rows) > 0
    iou = float(
        re.search(r"mean IoU vs ground truth on \d+ visible frames: ([0-9.]+)", result.stdout).group(1)
    )
    assert iou > 0.2  # csrt on the synthetic target; hand-checked runs give ~0.44
    cap = cv2.VideoCapture(str(video))
    n_video = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    # A frame is drawn when its record reaches the supervisor while the frame is still in the ring.
    assert 0.9 * len(rows) <= n_video <= len(rows)


def test_closed_loop_demo_keeps_the_target_in_view(tmp_path):
    """`flycamd run --demo`: the daemon with control against the fake autopilot and virtual camera."""
    log = tmp_path / "track.csv"
    result = _run_once(["run", "--demo", "--track-log", str(log)], timeout_s=90)
    assert result.returncode == 0, result.stderr
    m = re.search(r"^demo: the daemon tracked (\d+) frames", result.stdout, re.M)
    assert m and int(m.group(1)) == len(read_track_log(log)) > 100, result.stdout
    inside = float(re.search(r"target inside the view on ([0-9.]+)%", result.stdout).group(1))
    assert inside >= 95.0, result.stdout
