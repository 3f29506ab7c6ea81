"""`--protocol pipeline` and `--protocol realtime`: replays on a simulated clock.

pipeline: the daemon's own tracker-run loop (`flycamd.daemon.trackrun.TrackRun`, the code the tracker
process runs) with the real detector (`flycamd.daemon.detector.DetectorService`, the code the detector
process runs), on a simulated clock instead of processes:

- frame k (1-based) arrives at (k - 1) / fps (the clip's fps, or `fps`);
- the tracker process takes the newest frame that has arrived (older ones it did not take are
  dropped, as in the daemon); processing it occupies the tracker for its cost (one tracker cost per
  `init` or `update` call made, so a catch-up over n frames costs n + 1; a frame without a tracker
  costs `IDLE_COST_S`); if no new frame has arrived it waits for the next one;
- a detection request starts when the detector is free, on the newest frame that has arrived then,
  and its answer is there `detector` cost later; the loop sees it on the first frame it starts after;
- the target is selected with the ground truth of its first visible frame, through the same path as a
  ground-station selection (`TrackRun.select`), arriving with that frame; no other ground truth
  reaches the policy. With `select=False` the daemon acquires the target on its own.

A frame the tracker did not take shows the box last published before it (what the controller has).
Costs are given (a per-model table, overridable, scalable, and each detection's optionally varied by a
seeded `jitter`, as a real detector's time varies) or measured (the wall time of each call, which
makes the run depend on the machine). With given costs the result depends only on the clip, the
config, the seed and the code: two runs give identical trajectories.

realtime (VOT real-time semantics, a bare tracker): the same clock and costs; a tracker slower than
the source sees only the frames it keeps up with; in between its last box stands.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from benchmark.replay import Protocol, SafeRuntime, Trajectory, first_visible
from flycamd.core import GroundTruthFrame, TrackResult, TrackState
from flycamd.errors import FlycamError
from flycamd.trackers import Tracker

logger = logging.getLogger(__name__)

IDLE_COST_S = 0.001  # a frame taken while searching without a tracker (copy, bookkeeping)
# Seconds per call on the 2-core development machine (x86-64, one thread, 1280x720 frames; the DNN
# trackers and detectors work on fixed-size inputs, so their cost barely depends on the frame size).
# Measured with `python -m benchmark.pipeline --measure-costs ../shared/data/seedfmt/Person12.mp4`
# (rounded); scale=2 models a companion computer
# half as fast.
TRACKER_COSTS_S: dict[str, float] = {
    "nano": 0.006, "vit": 0.008, "csrt": 0.025, "kcf": 0.003, "mil": 0.030, "boosting": 0.030,
    "medianflow": 0.004, "tld": 0.040, "mosse": 0.001, "dasiamrpn": 0.030,
}
DETECTOR_COSTS_S: dict[str, float] = {"yolox": 0.030, "nanodet": 0.035, "fastestdet": 0.010, "hog": 0.150}
DEFAULT_TRACKER_COST_S = 0.020
DEFAULT_DETECTOR_COST_S = 0.050


@dataclass(frozen=True)
class Costs:
    """How long a tracker call and a detection take on the simulated machine."""

    tracker_s: float | None = None  # None: from the table by tracker name
    detector_s: float | None = None  # None: from the table by detector name
    scale: float = 1.0
    measured: bool = False
    # Each detection takes its cost x a factor drawn uniformly from [1 - jitter, 1 + jitter], from a
    # generator seeded with `seed` afresh for every clip: the real detector's time varies (it shares the
    # cores with the capture and the tracker), and with it the frames its checks land on.
    jitter: float = 0.0
    seed: int = 0

    def detection_times(self) -> Callable[[float], float] | None:
        """A fresh source of jittered detection costs (base cost -> this detection's), or None."""
        if self.jitter == 0.0:
            return None
        rng = np.random.default_rng(self.seed)
        return lambda base: base * float(rng.uniform(1.0 - self.jitter, 1.0 + self.jitter))

    def tracker(self, name: str) -> float:
        """Seconds per tracker init / update call."""
        base = (self.tracker_s if self.tracker_s is not None
                else TRACKER_COSTS_S.get(name, DEFAULT_TRACKER_COST_S))
        return base * self.scale

    def detector(self, name: str) -> float:
        """Seconds per detection."""
        base = (self.detector_s if self.detector_s is not None
                else DETECTOR_COSTS_S.get(name, DEFAULT_DETECTOR_COST_S))
        return base * self.scale

    def describe(self) -> str:
        """The canonical text form (also the cache key)."""
        if self.measured:
            return "measured"
        parts = []
        if self.tracker_s is not None:
            parts.append(f"tracker={self.tracker_s * 1e3:g}ms")
        if self.detector_s is not None:
            parts.append(f"detector={self.detector_s * 1e3:g}ms")
        if self.scale != 1.0:
            parts.append(f"scale={self.scale:g}")
        if self.jitter:
            parts.append(f"jitter={self.jitter:g},seed={self.seed}")
        return ",".join(parts) or "table"

    def resolved(self) -> dict[str, Any] | str:
        """The seconds every tracker and detector name costs (the table as this run uses it; for the key)."""
        if self.measured:
            return "measured"
        return {"trackers": {name: self.tracker(name) for name in sorted(TRACKER_COSTS_S)},
                "detectors": {name: self.detector(name) for name in sorted(DETECTOR_COSTS_S)},
                "default_tracker": self.tracker(""), "default_detector": self.detector(""),
                "jitter": self.jitter, "seed": self.seed}


_ROOT = Path(__file__).resolve().parent.parent
# The source that decides a pipeline or realtime trajectory besides the config and the costs: the
# tracker-run loop and its policy, the detector service, the detectors, the trackers, and this simulation.
POLICY_SOURCES = ("flycamd/daemon/trackrun.py", "flycamd/daemon/policy.py", "flycamd/daemon/detector.py",
                  "flycamd/detectors/*.py", "flycamd/trackers/*.py", "benchmark/pipeline.py")


@functools.cache
def policy_code_hash(root: Path = _ROOT) -> str:
    """sha256 of the policy code's source (`POLICY_SOURCES` under `root`), computed once per process.

    Part of the cache key of pipeline and realtime runs, so a rerun into an old --out folder after a
    code change recomputes them instead of returning stale trajectories.
    """
    digest = hashlib.sha256()
    for pattern in POLICY_SOURCES:
        for path in sorted(root.glob(pattern)):
            digest.update(path.relative_to(root).as_posix().encode() + b"\0")
            digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()


def _seconds(text: str, item: str) -> float:
    t = text.strip().lower()
    try:
        if t.endswith("ms"):
            value = float(t[:-2]) / 1e3
        elif t.endswith("s"):
            value = float(t[:-1])
        else:
            value = float(t) / 1e3
    except ValueError:
        value = -1.0
    if not math.isfinite(value) or value < 0:
        raise FlycamError(f"--cost {item!r}: expected a duration such as 25ms or 0.025s")
    return value


def _number(raw: str, item: str, ok: Callable[[float], bool], rule: str) -> float:
    """`raw` as a number that satisfies `ok`, else FlycamError naming the --cost item and the `rule`."""
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not ok(value):
        raise FlycamError(f"--cost {item!r}: {rule}")
    return value


def parse_costs(text: str) -> Costs:
    """'measured', 'table', or items 'tracker=25ms', 'detector=40ms', 'scale=2', 'jitter=0.5', 'seed=3'
    (the rest from the table)."""
    text = text.strip()
    if text == "measured":
        return Costs(measured=True)
    values: dict[str, Any] = {}
    for item in (p.strip() for p in text.split(",") if p.strip() and p.strip() != "table"):
        key, sep, raw = item.partition("=")
        if not sep or key not in ("tracker", "detector", "scale", "jitter", "seed"):
            raise FlycamError(f"--cost {item!r}: expected measured, table, tracker=25ms, detector=40ms, "
                              "scale=2, jitter=0.5 or seed=3 (comma-separated)")
        if key == "jitter":
            values["jitter"] = _number(raw, item, lambda v: 0.0 <= v < 1.0,
                                       "jitter must be a number in [0, 1)")
        elif key == "seed":
            if not raw.strip().isdigit():
                raise FlycamError(f"--cost {item!r}: seed must be a whole number >= 0")
            values["seed"] = int(raw)
        elif key == "scale":
            values["scale"] = _number(raw, item, lambda v: v > 0, "scale must be a number > 0")
        else:
            values[f"{key}_s"] = _seconds(raw, item)
    return Costs(**values)


class SimClock:
    """The simulated time, set by the scheduler; callable like time.monotonic."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Arrivals:
    """When frames arrive: frame k at (k - 1) / fps, n frames in all."""

    def __init__(self, n: int, fps: float) -> None:
        if not fps > 0:
            raise FlycamError(f"pipeline: frame rate must be > 0, got {fps}")
        self.n, self.fps = n, fps

    def newest(self, t: float) -> int:
        """The newest frame that has arrived at time t (1-based; at least 1)."""
        return max(1, min(self.n, int(math.floor(t * self.fps + 1e-9)) + 1))

    def at(self, k: int) -> float:
        """Arrival time of frame k."""
        return (k - 1) / self.fps


class CountingTracker:
    """Wraps a tracker to count its calls (the simulated tracker process is busy one cost per call)."""

    def __init__(self, tracker: Tracker, counter: list[int]) -> None:
        self.tracker = tracker
        self.counter = counter

    def init(self, frame: np.ndarray, box: Any) -> None:
        """Initialise the wrapped tracker."""
        self.counter[0] += 1
        self.tracker.init(frame, box)

    def update(self, frame: np.ndarray) -> TrackResult:
        """Update the wrapped tracker."""
        self.counter[0] += 1
        return self.tracker.update(frame)


class SimDetector:
    """The detector process on the simulated clock: one request at a time, answered after its cost."""

    def __init__(self, service: Any, frames: Sequence[np.ndarray], arrivals: Arrivals, clock: SimClock,
                 cost_s: float | None, jittered: Callable[[float], float] | None = None) -> None:
        self.service, self.frames, self.arrivals, self.clock = service, frames, arrivals, clock
        self.cost_s = cost_s  # None: measured
        self.jittered = jittered  # base cost -> this detection's (Costs.detection_times), or None
        self.free_at = 0.0
        self.answers: list[tuple[float, Any]] = []  # (ready at, answer), in order
        self.runs = 0

    def post(self, request: Any) -> None:
        """Run the detection for `request` on the frame newest when the detector gets to it."""
        start = max(self.clock.now, self.free_at)
        index = self.arrivals.newest(start)
        answer = self.service.answer(request, index, self.frames[index - 1], self.arrivals.at(index))
        cost = answer.inference_s if self.cost_s is None else self.cost_s
        if self.jittered is not None:
            cost = self.jittered(cost)
        self.free_at = start + cost
        self.answers.append((self.free_at, answer))
        self.runs += 1

    def take(self) -> Any:
        """The latest answer that is ready at the current simulated time."""
        ready = None
        for at, answer in self.answers:
            if at <= self.clock.now + 1e-12:
                ready = answer
        return ready


DAEMON_SECTIONS = ("source", "ring", "tracker", "detector", "reinit", "supervisor", "metrics", "logging",
                   "control", "mavlink")


def daemon_config(path: str | None, overrides: Sequence[tuple[str, Any]] = ()) -> Any:
    """The daemon config of FILE.yaml (or the defaults) with dotted-key overrides, validated strictly."""
    import yaml

    from flycamd import config as cfgmod
    from flycamd.daemon.settings import DaemonConfig

    source = path or "<defaults>"
    tree: dict[str, Any] = {}
    if path:
        cfgmod.load_file(DaemonConfig, path)  # strict errors with the file's line numbers
        tree = yaml.safe_load(Path(path).read_text()) or {}
    for dotted, value in overrides:
        node = tree
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise FlycamError(f"--param {dotted}: {part} is not a section")
        node[leaf] = value
    from flycamd.daemon.defaults import resolve_auto

    return resolve_auto(cfgmod.load(DaemonConfig, yaml.safe_dump(tree), f"{source} with --param"))


def _relative(box: Any, width: int, height: int) -> tuple[float, float, float, float]:
    return box.to_relative(width, height)


@dataclass
class Pipeline(Protocol):
    """The daemon's policy on a simulated clock (module doc)."""

    config: Any = None  # DaemonConfig (None: the daemon's defaults)
    costs: Costs = field(default_factory=Costs)
    fps: float | None = None  # None: the clip's own
    select: bool = True
    name: ClassVar[str] = "pipeline"

    def params(self) -> dict[str, Any]:
        """Everything that changes the outcome: the daemon config, the costs, the fps, the selection."""
        import dataclasses

        return {"config": dataclasses.asdict(self._config()), "costs": self.costs.describe(), "fps": self.fps,
                "select": self.select}

    def key_params(self, clip_fps: float) -> dict[str, Any]:
        """`params()`, the frame rate played, the cost table's values and the policy code's hash."""
        return {**self.params(), "fps_played": self.fps or clip_fps, "cost_table": self.costs.resolved(),
                "code": policy_code_hash()}

    def _config(self) -> Any:
        from flycamd.daemon.defaults import resolve_auto
        from flycamd.daemon.settings import DaemonConfig

        return resolve_auto(self.config if self.config is not None else DaemonConfig())

    def run(self, make_tracker: Callable[[], Tracker], frames: Sequence[np.ndarray],
            ground_truth: Sequence[GroundTruthFrame], label: str = "tracker", fps: float = 30.0,
            tracker_name: str = "") -> Trajectory:
        """Replay the clip through the daemon's loop; per-frame results, states and events."""
        from flycamd.config import replace_path
        from flycamd.daemon.detector import DetectorService, make_detector
        from flycamd.daemon.trackrun import TrackRun

        self._check(frames, ground_truth, label)
        cfg = self._config()
        if tracker_name and tracker_name != cfg.tracker.name:
            cfg = replace_path(cfg, "tracker.name", tracker_name)
        n = len(frames)
        trajectory = Trajectory([None] * n, states=[""] * n, events=[""] * n)
        arrivals = Arrivals(n, self.fps or fps)
        clock = SimClock()
        calls = [0]
        service = DetectorService(make_detector(cfg.detector), cfg)
        detector = SimDetector(service, frames, arrivals, clock,
                               None if self.costs.measured else self.costs.detector(cfg.detector.name),
                               self.costs.detection_times())
        slots = cfg.ring.slots

        def read_frame(k: int) -> np.ndarray | None:
            newest = arrivals.newest(clock.now)
            return frames[k - 1] if 1 <= k <= newest and newest - k < slots else None

        run = TrackRun(cfg, read_frame, detector, clock,
                       make_tracker=lambda: CountingTracker(make_tracker(), calls), max_catchup_lag=slots - 1)
        start = first_visible(ground_truth)
        selection = None
        if self.select and start is not None:
            height, width = frames[start].shape[:2]
            selection = (arrivals.at(start + 1),
                         ("select", _relative(ground_truth[start].box, width, height), start + 1))
            trajectory.init_boxes[start] = ground_truth[start].box
        tracker_cost = None if self.costs.measured else self.costs.tracker(tracker_name or cfg.tracker.name)
        t, last = 0.0, 0
        published: TrackResult = TrackResult.failure()
        state = TrackState.SEARCHING.value
        first_scored = start if (self.select and start is not None) else 0
        while last < n:
            newest = arrivals.newest(t)
            if newest <= last:
                newest = last + 1
                t = max(t, arrivals.at(newest))
            clock.now = t
            if selection is not None and t >= selection[0]:
                run.select(selection[1])
                selection = None
            calls[0] = 0
            wall = time.perf_counter()
            step = run.process(newest, frames[newest - 1])
            wall = time.perf_counter() - wall
            cost = wall if tracker_cost is None else (tracker_cost * calls[0] if calls[0] else IDLE_COST_S)
            t += cost
            clock.now = t
            box = run.finish(newest, step.result)
            for j in range(last + 1, newest):  # dropped: the last published box stands
                self._store(trajectory, j - 1, published, state, "dropped", first_scored)
            conf = step.result.confidence if step.result is not None else None
            published = TrackResult(box, box is not None, conf, cost)
            state = step.state.value
            self._store(trajectory, newest - 1, published, state, step.event, first_scored)
            last = newest
        trajectory.failures = sum(1 for e in trajectory.events if e.startswith(("drop:", "lost:")))
        logger.debug("%s: %d detector runs", label, detector.runs)
        return trajectory

    @staticmethod
    def _store(trajectory: Trajectory, i: int, result: TrackResult, state: str, event: str,
               first_scored: int) -> None:
        trajectory.states[i] = state
        trajectory.events[i] = event
        if i >= first_scored and i not in trajectory.init_boxes:
            trajectory.results[i] = result


@dataclass
class Realtime(Protocol):
    """A bare tracker on the simulated clock (VOT real-time): it sees only the frames it keeps up with."""

    costs: Costs = field(default_factory=Costs)
    fps: float | None = None
    name: ClassVar[str] = "realtime"

    def params(self) -> dict[str, Any]:
        """The costs and the fps."""
        return {"costs": self.costs.describe(), "fps": self.fps}

    def key_params(self, clip_fps: float) -> dict[str, Any]:
        """`params()`, the frame rate played, the cost table's values and the policy code's hash."""
        return {**self.params(), "fps_played": self.fps or clip_fps, "cost_table": self.costs.resolved(),
                "code": policy_code_hash()}

    def run(self, make_tracker: Callable[[], Tracker], frames: Sequence[np.ndarray],
            ground_truth: Sequence[GroundTruthFrame], label: str = "tracker", fps: float = 30.0,
            tracker_name: str = "") -> Trajectory:
        """Initialise on the first visible frame, then update on the newest frame each time it is free."""
        self._check(frames, ground_truth, label)
        n = len(frames)
        trajectory = Trajectory([None] * n)
        start = first_visible(ground_truth)
        if start is None:
            return trajectory
        arrivals = Arrivals(n, self.fps or fps)
        cost = None if self.costs.measured else self.costs.tracker(tracker_name)
        runtime = SafeRuntime(make_tracker(), label, trajectory)
        trajectory.init_boxes[start] = ground_truth[start].box
        wall = time.perf_counter()
        ok = runtime.init(start, frames[start], ground_truth[start].box)
        t = arrivals.at(start + 1) + (time.perf_counter() - wall if cost is None else cost)
        last, standing = start + 1, TrackResult(ground_truth[start].box, True)
        while last < n:
            newest = arrivals.newest(t)
            if newest <= last:
                newest = last + 1
                t = arrivals.at(newest)
            result = runtime.update(newest - 1, frames[newest - 1]) if ok else TrackResult.failure()
            t += result.seconds if cost is None else cost
            for j in range(last + 1, newest):
                trajectory.results[j - 1] = TrackResult(standing.box, standing.ok, standing.confidence, 0.0)
            trajectory.results[newest - 1] = result
            standing, last = result, newest
        return trajectory


def measure_costs(clip_path: str, n: int = 30) -> dict[str, float]:
    """Median seconds per call of each usable tracker and detector on a clip's frames (one thread)."""
    import cv2

    from flycamd import detectors, trackers
    from flycamd.daemon.detector import make_detector
    from flycamd.daemon.settings import DetectorSettings

    cv2.setNumThreads(1)
    cap = cv2.VideoCapture(clip_path)
    frames = []
    while len(frames) < n + 1:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    if len(frames) < 2:
        raise FlycamError(f"{clip_path}: cannot read frames to measure costs")
    h, w = frames[0].shape[:2]
    box = (w / 2 - 20, h / 2 - 40, 40, 80)
    out: dict[str, float] = {}
    for name in TRACKER_COSTS_S:
        if not trackers.usable(name):
            continue
        from flycamd.core import Box

        tracker = trackers.create(name)
        tracker.init(frames[0], Box(*box))
        times = []
        for frame in frames[1:]:
            start = time.perf_counter()
            tracker.update(frame)
            times.append(time.perf_counter() - start)
        out[f"tracker {name}"] = float(np.median(times))
    for name in DETECTOR_COSTS_S:
        if not detectors.usable(name):
            continue
        detector = make_detector(DetectorSettings(name=name))
        times = []
        for frame in frames[: min(10, len(frames))]:
            start = time.perf_counter()
            detector.detect(frame)
            times.append(time.perf_counter() - start)
        out[f"detector {name}"] = float(np.median(times))
    return out


if __name__ == "__main__":
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m benchmark.pipeline",
                                     description="measure the per-call costs of the cost table")
    parser.add_argument("--measure-costs", metavar="CLIP", required=True,
                        help="a video file (e.g. ../shared/data/seedfmt/Person12.mp4)")
    args = parser.parse_args()
    try:
        measured = measure_costs(args.measure_costs)
    except FlycamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    for key, seconds in measured.items():
        print(f"{key}: {seconds * 1e3:.1f} ms")
    sys.exit(0)
