"""The dataset contract: what ``generate.py`` writes and training, evaluation and the inspector read.

Modules (one job each):

* ``layout``: every file and folder name of the output folder (``DatasetLayout``, ``DEFAULT_DATASET``);
* ``layers``: the render layers (RGB, depth, instance ids, masks), one table that the Blender pass set-up,
  the labels, the BOP writer and reader and the shard writer and reader loop over, with their codecs;
* ``bop``: BOP scene folders, write and read (with ``models``, the only place with millimetres);
* ``shards``: webdataset shards, their sample schema and ``shards/index.json``;
* ``models``: BOP ``models/`` (PLY, ``models_info.json`` read as metres), the one ``mesh_diameter`` and the one
  symmetry expansion (``symmetry_rotations``);
* ``mesh``: the one mesh type, ``MeshModel``, and its loaders (``load_mesh``, ``load_bop_model``);
* ``reader``: ``BopDataset``, the one reader of BOP datasets (ours and real ones) for evaluation, the inspector
  and training; ``results``: the BOP results CSV and detections files;
* ``integrity``: the checks of a dataset against its shard index before training; ``io``: atomic writes with
  the user's umask.
* ``tools``: merge, split by object, reindex; ``inspect``: the contact sheet and summary; ``usd``: ``scene.usda``
  and model ``.usda`` files (usd-core, imported when a USD file is written).

The folder layout and every file's schema are documented in the modules and in docs/dataset_format.md.

Layer rule (tests/test_layers.py): ``dataset`` imports only ``geometry``; everything above may import it.
"""
from dataset.bop import (BopFormatError, DatasetError, m_to_mm, mm_to_m, pose_from_mm, read_bop_scene,
                         write_bop_scene)
from dataset.layers import (LAYERS, Encoding, Layer, decode_image, depth_to_uint16, encode_png, encode_rgb,
                            uint16_to_depth)
from dataset.layout import DEFAULT_DATASET, DatasetLayout
from dataset.mesh import load_bop_model, load_mesh, mesh_model
from dataset.models import (ModelInfo, mesh_diameter, model_file_name, model_info, models_info_entry, read_model_infos,
                            read_models_info, symmetry_rotations, write_models_info)
from dataset.ply import read_ply_model, write_ply_model
from dataset.reader import BopDataset, InstanceLabel, Target, ViewLabels
from dataset.shards import (ShardIndex, decode_sample, iter_shard_metas, parse_key, read_scene_samples, read_shard,
                            recompute_index, sample_key, shard_keys, shard_name, view_to_sample, write_shard)

__all__ = [
    "BopFormatError", "DatasetError", "m_to_mm", "mm_to_m", "pose_from_mm", "read_bop_scene", "write_bop_scene",
    "LAYERS", "Encoding", "Layer", "decode_image", "depth_to_uint16", "encode_png", "encode_rgb", "uint16_to_depth",
    "DEFAULT_DATASET", "DatasetLayout",
    "load_bop_model", "load_mesh", "mesh_model",
    "ModelInfo", "mesh_diameter", "model_file_name", "model_info", "models_info_entry", "read_model_infos",
    "read_models_info", "read_ply_model", "symmetry_rotations", "write_models_info", "write_ply_model",
    "BopDataset", "InstanceLabel", "Target", "ViewLabels",
    "ShardIndex", "decode_sample", "iter_shard_metas", "parse_key", "read_scene_samples", "read_shard",
    "recompute_index", "sample_key", "shard_keys", "shard_name", "view_to_sample", "write_shard",
]
