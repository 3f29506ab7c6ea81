"""Property-based tests (hypothesis): any ground-station command and any config text gets a clear
answer (a valid result or one rejection line), never an unexpected exception."""

from __future__ import annotations

import math

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flycamd.config import load
from flycamd.control.settings import MavlinkSettings
from flycamd.daemon.settings import DaemonConfig
from flycamd.errors import ConfigError
from flycamd.mavlink import mavlink
from flycamd.mavlink.gcs import MIN_SIZE, TRACK_COMMANDS, parse_track_command
from flycamd.mavlink.link import Link

floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
params = st.tuples(floats, floats, floats, floats, floats, floats, floats)
commands = st.one_of(st.sampled_from(TRACK_COMMANDS), st.integers(0, 65535))
ACK_RESULTS = {
    mavlink.MAV_RESULT_ACCEPTED,
    mavlink.MAV_RESULT_DENIED,
    mavlink.MAV_RESULT_FAILED,
    mavlink.MAV_RESULT_UNSUPPORTED,
}


@settings(max_examples=400, deadline=None)
@given(commands, params, st.floats(0.001, 1.0), st.floats(0.1, 10.0))
def test_parse_track_command_gives_a_valid_selection_or_a_value_error(command, p, box_size, aspect):
    try:
        selection = parse_track_command(command, p, point_box_size=box_size, aspect=aspect)
    except ValueError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert command in TRACK_COMMANDS
    if selection == ("stop",):
        return
    kind, (x, y, w, h) = selection
    assert kind == "select"
    assert all(math.isfinite(v) for v in (x, y, w, h))
    assert 0.0 <= x <= 1.0 and 0.0 <= y <= 1.0 and w >= MIN_SIZE and h >= MIN_SIZE
    assert x + w <= 1.0 + 1e-9 and y + h <= 1.0 + 1e-9


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    commands,
    params,
    st.integers(0, 255),
    st.integers(0, 255),
    st.sampled_from(["COMMAND_LONG", "COMMAND_INT"]),
    st.one_of(st.none(), st.tuples(st.integers(1, 8000), st.integers(1, 8000))),
)
def test_the_link_answers_any_command_with_one_ack_or_ignores_it(command, p, tsys, tcomp, kind, frame):
    link = Link(
        MavlinkSettings(connection="udpout:127.0.0.1:9"), on_selection=lambda s: mavlink.MAV_RESULT_ACCEPTED
    )
    link.frame_size = frame
    acks: list[int] = []
    link.send_ack = lambda request, result: acks.append(result) or True  # type: ignore[method-assign]
    if kind == "COMMAND_LONG":
        msg = mavlink.MAVLink_command_long_message(tsys, tcomp, command, 0, *p)
    else:
        x, y = (int(v) if math.isfinite(v) and abs(v) < 2**31 else 0 for v in p[4:6])
        msg = mavlink.MAVLink_command_int_message(tsys, tcomp, 0, command, 0, 0, *p[:4], x, y, p[6])
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
    link._on_command(msg)  # must not raise
    ours = tsys in (0, link.sysid) and tcomp in (0, link.compid)
    if not ours or (command not in TRACK_COMMANDS and tcomp != link.compid):
        assert acks == []
    else:
        assert len(acks) == 1 and acks[0] in ACK_RESULTS


yaml_scalars = st.one_of(st.none(), st.booleans(), st.integers(-(10**6), 10**6), floats, st.text(max_size=12))
yaml_values = st.recursive(
    yaml_scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=10), inner, max_size=4)
    ),
    max_leaves=12,
)
known_keys = st.sampled_from(
    [
        ("control", "mode"),
        ("control", "deadman_s"),
        ("control", "pitch_max_deg"),
        ("control", "camera"),
        ("mavlink", "connection"),
        ("mavlink", "profile"),
        ("supervisor", "control_freeze_timeout_s"),
        ("tracker", "initial_box"),
        ("source", "spec"),
        ("nonsense", "key"),
    ]
)


def _check(text: str) -> None:
    try:
        cfg = load(DaemonConfig, text, "x.yaml")
    except ConfigError as exc:
        line = str(exc)
        assert line.startswith("x.yaml") and "\n" not in line.strip(), line
        return
    assert isinstance(cfg, DaemonConfig)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(known_keys, yaml_values), max_size=4))
def test_config_loader_accepts_or_rejects_with_one_line(entries):
    doc: dict = {}
    for (section, key), value in entries:
        doc.setdefault(section, {})[key] = value
    _check(yaml.safe_dump(doc))


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_config_loader_survives_arbitrary_text(text):
    _check(text)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=120))
def test_config_file_with_any_bytes_is_loaded_or_rejected_with_one_line(tmp_path, data):
    from flycamd.config import load_file

    path = tmp_path / "x.yaml"
    path.write_bytes(data)
    try:
        load_file(DaemonConfig, path)
    except ConfigError as exc:
        assert str(exc).startswith(str(path)) and "\n" not in str(exc).strip()
