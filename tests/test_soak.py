"""The soak benchmark's own parts: /proc sampling, the growth table, what the daemon ran."""

from __future__ import annotations

import os

from flycamd.daemon import soak


def test_proc_stats_reads_this_process_and_none_for_a_gone_one():
    rss, fds, threads = soak.proc_stats(os.getpid())
    assert rss > 1.0 and fds >= 3 and threads >= 1  # stdin/stdout/stderr at least
    assert soak.proc_stats(2**22 + 12345) is None  # above pid_max's default: no such process


def test_report_gives_growth_from_the_first_sample_after_the_warm_up_per_hour(capsys):
    # The sample at 5 s is inside the 20 s warm-up and is not the baseline; 30 s -> 1830 s is half
    # an hour, so 100 -> 106 MB is +12 MB/h.
    samples = [
        (5.0, {"tracker": (90.0, 20, 7)}),
        (30.0, {"tracker": (100.0, 21, 7), "detector": (50.0, 16, 6)}),
        (1830.0, {"tracker": (106.0, 21, 8), "detector": (50.0, 16, 6)}),
    ]
    health = {"frames_tracked": 1234, "children": {"tracker": {"restarts": 1}}}
    metrics = ('flycamd_control_state_changes_total{state="lost"} 3.0\n'
               'flycamd_control_state_changes_total{state="tracking"} 4.0\n')
    soak._report(samples, health, metrics, minutes=30.5, speed=4.0)
    out = capsys.readouterr().out
    assert "| tracker | 100.0 -> 106.0 | +12.0 | 21 -> 21 | 7 -> 8 |" in out
    assert "| detector | 50.0 -> 50.0 | +0.0 | 16 -> 16 | 6 -> 6 |" in out
    assert "frames tracked 1234, control state changes 7, restarts {'tracker': 1}" in out


def test_resolved_names_what_the_daemon_ran(tmp_path):
    log = tmp_path / "daemon.log"
    log.write_text("2026-12-21 14:03:29,602 INFO flycamd.daemon.pipeline: pipeline running: source demo "
                   "(640x360), tracker nano, detector yolox, control\n")
    assert soak._resolved(log) == "ran: source demo (640x360), tracker nano, detector yolox, control"
    log.write_text("nothing started\n")
    assert "no 'pipeline running' line" in soak._resolved(log)
