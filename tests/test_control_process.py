"""The control process as a real child process (spawned), fed track records, stopped by SIGTERM."""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import queue
import signal
import time
from dataclasses import replace

from flycamd.control.process import control_standalone
from flycamd.control.settings import CameraModelSettings, ControlSettings, MavlinkSettings
from flycamd.core import Box, TrackRecord, TrackState
from flycamd.daemon.settings import DaemonConfig
from flycamd.sim.autopilot import FakeAutopilot, SimSettings

CTX = mp.get_context("spawn")


def start_control(connection: str, mode: str = "gimbal_rate", profile: str = "ardupilot",
                  hfov_deg: float = 60, **control: object):
    """The control process alone, a real spawned child on `connection`; `control`: settings to override.
    Returns the process, its record queue, stop event and progress value."""
    cfg = replace(
        DaemonConfig(),
        control=ControlSettings(enabled=True, mode=mode, camera=CameraModelSettings(hfov_deg=hfov_deg),
                                **control),
        mavlink=MavlinkSettings(connection=connection, profile=profile),
    )
    records, selections = CTX.Queue(32), CTX.Queue(8)
    stop_event, progress = CTX.Event(), CTX.Value("d", 0.0)
    proc = CTX.Process(target=control_standalone, args=(cfg, records, selections, stop_event, progress))
    proc.start()
    proc.keep = (records, selections, stop_event, progress)  # alive until the child has unpickled them
    return proc, records, stop_event, progress


RIGHT_OF_CENTRE = Box.from_centre(560.0, 180.0, 30, 60)  # on a 640x360 frame


def feed(records, seconds: float, box: Box | None = RIGHT_OF_CENTRE, start_index: int = 1,
         size: tuple[int, int] = (640, 360), until=lambda: False) -> int:  # noqa: ANN001
    """Track records at 30 fps for `seconds` (or until `until()`): the target at `box` on a frame of
    `size`, or (None) none, the tracker having lost it; the next frame index."""
    i = start_index
    end = time.monotonic() + seconds
    state = TrackState.TRACKING if box is not None else TrackState.LOST
    while time.monotonic() < end and not until():
        with contextlib.suppress(queue.Full):
            records.put_nowait(TrackRecord(i, time.monotonic(), box, box is not None, None, state, 0.005,
                                           *size))
        i += 1
        time.sleep(1 / 30)
    return i


def _ours(sim: FakeAutopilot, since: float = -math.inf):
    return [
        (t, m) for t, m in sim.messages("GIMBAL_MANAGER_SET_PITCHYAW", since) if m.get_srcComponent() == 191
    ]


def test_sigterm_sends_zero_rates_within_100ms():
    with FakeAutopilot(SimSettings()) as sim:
        proc, records, _, progress = start_control(sim.address)
        try:
            feed(records, 2.5)  # includes the child's start-up (spawn + imports)
            cmds = _ours(sim)
            assert cmds and cmds[-1][1].yaw_rate > 0  # turning right, toward the target
            assert time.monotonic() - progress.value < 1.0  # the loop reports progress
            t_term = time.monotonic()
            os.kill(proc.pid, signal.SIGTERM)
            proc.join(5.0)
            assert proc.exitcode == 0
            after = _ours(sim, since=t_term)
            zeros = [t for t, m in after if m.yaw_rate == 0.0 and m.pitch_rate == 0.0]
            assert zeros and zeros[0] - t_term < 0.1, (zeros[:1], t_term)
            assert after[-1][1].yaw_rate == 0.0
            time.sleep(0.1)
            assert sim.primary_control == (0, 0)  # control released
        finally:
            if proc.is_alive():
                proc.kill()


def test_stop_event_stops_the_child_with_zero_rates():
    with FakeAutopilot(SimSettings()) as sim:
        proc, records, stop_event, _ = start_control(sim.address)
        try:
            feed(records, 2.0)
            t_stop = time.monotonic()
            stop_event.set()
            proc.join(5.0)
            assert proc.exitcode == 0
            zeros = [t for t, m in _ours(sim, since=t_stop) if m.yaw_rate == 0.0 and m.pitch_rate == 0.0]
            assert zeros and zeros[0] - t_stop < 0.1
        finally:
            if proc.is_alive():
                proc.kill()


def test_a_lost_target_gets_zero_rates_at_once_not_a_coast():
    """By default (`control.coast_s` 0) the first command after the tracker reports the loss is zero
    rates, and so is every one after it: the gimbal does not turn on after the target it lost."""
    with FakeAutopilot(SimSettings()) as sim:
        proc, records, _, _ = start_control(sim.address)
        try:
            i = feed(records, 2.5)
            cmds = _ours(sim)
            assert cmds and cmds[-1][1].yaw_rate > 0  # turning right, toward the target
            t_lost = time.monotonic()
            feed(records, 1.0, None, i)
            after = _ours(sim, since=t_lost + 0.1)  # a command already in flight may still turn
            assert after, "no command after the loss"
            moving = [(round(t - t_lost, 3), m.yaw_rate, m.pitch_rate) for t, m in after
                      if m.yaw_rate != 0.0 or m.pitch_rate != 0.0]
            assert not moving, moving
        finally:
            if proc.is_alive():
                proc.kill()
