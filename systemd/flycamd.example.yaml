# frame source
source:
  # camera index (0), /dev/videoN, rtsp:// or http(s):// URL, video file, demo: or another registered scheme (e.g. virtualcam:); empty = give --source or --demo
  spec: ''
  # play files at their own frame rate (false: as fast as the tracker takes them, every frame, no drops)
  realtime: true
  # restart a file source at its end instead of ending the run
  loop: false
  # decode a file (or demo:) source whole into memory before playing it, so playback costs a frame copy instead of a decode (short looping clips, tests, benchmarks)
  preload: false
  # refuse to preload a source whose decoded frames exceed this many MB (>= 1; <= 65536)
  preload_max_mb: 1024.0
  # first wait before reconnecting a lost live source (>= 0.01; <= 60)
  reconnect_initial_s: 0.5
  # longest wait between reconnection attempts (doubling backoff) (>= 0.1; <= 600)
  reconnect_max_s: 10.0
  # a live source that cannot be opened at start-up for this long ends the daemon with one line and exit code 2; 0 = keep retrying (what a drone's own camera needs) (>= 0; <= 86400)
  give_up_s: 0.0
# shared-memory frame ring
ring:
  # frame slots in shared memory (bounds how far back latency compensation can go) (>= 4; <= 1024)
  slots: 32
# tracker process
tracker:
  # tracker from the registry (`flycamd trackers` lists them); auto: nano, the best measured, or csrt where nano's model files are missing (a one-line warning says how to fetch them)
  name: auto
  # for trackers that report a score: below it counts as a failure (null: use only the tracker's own ok flag) (>= 0.0; <= 1.0)
  score_threshold: null
  # motion-compensated search: while the target moves at least this many times its box's longer side per update, the tracker looks for it where its motion predicts (it is handed the frame translated by the prediction), not around its last box (0: never) (>= 0.0; <= 10.0)
  search_shift: 0.6
  # [rx, ry, rw, rh] normalised box to track from the first frame, like a ground-station selection (null: wait for a detection)
  initial_box: null
# detector process
detector:
  # detector: auto (yolox, the best measured, or hog where its model file is missing), hog (OpenCV people detector, no model file), yolox, nanodet, fastestdet (one of auto, hog, yolox, nanodet, fastestdet)
  name: auto
  # minimum detection confidence (>= 0.0; <= 1.0)
  conf_threshold: 0.4
  # IoU above which overlapping detections are merged (>= 0.0; <= 1.0)
  nms_iou: 0.45
  # class ids that can be the target (COCO: 0 person, 1 bicycle, 2 car, 3 motorcycle); acquisition without a selection looks for the first, and at the frame's centre, where it finds none, for the others in this order; a selected target's class is learnt
  classes: [0, 1, 2, 3]
  # network input size in pixels (null: the model's own) (>= 32; <= 4096)
  input_size: null
  # CPU threads for the detector (>= 1; <= 64)
  threads: 1
  # re-send a detection request that got no answer in this time (>= 0.1; <= 600)
  request_timeout_s: 5.0
