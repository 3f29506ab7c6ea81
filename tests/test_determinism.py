"""Every tracker gives the same trajectory whatever ran before it in the same process.

The runs go through the benchmark's replay loop (the code every run uses) on the synthetic clip, in two
orders, with the process-wide random generators deliberately disturbed between runs (C `rand()`,
OpenCV's `theRNG()`, Python's and NumPy's global generators). Without the seeding on every
(re)initialisation, MIL and TLD give a different trajectory in each order.
"""

from __future__ import annotations

import ctypes
import random

import cv2
import numpy as np
import pytest

from benchmark.demo import demo_clip
from benchmark.replay import OnePass, Reinit
from flycamd import trackers

# Trackers that are not reproducible even from a fixed random state, with the reason (none today).
NONDETERMINISTIC: dict[str, str] = {}

N_FRAMES = 40


@pytest.fixture(scope="module")
def clip_frames():
    clip = demo_clip(n_frames=N_FRAMES, width=320, height=180)
    return list(clip.frames()), list(clip.ground_truth)


def _disturb(amount: int) -> None:
    """Advance every process-wide generator a tracker might read, by an amount that differs per call."""
    libc = ctypes.CDLL(None)
    for _ in range(amount):
        libc.rand()
    cv2.randu(np.zeros((amount, 1), np.float32), 0, 1)
    random.random()
    np.random.random(amount)  # noqa: NPY002


def _trajectory(name: str, frames, gt, protocol) -> list[tuple]:
    """Boxes, ok flags and confidences of one replay (not the timings)."""
    spec = trackers.get_spec(name)
    traj = protocol.run(lambda: spec.factory(**spec.defaults), frames, gt, label=name)
    return [None if r is None else (r.box, r.ok, r.confidence) for r in traj.results]


def _usable() -> list[str]:
    return [n for n in trackers.specs() if trackers.usable(n) and trackers.get_spec(n).origin == "builtin"]


def test_every_tracker_repeats_in_any_order(clip_frames):
    frames, gt = clip_frames
    names = _usable()
    assert {"csrt", "kcf", "mil", "tld"} <= set(names)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # as in every benchmark worker
    try:
        results: dict[str, list[list[tuple]]] = {n: [] for n in names}
        for order in (names, names[::-1]):
            for i, name in enumerate(order):
                _disturb(7 + 13 * i)
                results[name].append(_trajectory(name, frames, gt, OnePass()))
    finally:
        cv2.setNumThreads(threads)
    differing = [n for n in names if n not in NONDETERMINISTIC and results[n][0] != results[n][1]]
    assert differing == []
    # The comparison can fail: the trajectories hold boxes, and MIL really moves its box.
    assert any(r is not None and r[0] is not None for r in results["mil"][0])


def test_reinit_spans_are_seeded_too(clip_frames):
    frames, gt = clip_frames
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        first = _trajectory("mil", frames, gt, Reinit())
        _disturb(101)
        second = _trajectory("mil", frames, gt, Reinit())
    finally:
        cv2.setNumThreads(threads)
    assert first == second
