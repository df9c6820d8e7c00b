"""A wrong OUT, as a new user gives one: every command that takes OUT stops with exit status 2
and one line that says what was given and what to pass instead, and writes nothing."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import run_cli

READERS = {  # command: its arguments after OUT
    "inspect": [],
    "frames": [],
    "review": [],
    "override": ["clip.mp4", "--reject"],
    "export": ["--webdataset", "SHARDS"],
}


def _tree(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


def _one_line_error(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    assert "Traceback" not in output
    return lines[0]


@pytest.mark.parametrize("command", sorted(READERS))
def test_a_folder_that_is_not_an_out_is_refused(command, tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    (videos / "clip.mp4").write_bytes(b"not a video")
    before = _tree(tmp_path)
    args = [a.replace("SHARDS", str(tmp_path / "shards")) for a in READERS[command]]
    code, output = run_cli(command, str(videos), *args)
    assert code == 2, output
    line = _one_line_error(output)
    assert str(videos) in line and "not a wsvdcurate output folder" in line
    assert "wsvdcurate run --out" in line  # what to pass instead
    assert _tree(tmp_path) == before  # review wrote no page, export no shards


@pytest.mark.parametrize("command", sorted(READERS))
def test_a_missing_out_or_a_file_is_refused(command, tmp_path):
    args = [a.replace("SHARDS", str(tmp_path / "shards")) for a in READERS[command]]
    missing, a_file = tmp_path / "nothing", tmp_path / "file.txt"
    a_file.write_text("x")
    for given, says in ((missing, "does not exist"), (a_file, "is a file")):
        code, output = run_cli(command, str(given), *args)
        assert code == 2, output
        line = _one_line_error(output)
        assert str(given) in line and says in line
        assert not missing.exists()


def test_run_into_an_out_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "videos").mkdir()
    (tmp_path / "videos" / "clip.mp4").write_bytes(b"not a video")
    out = tmp_path / "dataset"
    out.write_text("a file in the way")
    code, output = run_cli("run", str(tmp_path / "videos"), "--out", str(out))
    assert code == 2, output
    line = _one_line_error(output)
    assert f"--out {out} is a file" in line and "pass a new folder" in line
    assert out.read_text() == "a file in the way"


def test_an_out_being_written_is_an_out(tmp_path):
    """A run killed before its first manifest leaves its lock and cache: still an OUT, which
    the readers take (and find nothing in) rather than refuse."""
    out = tmp_path / "dataset"
    out.mkdir()
    (out / ".wsvdcurate.lock").write_text("pid 1")
    code, output = run_cli("inspect", str(out))
    assert code == 0, output
    assert output.startswith("0 videos")