# re-initialisation and latency compensation
reinit:
  # let the detector pick the target by itself, at start and after a loss (false: only tracker.initial_box or a ground-station selection starts tracking)
  auto_acquire: true
  # latency compensation: at most this many frames are fast-forwarded after initialising on the detection's frame; beyond, init on the newest frame (>= 0; <= 1024)
  max_catchup_frames: 12
  # every this many seconds the detector checks the tracked box (0: never) (>= 0.0; <= 3600)
  verify_interval_s: 0.6
  # a check disagrees when the best detection's IoU with the track is below this (>= 0.0; <= 1.0)
  verify_iou: 0.1
  # a confident agreeing detection whose aspect ratio (width / height) differs from the track's by at least this factor, which the template finds like the target and with no one else near, re-initialises the tracker on it: the tracker's box has lost the target's shape (0: never) (>= 0.0; <= 100.0)
  misshapen_ratio: 1.3
  # a confident agreeing detection lying inside the track's box, whose area is at least this many times the detection's (and than the least ratio on this track's checks), near its middle, and no smaller than the box the track started on, sizes the published box until the next check: the box takes the detection's size and place relative to the tracker's, which itself runs on unchanged (0: never) (>= 0.0; <= 100.0)
  refit_ratio: 1.2
  # a confident detection lying inside the track's box, whose area is at least this many times the detection's (and than the least ratio on this track's checks, for a selection framed wider than the detector frames the person), re-initialises on the detection at once: the tracker's box has swollen around its target (0: never) (>= 0.0; <= 100.0)
  swollen_ratio: 2.0
  # consecutive disagreeing checks before re-initialising (or, with no detection at all, declaring the target lost) (>= 1; <= 100)
  verify_failures: 2
  # re-acquiring outside the gate takes only a detection whose colour histogram is within this Bhattacharyya distance of the target's (learnt from verified tracks; 1 = off) (>= 0.0; <= 1.0)
  appearance_max_distance: 0.45
  # consecutive failed tracker updates before the tracker is dropped (state lost from the first; the detector is asked at once; meanwhile the tracker keeps updating and may recover) (>= 1; <= 1000000)
  failure_frames: 1
  # a tracked box narrower or lower than this many pixels counts as a failure (>= 0.0; <= 10000)
  min_box_px: 4.0
  # a tracker score at or above this means the tracker is confident in its box: detector misses never end such a track (1: the score never vouches for the box; NanoTrack's stays above 0.9 on background) (>= 0.0; <= 1.0)
  confident_score: 1.0
  # a tracker score below this means the tracker is unsure of its box: a check whose detection passes the target's colour check where the track fails it then re-initialises at once (NanoTrack's score stays above 0.9 on background but drops when a fast target slips out; 0: never unsure). With reinit.patch_check the same check also re-initialises at once, whatever the score, when the template finds the track unlike the target and the detection like it (>= 0.0; <= 1.0)
  unsure_score: 0.9
  # consecutive checks finding no target near the track (while the tracker is not confident, or reports no score) before the target counts as absent and is lost; also checks finding someone else beside a track the detector never confirmed (verify:unconfirmed) (>= 1; <= 1000)
  absence_checks: 2
  # those checks must span at least this many seconds (checks asked for at once land on nearly the same frame, and a detector that misses a person on one misses them on the next); not when the target was leaving at the frame's edge (>= 0.0; <= 60.0)
  absence_span_s: 0.15
  # a detector miss on a tracked box whose longer side is below this many pixels says nothing (the detector does not see people that small reliably) and never counts towards absence (>= 0.0; <= 10000.0)
  miss_min_px: 16.0
  # only a detection at least this confident can disagree with (and re-initialise) a track (>= 0.0; <= 1.0)
  disagree_conf: 0.5
  # while searching with a last known box, every this many detection requests cover the whole frame; the others a crop around the box at native resolution (>= 1; <= 1000)
  full_frame_every: 3
  # detection crop side in multiples of the box's longer side (at least the network input; 0: always the whole frame) (>= 0.0; <= 100.0)
  crop_scale: 6.0
  # after a loss, the acquisition gate and crop grow by this fraction of their size per second (>= 0.0; <= 100.0)
  gate_growth_per_s: 0.5
  # the tracker compares its box on every frame with a template of the target (grey and colour views, learnt while the detector confirms the track, calibrated on the target's own look); a box unlike it asks the detector at once, misses then count towards absence, and an absent target is tracked on unseen until it looks like itself again or the detector finds it there (false: the detector's colour check alone, and an absence drops the tracker)
  patch_check: true
  # a box is unlike the target when its template distance exceeds the mean of the distances seen on confirmed frames by this many standard deviations (>= 0.0; <= 100.0)
  patch_sd: 3.0
  # ... and also exceeds this distance (1 - normalised cross-correlation) (>= 0.0; <= 2.0)
  patch_floor: 0.3
  # a target whose threshold comes out above this distance varies too much for the grey template to tell it from anything else: the template is then no evidence (>= 0.0; <= 2.0)
  patch_ceiling: 0.6
# process supervision
supervisor:
  # restarts allowed within restart_window_s before the daemon exits non-zero (>= 0; <= 1000)
  max_restarts: 5
  # window for max_restarts (>= 1; <= 86400)
  restart_window_s: 60.0
  # first delay before restarting a child (doubles per recent restart) (>= 0.0; <= 60)
  restart_backoff_s: 0.2
  # longest delay before restarting a child (>= 0.0; <= 600)
  restart_backoff_max_s: 5.0
  # a child whose loop shows no progress for this long is killed and restarted (>= 0.5; <= 3600)
  freeze_timeout_s: 10.0
  # extra time a child gets to start (imports, model loading) before freeze detection applies (>= 0.0; <= 3600)
  startup_grace_s: 20.0
  # on SIGTERM, how long children get to exit before they are killed (>= 0.1; <= 60)
  stop_timeout_s: 1.5
  # the control process (whose loop beats at the command rate) is killed and restarted after this long without progress, once its loop has started (>= 0.1; <= 60)
  control_freeze_timeout_s: 1.0
