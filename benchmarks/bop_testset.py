"""A small BOP dataset made from the built-in library, with a test split rendered in another domain: the input of
``pipelines/bop_recipe.py``'s measured run (docs/bop_objects.md).

    python benchmarks/bop_testset.py --out BOP_DIR [--objects 8] [--test-scenes 4] [--size 320x240] [--workers 2]

Writes a BOP dataset folder, as a user's own recorded one would be laid out::

    BOP_DIR/models/obj_{id:06d}.ply, models_info.json, tags.json   the objects (mm, textures, symmetries)
    BOP_DIR/camera.json                                            LM-O's camera scaled to --size (square
                                                                   pixels: fx = fy, as Blender renders)
    BOP_DIR/test/{scene:06d}/                                      rgb, depth (sensor depth), mask_visib,
                                                                   scene_camera.json, scene_gt.json, scene_gt_info.json
    BOP_DIR/test_targets_bop19.json                                every target with visib_fract >= 0.1

The objects are ``--objects`` built-in assets (half with symmetries, half without, distinct categories) at
LM-O-like sizes (10-25 cm), under LM-O's obj_ids. The test split is rendered by this project's generator with the
objects as targets (``--targets``, upright, each once per scene) among unlabelled clutter from another part of the
built-in library than the recipe's distractors, in a domain unlike the recipe's training data
(:data:`TEST_DOMAIN`: one or two warm area lights and a dim dome instead of 0-5 lights of any colour and a bright
sky, a clipping tone curve instead of the filmic one, matte materials, a camera at LM-O's distances, 0.7-1.3 m,
with little roll, and LM-O's intrinsics) and its depth is what a depth sensor measures (``depth_sensor.enabled``:
noise growing with distance, holes on edges and dark or glossy surfaces, disparity steps; the labels come from
the exact depth). Helper files (libraries, the generated split before it is copied) go to ``--work`` (default
``BOP_DIR_work``).
"""
from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

import _root  # noqa: F401  (the project root on the import path: benchmarks/_root.py)

from assets import Library, build_library
from assets.sources import builtin_assets
from datagen.generate import generate_dataset
from dataset.io import write_json
from dataset.models import models_info_entry, scale_symmetries, write_models_info
from dataset.ply import write_ply_model

LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
LMO_K = (572.4114, 573.57043, 325.2611, 242.04899)
"""LM-O's camera at 640x480: fx, fy, cx, cy."""
OBJECT_SLICE = slice(150, 230)
"""Built-in assets the objects are chosen from (the recipe's distractors are the first 40)."""
CLUTTER_SLICE = slice(60, 100)
"""Built-in assets of the test split's clutter."""
TEST_DOMAIN = ["targets.upright=true", "targets.distractor_labels=false", "objects.count=[10,14]",
               "cameras.count=3", "cameras.radius=[0.7,1.3]", "cameras.elevation_deg=[25.0,65.0]",
               "cameras.roll_deg=[-10.0,10.0]", "lights.count=[1,2]", "lights.types=[area]", "lights.power=[60.0,160.0]",
               "lights.color_temperature=[2800.0,3800.0]", "dome.strength=[0.05,0.25]", "materials.roughness=[0.5,0.9]",
               "materials.metallic_probability=0.0", "render.tone_mapping=standard", "render.samples=24",
               "platform.size=[1.0,1.2]", "depth_sensor.enabled=true"]
"""The test domain's generation overrides, over configs/generate/bop.yaml (module docstring)."""


