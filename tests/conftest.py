"""Shared fixtures: tiny meshes and folders made by the tests themselves."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests.s3 import s3_server  # noqa: F401  (one local S3 server for the whole session: a second one imported
#                                 into another module would leave fsspec's cached filesystems on the first)

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _has_bpy() -> bool:
    try:
        import bpy  # noqa: F401
    except Exception:
        return False
    return True


def pytest_collection_modifyitems(config, items):
    if _has_bpy():
        return
    skip = pytest.mark.skip(reason="bpy not installed (pip install -e '.[datagen]')")
    for item in items:
        if "blender" in item.keywords:
            item.add_marker(skip)


# ------------------------------------------------------------------ a tiny generated dataset, shared by all tests
TINY = ["image.width=128", "image.height=96", "objects.count=[6,7]", "render.samples=4", "render.denoise=false",
        "cameras.radius=[0.5,0.8]", "cameras.fx=[450,550]", "physics.max_seconds=8.0", "writer.scenes_per_shard=2"]
"""Overrides of the ``fast`` preset for test scenes: 128x96, 6-7 objects, 4 samples."""
CATEGORIES = ["can", "box", "mug", "bowl", "ball", "block", "bottle", "cup"]


def dataset_files(root: Path) -> dict[str, bytes]:
    """Every file of a dataset except the generator's own (``.work/``) and the manifest (times, counts): what two
    runs that made the same dataset agree on byte for byte."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.parts[len(root.parts)] != ".work" and p.name != "dataset.json"}


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test (as debug=default and DataLoader workers use): on 2 busy cores more
    threads only contend (training steps ran 7x slower with 2)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def tiny_library(tmp_path_factory) -> Path:
    """A library of 8 procedural objects (one per category), built once per session."""
    from assets import build_library
    from assets.sources import SourceAsset

    root = tmp_path_factory.mktemp("lib")
    assets = [SourceAsset("builtin", f"procedural/{c}/0000", c, "MIT", procedural=(c, 0)) for c in CATEGORIES]
    summary = build_library(assets, root, workers=2, progress=False)
    assert summary.added == len(CATEGORIES), summary.lines()
    return root


@pytest.fixture(scope="session")
def dataset(tiny_library, tmp_path_factory) -> Path:
    """3 generated scenes (seed 5, all splits, 2 views each) with BOP folders and 2 shards."""
    return generate_three(tiny_library, tmp_path_factory.mktemp("ds"), TINY)


LONE = TINY + ["objects.count=[1,1]", "objects.size=[0.1,0.1]", "cameras.radius=[0.35,0.4]",
               "cameras.target_jitter=0.0"]
"""One 10 cm object per scene (its bounding sphere at most 8.7 cm in radius), each camera aimed at its centre from
0.35-0.4 m (fx 90-110 px at 128x96): the sphere reaches at most 29 px from the principal point, which is 47.5 px
from the nearest border, and nothing can stand in front of the object: every view shows all of it, none hidden,
none beyond the border, by construction, whichever way Bullet settles it."""


@pytest.fixture(scope="session")
def lone_objects(tiny_library, tmp_path_factory) -> Path:
    """3 scenes of :data:`LONE`, 2 views each: 6 views of one whole, unoccluded object, and their shards."""
    return generate_three(tiny_library, tmp_path_factory.mktemp("lone"), LONE)


def generate_three(library: Path, parent: Path, overrides: list[str]) -> Path:
    """``parent/d``: 3 scenes of the ``fast`` preset with ``overrides`` (seed 5, all splits, 2 workers); skips the
    test without bpy."""
    if not _has_bpy():
        pytest.skip("bpy not installed (pip install -e '.[datagen]')")
    from datagen.generate import generate_dataset

    out = parent / "d"
    summary = generate_dataset(out, 3, assets=library, preset="fast", overrides=overrides, workers=2, seed=5,
                               split=None, progress=False)
    assert summary.done_now == 3, summary.lines()
    return out


@pytest.fixture(scope="session")
def bop_objects(tmp_path_factory) -> Path:
    """A BOP dataset folder holding only its objects (``tests/bop_set.py``: obj_ids 3, 7, 12, mm, symmetries)."""
    from tests.bop_set import write_bop_objects

    return write_bop_objects(tmp_path_factory.mktemp("bop") / "tinybop")


@pytest.fixture(scope="session")
def bop_targets(bop_objects, tmp_path_factory) -> Path:
    """The targets library of :func:`bop_objects` (``--source bop:DIR``), built once per session."""
    from assets import build_library

    root = tmp_path_factory.mktemp("targets") / "lib"
    summary = build_library(f"bop:{bop_objects}", root, workers=2, progress=False)
    assert summary.added == 3 and not summary.rejected, summary.lines()
    return root
