"""Atomic writes: complete or absent, and readable like any other file the process creates."""

from __future__ import annotations

import json
import os
import stat

import pytest

from nnmpc.io import atomic_write_bytes, write_json_atomic


@pytest.fixture
def umask():
    def set_mask(mask: int) -> None:
        os.umask(mask)

    old = os.umask(0o022)
    os.umask(old)
    yield set_mask
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_new_files_follow_the_umask(tmp_path, umask):
    umask(0o022)
    assert _mode(atomic_write_bytes(tmp_path / "a.bin", b"x")) == 0o644
    assert _mode(write_json_atomic(tmp_path / "m.json", {"x": float("nan")})) == 0o644
    assert json.loads((tmp_path / "m.json").read_text()) == {"x": None}
    umask(0o077)
    assert _mode(atomic_write_bytes(tmp_path / "private.bin", b"x")) == 0o600


def test_a_replaced_file_keeps_its_mode(tmp_path, umask):
    umask(0o022)
    p = tmp_path / "kept.bin"
    p.write_bytes(b"old")
    p.chmod(0o640)
    atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"new" and _mode(p) == 0o640
    assert [q.name for q in tmp_path.iterdir()] == ["kept.bin"]  # no temporary file left
