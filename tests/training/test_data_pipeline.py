"""The assembled pipeline on a generated dataset: batch schema, targets, crop/render alignment, workers."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from omegaconf.errors import MissingMandatoryValue

from dataset.io import read_json
from dataset.shards import decode_sample, read_shard, shard_files
from geometry.rotations import symmetric_distance
from geometry.se3 import geodesic_distance
from posenet.pose_update import apply_update, compose_T, targets
from training.data import ObjectModels, build_loader, flatten_hypotheses, load_data_config

SMALL = ["instances.min_px_count_visib=30", "shuffle.views=4", "shuffle.examples=8", "batch_size=4"]
EXACT = ["augment.enabled=false", "refine.perturb.trans_max=[0,0,0]", "refine.perturb.rot_max_deg=0",
         "shuffle.views=0", "shuffle.examples=0", "shards.resample=false", "shards.epochs=1"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cfg(dataset, *overrides):
    return load_data_config([f"root={dataset}", *SMALL, *overrides])


def _take(loader, n):
    out = []
    for b in loader:
        out.append(b)
        if len(out) == n:
            break
    return out


def test_refiner_batch_schema_targets_and_windows(dataset):
    (b,) = _take(build_loader(_cfg(dataset), num_workers=0), 1)
    B, S = 4, 160
    shapes = {"rendered": (B, 6, S, S), "render_mask": (B, 1, S, S), "observed": (B, 6, S, S), "T_hyp": (B, 4, 4),
              "T_gt": (B, 4, 4), "rot_err": (B,), "K_crop": (B, 3, 3), "K": (B, 3, 3),
              "box": (B, 4), "radius": (B,), "visib_fract": (B,), "obj_id": (B,)}
    for name, shape in shapes.items():
        assert tuple(b[name].shape) == shape, name
        assert b[name].dtype == {"render_mask": torch.bool, "obj_id": torch.int64}.get(name, torch.float32), name
    assert len(b["key"]) == B
    T_hyp, T_gt = b["T_hyp"].double().numpy(), b["T_gt"].double().numpy()
    # Targets come from the fields the batch carries and invert the update rule; no target field in the batch.
    assert not {"dt", "dR"} & set(b)
    Th, Tg, r = b["T_hyp"].double(), b["T_gt"].double(), b["radius"].double()
    dt, w = targets(Th[:, :3, :3], Th[:, :3, 3], Tg[:, :3, :3], Tg[:, :3, 3], r, math.radians(20))
    up = compose_T(*apply_update(Th[:, :3, :3], Th[:, :3, 3], dt, w, r, math.radians(20)))
    np.testing.assert_allclose(up.numpy(), T_gt, atol=2e-5)
    # Hypotheses lie within the paper's perturbation.
    assert np.all(np.abs(T_hyp[:, :3, 3] - T_gt[:, :3, 3]) <= np.array([0.02, 0.02, 0.05]) + 1e-5)
    ang = geodesic_distance(T_hyp[:, :3, :3], T_gt[:, :3, :3])
    assert np.all(ang <= math.radians(20) + 1e-4)
    np.testing.assert_allclose(b["rot_err"].numpy(), _sym_err(dataset, b["obj_id"], T_gt, T_hyp), atol=1e-4)
    assert np.all(b["rot_err"].numpy() <= ang + 1e-4)
    # The window is centred on the projected hypothesis translation.
    uv = np.einsum("bij,bj->bi", b["K_crop"].double().numpy(), T_hyp[:, :3, 3])
    np.testing.assert_allclose(uv[:, :2] / uv[:, 2:], (S - 1) / 2, atol=1e-3)
    rgb, xyz = b["observed"][:, :3], b["observed"][:, 3:]
    assert rgb.min() >= 0 and rgb.max() <= 1 and xyz.abs().max() < 2 and b["rendered"][:, 3:].abs().max() < 2
    assert (b["rendered"][:, :3].sum(1) > 0).eq(b["render_mask"][:, 0]).float().mean() > 0.99


def _sym_err(dataset, obj_ids, T_gt, T_hyp):
    """Rotation errors (..., ) up to each object's symmetries; T_hyp (B, ..., 4, 4), T_gt (B, 4, 4)."""
    models = ObjectModels(dataset / "models")
    return np.stack([symmetric_distance(T_gt[i, :3, :3], T_hyp[i, ..., :3, :3], models.symmetries(int(o)))
                     for i, o in enumerate(obj_ids)])


def test_ground_truth_render_matches_observed_crop(lone_objects):
    """At the GT pose, rendered and observed normalised xyz agree up to the full image's pixel size, on the 6
    views of one whole object each (``lone_objects``: unoccluded by construction, not by Bullet's chance)."""
    cfg = _cfg(lone_objects, *EXACT, "instances.min_visib_fract=0.99", "batch_size=2")
    n = 0
    for b in build_loader(cfg, num_workers=0):
        obs, ren = b["observed"][:, 3:], b["rendered"][:, 3:]
        both = (obs.abs().sum(1) > 0) & b["render_mask"][:, 0]
        np.testing.assert_allclose(b["T_hyp"].numpy(), b["T_gt"].numpy())
        for i in range(len(obs)):
            if both[i].sum() < 500:
                continue
            err = (obs[i] - ren[i]).norm(dim=0)[both[i]] * b["radius"][i]  # metres
            pixel = b["T_gt"][i, 2, 3] / b["K"][i, 0, 0]  # metres per full-image pixel at the object
            # Nearest resampling of the observed full-resolution xyz: about 0.45 px here; a one-pixel
            # misalignment between crop and render would give more than 1.
            assert float(err.median()) < 0.75 * float(pixel), b["key"][i]
            n += 1
    assert n == 6


