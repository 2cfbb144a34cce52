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


def _lone(view) -> dict:
    """The view's one instance, asserted whole: none of it hidden or beyond the border (the labels' count), and
    Blender's index pass showing it (all of its silhouette but a pixel or two where the rays graze an edge)."""
    (ins,) = view["meta"]["instances"]
    assert ins["px_count_visib"] == ins["px_count_all"] >= 30, ins
    assert abs(int((view["inst"] == 1).sum()) - ins["px_count_all"]) <= 2, ins
    return ins


def test_gt_render_reproduces_blender_mask_and_depth(lone_objects):
    """Rendered into the whole image, the object's silhouette is Blender's and so is its depth. Both sample the
    pixel centres, so they may differ only where a ray grazes an edge: none measured here (one pixel for 2 of
    the shared pile's 31 unoccluded instances), at most 2 or 2 % of the silhouette allowed (a render 1 px off
    differs along the whole outline)."""
    hr = HypothesisRenderer(lone_objects / "models")
    backend = hr.backend
    views = _views(lone_objects)
    assert len(views) == 6
    for view in views:
        meta = view["meta"]
        K, W, H = np.asarray(meta["K"]), meta["width"], meta["height"]
        ins = _lone(view)
        hr.meshes.ensure([ins["obj_id"]])
        out = backend.render([ins["obj_id"]], np.asarray(ins["T_cam_obj"])[None], K, W, H, outputs=("mask", "depth"))
        mask, depth = out["mask"][0], out["depth"][0]
        blender = view["inst"] == 1
        differ = int((mask ^ blender).sum())
        assert differ <= max(2, 0.02 * blender.sum()), (view["__key__"], differ, int(blender.sum()))
        both = mask & blender & (view["depth"] > 0)
        assert np.median(np.abs(depth[both] - view["depth"][both])) < 1e-3


def test_crop_window_render_aligns_with_blender_crop(lone_objects):
    """Rendered straight into its window (K_crop), the GT silhouette matches the cropped Blender mask: they differ
    only within one image pixel of the mask's edge, where the window's nearest-neighbour upsampling of Blender's
    pixels cannot match a render sampled at the window's own pixels (2.3-4.5 window pixels an image pixel here; a
    window 2 px off fails every view, 1.5 px all but one, 1 px two of them)."""
    SIZE = 128
    hr = HypothesisRenderer(lone_objects / "models", size=SIZE)
    views = _views(lone_objects)
    assert len(views) == 6
    for view in views:
        K = np.asarray(view["meta"]["K"])
        ins = _lone(view)
        T = np.asarray(ins["T_cam_obj"])[None]
        box, K_crop = crop_windows(T[:, :3, 3], K, [hr.models.diameter(ins["obj_id"])], 1.2, SIZE)
        mask = hr.render([ins["obj_id"]], T, K_crop)["mask"][0, 0]
        blender = torch.as_tensor(view["inst"] == 1, dtype=torch.float32)[None]
        crop = warp_crops(blender, box, SIZE, "nearest")[0, 0] > 0
        inside = warp_crops(torch.ones_like(blender), box, SIZE, "nearest")[0, 0] > 0  # window part in the image
        mask = mask & inside
        r = int(np.ceil(SIZE / float(box[0, 2] - box[0, 0])))  # one image pixel, in window pixels
        c = crop.float()[None, None]
        grown = torch.nn.functional.max_pool2d(c, 2 * r + 1, 1, r)[0, 0] > 0
        shrunk = -torch.nn.functional.max_pool2d(-c, 2 * r + 1, 1, r)[0, 0] > 0
        off_edge = (mask ^ crop) & inside & ~(grown & ~shrunk)
        assert int(off_edge.sum()) <= 2, (view["__key__"], ins["obj_id"], int(off_edge.sum()), r)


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
    view = _views(dataset)[0]  # lists at least its camera's target (it aims at that object's centre)
    K = np.asarray(view["meta"]["K"])
    inst = view["meta"]["instances"]  # each rendered alone: hidden or not, CPU and GPU must agree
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
