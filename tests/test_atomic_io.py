"""atomic_io: a write either replaces the file whole or leaves the old one untouched."""
import os
import stat

import pytest

from atomic_io import FILE_MODE, DiskFullError, copy_atomic, write_atomic, write_bytes_atomic, write_text_atomic


def test_text_write_creates_parents_and_sets_the_mode(tmp_path):
    path = write_text_atomic(tmp_path / "a" / "b" / "out.txt", "hello\n")
    assert path.read_text() == "hello\n"
    assert stat.S_IMODE(os.stat(path).st_mode) == FILE_MODE


def test_bytes_write_replaces_the_old_content(tmp_path):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")
    write_bytes_atomic(path, b"new")
    assert path.read_bytes() == b"new"


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")

    def half_write(tmp: str) -> None:
        with open(tmp, "w") as f:
            f.write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(path, half_write)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_without_make_parents_a_missing_folder_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        write_bytes_atomic(tmp_path / "missing" / "out.bin", b"x", make_parents=False)


def test_a_copy_replaces_the_file_whole(tmp_path):
    source, path = tmp_path / "source.bin", tmp_path / "copy" / "out.bin"
    source.write_bytes(b"new")
    copy_atomic(source, path)
    assert path.read_bytes() == b"new" and stat.S_IMODE(os.stat(path).st_mode) == FILE_MODE


def test_a_copy_onto_a_full_disk_names_the_file_and_keeps_the_old_one(tmp_path, monkeypatch):
    from tests.disk_full import FullDisk

    source, path = tmp_path / "source.bin", tmp_path / "out.bin"
    source.write_bytes(b"new")
    path.write_bytes(b"old")
    FullDisk(monkeypatch, tmp_path, "out.bin")
    with pytest.raises(DiskFullError) as info:
        copy_atomic(source, path)
    assert info.value.filename == str(path) and path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin", "source.bin"]
