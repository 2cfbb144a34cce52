"""Training data read from object storage (a local S3 server), webdataset's ``pipe:`` form, and two torchrun nodes.

The shared tiny ``dataset`` is copied into a bucket; ``data.root=s3://...`` then gives the batches the folder
gives, its integrity checks run against the bucket, ``data.shards.cache=true`` keeps each shard on the node
once, and ``torchrun --nnodes 2`` (two processes on loopback, gloo) trains with each rank reading its share of
the shards from the bucket, ending with equal weights on both ranks.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from dataset import remote
from dataset.integrity import check_dataset
from geometry.errors import DataError
from tests.s3 import free_port
from training.config import resolve_data_root
from training.checkpoint_file import read_checkpoint
from training.data import build_loader
from training.trainer.dataset_stats import estimate_steps_per_epoch

ROOT = Path(__file__).resolve().parents[2]
SHRINK = ["debug=default", "model=small", "model.refiner.args.input_size=64", "model.ranker.args.input_size=64",
          "data.instances.min_px_count_visib=30", "data.batch_size=4", "trainer.optimizer.lr=1e-3"]
EPOCH = ["data.shards.resample=false", "data.shards.epochs=1", "data.augment.enabled=false"]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cfg(root: str, tmp_path: Path, *overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=[*SHRINK, *EPOCH, f"data.root={root}", f"out={tmp_path / 'run'}",
                                          *overrides])
    resolve_data_root(cfg)
    return cfg


@pytest.fixture(scope="module")
def bucket(s3_server, dataset):
    url = s3_server.bucket("train") + "/ds"
    s3_server.upload_folder(dataset, url)
    return url


def _batches(cfg) -> list[dict]:
    return list(build_loader(cfg.data, num_workers=0))


def test_a_bucket_gives_the_batches_of_the_folder(bucket, dataset, tmp_path):
    cfg = _cfg(bucket, tmp_path)
    summary = check_dataset(cfg.data.root)
    assert summary.describe().startswith(f"{bucket} (2 shards, 6 views)")
    assert remote.source(cfg.data.root)["url"] == bucket
    folder = _cfg(str(dataset), tmp_path)
    assert estimate_steps_per_epoch(cfg.data, 4) == estimate_steps_per_epoch(folder.data, 4)  # the mirror's labels
    got, want = _batches(cfg), _batches(folder)
    assert len(got) == len(want) > 0
    for a, b in zip(got, want):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], torch.Tensor):
                torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    assert not list((Path(cfg.data.root) / "shards").glob("*.tar"))  # streamed, not kept


def test_the_shard_cache_keeps_each_shard_on_the_node(bucket, dataset, tmp_path):
    cfg = _cfg(bucket, tmp_path, "data.shards.cache=true")
    _batches(cfg)
    for name in ("all-000000.tar", "all-000001.tar"):
        assert (Path(cfg.data.root) / "shards" / name).read_bytes() == (dataset / "shards" / name).read_bytes()


def test_a_replaced_shard_in_the_bucket_is_found(s3_server, dataset, tmp_path):
    url = s3_server.bucket("bad") + "/ds"
    s3_server.upload_folder(dataset, url)
    cut = tmp_path / "cut.tar"
    cut.write_bytes((dataset / "shards" / "all-000001.tar").read_bytes()[:5000])
    import s3fs

    s3fs.S3FileSystem(use_listings_cache=False).put_file(str(cut), f"{url[5:]}/shards/all-000001.tar")
    cfg = _cfg(url, tmp_path)
    with pytest.raises(DataError, match=rf"{url}/shards/all-000001.tar: index.json says \d+ bytes; the object has "
                                        r"5000: truncated or replaced"):
        check_dataset(cfg.data.root)
    cached = _cfg(url, tmp_path, "data.shards.cache=true")
    with pytest.raises(DataError, match=r"all-000001.tar \(fetched into the node's shard cache\)"):
        _batches(cached)
    assert not (Path(cached.data.root) / "shards" / "all-000001.tar").exists()  # a bad fetch is not kept


def test_a_pipe_location_streams_through_a_command(dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("FPSYNTH_REMOTE_CACHE", str(tmp_path / "cache"))
    cfg = _cfg(f"'pipe:cat {dataset}/{{path}}'", tmp_path)  # quoted for Hydra (a space, braces)
    assert check_dataset(cfg.data.root).views == 6
    assert remote.shard_locations(cfg.data.root, ["all-000000.tar"]) == [
        f"pipe:cat {dataset}/shards/all-000000.tar"]
    assert len(_batches(cfg)) == len(_batches(_cfg(str(dataset), tmp_path)))


def test_a_url_without_a_dataset_names_it(s3_server, tmp_path):
    empty = s3_server.bucket("empty")
    with pytest.raises(DataError, match=rf"data.root={empty}/ds: not a dataset: dataset.json not found"):
        _cfg(empty + "/ds", tmp_path)


def test_two_torchrun_nodes_stream_their_shares_from_the_bucket(bucket, tmp_path):
    """``torchrun --nnodes 2``: two single-process nodes on loopback (static rendezvous, gloo on ``lo``)."""
    out = tmp_path / "ddp"
    port = free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo",
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    nodes = []
    for rank in range(2):
        args = [sys.executable, "-m", "torch.distributed.run", "--nnodes=2", "--nproc_per_node=1",
                f"--node_rank={rank}", "--master_addr=127.0.0.1", f"--master_port={port}",
                "-m", "tests.training.ddp_weights", *SHRINK, f"data.root={bucket}", f"out={out}",
                "data.shards.resample=false", "trainer.max_steps=3", "trainer.checkpoint_every=2"]
        log = open(tmp_path / f"node{rank}.log", "w")
        nodes.append((subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=tmp_path), log))
    try:
        for proc, _ in nodes:
            proc.wait(timeout=600)
    finally:
        for proc, log in nodes:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            log.close()
    for rank, (proc, _) in enumerate(nodes):
        assert proc.returncode == 0, (tmp_path / f"node{rank}.log").read_text()[-4000:]
    ranks = [torch.load(out / "rank_weights" / f"rank{r}.pt", weights_only=True) for r in range(2)]
    assert ranks[0].keys() == ranks[1].keys() == {"refiner"}
    for k, v in ranks[0]["refiner"].items():
        torch.testing.assert_close(v, ranks[1]["refiner"][k], rtol=0, atol=0)
    ck = read_checkpoint(out / "checkpoints" / "last.pt")
    assert ck["step"] == 3 and ck["extra"]["config"]["data"]["root"] == str(remote.mirror_root(bucket))
    moved = [k for k, v in ranks[0]["refiner"].items() if not torch.equal(v, ck["model"][k])]
    assert moved == []  # rank 0's checkpoint holds the parameters both ranks hold
