"""The output folder of a generated dataset: every file and folder name, in one place.

    OUT/
      dataset.json                   manifest (format version, resolved config, seed, split, versions, counts)
      objects.json                   obj_id -> asset, category, split, size, texture record; and the catalogue
      failures.json                  scene id -> reason of the scenes that failed
      splits.json                    train/val split by object (``dataset_tools.py split``)
      merge.json                     where a merged dataset's scenes and obj_ids came from (``dataset_tools.py merge``)
      models/models_info.json        BOP models info (mm)
      models/obj_{obj_id:06d}.ply    BOP models (mm); textures and ``.usda`` twins beside them
      scenes/{scene_id:06d}/         BOP scene folders: scene_camera.json, scene_gt.json, scene_gt_info.json,
                                     scene.usda, and one sub-folder per stored layer (``dataset.layers``)
      shards/{split}-{n:06d}.tar     webdataset shards (``dataset.shards``)
      shards/index.json              shard -> sample count, keys, scenes, size
      splits/{train,val}/            per-split shards and their index (``dataset_tools.py split --shards``)
      .work/                         the generator's own files, internal:
        specs/{scene_id:06d}.json      scene specs
        results/{scene_id:06d}.json    worker results (status, timings, final object poses)
        logs/{scene_id:06d}.log        worker logs
        shard_index/{shard}.json       index entries written by chunk tasks, not yet merged into shards/index.json
        locks/{scene_id:06d}.lock      per-scene locks held by the scene's worker process group

:class:`DatasetLayout` names them for one root; the module constants are the bare names, for code that reads
other BOP datasets (whose scene folders are ``test/``, ``train_pbr/`` ...) or a folder of shards alone.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

DEFAULT_DATASET = Path("out/dataset")
"""Where ``pipelines/generate.py`` writes without ``--dataset`` and ``pipelines/train.py`` reads without
``data.root`` (relative to the working directory)."""

MANIFEST = "dataset.json"
OBJECTS = "objects.json"
FAILURES = "failures.json"
SPLITS_FILE = "splits.json"
MERGE_FILE = "merge.json"
SCENES = "scenes"
MODELS = "models"
MODELS_INFO = "models_info.json"
SHARDS = "shards"
SHARD_INDEX = "index.json"
SPLITS = "splits"
WORK = ".work"
WORK_DIRS = ("specs", "results", "logs", "shard_index", "locks")
"""The sub-folders of ``.work/``, in the order of the module docstring."""

SCENE_CAMERA = "scene_camera.json"
SCENE_GT = "scene_gt.json"
SCENE_GT_INFO = "scene_gt_info.json"
SCENE_USD = "scene.usda"
SCENE_FILES = (SCENE_CAMERA, SCENE_GT, SCENE_GT_INFO)
"""The BOP label files of a scene folder; ``scene_gt_info.json`` is written last (a scene is done when it exists)."""


def scene_dir_name(scene_id: int) -> str:
    """``{scene_id:06d}``: the name of a BOP scene folder."""
    return f"{int(scene_id):06d}"


def model_file_name(obj_id: int) -> str:
    """``obj_{obj_id:06d}.ply``: the name of a BOP model file."""
    return f"obj_{int(obj_id):06d}.ply"


def shard_name(split: str, index: int) -> str:
    """``{split}-{index:06d}.tar``, e.g. ``train-000000.tar``."""
    return f"{split}-{int(index):06d}.tar"


def shard_prefix(name: str) -> str:
    """The split prefix of a shard file name: ``train`` of ``train-000003.tar``."""
    return name.rsplit("-", 1)[0]


@dataclass(frozen=True)
class DatasetLayout:
    """Every path of the dataset folder ``root`` (module docstring). Names only: nothing is created or read."""

    root: Path

    def __init__(self, root: str | os.PathLike):
        object.__setattr__(self, "root", Path(root))

    # ------------------------------------------------------------ top level
    @property
    def manifest(self) -> Path:
        return self.root / MANIFEST

    @property
    def objects(self) -> Path:
        return self.root / OBJECTS

    @property
    def failures(self) -> Path:
        return self.root / FAILURES

    @property
    def splits_file(self) -> Path:
        return self.root / SPLITS_FILE

    @property
    def merge_file(self) -> Path:
        return self.root / MERGE_FILE

    # ------------------------------------------------------------ models
    @property
    def models(self) -> Path:
        return self.root / MODELS

    @property
    def models_info(self) -> Path:
        return self.models / MODELS_INFO

    def model(self, obj_id: int) -> Path:
        return self.models / model_file_name(obj_id)

    # ------------------------------------------------------------ scenes
    @property
    def scenes(self) -> Path:
        return self.root / SCENES

    def scene(self, scene_id: int) -> Path:
        return self.scenes / scene_dir_name(scene_id)

    def scene_ids(self) -> list[int]:
        """Ids of the scene folders present (numeric names), ascending; [] without ``scenes/``."""
        if not self.scenes.is_dir():
            return []
        return sorted(int(p.name) for p in self.scenes.iterdir() if p.is_dir() and p.name.isdigit())

    # ------------------------------------------------------------ shards
    @property
    def shards(self) -> Path:
        return self.root / SHARDS

    @property
    def shard_index(self) -> Path:
        return self.shards / SHARD_INDEX

    def shard(self, name: str) -> Path:
        return self.shards / name

    @property
    def splits(self) -> Path:
        return self.root / SPLITS

    def split_shards(self, split: str) -> Path:
        """``splits/{split}/``: the per-split shards of ``dataset_tools.py split --shards``."""
        return self.splits / split

    # ------------------------------------------------------------ .work
    @property
    def work(self) -> Path:
        return self.root / WORK

    def work_dirs(self) -> list[Path]:
        """The ``.work/`` sub-folders a generation run creates."""
        return [self.work / d for d in WORK_DIRS]

    def spec(self, scene_id: int) -> Path:
        return self.work / "specs" / f"{scene_dir_name(scene_id)}.json"

    def result(self, scene_id: int) -> Path:
        return self.work / "results" / f"{scene_dir_name(scene_id)}.json"

    @property
    def results(self) -> Path:
        return self.work / "results"

    def log(self, scene_id: int) -> Path:
        return self.work / "logs" / f"{scene_dir_name(scene_id)}.log"

    def lock(self, scene_id: int) -> Path:
        return self.work / "locks" / f"{scene_dir_name(scene_id)}.lock"

    @property
    def shard_index_parts(self) -> Path:
        return self.work / "shard_index"

    def shard_index_part(self, shard: str) -> Path:
        return self.shard_index_parts / f"{shard}.json"
