"""Targets and distractors (``generate.py --targets LIB [--distractors LIB2]``): training data for a BOP dataset's
objects, as BOP's "PBR" training sets are made.

The targets library is built from a BOP dataset (``prepare_assets.py --source bop:DIR``). Each target keeps its
BOP obj_id, its true size (one size: the model's, ``bop.diameter_m``), its frame and its own look (a texture
variant only with ``targets.variant_ratio`` > 0, under the same obj_id; never metallic); ``targets.count`` of them
go into each scene, with replacement when the set is smaller. Distractors come from another library at the sizes
of ``objects.*`` (``objects.count`` per scene) and are labelled under obj_ids from
``targets.distractor_obj_ids_from`` up, above every target's, so none can take one; with
``targets.distractor_labels: false`` they are rendered but left out of the labels, ``models/`` and ``scene.usda``.

Scene workers read one library: a run's *scene library* (``OUT/.work/library``) joins the two, its
``library.json`` holding every entry (with its ``role`` and the ``library`` it comes from) and ``assets/KEY``
linking to that library's folder of the asset.
"""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Literal

from assets.library import Library
from datagen.catalogue import build_catalogue
from datagen.scene_spec import CatalogueEntry
from geometry.errors import ConfigError

Role = Literal["target", "distractor"]


def scene_library(root: Path, targets: Library, distractors: Library | None) -> Library:
    """The run's scene library at ``root`` (in memory; :func:`write_scene_library` writes it): every asset of
    ``targets`` (role ``target``, each with its BOP obj_id) and of ``distractors`` (role ``distractor``)."""
    obj_ids: dict[int, str] = {}
    for key in targets.keys(originals_only=True):
        bop = targets.assets[key].get("bop")
        if not bop:
            raise ConfigError(f"--targets: asset {key} of {targets.root} has no BOP obj_id (source "
                              f"{targets.assets[key].get('source')!r})",
                              hint="build the targets library from the BOP dataset: python pipelines/"
                                   "prepare_assets.py --source bop:DIR --assets LIB")
        if int(bop["obj_id"]) in obj_ids:
            raise ConfigError(f"--targets: obj_id {bop['obj_id']} is held by two assets of {targets.root} "
                              f"({obj_ids[int(bop['obj_id'])]} and {key})",
                              hint="one BOP dataset per targets library")
        obj_ids[int(bop["obj_id"])] = key
    if not obj_ids:
        raise ConfigError(f"--targets: the library {targets.root} holds no asset")
    joined = Library(root=root)
    for role, lib in (("target", targets), ("distractor", distractors)):
        for key, entry in (lib.assets.items() if lib is not None else ()):
            if key in joined.assets:
                raise ConfigError(f"asset {key} is in both the --targets and the --distractors library",
                                  hint="distractors come from another library than the targets")
            joined.assets[key] = {**entry, "role": role, "library": str(lib.root.resolve())}
    return joined


def write_scene_library(lib: Library) -> None:
    """Write the scene library: ``library.json`` and one link ``assets/KEY`` per asset to its own library's folder."""
    assets = lib.root / "assets"
    assets.mkdir(parents=True, exist_ok=True)
    for key, entry in lib.assets.items():
        link, target = assets / key, Path(entry["library"]) / "assets" / key
        if link.is_symlink() and os.readlink(link) == str(target):
            continue
        tmp = assets / f".{key}.link"
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(target, target_is_directory=True)
        os.replace(tmp, link)
    lib.save()


def target_catalogue(cfg, lib: Library, seed: int, split: str | None) -> list[CatalogueEntry]:
    """The obj_ids of a targets-and-distractors run over the scene library ``lib``: each target original at its
    true size under its BOP obj_id, its texture variants under the same obj_id after it, then the distractors of
    ``split`` (None: all) at ``objects.*``'s sizes, numbered from ``targets.distractor_obj_ids_from``."""
    targets = _role_library(lib, "target")
    out: list[CatalogueEntry] = []
    for key in sorted(targets.keys(originals_only=True), key=lambda k: int(targets.assets[k]["bop"]["obj_id"])):
        e = targets.assets[key]
        d = float(e["bop"]["diameter_m"])
        for asset_key in [key] + targets.variants_of(key):
            out.append(CatalogueEntry(
                obj_id=int(e["bop"]["obj_id"]), asset_key=asset_key, original_key=key, size_index=0, diameter=d,
                largest_extent=float(max(e["extents"]) * d), category=e["category"], split=e["split"],
                extents=tuple(float(x * d) for x in e["extents"]), role="target", labelled=True,
                box_center=tuple(float(c * d) for c in e.get("box_center", (0.0, 0.0, 0.0)))))
    distractors = _role_library(lib, "distractor")
    if not distractors.assets:
        return out
    start = int(cfg.targets.distractor_obj_ids_from)
    highest = max(e.obj_id for e in out)
    if start <= highest:
        raise ConfigError(f"targets.distractor_obj_ids_from: {start} would let distractors take target obj_ids "
                          f"(the targets go up to {highest})",
                          hint=f"targets.distractor_obj_ids_from={1000 * (highest // 1000 + 1)}")
    found = build_catalogue(distractors, split, seed, int(cfg.objects.sizes_per_asset), tuple(cfg.objects.size),
                            cfg.objects.max_assets)
    labelled = bool(cfg.targets.distractor_labels)
    return out + [replace(e, obj_id=start + e.obj_id - 1, role="distractor", labelled=labelled) for e in found]


def _role_library(lib: Library, role: Role) -> Library:
    return Library(root=lib.root, assets={k: e for k, e in lib.assets.items() if e.get("role") == role})
