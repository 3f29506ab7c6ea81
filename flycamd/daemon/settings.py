"""The daemon's config schema: one root `DaemonConfig` with a section per part of the pipeline.

Every key is documented and bounded here; `systemd/flycamd.example.yaml` is generated from this schema
with `flycamd.config.example_yaml(DaemonConfig)`, so the example cannot drift from the code.
"""

from __future__ import annotations

from dataclasses import dataclass

from flycamd.config import opt, section
from flycamd.control.settings import ControlSettings, MavlinkSettings


@dataclass(frozen=True)
class SourceSettings:
    """Where frames come from."""

    spec: str = opt(
        "",
        "camera index (0), /dev/videoN, rtsp:// or http(s):// URL, video file, demo: or "
        "another registered scheme (e.g. virtualcam:); empty = give --source or --demo",
    )
    realtime: bool = opt(
        True,
        "play files at their own frame rate (false: as fast as the tracker takes them, "
        "every frame, no drops)",
    )
    loop: bool = opt(False, "restart a file source at its end instead of ending the run")
    preload: bool = opt(
        False,
        "decode a file (or demo:) source whole into memory before playing it, so playback costs a "
        "frame copy instead of a decode (short looping clips, tests, benchmarks)",
    )
    preload_max_mb: float = opt(
        1024.0, "refuse to preload a source whose decoded frames exceed this many MB", min=1, max=65536
    )
    reconnect_initial_s: float = opt(
        0.5, "first wait before reconnecting a lost live source", min=0.01, max=60
    )
    reconnect_max_s: float = opt(
        10.0, "longest wait between reconnection attempts (doubling backoff)", min=0.1, max=600
    )
    give_up_s: float = opt(
        0.0,
        "a live source that cannot be opened at start-up for this long ends the daemon with one line and "
        "exit code 2; 0 = keep retrying (what a drone's own camera needs)",
        min=0,
        max=86400,
    )

    def validate(self) -> None:
        """Backoff bounds must be ordered."""
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError("reconnect_max_s must be >= reconnect_initial_s")


@dataclass(frozen=True)
class RingSettings:
    """The shared-memory ring of frames between the capture process and its consumers."""

    slots: int = opt(
        32, "frame slots in shared memory (bounds how far back latency compensation can go)", min=4, max=1024
    )


@dataclass(frozen=True)
class TrackerSettings:
    """The single-object tracker process."""

    name: str = opt(
        "auto",
        "tracker from the registry (`flycamd trackers` lists them); auto: nano, the best measured, "
        "or csrt where nano's model files are missing (a one-line warning says how to fetch them)",
    )
    score_threshold: float | None = opt(
        None,
        "for trackers that report a score: below it counts as a failure "
        "(null: use only the tracker's own ok flag)",
        min=0.0,
        max=1.0,
    )
    search_shift: float = opt(
        0.6,
        "motion-compensated search: while the target moves at least this many times its box's longer "
        "side per update, the tracker looks for it where its motion predicts (it is handed the frame "
        "translated by the prediction), not around its last box (0: never)",
        min=0.0,
        max=10.0,
    )
    initial_box: list[float] | None = opt(
        None,
        "[rx, ry, rw, rh] normalised box to track from the first frame, "
        "like a ground-station selection (null: wait for a detection)",
    )

    def validate(self) -> None:
        """initial_box must be a non-degenerate box inside 0..1."""
        if self.initial_box is None:
            return
        if len(self.initial_box) != 4:
            raise ValueError(f"initial_box must have 4 numbers [rx, ry, rw, rh], got {len(self.initial_box)}")
        rx, ry, rw, rh = self.initial_box
        if not (
            0 <= rx < 1 and 0 <= ry < 1 and 0 < rw <= 1 and 0 < rh <= 1 and rx + rw <= 1 and ry + rh <= 1
        ):
            raise ValueError(
                f"initial_box must lie inside the frame in 0..1 with positive size, got {self.initial_box}"
            )


@dataclass(frozen=True)
class DetectorSettings:
    """The detector process that finds the target for (re-)initialisation."""

    name: str = opt(
        "auto",
        "detector: auto (yolox, the best measured, or hog where its model file is missing), hog "
        "(OpenCV people detector, no model file), yolox, nanodet, fastestdet",
        choices=("auto", "hog", "yolox", "nanodet", "fastestdet"),
    )
    conf_threshold: float = opt(0.4, "minimum detection confidence", min=0.0, max=1.0)
    nms_iou: float = opt(0.45, "IoU above which overlapping detections are merged", min=0.0, max=1.0)
    classes: list[int] = opt(
        [0, 1, 2, 3],
        "class ids that can be the target (COCO: 0 person, 1 bicycle, 2 car, 3 motorcycle); acquisition "
        "without a selection looks for the first, and at the frame's centre, where it finds none, for "
        "the others in this order; a selected target's class is learnt",
    )
    input_size: int | None = opt(
        None, "network input size in pixels (null: the model's own)", min=32, max=4096
    )
    threads: int = opt(1, "CPU threads for the detector", min=1, max=64)
    request_timeout_s: float = opt(
        5.0, "re-send a detection request that got no answer in this time", min=0.1, max=600
    )


