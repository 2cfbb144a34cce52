"""Stand-in networks and a synthetic scene for the inference tests.

* :class:`ICPRefiner`: a refiner with the network's interface whose output is the rigid correction
  found by point-to-point ICP between the rendered and the observed normalised xyz crops. In the
  normalised frame the hypothesis' object origin is at 0, so the ICP motion ``q = R p + d`` is the
  refiner's update exactly: ``dt = d`` (object radii) and ``tanh(w) * max_rot = log(R)``.
* :class:`AgreementRanker`: scores each (rendered, observed) pair by how well the xyz crops agree; a
  ranker design of its own with the two levels every ranker has (``forward_features``, ``forward_head``).
* :func:`scene`: an asymmetric coloured mesh rendered with ``geometry.render.MeshRenderer``.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree
from torch import nn

from geometry.render import MeshRenderer
from posenet.pose_update import so3_exp, so3_log

PAPER_MAX_ROTATION = math.radians(20.0)
"""The paper's rotation bound (a refiner built with max_rotation_deg=20 has it as ``max_rotation``)."""


def _kabsch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, d minimising sum |R p + d - q|^2 over matched rows of P, Q (M, 3)."""
    mp, mq = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((P - mp).T @ (Q - mq))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, mq - R @ mp


def icp(P: np.ndarray, Q: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R, d) with ``R P + d ~ Q``: each observed point q is matched to its nearest moved rendered point."""
    R, d = np.eye(3), np.zeros(3)
    if len(P) < 3 or len(Q) < 3:
        return R, d
    tree = cKDTree(P)
    for _ in range(iterations):
        _, idx = tree.query((Q - d) @ R)  # nearest of R p + d to q  <=>  nearest p to R^T (q - d)
        R, d = _kabsch(P[idx], Q)
    return R, d


class ICPRefiner(nn.Module):
    """forward(rendered (B, 6, S, S), observed (B, 6, S, S)) -> {"dt", "w"} from ICP on the xyz channels."""

    def __init__(self, inner: int = 15, max_rendered: int = 4000, max_observed: int = 500,
                 max_rotation: float = PAPER_MAX_ROTATION):
        super().__init__()
        self.inner, self.max_rotation = inner, max_rotation
        self.max_rendered, self.max_observed = max_rendered, max_observed  # dense targets, sparse queries
        self.calls = 0

    def forward(self, rendered: torch.Tensor, observed: torch.Tensor) -> dict[str, torch.Tensor]:
        self.calls += 1
        dts, ws = [], []
        for r, o in zip(rendered.double().cpu().numpy(), observed.double().cpu().numpy()):
            R, d = icp(_points(r[3:], self.max_rendered), _points(o[3:], self.max_observed), self.inner)
            rotvec = so3_log(torch.as_tensor(R)).numpy()
            dts.append(d)
            ws.append(np.arctanh(np.clip(rotvec / self.max_rotation, -1 + 1e-6, 1 - 1e-6)))
        return {"dt": torch.tensor(np.array(dts), dtype=torch.float32), "w": torch.tensor(np.array(ws), dtype=torch.float32)}


def _points(xyz: np.ndarray, max_points: int) -> np.ndarray:
    pts = xyz.reshape(3, -1).T
    pts = pts[(pts != 0).any(1)]
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    return pts


