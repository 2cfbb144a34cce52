"""One decoded view -> training examples, one per selected visible instance.

Per view (all instances of the view at once, so the depth filters and kornia crops run batched):

1. select instances (:class:`InstanceFilter`: visib_fract, visible pixel count, GT depth, obj ids);
2. erode and bilateral-filter the observed depth (:class:`posenet.depth.DepthFilterSpec`), back-project
   it to a camera-frame xyz map;
3. draw the hypotheses of each instance (:class:`HypothesisSpec`: 1 for the refiner, K for the
   ranker) and their pose-conditioned windows (:mod:`posenet.crops`);
4. crop RGB (bilinear) and xyz (nearest) into every window, augment (:mod:`training.data.augment`),
   normalise xyz by the hypothesis translation and the object radius;
5. measure each hypothesis' rotation error to the ground truth, up to symmetry.

Refiner targets are not made here: they depend on the refiner's rotation bound, so the training stage
computes them from ``T_hyp``, ``T_gt`` and ``radius`` with :func:`posenet.pose_update.targets` and the
network it trains (``training.stages``).

An example is a dict of CPU tensors (H = hypotheses per example, S = crop size)::

    key          str     "{scene:06d}_{view:06d}/{instance index in meta}"
    obj_id       int
    T_gt         (4, 4)     float32  ground-truth T_cam_obj, metres
    K            (3, 3)     float32  full-image intrinsics
    T_hyp        (H, 4, 4)  float32  hypotheses T_cam_obj
    K_crop       (H, 3, 3)  float32  intrinsics of each crop window (S x S)
    box          (H, 4)     float32  window (x0, y0, x1, y1) in full-image pixels
    obs_rgb      (H, 3, S, S) uint8  observed RGB crop (augmented)
    obs_xyz      (H, 3, S, S) float16 observed normalised xyz crop
    rot_err      (H,)       float32  rotation error to GT, radians, up to symmetry
    radius       float      metres;  visib_fract  float

(uint8 / float16 keep the shuffle buffer small; :func:`training.data.batch.collate` turns them into
float32.)
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np
import torch
from numpy.typing import ArrayLike

from dataset.shards import decode_sample
from geometry.camera import project
from geometry.rotations import symmetric_distance
from training.data.augment import AugmentSpec, augment_crops
from posenet.crops import XYZ_CLIP, WindowRule, XyzRule, crop_windows, depth_to_xyz_map, warp_crops
from posenet.depth import DepthFilterSpec
from training.data.meshes import ObjectModels
from training.data.perturb import PerturbSpec, perturb_pose, rank_hypotheses
from training.data.view_cache import ViewCache

Mode = Literal["refine", "rank"]

IN_IMAGE_POINTS = 256
"""Model vertices per object used to measure truncation (:attr:`InstanceFilter.min_in_image_fract`)."""


def in_image_fraction(points: ArrayLike, T_cam_obj: ArrayLike, K: ArrayLike, width: int, height: int) -> float:
    """Share of object points (P, 3) that land inside a ``width`` x ``height`` image at ``T_cam_obj``
    (points behind the camera count as outside); pixel centres at integers, so the image spans
    [-0.5, width - 0.5] x [-0.5, height - 0.5]."""
    T = np.asarray(T_cam_obj, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    front = pts[:, 2] > 1e-6
    if not front.any():
        return 0.0
    uv = project(K, pts[front])
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= height - 0.5)
    return float(inside.sum() / len(pts))


@dataclass(frozen=True)
class InstanceFilter:
    """Which labelled instances of a view become examples.

    Attributes:
        min_visib_fract: smallest visible fraction (meta ``visib_fract``), [0, 1].
        min_px_count_visib: fewest visible pixels (meta ``px_count_visib``).
        min_depth: smallest GT ``t_z`` in metres (keeps perturbed hypotheses in front of the camera).
        obj_ids: allowed obj ids (e.g. the objects of one split); None: all.
        max_per_view: at most this many instances per view, chosen at random; None: all.
        min_in_image_fract: smallest share of the object's model points (up to :data:`IN_IMAGE_POINTS`
            vertices) that project inside the image at the GT pose: a test of truncation alone, stricter than
            ``visib_fract`` (BOP's, whose ``px_count_all`` counts the silhouette beyond the image border too, so
            it already falls with truncation and occlusion together); an object mostly outside the image shows
            too little for its pose to be learned; 0 keeps everything.

    A view of a split shard (``dataset_tools.py split --shards``: ``splits/{train,val}/``) names the instances
    of its split in ``meta["split_instances"]``; only those are candidates (the others stay in the view as
    labelled occluders), so training on ``splits/train`` never trains on a val object.
    """

    min_visib_fract: float = 0.1
    min_px_count_visib: int = 100
    min_depth: float = 0.1
    obj_ids: frozenset[int] | None = None
    max_per_view: int | None = None
    min_in_image_fract: float = 0.0

    def select(self, meta: dict[str, Any], rng: np.random.Generator, image_size: tuple[int, int] | None = None,
               points: Callable[[int], np.ndarray] | None = None) -> list[int]:
        """Indices into ``meta["instances"]``, ascending: the label tests, a random subset when ``max_per_view``
        binds, then the in-image test. ``image_size`` (width, height) px and ``points(obj_id) -> (P, 3)`` model
        points (m, :func:`in_image_points`) are needed when ``min_in_image_fract > 0``."""
        keep = self._by_labels(meta)
        if self.max_per_view is not None and len(keep) > self.max_per_view:
            keep = sorted(rng.choice(keep, size=self.max_per_view, replace=False).tolist())
        return self._in_image(meta, keep, image_size, points)

    def count(self, meta: dict[str, Any], image_size: tuple[int, int] | None = None,
              points: Callable[[int], np.ndarray] | None = None) -> int:
        """How many instances of a view pass every test, at most ``max_per_view`` (no randomness: for counting
        examples, e.g. ``training.trainer.dataset_stats.estimate_steps_per_epoch``)."""
        n = len(self._in_image(meta, self._by_labels(meta), image_size, points))
        return min(n, self.max_per_view) if self.max_per_view is not None else n

    def _by_labels(self, meta: dict[str, Any]) -> list[int]:
        split = meta.get("split_instances")
        split = None if split is None else {int(i) for i in split}
        return [i for i, ins in enumerate(meta["instances"])
                if (split is None or i in split)
                and ins["visib_fract"] >= self.min_visib_fract
                and ins["px_count_visib"] >= self.min_px_count_visib
                and ins["T_cam_obj"][2][3] >= self.min_depth
                and (self.obj_ids is None or int(ins["obj_id"]) in self.obj_ids)]

    def _in_image(self, meta: dict[str, Any], keep: list[int], image_size: tuple[int, int] | None,
                  points: Callable[[int], np.ndarray] | None) -> list[int]:
        if not keep or self.min_in_image_fract <= 0:
            return keep
        if image_size is None or points is None:
            raise ValueError("InstanceFilter: min_in_image_fract > 0 needs the image size and the model points")
        K = np.asarray(meta["K"], dtype=np.float64)
        ins = meta["instances"]
        return [i for i in keep if in_image_fraction(points(int(ins[i]["obj_id"])), ins[i]["T_cam_obj"], K,
                                                     *image_size) >= self.min_in_image_fract]


def in_image_points(vertices: ArrayLike) -> np.ndarray:
    """Up to :data:`IN_IMAGE_POINTS` of a model's vertices (P, 3), object frame, metres (an even subsample):
    the points :attr:`InstanceFilter.min_in_image_fract` measures truncation with."""
    v = np.asarray(vertices, dtype=np.float64)
    return v[np.linspace(0, len(v) - 1, min(len(v), IN_IMAGE_POINTS)).astype(int)]


@dataclass(frozen=True)
class HypothesisSpec:
    """How hypotheses and windows are drawn.

    Attributes:
        mode: ``"refine"`` (one hypothesis per example) or ``"rank"`` (``num_hypotheses``).
        perturb: noise around the ground truth.
        crop_ratio: window side / projected diameter (1.2 refine, 1.1 rank in the paper).
        crop_size: crop side S, pixels (160).
        num_hypotheses: K for the ranker (5 in the paper); must be 1 for the refiner.
        positive_angle: radians; ranker hypotheses closer than this to GT count as positives.
        min_positive: the ranker gets at least this many positives per example (0: no guarantee).
        window: how the windows' boxes are drawn (the preprocessing profile's, ``posenet.crops.WindowRule``).
    """

    mode: Mode = "refine"
    perturb: PerturbSpec = field(default_factory=PerturbSpec)
    crop_ratio: float = 1.2
    crop_size: int = 160
    num_hypotheses: int = 1
    positive_angle: float = float(np.deg2rad(10.0))
    min_positive: int = 1
    window: WindowRule = WindowRule()

    def __post_init__(self) -> None:
        if self.mode not in ("refine", "rank"):
            raise ValueError(f"HypothesisSpec.mode must be 'refine' or 'rank', got {self.mode!r}")
        if self.mode == "refine" and self.num_hypotheses != 1:
            raise ValueError(f"HypothesisSpec: the refiner uses one hypothesis per example, got {self.num_hypotheses}")
        if self.num_hypotheses < 1 or self.crop_size < 8 or self.crop_ratio <= 0:
            raise ValueError(f"HypothesisSpec: need num_hypotheses >= 1, crop_size >= 8, crop_ratio > 0; got "
                             f"{self.num_hypotheses}, {self.crop_size}, {self.crop_ratio}")

    def draw(self, T_gt: np.ndarray, rng: np.random.Generator, symmetries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(hypotheses (H, 4, 4), rotation errors (H,) rad) for one instance."""
        if self.mode == "rank":
            return rank_hypotheses(T_gt, self.num_hypotheses, self.perturb, rng, self.positive_angle,
                                   self.min_positive, symmetries)
        T = perturb_pose(T_gt, self.perturb, rng, 1)
        return T, symmetric_distance(T_gt[:3, :3], T[:, :3, :3], symmetries)


