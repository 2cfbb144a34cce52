"""Generation on a real two-node Ray cluster (``ray start --head`` and ``ray start --address``) with no shared
folder, one node lost mid-run.

``pipelines/generate.py --ray ADDRESS`` runs 4 tiny scenes (2 per shard: two chunk tasks, one per 1-CPU node)
into a bucket of a local S3 server, from a library in that server, while the test waits for the second node
to finish a scene and then SIGKILLs every process of that node. Its chunk is run again on the head, which
keeps the scene the lost node finished and renders the rest: the run completes with nothing lost, scenes ran
on both nodes, and the bucket holds a local run's dataset file for file, byte for byte.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import TINY, dataset_files
from tests.datagen.ray_cluster import ROOT, RayCluster, ray_env

pytest.importorskip("ray", reason="ray not installed (pip install -e '.[distributed]')")
pytestmark = [pytest.mark.blender, pytest.mark.slow, pytest.mark.timeout(2400)]
SCENES = 4
WAIT_S = 900.0
"""How long the second node may take to finish its first scene (about a minute on an idle 2-core machine; far
longer when other jobs hold the cores)."""


def _generate_args(out: Path | str, library: Path | str, *extra: str) -> list[str]:
    return [sys.executable, str(ROOT / "pipelines" / "generate.py"), "--scenes", str(SCENES), "--dataset", str(out),
            "--assets", str(library), "--preset", "fast", "--seed", "5", "--split", "all", *extra, *TINY]


@pytest.fixture
def cluster(s3_server, tmp_path):  # after the S3 server: the nodes' tasks inherit its address
    c = RayCluster(nodes=2, cpus=1, log_dir=tmp_path)
    try:
        yield c
    finally:
        c.close()  # whatever happened in the test: no Ray process of ours outlives it


def _results(out: str) -> list[dict]:
    """The scene results in the bucket so far."""
    import s3fs

    fs = s3fs.S3FileSystem(use_listings_cache=False)
    found = []
    for key in sorted(fs.find(f"{out[len('s3://'):]}/.work/results")):
        if not key.rsplit("/", 1)[-1].startswith("."):
            found.append(json.loads(fs.cat_file(key)))
    return found


def test_two_nodes_no_shared_folder_one_lost_mid_run(cluster, s3_server, tiny_library, tmp_path):
    local = tmp_path / "local"
    done = subprocess.run(_generate_args(local, tiny_library, "--workers", "2"), capture_output=True, text=True,
                          env=ray_env(), cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]

    lib = s3_server.bucket("lib")
    s3_server.upload_folder(tiny_library, lib)
    out = s3_server.bucket("ds") + "/d"
    head, second = cluster.node_ids
    log = tmp_path / "driver.log"  # a file, not a pipe: the driver's output (Ray forwards the tasks') never blocks it
    staging = tmp_path / "driver_tmp"  # the driver's staging folder, here even if the test has to kill it
    staging.mkdir()
    with open(log, "w") as f:
        run = subprocess.Popen(_generate_args(out, lib, "--ray", cluster.address), stdout=f,
                               stderr=subprocess.STDOUT, text=True, env=dict(ray_env(), TMPDIR=str(staging)),
                               cwd=ROOT)
    try:
        deadline, found = time.monotonic() + WAIT_S, []
        while not any(r.get("ray_node") == second and r.get("status") == "ok" for r in found):
            assert run.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, (
                f"the second node finished no scene in {WAIT_S:.0f} s; results so far: "
                f"{[(r['scene_id'], r.get('status'), r.get('ray_node') == second) for r in found]}")
            time.sleep(0.5)
            found = _results(out)
        cluster.stop_node(1)  # mid-run: the second node's chunk has its other scene still to do
        run.wait(timeout=600)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    output = log.read_text()
    assert run.returncode == 0, output[-3000:]
    assert f"{SCENES} scenes requested: 0 already done, {SCENES} generated now, 0 failed" in output

    results = {r["scene_id"]: r for r in _results(out)}
    assert sorted(results) == list(range(SCENES)) and all(r["status"] == "ok" for r in results.values())
    nodes = {r["ray_node"] for r in results.values()}
    assert nodes == {head, second}, nodes  # scenes ran on both nodes; the lost node's last one on the head
    got = tmp_path / "got"
    s3_server.download_folder(out, got)
    assert json.loads((got / "failures.json").read_text()) == {}
    ray_files, local_files = dataset_files(got), dataset_files(local)
    assert sorted(ray_files) == sorted(local_files)
    assert [name for name in ray_files if ray_files[name] != local_files[name]] == []
