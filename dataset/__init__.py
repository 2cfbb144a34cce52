"""The dataset contract: what ``generate.py`` writes and training, evaluation and the inspector read.

BOP scene folders and models (the only place with millimetres), webdataset shards and their index, object models
(``models_info.json``, PLY), atomic writes with the user's umask, and the checks of a dataset against its index.
The folder layout and every file's schema are documented in the modules and in ``docs/dataset_format.md``.

Layer rule (tests/test_layers.py): ``dataset`` imports only ``geometry``; everything above may import it.
"""
from dataset.bop import (BopFormatError, decode_image, depth_to_uint16, encode_png, encode_rgb, read_bop_scene,
                         uint16_to_depth, write_bop_scene)
from dataset.models import (mesh_diameter, model_file_name, models_info_entry, read_models_info, read_ply_model,
                            vertex_normals, write_models_info, write_ply_model)
from dataset.shards import (ShardIndex, decode_sample, parse_key, read_scene_samples, read_shard, recompute_index,
                            sample_key, shard_keys, shard_name, view_to_sample, write_shard)

__all__ = [
    "BopFormatError", "decode_image", "depth_to_uint16", "encode_png", "encode_rgb", "read_bop_scene",
    "uint16_to_depth", "write_bop_scene",
    "mesh_diameter", "model_file_name", "models_info_entry", "read_models_info", "read_ply_model",
    "vertex_normals", "write_models_info", "write_ply_model",
    "ShardIndex", "decode_sample", "parse_key", "read_scene_samples", "read_shard", "recompute_index",
    "sample_key", "shard_keys", "shard_name", "view_to_sample", "write_shard",
]
