"""Hypothesis rendering against Blender's labels on a generated scene, mesh caching, CPU vs GPU."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dataset.shards import decode_sample, read_shard, shard_files
from posenet.crops import crop_windows, warp_crops
from posenet.render import MeshSet, make_backend
from training.data.meshes import ObjectModels
from training.data.render import HypothesisRenderer


def _views(dataset):
    return [decode_sample(s) for p in shard_files(dataset / "shards") for s in read_shard(p)]


def _unoccluded(view):
    return [(i, ins) for i, ins in enumerate(view["meta"]["instances"])
            if ins["visib_fract"] >= 0.99 and ins["px_count_visib"] >= 30]


def test_gt_render_reproduces_blender_mask_and_depth(dataset):
    hr = HypothesisRenderer(dataset / "models")
    backend = hr.backend
    checked = 0
    for view in _views(dataset):
        meta = view["meta"]
        K, W, H = np.asarray(meta["K"]), meta["width"], meta["height"]
        for i, ins in _unoccluded(view):
            hr.meshes.ensure([ins["obj_id"]])
            out = backend.render([ins["obj_id"]], np.asarray(ins["T_cam_obj"])[None], K, W, H,
                                  outputs=("mask", "depth"))
            mask, depth = out["mask"][0], out["depth"][0]
            blender = view["inst"] == i + 1
            iou = (mask & blender).sum() / (mask | blender).sum()
            assert iou >= 0.95, (view["__key__"], ins["obj_id"], iou)
            both = mask & blender & (view["depth"] > 0)
            assert np.median(np.abs(depth[both] - view["depth"][both])) < 1e-3
            checked += 1
    assert checked >= 3


def test_crop_window_render_aligns_with_blender_crop(dataset):
    """Rendered straight into its window (K_crop), the GT silhouette matches the cropped Blender mask."""
    hr = HypothesisRenderer(dataset / "models", size=64)
    ious = []
    for view in _views(dataset):
        K = np.asarray(view["meta"]["K"])
        for i, ins in _unoccluded(view):
            T = np.asarray(ins["T_cam_obj"])[None]
            box, K_crop = crop_windows(T[:, :3, 3], K, [hr.models.diameter(ins["obj_id"])], 1.2, 64)
            mask = hr.render([ins["obj_id"]], T, K_crop)["mask"][0, 0]
            blender = torch.as_tensor(view["inst"] == i + 1, dtype=torch.float32)[None]
            crop = warp_crops(blender, box, 64, "nearest")[0, 0] > 0
            inside = warp_crops(torch.ones_like(blender), box, 64, "nearest")[0, 0] > 0  # window part in the image
            mask = mask & inside
            ious.append(float((mask & crop).sum() / (mask | crop).sum()))
            # Not equal: the Blender mask is upsampled with nearest (3-8x here), the render is exact per pixel.
            # So they may differ only within one image pixel of the mask's edge (a shifted window differs more).
            r = int(np.ceil(64 / float(box[0, 2] - box[0, 0])))
            c = crop.float()[None, None]
            grown = torch.nn.functional.max_pool2d(c, 2 * r + 1, 1, r)[0, 0] > 0
            shrunk = -torch.nn.functional.max_pool2d(-c, 2 * r + 1, 1, r)[0, 0] > 0
            off_edge = (mask ^ crop) & inside & ~(grown & ~shrunk)
            assert int(off_edge.sum()) <= 2, (ins["obj_id"], int(off_edge.sum()), r)
    assert len(ious) >= 3 and np.median(ious) > 0.9


def test_meshes_load_once_and_lru_evicts(dataset):
    models = ObjectModels(dataset / "models")
    ids = sorted(models.info)[:3]
    backend = make_backend("warp", "cpu")
    cache = MeshSet(backend, models.load)
    cache.ensure([ids[0], ids[1], ids[0]])
    cache.ensure([ids[1]])
    assert cache.loads == 2
    small = MeshSet(make_backend("warp", "cpu"), models.load, max_meshes=2)
    small.ensure(ids[:2])
    small.ensure([ids[2]])
    assert small.loads == 3 and not small.backend.has_mesh(ids[0]) and small.backend.has_mesh(ids[2])
    with pytest.raises(ValueError, match="max_meshes"):
        small.ensure(ids)
    assert models.radius(ids[0]) == pytest.approx(models.info[ids[0]]["diameter"] / 2000.0)


def _cuda_available() -> bool:
    try:
        import warp as wp

        return torch.cuda.is_available() and wp.is_cuda_available()
    except Exception:
        return False


@pytest.mark.skipif(not _cuda_available(), reason="needs a CUDA GPU (torch and warp)")
def test_cpu_and_gpu_renders_agree(dataset):
    view = next(v for v in _views(dataset) if _unoccluded(v))
    K = np.asarray(view["meta"]["K"])
    inst = [ins for _, ins in _unoccluded(view)]
    T = np.stack([np.asarray(ins["T_cam_obj"]) for ins in inst])
    obj = [ins["obj_id"] for ins in inst]
    models = ObjectModels(dataset / "models")
    _, Kc = crop_windows(T[:, :3, 3], K, [models.diameter(o) for o in obj], 1.2, 160)
    radius = models.radii(obj)
    cpu, mc = HypothesisRenderer(dataset / "models", "cpu").render_inputs(obj, T, Kc, radius)
    gpu, mg = HypothesisRenderer(dataset / "models", "cuda:0").render_inputs(obj, T, Kc, radius)
    assert gpu.is_cuda
    agree = (mc == mg.cpu()).float().mean()
    assert agree > 0.999
    both = (mc & mg.cpu()).expand_as(cpu)
    assert (cpu - gpu.cpu())[both].abs().median() < 1e-4


def test_unknown_backend_is_a_clear_error(dataset):
    with pytest.raises(ValueError, match="backend"):
        HypothesisRenderer(dataset / "models", backend="opengl")
    with pytest.raises(ValueError, match="warp"):
        make_backend("nvdiffrast", "cpu")  # not registered: the error lists the registered backends