class AgreementRanker(nn.Module):
    """forward(rendered (B, K, 6, S, S), observed (B, K, 6, S, S)) -> (B, K): minus the mean xyz disagreement.

    Over pixels where either crop has a point: |rendered - observed| (object radii, capped at 1),
    1 where only one of them has a point.
    """

    def forward(self, rendered: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
        B, K = rendered.shape[:2]
        return self.forward_head(self.forward_features(rendered.flatten(0, 1), observed.flatten(0, 1)).reshape(B, K, 1))

    def forward_features(self, rendered: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
        """(N, 1): the mean disagreement of each pair (N, 6, S, S) x 2."""
        r, o = rendered[:, 3:], observed[:, 3:]
        rv, ov = (r != 0).any(1), (o != 0).any(1)
        diff = (r - o).norm(dim=1).clamp(max=1.0)
        cost = torch.where(rv & ov, diff, torch.ones_like(diff))
        union = (rv | ov).float()
        return ((cost * union).sum((-1, -2)) / union.sum((-1, -2)).clamp(min=1.0))[:, None]

    def forward_head(self, features: torch.Tensor) -> torch.Tensor:
        """(B, K, 1) disagreements -> scores (B, K), higher is better (no coupling across hypotheses)."""
        return -features[..., 0]


def asymmetric_mesh() -> trimesh.Trimesh:
    """An L-shaped block with a side bump, about 10 cm across, vertex-coloured by position (metres)."""
    a = trimesh.creation.box((0.08, 0.05, 0.03))
    b = trimesh.creation.box((0.03, 0.03, 0.04))
    b.apply_translation((0.025, 0.01, 0.03))
    c = trimesh.creation.box((0.02, 0.02, 0.02))
    c.apply_translation((-0.03, -0.03, 0.0))
    m = trimesh.util.concatenate([a, b, c])
    m.apply_translation(-m.bounds.mean(axis=0))
    lo, hi = m.bounds
    m.visual.vertex_colors = np.concatenate(
        [((m.vertices - lo) / (hi - lo) * 200 + 30).astype(np.uint8), np.full((len(m.vertices), 1), 255, np.uint8)], 1)
    return m


K_TEST = np.array([[440.0, 0.0, 159.5], [0.0, 440.0, 119.5], [0.0, 0.0, 1.0]])
W_TEST, H_TEST = 320, 240


def render_frames(meshes: list[trimesh.Trimesh], poses: np.ndarray, K: np.ndarray = K_TEST,
                  size: tuple[int, int] = (W_TEST, H_TEST)) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """(rgb uint8, depth float32 m, visible masks) of the meshes at ``poses`` (one per mesh), composited by depth."""
    w, h = size
    ren = MeshRenderer("cpu")
    for i, m in enumerate(meshes):
        ren.add_mesh(i, m.vertices, m.faces, vertex_colors=m.visual.vertex_colors)
    out = ren.render(list(range(len(meshes))), np.asarray(poses), K, w, h, outputs=("depth", "rgb", "mask"))
    d = np.where(out["mask"], out["depth"], np.inf)
    front = d.argmin(0)
    depth = np.where(np.isfinite(d.min(0)), d.min(0), 0).astype(np.float32)
    rgb = np.take_along_axis(out["rgb"], front[None, ..., None], 0)[0]
    masks = [(front == i) & out["mask"][i] for i in range(len(meshes))]
    return (rgb * 255).round().astype(np.uint8), depth, masks


def pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def small_rotation(axis, deg: float) -> np.ndarray:
    v = torch.tensor(np.asarray(axis, float) / np.linalg.norm(axis) * math.radians(deg))
    return so3_exp(v).numpy()


def write_bop_dataset(root, meshes: list[trimesh.Trimesh], poses: np.ndarray, K: np.ndarray = K_TEST,
                      size: tuple[int, int] = (W_TEST, H_TEST), symmetries: list[dict] | None = None):
    """A BOP dataset of one scene whose views are frames: ``poses`` (F, M, 4, 4) of the M meshes (obj ids 1..M).

    Written with the project's BOP writers (models in mm, PNG RGB, uint16 depth at 0.1 mm), so the
    evaluation reads it back exactly as a generated dataset.
    """
    from pathlib import Path

    from dataset.bop import write_bop_scene
    from dataset.models import models_info_entry, write_models_info
    from dataset.ply import write_ply_model

    root = Path(root)
    (root / "models").mkdir(parents=True, exist_ok=True)
    entries = {}
    for i, m in enumerate(meshes, start=1):
        write_ply_model(root / "models" / f"obj_{i:06d}.ply", m.vertices, m.faces,
                        vertex_colors=np.asarray(m.visual.vertex_colors)[:, :3])
        entries[i] = models_info_entry(m.vertices, (symmetries or [None] * len(meshes))[i - 1])
    write_models_info(root / "models", entries)
    write_bop_scene(root / "scenes" / "000000", bop_views(meshes, range(1, len(meshes) + 1), poses, K, size),
                    rgb_format="png")
    return root


def bop_views(meshes: list[trimesh.Trimesh], obj_ids, poses: np.ndarray, K: np.ndarray = K_TEST,
              size: tuple[int, int] = (W_TEST, H_TEST)) -> list[dict]:
    """The views (``dataset.bop`` writer format) of ``poses`` (F, M, 4, 4) of the M meshes labelled ``obj_ids``,
    rendered by :func:`render_frames`; every instance counts as fully visible (``visib_fract`` 1, its box both
    ``bbox_obj`` and ``bbox_visib``)."""
    views = []
    for f, P in enumerate(poses):
        rgb, depth, masks = render_frames(meshes, P, K, size)
        inst = np.zeros(depth.shape, np.uint16)
        instances = []
        for i, (obj_id, m) in enumerate(zip(obj_ids, masks)):
            inst[m] = i + 1
            ys, xs = np.nonzero(m)
            box = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]
            instances.append({"obj_id": int(obj_id), "T_cam_obj": P[i], "bbox_obj": box, "bbox_visib": box,
                              "px_count_all": int(m.sum()), "px_count_valid": int(m.sum()),
                              "px_count_visib": int(m.sum()), "visib_fract": 1.0, "mask": m, "mask_visib": m})
        views.append({"view_id": f, "width": size[0], "height": size[1], "K": K, "T_world_cam": np.eye(4),
                      "rgb": rgb, "depth": depth, "inst": inst, "instances": instances})
    return views
