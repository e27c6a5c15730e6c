"""Atomic output refuses paths it cannot make into a folder or a file, before any work."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pluto.cli import main
from pluto.recordings import atomic
from pluto.runtime.errors import PlutoError


def test_output_dir_naming_an_existing_file_is_refused(tmp_path: Path) -> None:
    # used to be NotADirectoryError from `any(path.iterdir())`
    f = tmp_path / "report"
    f.write_text("mine")
    for overwrite in (False, True):
        with pytest.raises(PlutoError, match="output folder names an existing file"), \
                atomic.output_dir(f, overwrite=overwrite):
            pass
    with pytest.raises(PlutoError, match=r"is inside the file .*report"), \
            atomic.output_dir(f / "sub"):
        pass
    assert f.read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_write_bytes_refuses_a_folder_or_a_file_as_parent(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    with pytest.raises(PlutoError, match="is a folder"):
        atomic.write_bytes(tmp_path / "d", b"x")
    (tmp_path / "f").write_text("x")
    with pytest.raises(PlutoError, match="a parent of this output is an existing file"):
        atomic.write_bytes(tmp_path / "f" / "g.json", b"x")


@pytest.mark.parametrize("argv", [
    ["data", "synth", "--subjects", "2", "--minutes", "0.2", "--out"],
    ["data", "md", "RAW", "--out"],
    ["eval", "--data", "SET", "--sequences", "2", "--out"],
    ["train", "--data", "SET", "--out"],
])
def test_every_out_naming_a_file_is_one_line_and_exit_2(
        small_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        argv: list[str]) -> None:
    f = tmp_path / "taken.txt"
    f.write_text("mine")
    subs = {"RAW": str(small_set / "raw"), "SET": str(small_set)}
    assert main([subs.get(a, a) for a in argv] + [str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert re.search(r"taken\.txt(/md)?: output folder (names an existing|is inside the) file", err)
    assert f.read_text() == "mine" and [p.name for p in tmp_path.iterdir()] == ["taken.txt"]