def _count_instances(dataset, min_px, min_visib, obj_ids=None):
    n = 0
    for p in shard_files(dataset / "shards"):
        for s in read_shard(p):
            for ins in decode_sample(s)["meta"]["instances"]:
                n += (ins["px_count_visib"] >= min_px and ins["visib_fract"] >= min_visib
                      and (obj_ids is None or ins["obj_id"] in obj_ids))
    return n


def test_one_epoch_gives_one_example_per_selected_instance(dataset):
    cfg = _cfg(dataset, *EXACT, "batch_size=1", "crop_size=32", "instances.object_split=train",
               "instances.min_in_image_fract=0")
    objects = read_json(dataset / "objects.json")["objects"]
    train_ids = {int(k) for k, v in objects.items() if v["split"] == "train"}
    batches = list(build_loader(cfg, num_workers=0))
    assert {int(b["obj_id"]) for b in batches} <= train_ids
    keys = [b["key"][0] for b in batches]
    assert len(keys) == len(set(keys)) == _count_instances(dataset, 30, 0.1, train_ids)


def test_ranker_batches_group_k_hypotheses(dataset):
    (b,) = _take(build_loader(_cfg(dataset, "mode=rank", "batch_size=2"), num_workers=0), 1)
    B, K, S = 2, 5, 160
    assert tuple(b["rendered"].shape) == (B, K, 6, S, S) and tuple(b["observed"].shape) == (B, K, 6, S, S)
    assert tuple(b["T_hyp"].shape) == (B, K, 4, 4) and tuple(b["T_gt"].shape) == (B, 4, 4)
    assert tuple(b["positive"].shape) == (B, K) and b["positive"].any(dim=1).all()
    err = _sym_err(dataset, b["obj_id"], b["T_gt"].double().numpy(), b["T_hyp"].double().numpy())
    np.testing.assert_allclose(b["rot_err"].numpy(), err, atol=1e-4)
    np.testing.assert_array_equal(b["positive"].numpy(), b["rot_err"].numpy() < math.radians(10))
    flat = flatten_hypotheses(b)
    assert tuple(flat["rendered"].shape) == (B * K, 6, S, S) and tuple(flat["T_gt"].shape) == (B * K, 4, 4)
    torch.testing.assert_close(flat["T_gt"][K], b["T_gt"][1])
    # Each hypothesis has its own window (crop ratio 1.1), centred on its own translation.
    uv = torch.einsum("bkij,bkj->bki", b["K_crop"].double(), b["T_hyp"][..., :3, 3].double())
    torch.testing.assert_close(uv[..., :2] / uv[..., 2:], torch.full((B, K, 2), 79.5, dtype=torch.float64),
                               atol=1e-3, rtol=0)


def test_rendering_in_a_worker_equals_rendering_in_the_main_process(dataset):
    main = _take(build_loader(_cfg(dataset, "render.where=main"), num_workers=0), 2)
    worker = _take(build_loader(_cfg(dataset, "render.where=worker", "loader.persistent_workers=false"),
                                num_workers=1), 2)
    for a, b in zip(main, worker):
        assert a["key"] == b["key"]
        for name in ("rendered", "observed", "T_hyp", "T_gt", "radius"):
            torch.testing.assert_close(a[name], b[name], atol=0, rtol=0)


def test_config_needs_a_root():
    cfg = load_data_config()
    with pytest.raises(MissingMandatoryValue):
        build_loader(cfg)


def test_a_second_pass_is_not_a_replay(dataset):
    loader = build_loader(_cfg(dataset, "shards.resample=false", "shards.epochs=1", "batch_size=1", "crop_size=32"),
                          num_workers=0)
    first = [k for b in loader for k in b["key"]]
    second = [k for b in loader for k in b["key"]]
    assert sorted(first) == sorted(second) and first != second  # same examples, new order


def test_truncated_instances_are_left_out(dataset):
    """min_in_image_fract drops instances whose model lies mostly outside the image, and only those."""
    from training.data.examples import in_image_fraction
    from training.data.meshes import ObjectModels

    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    square = np.array([[x, y, 0.0] for x in (-0.1, 0.1) for y in (-0.1, 0.1)])
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.0]
    assert in_image_fraction(square, T, K, 64, 48) == 1.0  # corners at u = 21.5 / 41.5, v = 13.5 / 33.5
    T[0, 3] = 0.3  # shifted right: the two corners at x = +0.1 land at u = 71.5 > 63.5
    assert in_image_fraction(square, T, K, 64, 48) == 0.5
    T[2, 3] = -1.0  # behind the camera
    assert in_image_fraction(square, T, K, 64, 48) == 0.0

    models = ObjectModels(dataset / "models")
    expected, total = set(), 0
    for p in shard_files(dataset / "shards"):
        for s in read_shard(p):
            d = decode_sample(s)
            meta, (h, w) = d["meta"], d["depth"].shape[:2]
            for i, ins in enumerate(meta["instances"]):
                if ins["px_count_visib"] < 30 or ins["visib_fract"] < 0.1:
                    continue
                total += 1
                if in_image_fraction(models.load(ins["obj_id"]).vertices, ins["T_cam_obj"], meta["K"], w, h) >= 0.9:
                    expected.add(f"{s['__key__']}/{i}")
    cfg = _cfg(dataset, *EXACT, "batch_size=1", "crop_size=32", "instances.min_in_image_fract=0.9")
    keys = {b["key"][0] for b in build_loader(cfg, num_workers=0)}
    assert keys == expected and 0 < len(keys) <= total