@dataclass(frozen=True)
class ReinitSettings:
    """When and how the tracker is (re-)initialised from a detection."""

    auto_acquire: bool = opt(
        True,
        "let the detector pick the target by itself, at start and after a loss (false: only "
        "tracker.initial_box or a ground-station selection starts tracking)",
    )
    max_catchup_frames: int = opt(
        12,
        "latency compensation: at most this many frames are fast-forwarded "
        "after initialising on the detection's frame; beyond, init on the "
        "newest frame",
        min=0,
        max=1024,
    )
    verify_interval_s: float = opt(
        0.6, "every this many seconds the detector checks the tracked box (0: never)", min=0.0, max=3600
    )
    verify_iou: float = opt(
        0.1, "a check disagrees when the best detection's IoU with the track is below this", min=0.0, max=1.0
    )
    misshapen_ratio: float = opt(
        1.3,
        "a confident agreeing detection whose aspect ratio (width / height) differs from the track's by at "
        "least this factor, which the template finds like the target and with no one else near, "
        "re-initialises the tracker on it: the tracker's box has lost the target's shape (0: never)",
        min=0.0,
        max=100.0,
    )
    refit_ratio: float = opt(
        1.2,
        "a confident agreeing detection lying inside the track's box, whose area is at least this many times "
        "the detection's (and than the least ratio on this track's checks), near its middle, and no smaller "
        "than the box the track started on, sizes the published box until "
        "the next check: the box takes the detection's size and place relative to the tracker's, which "
        "itself runs on unchanged (0: never)",
        min=0.0,
        max=100.0,
    )
    swollen_ratio: float = opt(
        2.0,
        "a confident detection lying inside the track's box, whose area is at least this many times the "
        "detection's (and than the least ratio on this track's checks, for a selection framed wider than "
        "the detector frames the person), re-initialises on the detection at once: the tracker's box has "
        "swollen around its target (0: never)",
        min=0.0,
        max=100.0,
    )
    verify_failures: int = opt(
        2,
        "consecutive disagreeing checks before re-initialising (or, with no "
        "detection at all, declaring the target lost)",
        min=1,
        max=100,
    )
    appearance_max_distance: float = opt(
        0.45,
        "re-acquiring outside the gate takes only a detection whose colour "
        "histogram is within this Bhattacharyya distance of the "
        "target's (learnt from verified tracks; 1 = off)",
        min=0.0,
        max=1.0,
    )
    failure_frames: int = opt(
        1,
        "consecutive failed tracker updates before the tracker is dropped (state "
        "lost from the first; the detector is asked at once; meanwhile the tracker "
        "keeps updating and may recover)",
        min=1,
        max=1000000,
    )
    min_box_px: float = opt(
        4.0, "a tracked box narrower or lower than this many pixels counts as a failure", min=0.0, max=10000
    )

    confident_score: float = opt(
        1.0,
        "a tracker score at or above this means the tracker is confident in its box: detector misses "
        "never end such a track (1: the score never vouches for the box; NanoTrack's stays above 0.9 "
        "on background)",
        min=0.0,
        max=1.0,
    )
    unsure_score: float = opt(
        0.9,
        "a tracker score below this means the tracker is unsure of its box: a check whose detection "
        "passes the target's colour check where the track fails it then re-initialises at once "
        "(NanoTrack's score stays above 0.9 on background but drops when a fast target slips out; "
        "0: never unsure). With reinit.patch_check the same check also re-initialises at once, whatever "
        "the score, when the template finds the track unlike the target and the detection like it",
        min=0.0,
        max=1.0,
    )
    absence_checks: int = opt(
        2,
        "consecutive checks finding no target near the track (while the tracker is not confident, or "
        "reports no score) before the target counts as absent and is lost; also checks finding someone "
        "else beside a track the detector never confirmed (verify:unconfirmed)",
        min=1,
        max=1000,
    )
    absence_span_s: float = opt(
        0.15,
        "those checks must span at least this many seconds (checks asked for at once land on nearly the "
        "same frame, and a detector that misses a person on one misses them on the next); not when the "
        "target was leaving at the frame's edge",
        min=0.0,
        max=60.0,
    )
    miss_min_px: float = opt(
        16.0,
        "a detector miss on a tracked box whose longer side is below this many pixels says nothing "
        "(the detector does not see people that small reliably) and never counts towards absence",
        min=0.0,
        max=10000.0,
    )
    disagree_conf: float = opt(
        0.5, "only a detection at least this confident can disagree with (and re-initialise) a track",
        min=0.0, max=1.0,
    )
    full_frame_every: int = opt(
        3,
        "while searching with a last known box, every this many detection requests cover the whole "
        "frame; the others a crop around the box at native resolution",
        min=1,
        max=1000,
    )
    crop_scale: float = opt(
        6.0,
        "detection crop side in multiples of the box's longer side (at least the network input; "
        "0: always the whole frame)",
        min=0.0,
        max=100.0,
    )
    gate_growth_per_s: float = opt(
        0.5,
        "after a loss, the acquisition gate and crop grow by this fraction of their size per second",
        min=0.0,
        max=100.0,
    )
    patch_check: bool = opt(
        True,
        "the tracker compares its box on every frame with a template of the target (grey and colour "
        "views, learnt while the detector confirms the track, calibrated on the target's own look); a "
        "box unlike it asks the detector at once, misses then count towards absence, and an absent "
        "target is tracked on unseen until it looks like itself again or the detector finds it there "
        "(false: the detector's colour check alone, and an absence drops the tracker)",
    )
    patch_sd: float = opt(
        3.0,
        "a box is unlike the target when its template distance exceeds the mean of the distances seen "
        "on confirmed frames by this many standard deviations",
        min=0.0,
        max=100.0,
    )
    patch_floor: float = opt(
        0.3, "... and also exceeds this distance (1 - normalised cross-correlation)", min=0.0, max=2.0
    )
    patch_ceiling: float = opt(
        0.6,
        "a target whose threshold comes out above this distance varies too much for the grey template "
        "to tell it from anything else: the template is then no evidence",
        min=0.0,
        max=2.0,
    )

    def validate(self) -> None:
        """Nothing cross-field yet; bounds are per key."""


