"""Shared-memory frame ring and lock-free mailboxes between the daemon's processes.

The ring is `slots` frame buffers in one `multiprocessing.shared_memory` block plus a small header
block: per slot the frame index it holds (-1 while being written) and the capture timestamp, and a few
shared counters (newest frame index, the tracker's consumed index, source state). Frame `i` (1-based)
always lives in slot `i % slots`; only frame indices travel between processes. Readers check the slot's
index before and after copying, so a frame overwritten while read is detected, never returned torn.

Nothing here takes a lock: a child killed at any instant cannot leave a lock held or a half message
for the others (the weakness of `multiprocessing.Queue` under SIGKILL).
"""

from __future__ import annotations

import contextlib
import socket
import time
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

# Shared counters in the header (int64 cells).
LATEST = 0  # newest frame index written (0: none yet)
CONSUMED = 1  # newest frame index the tracker has taken
SOURCE_STATE = 2  # see SourceState
FRAMES_READ = 3  # frames read from the source so far (to resume a file after a restart)
WIDTH = 4
HEIGHT = 5
TRACKED = 6  # frames processed by the tracker (tracked or searched)
LAST_TRACK_NS = 7  # time.monotonic_ns() of the tracker's last processed frame
TRACK_STATE = 8  # 0 searching, 1 tracking, 2 lost
TRACKER_READY = 10  # 1 once a tracker process is attached and waiting for frames
RESUME = 11  # 1 after a reload: the new tracker starts on the last box of the old one
LOSSLESS = 9  # 1: the capture waits for the tracker (non-realtime file), the tracker takes every frame
TARGET_ID = 12  # the tracker's target id (counts selections), for a restarted tracker: the same target
_N_META = 16


class SourceState:
    """Values of the SOURCE_STATE cell."""

    STARTING = 0
    STREAMING = 1
    RECONNECTING = 2
    ENDED = 3
    FAILED = 4
    NAMES = {0: "starting", 1: "streaming", 2: "reconnecting", 3: "ended", 4: "failed"}


@dataclass(frozen=True)
class RingSpec:
    """What a process needs to attach to a ring: the two block names and the geometry."""

    data_name: str
    header_name: str
    slots: int
    width: int
    height: int
    mailbox_cells: int


