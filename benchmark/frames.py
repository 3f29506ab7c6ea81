"""The frame store: each clip decoded once, resized once per resolution, memory-mapped by its jobs.

Frames of a clip at one size live in an uint8 `.npy` file under `OUT/.frames/` (one per clip content hash
and size). A complete frame file left by an interrupted benchmark is reused.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import os
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.plan import BenchmarkConfig, ClipInfo
from flycamd.errors import DataError

logger = logging.getLogger(__name__)


def frames_path(config: BenchmarkConfig, clip: ClipInfo, width: int, height: int) -> Path:
    """The frame file of a clip at one size."""
    return config.frames_dir / f"{clip.content_hash[:20]}_{width}x{height}.npy"


def frames_file_ok(path: Path, n_frames: int, width: int, height: int) -> bool:
    """Whether `path` is a complete frame file of that many frames at that size."""
    try:
        frames = np.load(path, mmap_mode="r")
    except (OSError, ValueError):
        return False
    return frames.shape == (n_frames, height, width, 3) and frames.dtype == np.uint8


def frames_bytes(n_frames: int, width: int, height: int) -> int:
    """Size in bytes of a frame file (uint8 BGR frames plus the .npy header)."""
    return n_frames * width * height * 3 + 128


def check_free_space(folder: Path, need: int, what: str) -> None:
    """DataError naming the folder when it has less than `need` bytes (plus 1 %) free."""
    folder.mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(folder).free
    if free < need * 1.01:
        raise DataError(f"{folder}: not enough free space for {what}: needs {need / 1e9:.2f} GB, "
                        f"{free / 1e9:.2f} GB free; free some space, use fewer --res widths or "
                        "--out on a larger disk")


def decode_clip(clip: Any, targets: Sequence[tuple[int, int, str]]) -> float:
    """Decode `clip` once and write every frame, resized to each (width, height), to its `.npy` path.

    Frames are written straight into the files the jobs memory-map. Returns the seconds taken.
    DataError before anything is written if the folder lacks the space.
    """
    import cv2

    start = time.perf_counter()
    n = clip.n_frames
    if targets:
        need = sum(frames_bytes(n, w, h) for w, h, _ in targets)
        check_free_space(Path(targets[0][2]).parent, need, f"the frames of {clip.path}")
    outs = []
    try:
        for width, height, path in targets:
            tmp = f"{path}.{os.getpid()}.tmp"
            fh = open(tmp, "wb")  # noqa: SIM115  (closed below, or in finally)
            np.lib.format.write_array_header_1_0(fh, {"descr": "|u1", "fortran_order": False,
                                                      "shape": (n, height, width, 3)})
            buffer = np.empty((height, width, 3), np.uint8)
            outs.append((width, height, path, tmp, fh, buffer))
        # Video frames are decoded into one reused buffer and written from it (readers that take
        # `out`): no allocation or page fault per frame; the kernel copies each frame once.
        native = np.empty((clip.height, clip.width, 3), np.uint8)
        takes_out = "out" in inspect.signature(clip.frames).parameters
        count = 0
        # Every frame the reader yields is counted, past `n` too: a video whose frames were not counted
        # when it was opened (`Clip.count_from_gt`) is checked against its ground truth here, by the
        # reader, in this one decode.
        for frame in clip.frames(out=native) if takes_out else clip.frames():
            count += 1
            if count > n:
                continue
            for width, height, _, _, fh, buffer in outs:
                if (frame.shape[1], frame.shape[0]) == (width, height):
                    fh.write(np.ascontiguousarray(frame).data)
                else:
                    shrink = width < frame.shape[1]
                    cv2.resize(frame, (width, height), dst=buffer,
                               interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
                    fh.write(buffer.data)
        if count != n:
            raise DataError(f"{clip.path}: decoded {count} frames, the ground truth has {n}")
        # No fsync: the jobs read the pages from the page cache, and a frame file is deleted after its
        # jobs, usually before the kernel would write it back; os.replace only after every frame is
        # in, so an interrupted decode never leaves a complete-looking file.
        for _, _, path, tmp, fh, _ in outs:
            fh.close()
            os.replace(tmp, path)
        outs = []
    finally:
        for *_, tmp, fh, _ in outs:
            fh.close()
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    return time.perf_counter() - start


class FrameSequence:
    """Frames of a memory-mapped frame file; each access is a read-only view (no copy).

    Every OpenCV tracker reads its input frame without writing to it; one that tried would get
    "assignment destination is read-only" rather than corrupt the frames of the other jobs.
    """

    def __init__(self, path: str | Path) -> None:
        self._frames = np.load(path, mmap_mode="r")

    def __len__(self) -> int:
        return int(self._frames.shape[0])

    def __getitem__(self, index: int) -> np.ndarray:
        return self._frames[index]
