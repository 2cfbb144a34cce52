"""The dataset's identity hash: what checkpoints and exports record as their training data."""
from __future__ import annotations

import hashlib

import pytest

from dataset.integrity import data_manifest_hash
from geometry.errors import DataError


def _dataset(root, manifest: bytes = b'{"format_version": 1}', index: bytes = b'{"shards": {}}'):
    (root / "shards").mkdir(parents=True)
    (root / "dataset.json").write_bytes(manifest)
    (root / "shards" / "index.json").write_bytes(index)
    return root


def test_the_hash_is_the_manifest_and_the_shard_index_bytes(tmp_path):
    # The value is stored in checkpoints and exports: the formula must not change.
    root = _dataset(tmp_path / "d", b"M", b"I")
    assert data_manifest_hash(root) == hashlib.sha256(b"M\0I\0").hexdigest()


def test_the_hash_changes_with_the_index(tmp_path):
    before = data_manifest_hash(_dataset(tmp_path / "a"))
    assert data_manifest_hash(_dataset(tmp_path / "b")) == before
    index = tmp_path / "b" / "shards" / "index.json"
    index.write_text(index.read_text() + " ")
    assert data_manifest_hash(tmp_path / "b") != before


def test_a_folder_without_a_shard_index_is_named(tmp_path):
    root = _dataset(tmp_path / "d")
    (root / "shards" / "index.json").unlink()
    with pytest.raises(DataError, match=r"index\.json not found: data\.root must be a dataset"):
        data_manifest_hash(root)
