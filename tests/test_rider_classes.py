"""A rider is one target whatever the detector calls them: bicycle, motorcycle or person.

YOLOX boxes the same mountain biker as a person on most frames, as a bicycle or a motorcycle on some
(DTB70 MountainBike6: measured with the detector on a crop around each ground-truth box). The class a
target is learnt as comes from the first agreeing check, wherever it lands; a rider learnt as a bike
must still be found as a person afterwards.
"""

from __future__ import annotations

import numpy as np

from flycamd.core import Box, Detection
from flycamd.daemon.detector import ACQUIRE, VERIFY, DetectionRequest, DetectorService, target_classes
from flycamd.daemon.settings import DaemonConfig


def test_a_ride_is_looked_for_as_either_ride_and_as_a_person_anything_else_alone() -> None:
    every = (0, 1, 2, 3)
    assert target_classes(1, every) == (1, 3, 0)
    assert target_classes(3, every) == (3, 1, 0)
    assert target_classes(0, every) == (0,)  # a person is never taken for a parked bike
    assert target_classes(2, every) == (2,)  # a car is a car
    assert target_classes(1, (0, 1)) == (1, 0)  # only the configured classes
    assert target_classes(1, (1,)) == (1,)


class _Scripted:  # a detector that finds what it is given, on any image
    input_size = 416
    found: list = []

    def detect(self, image: np.ndarray) -> list:
        return list(self.found)


def test_a_rider_learnt_as_a_bicycle_is_still_checked_and_found_as_a_person() -> None:
    frame = np.zeros((240, 320, 3), np.uint8)
    track = Box(100, 80, 40, 50)
    service = DetectorService(_Scripted(), DaemonConfig())  # detector.classes [0, 1, 2, 3]
    _Scripted.found = [Detection(Box(102, 82, 38, 46), 1, 0.7)]  # the first agreeing check: a bicycle
    assert service.answer(DetectionRequest(1, VERIFY, track, target_id=1), 1, frame, 0.0).target is not None
    assert service.target_class == 1
    rider = Detection(Box(104, 78, 34, 50), 0, 0.8)
    _Scripted.found = [rider]
    assert service.answer(DetectionRequest(2, VERIFY, track, target_id=1), 2, frame, 0.1).target == rider.box
    lost = DetectionRequest(3, ACQUIRE, track, lost_s=0.5, target_id=1, judged=True)
    assert service.answer(lost, 3, frame, 0.2).target == rider.box
    # A car learnt from its first check is never confirmed by a person.
    cars = DetectorService(_Scripted(), DaemonConfig())
    _Scripted.found = [Detection(Box(102, 82, 38, 46), 2, 0.7)]
    cars.answer(DetectionRequest(1, VERIFY, track, target_id=1), 1, frame, 0.0)
    assert cars.target_class == 2
    _Scripted.found = [rider]
    assert cars.answer(DetectionRequest(2, VERIFY, track, target_id=1), 2, frame, 0.1).target is None


def test_a_mountain_biker_learnt_as_a_bicycle_is_found_on_later_frames(data_dir, models_dir) -> None:
    """MountainBike6 frame 42 (0-based), where YOLOX finds only the bicycle: the class is learnt there;
    then checks on the ground-truth box of each later frame find the rider on 31 of 38 and acquisition
    on 28 (learnt as a bicycle alone they did on 8 and 2; learnt as a person at frame 39 instead: 30
    and 31)."""
    from dataclasses import replace

    from benchmark.datasets import open_clip
    from flycamd.daemon.detector import make_detector

    cfg = DaemonConfig()
    clip = open_clip(data_dir / "dtb70" / "MountainBike6")
    frames, truth = list(clip.frames()), clip.ground_truth
    service = DetectorService(make_detector(replace(cfg.detector, name="yolox")), cfg)
    service.answer(DetectionRequest(1, VERIFY, truth[42].box, target_id=1), 42, frames[42], 0.0)
    assert service.target_class == 1, "frame 42 no longer teaches a bicycle"
    checks = found = 0
    for k in range(43, len(frames)):
        box = truth[k].box
        check = service.answer(DetectionRequest(2 * k, VERIFY, box, target_id=1), k, frames[k], 0.0)
        lost = DetectionRequest(2 * k + 1, ACQUIRE, box, lost_s=0.5, target_id=1, judged=True)
        search = service.answer(lost, k, frames[k], 0.0)
        checks += check.target is not None and check.target.iou(box) > 0.2
        found += search.target is not None and search.target.iou(box) > 0.2
    assert checks >= 25 and found >= 20, (checks, found)