@dataclass(frozen=True)
class SupervisorSettings:
    """Restarts of child processes and shutdown."""

    max_restarts: int = opt(
        5, "restarts allowed within restart_window_s before the daemon exits non-zero", min=0, max=1000
    )
    restart_window_s: float = opt(60.0, "window for max_restarts", min=1, max=86400)
    restart_backoff_s: float = opt(
        0.2, "first delay before restarting a child (doubles per recent restart)", min=0.0, max=60
    )
    restart_backoff_max_s: float = opt(5.0, "longest delay before restarting a child", min=0.0, max=600)
    freeze_timeout_s: float = opt(
        10.0, "a child whose loop shows no progress for this long is killed and restarted", min=0.5, max=3600
    )
    startup_grace_s: float = opt(
        20.0,
        "extra time a child gets to start (imports, model loading) before freeze detection applies",
        min=0.0,
        max=3600,
    )
    stop_timeout_s: float = opt(
        1.5, "on SIGTERM, how long children get to exit before they are killed", min=0.1, max=60
    )
    control_freeze_timeout_s: float = opt(
        1.0,
        "the control process (whose loop beats at the command rate) is killed and restarted after this "
        "long without progress, once its loop has started",
        min=0.1,
        max=60,
    )


@dataclass(frozen=True)
class MetricsSettings:
    """Prometheus metrics and health endpoints served by the supervisor."""

    enabled: bool = opt(True, "serve /metrics, /healthz and /readyz")
    host: str = opt("127.0.0.1", "address to listen on")
    port: int = opt(9120, "TCP port (0: any free port, logged at start)", min=0, max=65535)
    ready_stale_s: float = opt(
        2.0, "/readyz fails when no frame was tracked within this time", min=0.1, max=3600
    )


@dataclass(frozen=True)
class LoggingSettings:
    """Log output (stderr; journald picks it up under systemd)."""

    level: str = opt("info", "log level", choices=("debug", "info", "warning", "error"))
    track_log: str = opt("", "write every track record to this CSV file (empty: none; --track-log overrides)")


@dataclass(frozen=True)
class DaemonConfig:
    """Root of the `flycamd run` config file."""

    source: SourceSettings = section(SourceSettings, "frame source")
    ring: RingSettings = section(RingSettings, "shared-memory frame ring")
    tracker: TrackerSettings = section(TrackerSettings, "tracker process")
    detector: DetectorSettings = section(DetectorSettings, "detector process")
    reinit: ReinitSettings = section(ReinitSettings, "re-initialisation and latency compensation")
    supervisor: SupervisorSettings = section(SupervisorSettings, "process supervision")
    metrics: MetricsSettings = section(MetricsSettings, "metrics and health HTTP endpoints")
    logging: LoggingSettings = section(LoggingSettings, "logging and the track log")
    control: ControlSettings = section(ControlSettings, "control: track records to gimbal / yaw commands")
    mavlink: MavlinkSettings = section(MavlinkSettings, "MAVLink link to the autopilot and ground station")
