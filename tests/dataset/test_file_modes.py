"""Files and folders a dataset, a library or a training run writes get the user's umask modes, so teammates on
shared storage can read them (tempfile alone would make them 0600 / 0700)."""
from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from dataset.io import atomic_path, current_umask, make_temp_dir, write_json
from dataset import write_bop_scene
from dataset.shards import read_scene_samples, recompute_index, shard_name, write_shard
from tests.dataset.test_writers import _view


@pytest.fixture(params=[0o022, 0o027])
def umask(request):
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def _modes(root: Path) -> dict[str, int]:
    """Modes of everything under ``root`` (pytest makes ``root`` itself 0700)."""
    return {str(p.relative_to(root)): stat.S_IMODE(p.stat().st_mode) for p in root.rglob("*")}


def _expected(path: Path, mask: int) -> int:
    return (0o777 if path.is_dir() else 0o666) & ~mask


def test_current_umask_reads_the_process_umask(umask):
    assert current_umask() == umask


def test_atomic_writes_and_temp_dirs_follow_the_umask(tmp_path, umask):
    write_json(tmp_path / "a.json", {"x": 1})
    with atomic_path(tmp_path / "b.bin") as tmp:
        tmp.write_bytes(b"123")
    d = make_temp_dir(tmp_path, prefix=".scene.")
    for p in (tmp_path / "a.json", tmp_path / "b.bin", d):
        assert stat.S_IMODE(p.stat().st_mode) == _expected(p, umask), p


def test_bop_scene_and_shard_follow_the_umask(tmp_path, umask):
    rng = np.random.default_rng(0)
    scene = write_bop_scene(tmp_path / "scenes" / "000000", [_view(rng, 0), _view(rng, 1)], depth_scale=0.1)
    shards = tmp_path / "shards"
    write_shard(shards / shard_name("train", 0), read_scene_samples(scene, 0))
    recompute_index(shards).save(shards)
    for rel, mode in _modes(tmp_path).items():
        assert mode == _expected(tmp_path / rel, umask), f"{rel}: {oct(mode)}"


def test_checkpoint_and_export_follow_the_umask(tmp_path, umask):
    import torch

    from training.checkpoint_file import save_checkpoint
    from training.checkpoint_export import export
    from posenet.models import create_model

    torch.manual_seed(0)
    net = create_model("refiner_small")
    save_checkpoint(tmp_path / "ckpt" / "step_00000001.pt", net, 1)
    export(net, tmp_path / "export", {"crop_ratio": 1.2, "normalisers": {}, "data_manifest_hash": None})
    for rel, mode in _modes(tmp_path).items():
        assert mode == _expected(tmp_path / rel, umask), f"{rel}: {oct(mode)}"