# metrics and health HTTP endpoints
metrics:
  # serve /metrics, /healthz and /readyz
  enabled: true
  # address to listen on
  host: 127.0.0.1
  # TCP port (0: any free port, logged at start) (>= 0; <= 65535)
  port: 9120
  # /readyz fails when no frame was tracked within this time (>= 0.1; <= 3600)
  ready_stale_s: 2.0
# logging and the track log
logging:
  # log level (one of debug, info, warning, error)
  level: info
  # write every track record to this CSV file (empty: none; --track-log overrides)
  track_log: ''
# control: track records to gimbal / yaw commands
control:
  # send control commands over MAVLink (starts the control process)
  enabled: false
  # gimbal_angle: absolute angles from the attitude at capture time (a pose: a dead daemon leaves the gimbal still); gimbal_rate: PID on rates; vehicle_yaw: vehicle yaw rate, gimbal pitch rate (one of gimbal_rate, gimbal_angle, vehicle_yaw)
  mode: gimbal_angle
  # camera model used to turn pixels into angles
  camera:
    # horizontal field of view at the capture resolution, degrees (>= 1.0; <= 179.0)
    hfov_deg: 60.0
    # vertical field of view, degrees (null: square pixels, from hfov) (>= 1.0; <= 179.0)
    vfov_deg: null
    # focal length x in pixels at calib_width (overrides the FOV when set) (>= 1.0; <= 100000.0)
    fx: null
    # focal length y in pixels at calib_height (null: same as fx) (>= 1.0; <= 100000.0)
    fy: null
    # principal point x in pixels at calib_width (null: image centre) (>= 0.0; <= 100000.0)
    cx: null
    # principal point y in pixels at calib_height (null: image centre) (>= 0.0; <= 100000.0)
    cy: null
    # image width the intrinsics refer to (0: the capture width) (>= 0; <= 20000)
    calib_width: 0
    # image height the intrinsics refer to (0: the capture height) (>= 0; <= 20000)
    calib_height: 0
  # PID of the rate loops (both axes)
  pid:
    # proportional gain, (rad/s) per rad of error (>= 0.0; <= 100.0)
    kp: 2.0
    # integral gain, (rad/s) per rad*s of error (>= 0.0; <= 100.0)
    ki: 0.2
    # derivative gain, (rad/s) per rad/s of error (>= 0.0; <= 100.0)
    kd: 0.05
    # anti-windup: the integral term's output is bounded by this, deg/s (>= 0.0; <= 720.0)
    i_limit_deg_s: 10.0
    # errors smaller than this are treated as zero, degrees (>= 0.0; <= 45.0)
    deadband_deg: 0.5
    # feed-forward gain on the target's estimated angular velocity (>= 0.0; <= 2.0)
    ff_gain: 1.0
  # bounded search after a loss
  search:
    # sweep the gimbal yaw around the last known direction after a loss
    enabled: false
    # half-width of the yaw sweep, degrees (>= 0.0; <= 180.0)
    amplitude_deg: 20.0
    # period of one full sweep, seconds (>= 0.5; <= 120.0)
    period_s: 6.0
    # search time before giving up (then idle), seconds (>= 0.0; <= 600.0)
    duration_s: 12.0
  # rate of the command stream, whatever the vision rate, Hz (>= 1.0; <= 200.0)
  command_rate_hz: 20.0
  # maximum commanded angular rate per axis, deg/s (>= 0.1; <= 720.0)
  max_rate_deg_s: 60.0
  # maximum change of the commanded rate, deg/s per second (>= 1.0; <= 100000.0)
  slew_deg_s2: 240.0
  # no fresh track record for this long -> zero rates (>= 0.05; <= 10.0)
  stale_after_s: 0.5
  # a gap between measurements longer than this resets the I and D terms (>= 0.01; <= 10.0)
  i_reset_gap_s: 0.5
  # after a loss, keep following the predicted motion this long, seconds (0: hold the pose at once; the re-acquisition gate is in the view's pixels, so a view that moves on after the loss moves away from where the target is looked for) (>= 0.0; <= 30.0)
  coast_s: 0.0
  # time constant of the coasting rate's exponential decay, seconds (>= 0.01; <= 30.0)
  coast_decay_s: 0.5
  # time in 'lost' (zero rates, hold) before search or idle, seconds (>= 0.0; <= 600.0)
  lost_hold_s: 2.0
  # time constant of the target angular-velocity estimate, seconds (>= 0.0; <= 10.0)
  velocity_filter_s: 0.3
  # bound of the feed-forward (estimated target velocity), deg/s (>= 0.0; <= 720.0)
  max_ff_deg_s: 45.0
  # gimbal_angle: attitude reports older than this at capture time are not used (falls back to the rate PID) (>= 0.01; <= 10.0)
  attitude_max_age_s: 0.5
  # lowest commanded gimbal pitch, degrees (the mount's own limit from GIMBAL_MANAGER_INFORMATION applies too) (>= -180.0; <= 180.0)
  pitch_min_deg: -90.0
  # highest commanded gimbal pitch, degrees (and the mount's own limit) (>= -180.0; <= 180.0)
  pitch_max_deg: 30.0
  # lowest commanded gimbal yaw, degrees (and the mount's own limit) (>= -360.0; <= 360.0)
  yaw_min_deg: -180.0
  # highest commanded gimbal yaw, degrees (and the mount's own limit) (>= -360.0; <= 360.0)
  yaw_max_deg: 180.0
  # rate modes: the supervisor's MAVLink relay sends zero rates when the control process sent no command for this long (dead or hung); must exceed 2 command periods (>= 0.02; <= 5.0)
  deadman_s: 0.15
  # size (fraction of the frame) of the box made from a TRACK_POINT command with radius 0 (>= 0.001; <= 1.0)
  point_box_size: 0.1
  # stop commanding while someone else has primary gimbal control (until a new track command re-enables)
  backoff_on_takeover: true
