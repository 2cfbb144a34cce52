"""Generation into object storage: ``--dataset s3://...`` and ``--assets s3://...`` against a local S3 server.

The 3 tiny scenes of the shared ``dataset`` fixture (seed 5, 2 per shard) are generated into a bucket from a
library in a bucket, with no folder shared with the run; the bucket then holds the same dataset, file for
file and byte for byte, and no temporary key. A run cut short (a scene's result, folder and shard deleted
from the bucket, as if the run had stopped before they were sent) is completed by the same command.
"""
from __future__ import annotations

import json

import pytest

from datagen.generate import generate_dataset
from tests.conftest import TINY, dataset_files

pytestmark = pytest.mark.blender


def _generate(out: str, lib: str):
    return generate_dataset(out, 3, assets=lib, preset="fast", overrides=TINY, workers=2, seed=5, split=None,
                            progress=False)


def test_generate_into_a_bucket_and_resume(s3_server, tiny_library, dataset, tmp_path):
    lib = s3_server.bucket("lib")
    s3_server.upload_folder(tiny_library, lib)
    out = s3_server.bucket("ds") + "/runs/d"
    first = _generate(out, lib)
    assert first.done_now == 3 and not first.failed, first.lines()
    keys = s3_server.keys(out)
    assert not [k for k in keys if k.rsplit("/", 1)[-1].startswith(".tmp-")]  # every upload moved into place
    got = tmp_path / "got"
    s3_server.download_folder(out, got)
    manifest = json.loads((got / "dataset.json").read_text())
    assert manifest["library"] == lib and manifest["counts"]["scenes"] == 3 and manifest["counts"]["images"] == 6
    assert dataset_files(got) == dataset_files(dataset)

    import s3fs

    fs = s3fs.S3FileSystem(use_listings_cache=False)
    root = out[len("s3://"):]
    fs.rm(f"{root}/scenes/000002", recursive=True)
    fs.rm_file(f"{root}/.work/results/000002.json")
    fs.rm_file(f"{root}/shards/all-000001.tar")
    second = _generate(out, lib)
    assert second.done_before == 2 and second.done_now == 1 and not second.failed, second.lines()
    again = tmp_path / "again"
    s3_server.download_folder(out, again)
    assert dataset_files(again) == dataset_files(dataset)


def test_a_library_url_without_a_library_is_refused(s3_server, tmp_path):
    from geometry.errors import ConfigError

    empty = s3_server.bucket("nolib")
    out = tmp_path / "d"
    with pytest.raises(ConfigError, match=r"--assets: no asset library at s3://nolib-\d+ \(missing library.json\)"):
        generate_dataset(out, 1, assets=empty, preset="fast", overrides=TINY, progress=False)
    assert not out.exists()
