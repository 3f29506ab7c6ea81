"""benchmark/suites/shared.yaml: the shared clips, each at its own frame rate, with tags."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmark.datasets import resolve_inputs
from benchmark.datasets.suite import load_suite

SUITE = Path(__file__).resolve().parent.parent / "benchmark" / "suites" / "shared.yaml"


def test_suite_lists_every_shared_clip_once(data_dir: Path) -> None:
    if data_dir.resolve() != (SUITE.parent / "../../../shared/data").resolve():
        pytest.skip("the suite refers to ../shared/data beside the clone; FLYCAMD_DATA points elsewhere")
    suite = load_suite(SUITE)
    assert sorted(c.name for c in suite) == sorted(c.name for c in resolve_inputs([data_dir]))
    for clip in suite:
        assert {"view", "activity", "small_target", "absence"} <= set(clip.tags), clip.name


def test_uav123_clips_play_at_10_fps(data_dir: Path) -> None:
    """UAV123@10fps folders carry no frame rate of their own (their SOURCE.txt says 10 fps)."""
    if data_dir.resolve() != (SUITE.parent / "../../../shared/data").resolve():
        pytest.skip("the suite refers to ../shared/data beside the clone; FLYCAMD_DATA points elsewhere")
    fps = {c.name: c.fps for c in load_suite(SUITE)}
    assert fps["person12_1"] == fps["wakeboard3"] == fps["group3_2_f523-782"] == fps["wakeboard7"] == 10.0
    assert fps["Person12"] == 10.0  # the same footage as an MP4: its container's rate agrees