class FrameRing:
    """A ring of BGR frame slots in shared memory; `create` in the supervisor, `attach` in children."""

    MAILBOX_CELLS = 192  # six mailboxes of 32 cells

    def __init__(
        self,
        spec: RingSpec,
        data: shared_memory.SharedMemory,
        header: shared_memory.SharedMemory,
        owner: bool,
    ) -> None:
        self.spec = spec
        self._data, self._header, self._owner = data, header, owner
        self.slots, self.width, self.height = spec.slots, spec.width, spec.height
        self.frames = np.ndarray((spec.slots, spec.height, spec.width, 3), np.uint8, data.buf)
        n_int = _N_META + spec.slots
        self.meta = np.ndarray((n_int,), np.int64, header.buf)
        self._slot_index = self.meta[_N_META:]
        self._slot_ts = np.ndarray((spec.slots,), np.float64, header.buf, offset=n_int * 8)
        self._mail = np.ndarray(
            (spec.mailbox_cells,), np.float64, header.buf, offset=(n_int + spec.slots) * 8
        )

    @classmethod
    def create(cls, slots: int, width: int, height: int) -> FrameRing:
        """Allocate a zeroed ring for frames of width x height."""
        n_int = _N_META + slots
        mailbox_cells = cls.MAILBOX_CELLS
        data = shared_memory.SharedMemory(create=True, size=max(1, slots * width * height * 3))
        header = shared_memory.SharedMemory(create=True, size=(n_int + slots + mailbox_cells) * 8)
        spec = RingSpec(data.name, header.name, slots, width, height, mailbox_cells)
        ring = cls(spec, data, header, owner=True)
        ring.meta[:] = 0
        ring._slot_index[:] = 0
        ring._mail[:] = 0
        ring.meta[WIDTH], ring.meta[HEIGHT] = width, height
        return ring

    @classmethod
    def attach(cls, spec: RingSpec) -> FrameRing:
        """Attach to a ring created by another process."""
        data = shared_memory.SharedMemory(name=spec.data_name)
        header = shared_memory.SharedMemory(name=spec.header_name)
        return cls(spec, data, header, owner=False)

    def mailbox(self, index: int, cells: int = 32) -> Mailbox:
        """Mailbox number `index` (of `cells` float64 cells) inside the header block."""
        start = index * cells
        if start + cells > self.spec.mailbox_cells:
            raise ValueError("mailbox outside the header block")
        return Mailbox(self._mail[start : start + cells])

    # --- writer (capture) ----------------------------------------------------------------------
    def write(self, frame: np.ndarray, capture_ts: float) -> int:
        """Store the next frame; returns its 1-based index."""
        index = int(self.meta[LATEST]) + 1
        slot = index % self.slots
        self._slot_index[slot] = -1
        if frame.shape[0] != self.height or frame.shape[1] != self.width:
            import cv2

            frame = cv2.resize(frame, (self.width, self.height), interpolation=cv2.INTER_AREA)
        self.frames[slot][...] = frame
        self._slot_ts[slot] = capture_ts
        self._slot_index[slot] = index
        self.meta[LATEST] = index
        return index

    def begin_write(self) -> tuple[int, np.ndarray]:
        """Index of the next frame and its slot, marked as being written (decode into it, then commit)."""
        index = int(self.meta[LATEST]) + 1
        slot = index % self.slots
        self._slot_index[slot] = -1
        return index, self.frames[slot]

    def commit(self, index: int, capture_ts: float) -> None:
        """Publish frame `index` written in place after `begin_write`."""
        slot = index % self.slots
        self._slot_ts[slot] = capture_ts
        self._slot_index[slot] = index
        self.meta[LATEST] = index

    def wait_for_room(self, index: int, stop: object, timeout_s: float = 0.5) -> bool:
        """Lossless mode: wait until writing `index` cannot overwrite a frame the tracker has not taken."""
        deadline = time.monotonic() + timeout_s
        while index - int(self.meta[CONSUMED]) > self.slots - 2:
            if getattr(stop, "is_set", lambda: False)() or time.monotonic() > deadline:
                return False
            time.sleep(0.0005)
        return True

    # --- readers -------------------------------------------------------------------------------
    @property
    def latest(self) -> int:
        """Index of the newest frame (0 when none)."""
        return int(self.meta[LATEST])

    def holds(self, index: int) -> bool:
        """True iff frame `index` is still in its slot."""
        return index > 0 and int(self._slot_index[index % self.slots]) == index

    def view(self, index: int) -> tuple[np.ndarray, float] | None:
        """Zero-copy view of frame `index` and its capture timestamp, or None if it was overwritten.

        The view stays valid only until the writer laps the ring; call `holds(index)` after using it.
        """
        slot = index % self.slots
        if int(self._slot_index[slot]) != index:
            return None
        ts = float(self._slot_ts[slot])
        frame = self.frames[slot]
        if int(self._slot_index[slot]) != index:
            return None
        return frame, ts

    def read(self, index: int) -> tuple[np.ndarray, float] | None:
        """A private copy of frame `index` and its timestamp, or None if it is gone (or was torn)."""
        got = self.view(index)
        if got is None:
            return None
        copy = got[0].copy()
        return (copy, got[1]) if self.holds(index) else None

    def read_latest(self) -> tuple[int, np.ndarray, float] | None:
        """A copy of the newest frame as (index, frame, capture_ts), or None when there is none."""
        for _ in range(3):
            index = self.latest
            if index <= 0:
                return None
            got = self.read(index)
            if got is not None:
                return index, got[0], got[1]
        return None

    def wait_newer(self, index: int, timeout_s: float, bell: Doorbell | None = None) -> int | None:
        """Block until a frame newer than `index` exists; its index, or None on timeout.

        With `bell` (the frames doorbell) the wait sleeps in the kernel until the capture rings it;
        without, it polls every 0.5 ms.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            latest = int(self.meta[LATEST])
            if latest > index:
                return latest
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            if bell is not None and bell.listening:
                bell.wait(remaining)
            else:
                time.sleep(0.0005)

    def doorbell(self, name: str) -> Doorbell:
        """The doorbell `name` ("frames", "requests") of this ring."""
        return Doorbell(f"{self.spec.header_name}-{name}")

    def close(self) -> None:
        """Detach; the creating process also frees the shared memory."""
        del self.frames, self.meta, self._slot_index, self._slot_ts, self._mail
        for block in (self._data, self._header):
            with contextlib.suppress(BufferError):  # a caller still holds a view; it goes with the process
                block.close()
            if self._owner:
                with contextlib.suppress(FileNotFoundError):
                    block.unlink()


class Mailbox:
    """A single-writer, single-reader message slot of float64 cells guarded by a sequence counter.

    Cell 0 is the sequence number (odd while the writer is busy); a reader accepts a message only when
    the sequence is even and unchanged across its copy, so a writer killed mid-write is harmless.
    """

    def __init__(self, cells: np.ndarray) -> None:
        self._cells = cells

    def post(self, values: list[float]) -> None:
        """Publish a message (replacing the previous one)."""
        if len(values) > len(self._cells) - 1:
            raise ValueError("message longer than the mailbox")
        seq = int(self._cells[0])
        if seq % 2:
            seq += 1  # a previous writer died mid-write: skip its odd number
        self._cells[0] = seq + 1
        self._cells[1 : 1 + len(values)] = values
        self._cells[1 + len(values) :] = 0.0
        self._cells[0] = seq + 2

    def peek(self) -> tuple[int, np.ndarray] | None:
        """(sequence, copy of the payload) of the current message, or None while it is being written."""
        seq = int(self._cells[0])
        if seq % 2:
            return None
        payload = self._cells[1:].copy()
        if int(self._cells[0]) != seq:
            return None
        return seq, payload


class Doorbell:
    """A wake-up signal between two processes: an abstract AF_UNIX datagram socket, one byte per ring.

    The waiting side `listen()`s (binds the name); the other side `ring()`s, which never blocks and is
    a no-op while nobody listens. Bytes carry no data, so a process killed mid-way corrupts nothing,
    and the name is free again as soon as the listener's process is gone.
    """

    def __init__(self, name: str) -> None:
        self.address = "\0flycamd-" + name.lstrip("/")
        self._send: socket.socket | None = None
        self._recv: socket.socket | None = None

    @property
    def listening(self) -> bool:
        """True once `listen()` succeeded."""
        return self._recv is not None

    def listen(self) -> bool:
        """Bind the name (False, and the caller polls, if another live process holds it)."""
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        try:
            sock.bind(self.address)
        except OSError:
            sock.close()
            return False
        self._recv = sock
        return True

    def ring(self) -> None:
        """Wake the listener (if any)."""
        if self._send is None:
            self._send = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._send.setblocking(False)
        with contextlib.suppress(OSError):  # nobody listening, or its queue is full: it is awake anyway
            self._send.sendto(b"\1", self.address)

    def wait(self, timeout_s: float) -> bool:
        """Sleep until rung or `timeout_s`; drains every pending ring. True if rung."""
        if self._recv is None:
            time.sleep(min(timeout_s, 0.0005))
            return False
        self._recv.settimeout(max(timeout_s, 1e-4))
        try:
            self._recv.recv(16)
        except (TimeoutError, BlockingIOError):
            return False
        self._recv.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            while True:
                self._recv.recv(16)
        return True

    def close(self) -> None:
        """Close both ends."""
        for sock in (self._send, self._recv):
            if sock is not None:
                sock.close()
        self._send = self._recv = None
