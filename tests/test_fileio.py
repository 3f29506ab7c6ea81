"""flycamd.fileio: a folder named on the command line."""

from __future__ import annotations

import pytest

from flycamd.errors import FlycamError
from flycamd.fileio import make_folder


def test_make_folder_creates_the_parents_and_names_the_option_where_it_cannot(tmp_path):
    nested = tmp_path / "a" / "b"
    make_folder(nested, "--track-logs")
    make_folder(nested, "--track-logs")  # already there: fine
    assert nested.is_dir()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(FlycamError) as err:
        make_folder(blocker / "logs", "--track-logs")
    assert str(err.value) == f"--track-logs {blocker / 'logs'}: Not a directory"
