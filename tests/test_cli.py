"""The `flycamd` entry point: global options before or after the command, exit codes, --debug."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from flycamd import cli

REPO = Path(__file__).resolve().parent.parent


def _flycamd(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flycamd", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=60, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


def test_global_flags_before_the_command_are_taken() -> None:
    assert cli._split_global(["-v", "--debug", "benchmark", "-v", "x"]) == (
        {"verbose": True, "debug": True}, ["benchmark", "-v", "x"])
    assert cli._split_global(["benchmark", "--debug"]) == ({"verbose": False, "debug": False},
                                                          ["benchmark", "--debug"])


@pytest.mark.parametrize("argv", [["-v", "trackers"], ["trackers", "-v"], ["--debug", "trackers"]])
def test_v_and_debug_work_before_and_after_the_command(argv: list[str], capsys) -> None:
    assert cli.main(argv) == 0
    assert "csrt" in capsys.readouterr().out


def test_bad_input_exits_2_with_one_line_and_debug_keeps_the_code(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("tracker:\n  nmae: csrt\n")
    plain = _flycamd("validate-config", str(bad), cwd=tmp_path)
    assert plain.returncode == 2
    assert plain.stderr.strip().count("\n") == 0 and "nmae" in plain.stderr
    for argv in (["--debug", "validate-config", str(bad)], ["validate-config", str(bad), "--debug"]):
        debug = _flycamd(*argv, cwd=tmp_path)
        assert debug.returncode == 2, argv
        assert "Traceback" in debug.stderr and debug.stderr.rstrip().endswith(plain.stderr.strip())
