"""The pipeline and realtime protocols: simulated clock, drops, determinism, on real clips and trackers."""

from __future__ import annotations

import math

import pytest

from benchmark.datasets import open_clip
from benchmark.pipeline import Arrivals, Costs, Pipeline, Realtime, daemon_config, parse_costs
from flycamd import trackers
from flycamd.errors import FlycamError


@pytest.fixture(scope="module")
def pedestrian(data_dir):  # noqa: ANN001, ANN201
    """The first 60 frames of TLD pedestrian2 (320x240, 25 fps) with its ground truth."""
    clip = open_clip(data_dir / "seedfmt" / "Pedestrian2.mp4")
    frames = []
    for frame in clip.frames():
        frames.append(frame)
        if len(frames) == 60:
            break
    return frames, list(clip.ground_truth[:60]), clip.fps


def test_parse_costs_reads_items_and_names_bad_ones() -> None:
    costs = parse_costs("tracker=25ms,detector=0.04s,scale=2")
    assert costs.tracker("nano") == pytest.approx(0.05) and costs.detector("yolox") == pytest.approx(0.08)
    assert parse_costs("table").tracker("nano") == Costs().tracker("nano")
    assert parse_costs("measured").measured and parse_costs("scale=2").describe() == "scale=2"
    for bad in ("tracker=fast", "speed=2", "scale=0", "jitter=1", "jitter=-0.1", "jitter=x", "seed=-1",
                "seed=1.5"):
        with pytest.raises(FlycamError, match="--cost"):
            parse_costs(bad)
    jittered = parse_costs("detector=40ms,jitter=0.5,seed=3")
    assert (jittered.jitter, jittered.seed) == (0.5, 3)
    assert jittered.describe() == "detector=40ms,jitter=0.5,seed=3" and parse_costs("table").jitter == 0.0


def test_jitter_varies_each_detection_within_its_bounds_reproducibly_per_seed() -> None:
    def times(seed: int) -> list[float]:
        draw = parse_costs(f"jitter=0.5,seed={seed}").detection_times()
        return [draw(0.040) for _ in range(200)]

    a = times(3)
    assert a == times(3) and a != times(4)  # a fresh generator per clip: the same seed, the same costs
    assert all(0.020 <= t <= 0.060 for t in a)  # 40 ms x [0.5, 1.5]
    assert min(a) < 0.025 and max(a) > 0.055 and len(set(a)) == 200  # spread over the whole range
    assert parse_costs("table").detection_times() is None


def test_arrivals_give_the_newest_frame_at_a_time() -> None:
    arrivals = Arrivals(10, 25.0)
    assert [arrivals.newest(t) for t in (0.0, 0.039, 0.04, 0.1, 5.0)] == [1, 1, 2, 3, 10]
    assert arrivals.at(3) == pytest.approx(0.08)


def _processed(n: int, fps: float, cost: float) -> list[int]:
    """Frames a tracker busy `cost` s per frame takes, worked out from the arrival times alone.

    When free at t it takes the newest frame arrived by t (the last frame stays there once the clip ends).
    """
    out, t = [1], cost
    while out[-1] < n:
        nxt = min(n, max(out[-1] + 1, math.floor(t * fps + 1e-9) + 1))
        t = max(t, (nxt - 1) / fps) + cost
        out.append(nxt)
    return out


def test_a_slow_tracker_drops_frames_newest_first_and_its_last_box_stands(pedestrian) -> None:
    frames, gt, fps = pedestrian
    cfg = daemon_config(None, [("tracker.name", "nano"), ("reinit.verify_interval_s", 0)])
    cost = 0.1  # 2.5 frame intervals at 25 fps
    traj = Pipeline(config=cfg, costs=Costs(tracker_s=cost)).run(
        lambda: trackers.create("nano"), frames, gt, fps=fps, tracker_name="nano")
    taken = [i + 1 for i, e in enumerate(traj.events) if e != "dropped"]
    assert taken == _processed(len(frames), fps, cost)
    for i in range(2, len(frames)):  # (frame 1 is the selection frame, not scored)
        if traj.events[i] == "dropped":  # the box published before it stands
            assert traj.results[i].box == traj.results[i - 1].box
    # The same bare tracker under the realtime protocol takes the same frames.
    rt = Realtime(costs=Costs(tracker_s=cost)).run(lambda: trackers.create("nano"), frames, gt, fps=fps,
                                                  tracker_name="nano")
    stood = [i + 1 for i in range(1, len(frames)) if rt.results[i].seconds == 0.0]
    assert sorted(set(range(2, len(frames) + 1)) - set(stood)) == _processed(len(frames), fps, cost)[1:]


