"""The daemon's config schema: defaults, the generated example file, the control contract sections."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from flycamd.config import example_yaml, load
from flycamd.control.settings import ControlSettings, MavlinkSettings
from flycamd.daemon.settings import DaemonConfig
from flycamd.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parent.parent / "systemd" / "flycamd.example.yaml"


def test_committed_example_is_the_generated_text():
    """systemd/flycamd.example.yaml == example_yaml(DaemonConfig) (regenerate it when the schema changes:
    python -c 'from flycamd.config import example_yaml; from flycamd.daemon.settings import DaemonConfig;
    print(example_yaml(DaemonConfig))' > systemd/flycamd.example.yaml)."""
    assert EXAMPLE.read_text() == example_yaml(DaemonConfig) + "\n"


def test_example_loads_to_the_defaults():
    assert load(DaemonConfig, EXAMPLE.read_text(), str(EXAMPLE)) == DaemonConfig()


def test_every_key_is_documented_in_the_example():
    text = EXAMPLE.read_text()

    def keys(cls: type):  # noqa: ANN202
        for f in dataclasses.fields(cls):
            yield f.name
            if dataclasses.is_dataclass(f.type if isinstance(f.type, type) else None):
                yield from keys(f.type)

    for name in keys(DaemonConfig):
        assert f"{name}:" in text, name


def test_defaults_run_anywhere():
    cfg = DaemonConfig()
    assert cfg.detector.name == "auto" and cfg.tracker.name == "auto"
    assert cfg.control.enabled is False and cfg.metrics.port == 9120 and cfg.metrics.host == "127.0.0.1"
    assert isinstance(cfg.control, ControlSettings) and isinstance(cfg.mavlink, MavlinkSettings)


def test_cross_field_rules_name_the_section_and_line():
    with pytest.raises(
        ConfigError, match=r"^x\.yaml:2: source: reconnect_max_s must be >= reconnect_initial_s"
    ):
        load(DaemonConfig, "source:\n  reconnect_initial_s: 5\n  reconnect_max_s: 1\n", "x.yaml")
    with pytest.raises(ConfigError, match=r"initial_box must have 4 numbers"):
        load(DaemonConfig, "tracker:\n  initial_box: [0.1, 0.2]\n", "x.yaml")


def test_mavlink_option_sets_the_connection_and_enables_control():
    import argparse

    from flycamd.commands.run import add_arguments, effective_config

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    cfg = effective_config(parser.parse_args(["--mavlink", "udpout:127.0.0.1:14555", "--tracker", "kcf"]))
    assert cfg.mavlink.connection == "udpout:127.0.0.1:14555"
    assert cfg.control.enabled and cfg.tracker.name == "kcf"
    assert not effective_config(parser.parse_args([])).control.enabled
