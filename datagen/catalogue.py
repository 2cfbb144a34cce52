"""The dataset's object catalogue: which obj_id is which asset, texture variant and size.

An obj_id is one (asset, variant, size). Each original asset gets a small pool of sizes drawn from
(run seed, asset key), shared by its texture variants, so BOP's one-model-per-obj_id assumption holds while
objects still vary in size. The catalogue is fixed at the start of a run and saved in ``objects.json``.
"""
from __future__ import annotations

from dataclasses import asdict

import numpy as np

from assets.library import Library
from datagen.scene_spec import CatalogueEntry
from geometry.errors import ConfigError


def _size_rng(seed: int, key: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(key[:15], 16), 7]))


def build_catalogue(lib: Library, split: str | None, seed: int, sizes_per_asset: int,
                    size_range: tuple[float, float], max_assets: int | None = None) -> list[CatalogueEntry]:
    """All obj_ids of a run over the library's assets of ``split`` (None = all), in a stable order."""
    originals = lib.keys(split=split, originals_only=True)
    if max_assets is not None:
        originals = originals[:max_assets]
    if not originals:
        raise ConfigError(f"asset library {lib.root} has no assets in split {split!r}")
    lo, hi = (float(v) for v in size_range)
    if not 0 < lo <= hi:
        raise ConfigError(f"objects.size must be 0 < min <= max metres, got {size_range}")
    out: list[CatalogueEntry] = []
    for key in originals:
        entry = lib.assets[key]
        largest = max(entry["extents"])
        sizes = sorted(_size_rng(seed, key).uniform(lo, hi, size=sizes_per_asset))
        for asset_key in [key] + lib.variants_of(key):
            for i, size in enumerate(sizes):
                out.append(CatalogueEntry(obj_id=len(out) + 1, asset_key=asset_key, original_key=key, size_index=i,
                                          diameter=float(size / largest), largest_extent=float(size),
                                          category=entry["category"], split=entry["split"],
                                          extents=tuple(float(x * size / largest) for x in entry["extents"])))
    return out


def entries_by_obj_id(catalogue: list[CatalogueEntry]) -> dict[int, CatalogueEntry]:
    """obj_id -> its entry. A target's texture variants share its obj_id (``datagen.targets``); its original, listed
    first, is the entry its model and ``objects.json`` record are made from."""
    out: dict[int, CatalogueEntry] = {}
    for e in catalogue:
        out.setdefault(e.obj_id, e)
    return out


def variants_map(catalogue: list[CatalogueEntry]) -> dict[str, list[str]]:
    """original key -> sorted variant keys present in the catalogue."""
    out: dict[str, set[str]] = {}
    for e in catalogue:
        if e.asset_key != e.original_key:
            out.setdefault(e.original_key, set()).add(e.asset_key)
    return {k: sorted(v) for k, v in out.items()}


def catalogue_to_json(catalogue: list[CatalogueEntry]) -> list[dict]:
    return [asdict(e) for e in catalogue]


def catalogue_from_json(items: list[dict]) -> list[CatalogueEntry]:
    """Inverse of :func:`catalogue_to_json`; a ``scale`` key is read as ``diameter`` (its name in scene spec v1)."""
    return [CatalogueEntry(**{("diameter" if k == "scale" else k): v for k, v in d.items()}) for d in items]