# MAVLink link to the autopilot and ground station
mavlink:
  # pymavlink connection string: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or a serial device (/dev/ttyUSB0)
  connection: 'udpout:127.0.0.1:14550'
  # baud rate of a serial connection (>= 1200; <= 12000000)
  baud: 921600
  # autopilot profile (gimbal protocol differences) (one of ardupilot, px4)
  profile: ardupilot
  # our MAVLink system id (0: adopt the vehicle's from its HEARTBEAT) (>= 0; <= 255)
  source_system: 0
  # our MAVLink component id (191 = onboard computer) (>= 1; <= 255)
  source_component: 191
  # the vehicle's system id (0: from its HEARTBEAT) (>= 0; <= 255)
  target_system: 0
  # component id of the gimbal manager (1 = autopilot) (>= 0; <= 255)
  target_component: 1
  # gimbal_device_id in gimbal commands (0: profile default: ardupilot 1 = first gimbal, px4 0 = all) (>= 0; <= 255)
  gimbal_device_id: 0
  # vehicle_yaw: SET_POSITION_TARGET_LOCAL_NED yaw rate or MAV_CMD_CONDITION_YAW (one of position_target, condition_yaw)
  yaw_method: position_target
  # our HEARTBEAT rate, Hz (>= 0.1; <= 10.0)
  heartbeat_rate_hz: 1.0
  # requested GIMBAL_DEVICE_ATTITUDE_STATUS rate, Hz (>= 1.0; <= 200.0)
  attitude_rate_hz: 50.0
  # requested GIMBAL_MANAGER_STATUS rate, Hz (>= 0.1; <= 50.0)
  manager_status_rate_hz: 5.0
  # CAMERA_TRACKING_IMAGE_STATUS rate (0: never), Hz (>= 0.0; <= 50.0)
  tracking_status_rate_hz: 5.0
  # no vehicle HEARTBEAT for this long -> link down, seconds (>= 0.5; <= 60.0)
  link_timeout_s: 3.0
  # delay before reopening a failed connection, seconds (>= 0.1; <= 60.0)
  reconnect_s: 2.0
  # MAVLink 2 signing key file (64 hex chars, or a passphrase whose SHA-256 is the key); empty: no signing
  signing_key_file: ''
  # with signing: accept unsigned non-command messages (commands must always be signed)
  signing_allow_unsigned_telemetry: true
  # record every message in and out to this .tlog file (empty: off)
  tlog: ''
  # transport delay subtracted from attitude report receive times, s (>= 0.0; <= 1.0)
  attitude_latency_s: 0.0