def test_the_pipeline_replays_identically_for_a_given_cost_table(pedestrian, models_dir) -> None:
    frames, gt, fps = pedestrian
    cfg = daemon_config(None, [("tracker.name", "nano"), ("detector.name", "yolox"),
                               ("reinit.verify_interval_s", 0.2)])

    def once():  # noqa: ANN202
        traj = Pipeline(config=cfg, costs=parse_costs("tracker=8ms,detector=40ms")).run(
            lambda: trackers.create("nano"), frames, gt, fps=fps, tracker_name="nano")
        return [(r.box, r.ok) if r else None for r in traj.results], traj.states, traj.events

    first, second = once(), once()
    assert first == second
    assert any(e.startswith("verify:") for e in first[2])  # the detector really took part
    assert first[1][0] == "tracking" and first[2][0] == "init:select"

    def checked(costs: str) -> list[int]:  # the frames whose detector answer the loop saw
        traj = Pipeline(config=cfg, costs=parse_costs(costs)).run(
            lambda: trackers.create("nano"), frames, gt, fps=fps, tracker_name="nano")
        return [i for i, e in enumerate(traj.events) if e.startswith("verify:")]

    jittered = checked("tracker=8ms,detector=40ms,jitter=0.9,seed=1")
    assert jittered == checked("tracker=8ms,detector=40ms,jitter=0.9,seed=1")  # seeded: identical
    assert jittered != checked("tracker=8ms,detector=40ms")  # answers come at other times


def test_daemon_config_overrides_are_checked_like_the_daemon_s_own() -> None:
    cfg = daemon_config(None, [("reinit.verify_interval_s", 0.5), ("tracker.name", "vit")])
    assert cfg.reinit.verify_interval_s == 0.5 and cfg.tracker.name == "vit"
    with pytest.raises(FlycamError, match="verify_interval_s"):
        daemon_config(None, [("reinit.verify_interval_s", -1)])
    with pytest.raises(FlycamError, match="no_such_key"):
        daemon_config(None, [("reinit.no_such_key", 1)])


def test_the_cache_key_covers_config_costs_fps_and_policy_code(tmp_path, monkeypatch) -> None:
    from benchmark import pipeline
    from benchmark.plan import BenchmarkConfig, ClipInfo, run_key

    def key(protocol, fps: float = 25.0) -> str:  # noqa: ANN001
        config = BenchmarkConfig(trackers=["kcf"], out_dir=tmp_path, protocol=protocol)
        return run_key(ClipInfo(0, "c", "seedfmt", "c.mp4", 320, 240, fps, "abc", ()), (320, 240), "kcf", {},
                       1, config)

    base = key(Pipeline(config=daemon_config(None, [])))
    assert key(Pipeline(config=daemon_config(None, []))) == base  # identical inputs, same key
    assert key(Pipeline(config=daemon_config(None, [("reinit.verify_interval_s", 0.5)]))) != base
    assert key(Pipeline(config=daemon_config(None, []), costs=parse_costs("scale=2"))) != base
    assert key(Pipeline(config=daemon_config(None, []), fps=30.0)) != base
    assert key(Pipeline(config=daemon_config(None, [])), fps=10.0) != base  # the clip's own fps is played
    monkeypatch.setitem(pipeline.TRACKER_COSTS_S, "kcf", 0.5)  # an edited cost table
    assert key(Pipeline(config=daemon_config(None, []))) != base
    monkeypatch.undo()
    assert key(Pipeline(config=daemon_config(None, []))) == base
    real = key(Realtime())
    assert key(Realtime()) == real and key(Realtime(costs=parse_costs("tracker=9ms"))) != real
    monkeypatch.setattr(pipeline, "policy_code_hash", lambda: "edited")  # the policy code changed
    assert key(Pipeline(config=daemon_config(None, []))) != base and key(Realtime()) != real


def test_the_policy_code_hash_covers_the_policy_sources(tmp_path) -> None:
    from benchmark.pipeline import POLICY_SOURCES, policy_code_hash

    for name in ("flycamd/daemon/trackrun.py", "flycamd/daemon/policy.py", "flycamd/trackers/opencv.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x = 1\n")
    before = policy_code_hash(tmp_path)
    assert policy_code_hash(tmp_path) == before and len(before) == 64
    policy_code_hash.cache_clear()
    (tmp_path / "flycamd/daemon/policy.py").write_text("x = 2\n")
    assert policy_code_hash(tmp_path) != before
    assert "flycamd/daemon/trackrun.py" in POLICY_SOURCES and policy_code_hash() == policy_code_hash()


