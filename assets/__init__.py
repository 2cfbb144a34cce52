"""Asset library: sources, normalization, convex decomposition and the on-disk catalogue.

Layer rule (tests/test_layers.py): ``assets`` imports ``dataset`` and ``geometry`` only (``posenet`` is its
sibling, and ``datagen`` and ``textures`` stand on it).
"""
from assets.asset_folder import process_asset
from assets.build import BuildSummary, build_library
from assets.library import Library, stable_split
from assets.normalize import MeshRejected, NormalizeOptions, NormalizedMesh, load_asset_mesh, normalize_mesh
from assets.sources import SourceAsset, list_source

__all__ = ["BuildSummary", "build_library", "process_asset", "Library", "stable_split", "MeshRejected",
           "NormalizeOptions", "NormalizedMesh", "load_asset_mesh", "normalize_mesh", "SourceAsset", "list_source"]
