"""Atomic writes (``dataset.io``): all or nothing under the final name, and durable with ``fsync=True``."""
from __future__ import annotations

import os
import sys

import pytest

from dataset import io as dio


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="names the synced descriptors through /proc")
def test_fsync_flushes_the_file_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    synced = []
    real = os.fsync
    monkeypatch.setattr(dio.os, "fsync", lambda fd: synced.append(os.readlink(f"/proc/self/fd/{fd}")) or real(fd))
    target = tmp_path / "ckpt" / "weights.bin"
    with dio.atomic_path(target, fsync=True) as tmp:
        tmp.write_bytes(b"abc")
    assert target.read_bytes() == b"abc"
    assert len(synced) == 2 and synced[0].startswith(str(target.parent / ".weights.bin.")) and \
        synced[1] == str(target.parent)
    synced.clear()
    with dio.atomic_path(target) as tmp:  # the default: atomic, not synced
        tmp.write_bytes(b"def")
    assert target.read_bytes() == b"def" and synced == []


def test_a_failed_block_leaves_the_old_file(tmp_path):
    target = tmp_path / "a.json"
    dio.write_json(target, {"v": 1})
    with pytest.raises(RuntimeError):
        with dio.atomic_path(target, fsync=True) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert dio.read_json(target) == {"v": 1} and sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_replace_dir_swaps_a_folder_whole_and_puts_the_old_one_back_on_failure(tmp_path, monkeypatch):
    dst = tmp_path / "scene"
    for name, text in (("new", "1"), ("newer", "2")):
        src = tmp_path / name
        src.mkdir()
        (src / "a.txt").write_text(text)
        dio.replace_dir(src, dst)
        assert (dst / "a.txt").read_text() == text and not src.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]  # the old folder went with its hidden holder

    src = tmp_path / "failing"
    src.mkdir()
    real = os.replace

    def refuse_src(a, b):
        if os.fspath(a) == os.fspath(src):
            raise OSError("disk full")
        real(a, b)

    monkeypatch.setattr(dio.os, "replace", refuse_src)
    with pytest.raises(OSError, match="disk full"):
        dio.replace_dir(src, dst)
    assert (dst / "a.txt").read_text() == "2" and sorted(p.name for p in tmp_path.iterdir()) == ["failing", "scene"]