def test_a_detector_restarted_while_the_target_is_hidden_re_acquires_it(data_dir, models_dir,
                                                                         monkeypatch) -> None:
    """UAV123 group3 (30 fps as read): the customer walks under the trees at frame 91, the daemon
    declares them hidden at 93, they come out at 126 and the detector finds them again at 158. Here a
    new detector service, as in a restarted detector process (it holds nothing of the customer), takes
    over at frame 120. Told by the tracker's requests that the tracker judges the candidates with its
    template, it offers whoever is in the gate and the customer is re-acquired as with its predecessor;
    before, it refused a selected target that it had not confirmed itself, and the clip had no box from
    frame 93 to its end."""
    from benchmark import pipeline as pl
    from flycamd.daemon.detector import ACQUIRE, DetectorService

    clip = open_clip(data_dir / "uav123" / "group3_2_f523-782")
    frames, gt = list(clip.frames()), list(clip.ground_truth)
    cfg = daemon_config(None)
    post, restarted = pl.SimDetector.post, []

    def restarting_post(self, request) -> None:  # noqa: ANN001
        if not restarted and self.arrivals.newest(max(self.clock.now, self.free_at)) >= 120:
            self.service = DetectorService(self.service.detector, cfg)
            restarted.append(request)
        post(self, request)

    monkeypatch.setattr(pl.SimDetector, "post", restarting_post)
    traj = Pipeline(config=cfg, costs=parse_costs("table")).run(
        lambda: trackers.create(cfg.tracker.name), frames, gt, fps=clip.fps, tracker_name=cfg.tracker.name)
    assert restarted and restarted[0].purpose == ACQUIRE and restarted[0].judged
    boxes = [r.box if r is not None and r.has_hypothesis else None for r in traj.results]
    assert all(b is None for b in boxes[93:125]), boxes[93:125]  # hidden when the detector restarts
    back = range(160, 191)  # 1-based frames: the customer in the open again
    on = [k for k in back if boxes[k - 1] is not None and boxes[k - 1].iou(gt[k - 1].box) >= 0.3]
    assert len(on) >= 0.8 * len(back), on


def test_motion_compensated_search_keeps_a_fast_rider_on_a_slow_computer(data_dir, models_dir) -> None:
    """UAV123 wakeboard3 with the cost table doubled (a computer half as fast: NanoTrack updates on
    every other frame). On frames 73-81 the rider crosses the wake at 18-29 px per frame (the ground
    truth's centres), 1.1-1.8 times their box's longer side (31-35 px) per update. Without
    motion-compensated search NanoTrack's box is left on the water from frame 76 until a detector check
    moves it back, 20 frames later; with it (the default) the rider is kept throughout. (Measured with
    `reinit.misshapen_ratio` 0, which alone also keeps the rider here.)"""
    clip = open_clip(data_dir / "uav123" / "wakeboard3")
    frames, gt = list(clip.frames()), list(clip.ground_truth)
    speeds = [gt[k - 1].box.centre_distance(gt[k - 2].box) for k in range(73, 82)]  # frame k-1 to k
    assert min(speeds) > 18 and max(speeds) < 30, speeds

    def on_target(*changes: tuple[str, float]) -> list[float]:
        cfg = daemon_config(None, list(changes))
        name = cfg.tracker.name
        traj = Pipeline(config=cfg, costs=parse_costs("scale=2")).run(
            lambda: trackers.create(name), frames, gt, fps=clip.fps, tracker_name=name)
        return [r.box.iou(gt[k - 1].box) if r is not None and r.has_hypothesis else 0.0
                for k, r in zip(range(76, 97), traj.results[75:96], strict=True)]

    # The shifted search alone: without re-initialisation on a misshapen box, which also moves the box
    # back onto the rider here (from a check before frame 76).
    alone = ("reinit.misshapen_ratio", 0.0)
    bare, shifted = on_target(("tracker.search_shift", 0.0), alone), on_target(alone)
    assert sum(iou < 0.1 for iou in bare) >= 15, bare
    assert min(shifted) >= 0.4, shifted
    assert min(on_target()) >= 0.4  # the default


def test_measuring_costs_on_a_file_that_is_no_video_is_one_line_and_exit_2(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    junk = tmp_path / "clip.mp4"
    junk.write_text("not a video")
    repo = Path(__file__).resolve().parent.parent
    proc = subprocess.run([sys.executable, "-m", "benchmark.pipeline", "--measure-costs", str(junk)],
                          capture_output=True, text=True, timeout=60, cwd=repo)
    assert proc.returncode == 2
    assert f"error: {junk}: cannot read frames to measure costs" in proc.stderr
    assert "Traceback" not in proc.stderr
