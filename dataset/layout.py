"""The output folder of a generated dataset: every file and folder name, in one place.

    OUT/
      dataset.json                   manifest (format version, resolved config, seed, split, versions, counts)
      objects.json                   obj_id -> asset, category, split, size, texture record; and the catalogue
      failures.json                  scene id -> reason of the scenes that failed
      splits.json                    train/val split by object (``dataset_tools.py split``)
      merge.json                     where a merged dataset's scenes and obj_ids came from (``dataset_tools.py merge``)
      camera.json                    BOP camera: the intrinsics every view shares; absent when views differ
      models/models_info.json        BOP models info (mm)
      models/obj_{obj_id:06d}.ply    BOP models (mm); textures and ``.usda`` twins beside them
      scenes/{scene_id:06d}/         BOP scene folders: scene_camera.json, scene_gt.json, scene_gt_info.json,
                                     scene_gt_coco.json, scene.usda, and one sub-folder per stored layer
                                     (``dataset.layers``)
      shards/{split}-{n:06d}.tar     webdataset shards (``dataset.shards``)
      shards/index.json              shard -> sample count, keys, scenes, size
      splits/{train,val}/            per-split shards and their index (``dataset_tools.py split --shards``)
      .work/                         the generator's own files, internal:
        specs/{scene_id:06d}.json      scene specs
        results/{scene_id:06d}.json    worker results (status, timings, final object poses)
        logs/{scene_id:06d}.log        worker logs
        shard_index/{shard}.json       index entries written by chunk tasks, not yet merged into shards/index.json
        locks/{scene_id:06d}.lock      per-scene locks held by the scene's worker process group
        library/                       with --targets: the run's scene library (targets and distractors joined,
                                       ``assets/KEY`` linking to each asset's own library)

:class:`DatasetLayout` names them for one root; the module constants are the bare names, for code that reads
other BOP datasets (whose scene folders are ``test/``, ``train_pbr/`` ...) or a folder of shards alone.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_DATASET = Path("out/dataset")
"""Where ``pipelines/generate.py`` writes without ``--dataset`` and ``pipelines/train.py`` reads without
``data.root`` (relative to the working directory)."""

MANIFEST = "dataset.json"
OBJECTS = "objects.json"
FAILURES = "failures.json"
SPLITS_FILE = "splits.json"
MERGE_FILE = "merge.json"
CAMERA = "camera.json"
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
SCENE_GT_COCO = "scene_gt_coco.json"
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


class _Under:
    """A fixed path of the layout, ``root / parts`` (a class attribute of :class:`DatasetLayout`)."""

    def __init__(self, *parts: str):
        self.parts = parts

    def __get__(self, layout: "DatasetLayout | None", owner: type | None = None) -> Any:
        return self if layout is None else layout.root.joinpath(*self.parts)


_WORK_FILES = {"spec": ("specs", ".json"), "result": ("results", ".json"), "log": ("logs", ".log"),
               "lock": ("locks", ".lock")}
"""Per-scene files of ``.work/``: kind -> (folder, suffix)."""


@dataclass(frozen=True)
class DatasetLayout:
    """Every path of the dataset folder ``root`` (module docstring). Names only: nothing is created or read."""

    root: Path

    manifest = _Under(MANIFEST)
    objects = _Under(OBJECTS)
    failures = _Under(FAILURES)
    splits_file = _Under(SPLITS_FILE)
    merge_file = _Under(MERGE_FILE)
    camera = _Under(CAMERA)
    models = _Under(MODELS)
    models_info = _Under(MODELS, MODELS_INFO)
    scenes = _Under(SCENES)
    shards = _Under(SHARDS)
    shard_index = _Under(SHARDS, SHARD_INDEX)
    splits = _Under(SPLITS)
    work = _Under(WORK)
    results = _Under(WORK, "results")
    shard_index_parts = _Under(WORK, "shard_index")
    scene_library = _Under(WORK, "library")

    def __init__(self, root: str | os.PathLike):
        object.__setattr__(self, "root", Path(root))

    def model(self, obj_id: int) -> Path:
        """``models/obj_{obj_id:06d}.ply``."""
        return self.models / model_file_name(obj_id)

    def scene(self, scene_id: int) -> Path:
        """``scenes/{scene_id:06d}/``."""
        return self.scenes / scene_dir_name(scene_id)

    def scene_ids(self) -> list[int]:
        """Ids of the scene folders present (numeric names), ascending; [] without ``scenes/``."""
        if not self.scenes.is_dir():
            return []
        return sorted(int(p.name) for p in self.scenes.iterdir() if p.is_dir() and p.name.isdigit())

    def shard(self, name: str) -> Path:
        """``shards/{name}``."""
        return self.shards / name

    def split_shards(self, split: str) -> Path:
        """``splits/{split}/``: the per-split shards of ``dataset_tools.py split --shards``."""
        return self.splits / split

    def work_dirs(self) -> list[Path]:
        """The ``.work/`` sub-folders a generation run creates."""
        return [self.work / d for d in WORK_DIRS]

    def work_file(self, kind: str, scene_id: int) -> Path:
        """``.work/{specs,results,logs,locks}/{scene_id:06d}.{json,json,log,lock}`` for kind spec, result, log,
        lock."""
        folder, suffix = _WORK_FILES[kind]
        return self.work / folder / f"{scene_dir_name(scene_id)}{suffix}"

    def spec(self, scene_id: int) -> Path:
        return self.work_file("spec", scene_id)

    def result(self, scene_id: int) -> Path:
        return self.work_file("result", scene_id)

    def log(self, scene_id: int) -> Path:
        return self.work_file("log", scene_id)

    def lock(self, scene_id: int) -> Path:
        return self.work_file("lock", scene_id)

    def shard_index_part(self, shard: str) -> Path:
        """``.work/shard_index/{shard}.json``."""
        return self.shard_index_parts / f"{shard}.json"
