"""Model-based 6D pose estimation of one object in an RGB-D frame (FoundationPose's "register").

Steps (DESIGN.md "estimation"; timings reported under the names in brackets):

Defaults come from the networks' preprocessing profile (``posenet.profiles``; the refiner's export
names it, ``fpsynth`` when it names none): the rotation grid, the refinement iterations and, when the
export does not record them, the depth filters. The renderer is the backend the networks were trained
with (``input.render_backend`` of their exports). Each network's crops follow its export
(``posenet.net_input.NetInput``): crop ratio, window rule, xyz rule and render shading.

With a profile that re-centres meshes (``foundationpose``: the released code does), every mesh is rendered
and refined re-centred at its bounding-box centre ``c``; poses go in and out in the caller's mesh frame
(``T_centred = T @ [I, c]`` and back), so results, hypotheses and tracked poses are in that frame.

1. [hypotheses] Depth erosion and bilateral filter (training's filters and settings). The
   translation is the detection centre back-projected at the median filtered depth inside the
   detection: the centre of the mask's tight box (or of the box), as FoundationPose does. Rotations:
   ``geometry.rotations.viewpoint_rotations(n_views, n_inplane)`` (42 icosphere viewpoints x 12
   in-plane angles = 504); when the object's symmetries are given, rotations that are symmetric
   duplicates (symmetric geodesic distance below ``symmetry_cluster_deg``) are removed with
   ``geometry.rotations.cluster_rotations``. Each rotation with that translation is a hypothesis.
2. [refine] ``iterations`` refiner steps on every hypothesis: render the hypothesis into its
   pose-conditioned window (refiner crop ratio and input size from its export config), crop the
   observation in the same window, run the refiner, apply ``posenet.pose_update.apply_update`` with the
   refiner's own ``max_rotation``. Pairs
   go through the network in batches of ``batch_size`` (from free CUDA memory by default).
3. [select] The ranker scores all N refined hypotheses together: one group of K = N for its
   cross-hypothesis attention (``forward_features`` runs in chunks, ``forward_head`` once; see
   :func:`inference.models.rank_all`), so the scores are exactly those of one
   ``ranker(rendered[None], observed[None])`` call. The best-scoring hypothesis is returned.

Refined translations are kept at ``t_z >= radius`` (the object centre cannot be closer to the
camera than the object's own radius), so an untrained refiner cannot push a hypothesis behind the
camera.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import nn

from dataset.mesh import MeshModel
from geometry.camera import backproject
from geometry.rotations import cluster_rotations, viewpoint_rotations
from inference.inputs import (BoxFormat, InputError, check_device, check_int, check_symmetries, detection_mask,
                              load_mesh, mask_box, mesh_model)
from inference.models import auto_batch_size, check_ranker, load_network, score_group
from inference.observation import Observation, observe
from inference.render import CropRenderer
from posenet.crops import crop_windows
from posenet.depth import DepthFilterSpec
from posenet.net_input import NetInput
from posenet.pose_update import apply_update
from posenet.profiles import Profile, get_profile
from posenet.render.shading import Shading


@dataclass
class EstimateResult:
    """What :meth:`PoseEstimator.register` returns.

    Attributes:
        pose: (4, 4) float64 ``T_cam_obj`` (metres) of the best hypothesis.
        score: its ranker score (higher is better; not calibrated across objects).
        hypotheses: (N, 4, 4) every refined hypothesis, best first.
        scores: (N,) their scores, descending.
        timings: seconds per stage: ``hypotheses``, ``refine``, ``select`` and ``total``.
        t_init: (3,) the initial translation (median depth at the detection centre), metres.
    """

    pose: np.ndarray
    score: float
    hypotheses: np.ndarray
    scores: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    t_init: np.ndarray | None = None


class PoseEstimator:
    """Pose estimation (and the refine / score steps the tracker reuses) from a refiner and a ranker.

    Args:
        refiner: module with ``forward(rendered (B, 6, S, S), observed (B, 6, S, S)) -> {"dt", "w"}``
            ((B, 3) each, see ``posenet.pose_update``) and ``max_rotation`` (rad), the rotation bound of
            one step (``posenet.models.Refiner``: from its ``max_rotation_deg`` argument).
        ranker: module with ``forward_features(rendered (N, 6, S, S), observed (N, 6, S, S)) -> (N, D)``,
            ``forward_head(features (B, K, D)) -> (B, K)`` and ``forward`` = the two (``posenet.models``).
        refiner_input, ranker_input: crop size, crop ratio, normalisation, depth filters, render backend
            and profile of each network (``posenet.net_input.NetInput``).
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``: networks, renders and crops all run there.
        n_views, n_inplane: rotation grid (42 x 12 in the paper); integers >= 1; None: the profile's.
        iterations: refinement steps per hypothesis (5 in the paper); an integer >= 0 (0: rank the
            unrefined grid); None: the profile's.
        batch_size: crop pairs per network call (an integer >= 1); None: from free CUDA memory, else
            64 on the CPU.
        depth_filter: depth pre-processing; None: the refiner's training settings (its export), else the
            profile's.
        ambient: ambient fraction of headlight-shaded hypothesis renders, in [0, 1]; None: the networks' (as
            trained: their export's, else the profile's, 0.3). Shading models of other profiles ignore it.
        symmetry_cluster_deg: symmetric duplicates closer than this are removed (degrees, in [0, 360)).
        check_scale: refuse meshes with a diameter outside [5 mm, 3 m] (likely not metres).
        box_format: how a 4-number detection is read: ``"xywh"`` (BOP / COCO ``[x, y, w, h]``, the
            default) or ``"xyxy"`` (``[x0, y0, x1, y1]``).
        profile: the preprocessing profile (a name of ``posenet.profiles.PROFILES`` or a Profile); None: the
            refiner's (``refiner_input.profile``).
    """

    def __init__(self, refiner: nn.Module, ranker: nn.Module, refiner_input: NetInput, ranker_input: NetInput,
                 device: str = "cpu", n_views: int | None = None, n_inplane: int | None = None,
                 iterations: int | None = None, batch_size: int | None = None,
                 depth_filter: DepthFilterSpec | None = None, ambient: float | None = None,
                 symmetry_cluster_deg: float = 15.0,
                 check_scale: bool = True, box_format: BoxFormat = "xywh", profile: str | Profile | None = None):
        try:
            self.profile = get_profile(refiner_input.profile if profile is None else profile)
        except KeyError as exc:
            raise InputError(f"PoseEstimator: {exc.args[0]}") from None
        p = self.profile
        iterations = check_int(p.iterations if iterations is None else iterations,
                               "PoseEstimator: iterations (refiner steps per hypothesis)", 0)
        n_views = p.n_views if n_views is None else n_views
        n_inplane = p.n_inplane if n_inplane is None else n_inplane
        n_views = check_int(n_views, "PoseEstimator: n_views (icosphere viewpoints)", 1)
        n_inplane = check_int(n_inplane, "PoseEstimator: n_inplane (in-plane rotations per viewpoint)", 1)
        if batch_size is not None:
            batch_size = check_int(batch_size, "PoseEstimator: batch_size (crop pairs per network call; None: automatic)", 1)
        if ambient is not None and not 0.0 <= float(ambient) <= 1.0:
            raise InputError(f"PoseEstimator: ambient is a shading fraction in [0, 1], got {ambient!r}")
        if not 0.0 <= float(symmetry_cluster_deg) < 360.0:
            raise InputError(f"PoseEstimator: symmetry_cluster_deg must be an angle in [0, 360) degrees, "
                             f"got {symmetry_cluster_deg!r}")
        if box_format not in ("xywh", "xyxy"):
            raise InputError(f"PoseEstimator: box_format must be 'xywh' ([x, y, w, h], BOP / COCO) or 'xyxy', "
                             f"got {box_format!r}")
        device = check_device(device, "PoseEstimator: device")
        if refiner_input.render_backend != ranker_input.render_backend:
            raise InputError(f"PoseEstimator: the refiner was trained on {refiner_input.render_backend!r} renders and "
                             f"the ranker on {ranker_input.render_backend!r} renders; use networks of one training "
                             "setup")
        bound = getattr(refiner, "max_rotation", None)
        if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not bound > 0:
            raise TypeError(f"PoseEstimator: the refiner ({type(refiner).__name__}) needs max_rotation (rad, a number "
                            f"> 0), the rotation bound of its update (posenet.models.Refiner has it), got {bound!r}")
        check_ranker(ranker, "PoseEstimator")
        self.ambient = None if ambient is None else float(ambient)
        # The crop renders are shaded per network (_shading); this ambient is the full renders' (overlays, VSD).
        self.renderer = CropRenderer(device, 0.3 if self.ambient is None else self.ambient,
                                     refiner_input.render_backend)
        self.device = self.renderer.torch_device
        self.refiner = refiner.to(self.device).eval()
        self.ranker = ranker.to(self.device).eval()
        self.refiner_input, self.ranker_input = refiner_input, ranker_input
        self.max_rotation = float(refiner.max_rotation)
        self.rotations = viewpoint_rotations(n_views, n_inplane)
        self.n_views, self.n_inplane, self.iterations = n_views, n_inplane, int(iterations)
        width = float(dict(getattr(refiner, "args", None) or {}).get("width", 1.0))
        self.batch_size = batch_size if batch_size is not None else auto_batch_size(
            self.device, max(refiner_input.size, ranker_input.size), width)
        self.depth_filter = depth_filter or refiner_input.depth or p.depth
        self.symmetry_cluster = float(np.radians(symmetry_cluster_deg))
        self.check_scale, self.box_format = check_scale, box_format
        self._clustered: dict[bytes, np.ndarray] = {}
        self._render_models: dict[str, tuple[MeshModel, np.ndarray]] = {}

    @classmethod
    def from_pretrained(cls, refiner_dir: str | Path, ranker_dir: str | Path, device: str = "cpu",
                        **kwargs: Any) -> "PoseEstimator":
        """Load exported refiner and ranker folders (``posenet.export``); ``kwargs`` as the constructor."""
        device = check_device(device, "PoseEstimator.from_pretrained: device")  # before loading anything
        refiner, r_in = load_network(refiner_dir, "refiner", "cpu")
        ranker, k_in = load_network(ranker_dir, "ranker", "cpu")
        return cls(refiner, ranker, r_in, k_in, device=device, **kwargs)

    # ------------------------------------------------------------------------------ public steps

    def observe(self, rgb: ArrayLike, depth: ArrayLike, K: ArrayLike) -> Observation:
        """Validate a frame and pre-process it on the device (see :mod:`inference.observation`)."""
        return observe(rgb, depth, K, self.device, self.depth_filter)

    def mesh(self, mesh: Any) -> MeshModel:
        """A :class:`MeshModel` from ``mesh`` (trimesh, path or MeshModel), scale-checked and registered for rendering
        (re-centred when the profile says so: the returned model keeps the caller's frame)."""
        model = load_mesh(mesh, self.check_scale)
        self.render_model(model)
        return model

    def render_model(self, mesh: MeshModel) -> tuple[MeshModel, np.ndarray]:
        """``(model the hypotheses are rendered with, offset c (3,) m)``, registered once per mesh.

        With the profile's ``recenter_mesh``: the mesh with its vertices minus its bounding-box centre ``c``
        (a pose ``T`` of the mesh is ``T @ [I, c]`` of that model); otherwise the mesh itself and ``c = 0``.
        """
        if mesh.key not in self._render_models:
            if self.profile.recenter_mesh:
                c = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
                model = mesh_model(mesh.vertices - c, mesh.faces, mesh.uv, mesh.texture, mesh.vertex_colors,
                                   check_scale=False)
            else:
                c, model = np.zeros(3), mesh
            self.renderer.add(model)
            self._render_models[mesh.key] = (model, c)
        return self._render_models[mesh.key]

    def register(self, rgb: ArrayLike, depth: ArrayLike, K: ArrayLike, mask_or_bbox: ArrayLike, mesh: Any,
                 symmetries: Any = None) -> EstimateResult:
        """Estimate the pose of ``mesh`` in a frame.

        Args:
            rgb: (H, W, 3) uint8. depth: (H, W) planar depth in metres (0 = unknown). K: (3, 3).
            mask_or_bbox: (H, W) binary mask of the object (bool; integers 0 and one value such as
                0/1 or 0/255; floats only 0.0 and 1.0: threshold a soft mask first, ``mask > 0.5``;
                see :func:`inference.inputs.check_detection`), or a box of 4 numbers in
                ``box_format`` (``[x, y, w, h]`` by default).
            mesh: ``trimesh.Trimesh`` in metres, a mesh file path, or a :class:`dataset.mesh.MeshModel`.
            symmetries: optional BOP ``models_info`` entry (``symmetries_discrete`` /
                ``symmetries_continuous``, mm) or an (S, 3, 3) / (S, 4, 4) array; symmetric
                duplicate hypotheses are then removed.
        """
        t0 = self._now()
        obs = self.observe(rgb, depth, K)
        return self.register_observation(obs, mask_or_bbox, mesh, symmetries, _start=t0)

    def register_observation(self, obs: Observation, mask_or_bbox: ArrayLike, mesh: Any, symmetries: Any = None,
                             _start: float | None = None) -> EstimateResult:
        """:meth:`register` on a frame already prepared by :meth:`observe` (several objects, one frame)."""
        t0 = self._now() if _start is None else _start
        model = self.mesh(mesh)
        mask = detection_mask(mask_or_bbox, obs.shape, self.box_format)
        T, t_init = self.hypotheses(obs, mask, model, symmetries)
        t1 = self._now()
        T = self.refine(obs, [model], T, self.iterations)
        t2 = self._now()
        scores = self.score_together(obs, model, T)
        order = np.argsort(-scores, kind="stable")
        t3 = self._now()
        timings = {"hypotheses": t1 - t0, "refine": t2 - t1, "select": t3 - t2, "total": t3 - t0}
        return EstimateResult(T[order[0]].copy(), float(scores[order[0]]), T[order], scores[order], timings, t_init)

    def initial_translation(self, obs: Observation, mask: np.ndarray) -> np.ndarray:
        """(3,) metres: the centre of the detection's tight box back-projected at the median depth inside it."""
        x0, y0, x1, y1 = mask_box(mask)
        # Box edges are pixel indices with x1 exclusive; pixel centres are at integers.
        uv = np.array([0.5 * (x0 + x1 - 1.0), 0.5 * (y0 + y1 - 1.0)])
        return backproject(obs.K, uv, np.float64(obs.median_depth(mask)))

    def hypotheses(self, obs: Observation, mask: np.ndarray, mesh: MeshModel,
                   symmetries: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(T (N, 4, 4), t_init (3,))``: the rotation grid (symmetric duplicates removed) at the initial translation.

        The object's (re-centred, with ``recenter_mesh``) origin is put at ``t_init``; ``T`` is in the mesh's frame.
        """
        t = self.initial_translation(obs, mask)
        R = self._rotations(check_symmetries(symmetries))
        T = np.tile(np.eye(4), (len(R), 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = t
        return offset_poses(T, -self.render_model(mesh)[1]), t

    @torch.inference_mode()
    def refine(self, obs: Observation, meshes: Sequence[MeshModel], T: np.ndarray, iterations: int) -> np.ndarray:
        """Refined poses (N, 4, 4) after ``iterations`` refiner steps.

        ``meshes`` has one model (shared by all N) or one per pose, registered with :meth:`mesh`.
        """
        iterations = check_int(iterations, "PoseEstimator.refine: iterations", 0)
        T = np.array(T, dtype=np.float64).reshape(-1, 4, 4)
        keys, diam, c = self._per_item(meshes, len(T))
        T = offset_poses(T, c)
        for _ in range(iterations):
            for s in range(0, len(T), self.batch_size):
                sl = slice(s, s + self.batch_size)
                T[sl] = self._refine_step(obs, keys[sl], T[sl], diam[sl])
        return offset_poses(T, -c)

    @torch.inference_mode()
    def score_together(self, obs: Observation, mesh: MeshModel, T: np.ndarray) -> np.ndarray:
        """Ranker scores (N,) of N hypotheses of one object, attending across all of them (one group of K = N).

        Renders, crops and ``ranker.forward_features`` run in chunks of ``batch_size``; only the (N, D)
        features meet in ``ranker.forward_head`` (see :func:`inference.models.rank_all`).
        """
        keys, diam, c = self._per_item([mesh], len(T))
        T = offset_poses(np.asarray(T, dtype=np.float64).reshape(-1, 4, 4), c)
        feats = []
        for s in range(0, len(T), self.batch_size):
            sl = slice(s, s + self.batch_size)
            feats.append(self.ranker.forward_features(*self._pairs(obs, keys[sl], T[sl], diam[sl], self.ranker_input)))
        return score_group(self.ranker, torch.cat(feats)).float().cpu().numpy().astype(np.float64)

    @torch.inference_mode()
    def score_each(self, obs: Observation, meshes: Sequence[MeshModel], T: np.ndarray) -> np.ndarray:
        """Ranker scores (B,) of B poses scored independently (K = 1 each; e.g. B tracked objects)."""
        keys, diam, c = self._per_item(meshes, len(np.asarray(T).reshape(-1, 4, 4)))
        T = offset_poses(np.asarray(T, dtype=np.float64).reshape(-1, 4, 4), c)
        out = []
        for s in range(0, len(T), self.batch_size):
            sl = slice(s, s + self.batch_size)
            rendered, observed = self._pairs(obs, keys[sl], T[sl], diam[sl], self.ranker_input)
            out.append(self.ranker(rendered[:, None], observed[:, None])[:, 0].float().cpu())
        return torch.cat(out).numpy().astype(np.float64)

    # ------------------------------------------------------------------------------ internals

    def _refine_step(self, obs: Observation, keys: list[str], T: np.ndarray, diam: np.ndarray) -> np.ndarray:
        rendered, observed = self._pairs(obs, keys, T, diam, self.refiner_input)
        out = self.refiner(rendered, observed)
        R_new, t_new = apply_update(torch.as_tensor(T[:, :3, :3]), torch.as_tensor(T[:, :3, 3]),
                                    out["dt"].double().cpu(), out["w"].double().cpu(),
                                    torch.as_tensor(0.5 * diam), self.max_rotation)
        T_new = T.copy()
        T_new[:, :3, :3] = R_new.numpy()
        T_new[:, :3, 3] = t_new.numpy()
        T_new[:, 2, 3] = np.maximum(T_new[:, 2, 3], 0.5 * diam)  # the centre cannot be nearer than the radius
        return T_new

    def _pairs(self, obs: Observation, keys: list[str], T: np.ndarray, diam: np.ndarray,
               net: NetInput) -> tuple[torch.Tensor, torch.Tensor]:
        """(rendered, observed) network inputs (N, 6, S, S) for poses T (of the render models) in their windows."""
        boxes, K_crop = crop_windows(T[:, :3, 3], obs.K, diam, net.crop_ratio, net.size, net.window)
        radius = torch.as_tensor(0.5 * diam, dtype=torch.float32, device=self.device)
        t = torch.as_tensor(T[:, :3, 3], dtype=torch.float32, device=self.device)
        rendered = self.renderer.render_inputs(keys, T, K_crop, net.size, radius, xyz=net.xyz_rule,
                                               shading=self._shading(net))
        observed = obs.crops(boxes, net.size, t, radius, rule=net.xyz_rule)
        return net.normalise(rendered), net.normalise(observed)

    def _shading(self, net: NetInput) -> Shading:
        """The shading of a network's hypothesis renders: as trained (export, else profile), ``ambient`` if given."""
        shading = net.shading or self.profile.shading
        if shading.model == "headlight" and self.ambient is not None:
            return Shading("headlight", self.ambient)
        return shading

    def _per_item(self, meshes: Sequence[MeshModel], n: int) -> tuple[list[str], np.ndarray, np.ndarray]:
        """(render-model keys (n,), diameters (n,) m, offsets c (n, 3) m) for one mesh for all n poses or one each."""
        if len(meshes) not in (1, n):
            raise ValueError(f"give one mesh for all {n} poses or one per pose, got {len(meshes)}")
        ms = list(meshes) * n if len(meshes) == 1 else list(meshes)
        models = {m.key: self.render_model(m) for m in dict.fromkeys(ms)}
        return ([models[m.key][0].key for m in ms], np.array([m.diameter for m in ms], dtype=np.float64),
                np.array([models[m.key][1] for m in ms], dtype=np.float64).reshape(-1, 3))

    def _rotations(self, symmetries: np.ndarray | None) -> np.ndarray:
        if symmetries is None:
            return self.rotations
        key = np.ascontiguousarray(symmetries).tobytes()
        if key not in self._clustered:
            self._clustered[key] = cluster_rotations(self.rotations, self.symmetry_cluster, symmetries)
        return self.rotations[self._clustered[key]]

    def _now(self) -> float:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return time.perf_counter()


def offset_poses(T: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``T @ [I, c]`` for poses (N, 4, 4) and offsets (N, 3) or (3,) m: the pose of the mesh moved by ``-c``
    (re-centred at ``c``) from the pose ``T`` of the mesh; ``offset_poses(., -c)`` undoes it. A copy."""
    out = np.array(T, dtype=np.float64)
    out[:, :3, 3] += np.einsum("nij,nj->ni", out[:, :3, :3], np.broadcast_to(np.asarray(c, np.float64), (len(out), 3)))
    return out
