"""The atomic writer: whole files or none, with the mode a plain ``open`` would give."""

from __future__ import annotations

import os

import pytest

from mpc_stl.atomic import new_sibling, write_bytes, write_text


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_a_written_file_has_the_mode_that_open_gives(tmp_path, mask):
    old = os.umask(mask)
    try:
        (tmp_path / "plain").write_text("x")
        write_text(tmp_path / "text", "x")
        write_bytes(tmp_path / "bytes", b"x")
        folder = new_sibling(tmp_path / "run", ".tmp", directory=True)
        assert os.umask(mask) == mask  # never changed behind the caller's back
    finally:
        os.umask(old)
    assert folder.stat().st_mode & 0o777 == 0o777 & ~mask  # a run folder's staging
    folder.rmdir()
    modes = {p.name: p.stat().st_mode & 0o777 for p in tmp_path.iterdir()}
    assert modes == dict.fromkeys(("plain", "text", "bytes"), 0o666 & ~mask)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "data.bin"
    write_bytes(target, b"old")
    with pytest.raises(TypeError):
        write_text(target, b"new")  # not a str: fails inside the block
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["data.bin"]
