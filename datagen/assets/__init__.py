"""Asset library: sources, normalisation and the on-disk catalogue."""
from datagen.assets.build import BuildSummary, build_library, process_asset
from datagen.assets.library import Library, stable_split
from datagen.assets.normalize import MeshRejected, NormaliseOptions, NormalisedMesh, load_mesh, normalise_mesh
from datagen.assets.sources import SourceAsset, list_source

__all__ = ["BuildSummary", "build_library", "process_asset", "Library", "stable_split", "MeshRejected",
           "NormaliseOptions", "NormalisedMesh", "load_mesh", "normalise_mesh", "SourceAsset", "list_source"]