class ExampleMaker:
    """Turns decoded views (``dataset.shards.decode_sample`` dicts) into examples (module docstring).

    ``xyz`` is the normalised-xyz rule (the profile's, :class:`posenet.crops.XyzRule`); None: whole-pixel zeroing at
    ``clip``. ``cache``: where each view's RGB and filtered depth are kept once made (by ``__url__`` and
    ``__key__``); a view that holds them already as ``prepared`` (:meth:`decode`) skips both.
    """

    def __init__(self, models: ObjectModels, hypotheses: HypothesisSpec, instances: InstanceFilter | None = None,
                 depth: DepthFilterSpec | None = None, augment: AugmentSpec | None = None, clip: float = XYZ_CLIP,
                 xyz: XyzRule | None = None, cache: ViewCache | None = None):
        self.models = models
        self.hyp = hypotheses
        self.instances = instances or InstanceFilter()
        self.depth = depth or DepthFilterSpec()
        self.augment = augment or AugmentSpec(enabled=False)
        self.xyz = xyz or XyzRule(float(clip))
        self.clip = self.xyz.clip
        self.cache = cache
        if self.instances.min_depth <= self.hyp.perturb.trans_max[2]:
            raise ValueError(f"instance filter min_depth ({self.instances.min_depth} m) must exceed the z "
                             f"perturbation ({self.hyp.perturb.trans_max[2]} m) so hypotheses stay in front of "
                             "the camera")
        self._symmetries: dict[int, np.ndarray] = {}
        self._point_cache: dict[int, np.ndarray] = {}

    def _sym(self, obj_id: int) -> np.ndarray:
        if obj_id not in self._symmetries:
            self._symmetries[obj_id] = self.models.symmetries(obj_id)
        return self._symmetries[obj_id]

    def _points(self, obj_id: int) -> np.ndarray:
        """The model's :func:`in_image_points` (P, 3), cached per obj_id."""
        if obj_id not in self._point_cache:
            self._point_cache[obj_id] = in_image_points(self.models.load(obj_id).vertices)
        return self._point_cache[obj_id]

    def decode(self, sample: dict[str, Any]) -> dict[str, Any]:
        """A byte sample's view: from the cache, only its meta (and ``prepared``: RGB, filtered depth), else all of
        it decoded (``dataset.shards.decode_sample``)."""
        hit = None if self.cache is None else self.cache.get((sample.get("__url__"), sample.get("__key__")))
        if hit is None:
            return decode_sample(sample)
        return {"__key__": sample["__key__"], "meta": json.loads(sample["meta.json"]), "prepared": hit}

    def _prepared(self, view: dict[str, Any]) -> tuple[np.ndarray, torch.Tensor]:
        """The view's RGB (H, W, 3) uint8 and filtered depth (H, W), made once per view and process with a cache."""
        if "prepared" in view:
            return view["prepared"]
        rgb, depth = view["rgb"], self.depth.apply(torch.tensor(view["depth"], dtype=torch.float32))
        if self.cache is not None:
            self.cache.put((view.get("__url__"), view["__key__"]), rgb, depth)
        return rgb, depth

    def __call__(self, view: dict[str, Any], rng: np.random.Generator) -> list[dict[str, Any]]:
        meta = view["meta"]
        h, w = np.shape(view["prepared"][1] if "prepared" in view else view["depth"])[:2]
        chosen = self.instances.select(meta, rng, (w, h), self._points)
        K = np.asarray(meta["K"], dtype=np.float64)
        if not chosen:
            return []
        S, H = self.hyp.crop_size, self.hyp.num_hypotheses
        insts = [meta["instances"][i] for i in chosen]
        obj_ids = [int(ins["obj_id"]) for ins in insts]
        T_gt = np.asarray([ins["T_cam_obj"] for ins in insts], dtype=np.float64)  # (N, 4, 4)
        drawn = [self.hyp.draw(T, rng, self._sym(o)) for T, o in zip(T_gt, obj_ids)]
        T_hyp = np.stack([d[0] for d in drawn])  # (N, H, 4, 4)
        rot_err = np.stack([d[1] for d in drawn])  # (N, H)
        diam = np.repeat([self.models.diameter(o) for o in obj_ids], H)
        radius = 0.5 * diam
        flat_T = T_hyp.reshape(-1, 4, 4)
        boxes, K_crop = crop_windows(flat_T[:, :3, 3], K, diam, self.hyp.crop_ratio, S, self.hyp.window)

        rgb_u8, depth = self._prepared(view)
        xyz_full = depth_to_xyz_map(depth, K)
        rgb_full = torch.tensor(rgb_u8).permute(2, 0, 1).float() / 255.0
        rgb = warp_crops(rgb_full, boxes, S, "bilinear")
        xyz = warp_crops(xyz_full, boxes, S, "nearest")
        rgb, xyz = augment_crops(rgb, xyz, K_crop, self.augment, rng)
        xyz = self.xyz.apply(xyz, torch.as_tensor(flat_T[:, :3, 3], dtype=torch.float32),
                             torch.as_tensor(radius, dtype=torch.float32))

        rgb8 = (rgb * 255.0).round_().clamp_(0, 255).to(torch.uint8).reshape(len(chosen), H, 3, S, S)
        xyz16 = xyz.to(torch.float16)
        # Values just below the clip can round up to it in float16: zero those too, as normalize_xyz does.
        beyond = xyz16.abs() >= self.clip
        xyz16 = xyz16.masked_fill(beyond if self.xyz.per_component else beyond.any(dim=1, keepdim=True), 0.0)
        xyz16 = xyz16.reshape(len(chosen), H, 3, S, S)

        def f32(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(a, dtype=torch.float32)

        Kt, boxes_t, Kc = f32(K), f32(boxes).reshape(-1, H, 4), f32(K_crop).reshape(-1, H, 3, 3)
        return [{"key": f"{view['__key__']}/{idx}", "obj_id": obj_ids[n], "T_gt": f32(T_gt[n]), "K": Kt,
                 "T_hyp": f32(T_hyp[n]), "K_crop": Kc[n], "box": boxes_t[n], "obs_rgb": rgb8[n], "obs_xyz": xyz16[n],
                 "rot_err": f32(rot_err[n]), "radius": float(radius[n * H]),
                 "visib_fract": float(insts[n]["visib_fract"])}
                for n, idx in enumerate(chosen)]