def choose_objects(lib: Library, n: int, rng: np.random.Generator) -> list[str]:
    """``n`` original assets of distinct categories, half with symmetries and half without."""
    keys = lib.keys(originals_only=True)
    rng.shuffle(keys)
    symmetric = [k for k in keys if any((lib.assets[k].get("symmetries") or {}).values())]
    asymmetric = [k for k in keys if k not in symmetric]
    out, categories = [], set()
    for pool, want in ((asymmetric, n - n // 2), (symmetric, n // 2)):
        taken = 0
        for k in pool:
            if taken < want and lib.assets[k]["category"] not in categories:
                out.append(k)
                categories.add(lib.assets[k]["category"])
                taken += 1
    if len(out) < n:
        raise SystemExit(f"{lib.root}: only {len(out)} assets of distinct categories; ask for fewer --objects")
    return out


def write_models(lib: Library, keys: list[str], folder: Path, rng: np.random.Generator) -> dict[int, dict]:
    """BOP models of the chosen assets at LM-O-like diameters (10-25 cm) under LM-O's obj_ids; their records."""
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    entries, tags, records = {}, {}, {}
    for obj_id, key in zip(LMO_IDS, keys):
        e = lib.assets[key]
        d = float(rng.uniform(0.10, 0.25))
        mesh = trimesh.load(lib.path(key, "visual" if e["n_faces"] <= 20_000 else "collision"), force="mesh",
                            process=False)
        v = np.asarray(mesh.vertices) * d
        uv = getattr(mesh.visual, "uv", None)
        tex = lib.path(key, "texture")
        name = f"obj_{obj_id:06d}"
        if uv is not None and tex is not None and tex.is_file():
            shutil.copyfile(tex, folder / f"{name}{tex.suffix}")
            write_ply_model(folder / f"{name}.ply", v, mesh.faces, uv=np.asarray(uv), texture_png_name=name + tex.suffix)
        else:  # an untextured asset: one colour, as a scanned model would have
            color = (rng.uniform(40, 220, size=3)).astype(np.uint8)
            write_ply_model(folder / f"{name}.ply", v, mesh.faces, vertex_colors=np.tile(color, (len(v), 1)))
        sym = scale_symmetries(e.get("symmetries") or {}, d, np.zeros(3))
        entries[obj_id] = models_info_entry(v, sym)
        tags[str(obj_id)] = e["category"]
        records[obj_id] = {"asset": key, "category": e["category"], "diameter_mm": round(entries[obj_id]["diameter"], 1),
                           "symmetric": bool(any(sym.values()))}
    write_models_info(folder, entries)
    (folder / "tags.json").write_text(json.dumps(tags, indent=1))
    return records


def copy_split(generated: Path, split: Path) -> list[dict]:
    """Copy a generated dataset's scenes (their images, masks and labels) into a BOP split folder; returns the
    split's targets (test_targets_bop19.json entries: every instance with visib_fract >= 0.1)."""
    targets = []
    for scene in sorted(p for p in (generated / "scenes").iterdir() if p.is_dir()):
        dst = split / scene.name
        if dst.exists():
            shutil.rmtree(dst)
        dst.mkdir(parents=True)
        for folder in ("rgb", "depth", "mask_visib"):
            shutil.copytree(scene / folder, dst / folder)
        for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
            shutil.copyfile(scene / name, dst / name)
        gts = json.loads((scene / "scene_gt.json").read_text())
        infos = json.loads((scene / "scene_gt_info.json").read_text())
        for im in sorted(gts, key=int):
            counts: dict[int, int] = {}
            for g, info in zip(gts[im], infos[im]):
                if info["visib_fract"] >= 0.1:
                    counts[int(g["obj_id"])] = counts.get(int(g["obj_id"]), 0) + 1
            targets += [{"im_id": int(im), "inst_count": c, "obj_id": o, "scene_id": int(scene.name)}
                        for o, c in sorted(counts.items())]
    return targets


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="the BOP dataset folder to write")
    ap.add_argument("--work", type=Path, default=None, help="helper files (default: OUT_work)")
    ap.add_argument("--objects", type=int, default=8, choices=range(2, len(LMO_IDS) + 1), metavar="2..8")
    ap.add_argument("--test-scenes", type=int, default=4)
    ap.add_argument("--size", default="320x240", help="image size WxH (LM-O's camera scaled to it)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=11)
    a = ap.parse_args(argv)
    out = a.out.resolve()
    work = (a.work or out.with_name(out.name + "_work")).resolve()
    w, h = (int(x) for x in a.size.split("x"))
    s = w / 640.0
    K = [LMO_K[0] * s, LMO_K[1] * s, LMO_K[2] * s, LMO_K[3] * s]
    rng = np.random.default_rng(a.seed)
    t0 = time.time()
    builtin = builtin_assets()
    build_library(builtin[OBJECT_SLICE], work / "objects_lib", workers=a.workers)
    records = write_models(Library.open(work / "objects_lib"), choose_objects(Library.open(work / "objects_lib"),
                                                                              a.objects, rng), out / "models", rng)
    build_library(f"bop:{out}", work / "targets", workers=a.workers)
    build_library(builtin[CLUTTER_SLICE], work / "clutter", workers=a.workers)
    t_assets = time.time() - t0
    camera = [f"image.width={w}", f"image.height={h}", f"cameras.K=[{','.join(repr(k) for k in K)}]",
              f"targets.count=[{a.objects},{a.objects}]"]
    t0 = time.time()
    summary = generate_dataset(work / "test_generated", a.test_scenes, assets=work / "clutter",
                               targets=work / "targets", preset="bop", overrides=camera + TEST_DOMAIN,
                               workers=a.workers, seed=a.seed, split=None)
    print("\n".join(summary.lines()))
    t_render = time.time() - t0
    targets = copy_split(work / "test_generated", out / "test")
    write_json(out / "test_targets_bop19.json", targets, indent=None)
    shutil.copyfile(work / "test_generated" / "camera.json", out / "camera.json")  # the renders' camera
    print(f"\n{out}: {len(records)} objects, {a.test_scenes} test scenes, {len(targets)} targets "
          f"(assets {t_assets:.0f} s, test split {t_render:.0f} s)")
    print("| obj_id | category | diameter (mm) | symmetric | asset |\n| --- | --- | --- | --- | --- |")
    for obj_id, r in records.items():
        print(f"| {obj_id} | {r['category']} | {r['diameter_mm']} | {'yes' if r['symmetric'] else 'no'} | {r['asset']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
