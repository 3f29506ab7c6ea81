"""The measured default tracker / detector, and the model-free fallback with its one-line hint."""

from __future__ import annotations

import logging

import pytest

from flycamd.config import replace_path
from flycamd.daemon.defaults import resolve_auto
from flycamd.daemon.settings import DaemonConfig


def test_auto_is_nano_and_yolox_where_their_models_are_found(models_dir) -> None:  # noqa: ANN001
    cfg = resolve_auto(DaemonConfig())
    assert (cfg.tracker.name, cfg.detector.name) == ("nano", "yolox")


def test_without_model_files_auto_falls_back_to_csrt_and_hog_with_one_line_each(
        tmp_path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:  # noqa: ANN001
    monkeypatch.setenv("FLYCAMD_MODELS", str(tmp_path))
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.cache/flycamd/models either
    monkeypatch.chdir(tmp_path)
    with caplog.at_level(logging.WARNING, logger="flycamd.daemon.defaults"):
        cfg = resolve_auto(DaemonConfig())
    assert (cfg.tracker.name, cfg.detector.name) == ("csrt", "hog")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2 and all("\n" not in line for line in lines)
    assert "flycamd models fetch nanotrack" in lines[0] and "flycamd models fetch yolox_nano" in lines[1]
    # A name given explicitly is kept (a missing model then stops the daemon with its own message).
    explicit = replace_path(replace_path(DaemonConfig(), "tracker.name", "vit"), "detector.name", "yolox")
    assert resolve_auto(explicit) == explicit
