"""Atomic output: the new content replaces the old only on success, and no temporary stays behind."""

from __future__ import annotations

import pytest

from facegeo.fileio import atomic_open, write_report


def test_atomic_open_replaces_on_success(tmp_path):
    path = tmp_path / "sub" / "a.bin"
    with atomic_open(path) as fh:
        fh.write(b"first")
    with atomic_open(path) as fh:
        fh.write(b"second")
    assert path.read_bytes() == b"second"
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.bin"]


def test_atomic_open_keeps_old_file_on_error(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_open(path, "w") as fh:
            fh.write("half of the new")
            raise RuntimeError("interrupted")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_open_rejects_other_modes(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        with atomic_open(tmp_path / "x", "a"):
            pass


def test_write_report_creates_folder_and_echoes(tmp_path, capsys):
    path = write_report(tmp_path / "out" / "r.md", "| a |\n")
    assert path.read_text() == "| a |\n"
    assert "| a |" in capsys.readouterr().out
    write_report(path, "quiet\n", echo=False)
    assert path.read_text() == "quiet\n" and capsys.readouterr().out == ""
