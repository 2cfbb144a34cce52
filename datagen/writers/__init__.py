"""Dataset writers: BOP scene folders, webdataset shards with their index, BOP models and models_info."""
from datagen.writers.bop import (BopFormatError, decode_image, depth_to_uint16, encode_png, encode_rgb,
                                 read_bop_scene, uint16_to_depth, write_bop_scene)
from datagen.writers.models import (mesh_diameter, model_file_name, models_info_entry, read_models_info,
                                    read_ply_model, vertex_normals, write_models_info, write_ply_model)
from datagen.writers.shards import (ShardIndex, decode_sample, parse_key, read_scene_samples, read_shard,
                                    recompute_index, sample_key, shard_keys, shard_name, view_to_sample,
                                    write_shard)

__all__ = [
    "BopFormatError", "decode_image", "depth_to_uint16", "encode_png", "encode_rgb", "read_bop_scene",
    "uint16_to_depth", "write_bop_scene",
    "mesh_diameter", "model_file_name", "models_info_entry", "read_models_info", "read_ply_model",
    "vertex_normals", "write_models_info", "write_ply_model",
    "ShardIndex", "decode_sample", "parse_key", "read_scene_samples", "read_shard", "recompute_index",
    "sample_key", "shard_keys", "shard_name", "view_to_sample", "write_shard",
]
