"""Fitting the neural object field to the reference views (FoundationPose, paper Sec. 3.2, with two additions).

Every step draws rays through reference pixels (``rays`` of them, ``object_fraction`` through the object's mask
with valid depth, the rest through background pixels near it) and points of the cube, and minimises, with the
paper's weights, in metres (``Omega`` the truncated SDF, ``lambda`` the truncation, ``d_D`` the observed depth and
``d_x`` a sample's depth, both as distances along the ray):

* near-surface (weight 1000): ``(Omega - (d_D - d_x))^2`` at samples in the band ``[d_D - lambda, d_D + 0.5 lambda]``;
* empty space (weight 1): ``|Omega - lambda|`` at samples in front of the band;
* colour (weight 100): ``|c - c_obs|^2``, ``c`` the colours of the band samples weighted by
  ``sigmoid(alpha Omega) sigmoid(-alpha Omega)`` (only the band is integrated). Ours: the weights, normals and
  geometry features are detached, so the colour trains the appearance network only: measured here, its
  gradients through the shared geometry MLP kept the surface from forming (after 150 steps 18 % of points 3 mm
  inside the true surface were inside the field, against 98 % with them detached). The mesh's colours come from
  the views anyway; the appearance network colours what no view saw;
* eikonal (weight 0.01): ``(|grad Omega| - 1)^2`` at the colour samples (0.1 slowed the surface down likewise);
* background rays (weight 1, as the released code's free-space loss): ``relu(-Omega)`` along rays outside the mask
  (and outside other objects' pixels, ``References.occluder``, behind which the object may be hidden);
* carved hull (weight 10; ours): ``relu(Omega)`` at cube points every view sees behind the observed surface and
  ``relu(-Omega)`` at points some view sees as empty (``posenet.modelfree.normalize.carve``). The paper's losses
  say nothing about the object's unobserved interior; this keeps the zero level set closed around it.

All of it is torch on one device (CPU or CUDA); randomness comes from a ``torch.Generator`` seeded by ``seed``.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch

from posenet.modelfree.field import ObjectField, cosine_factor, parameter_groups
from posenet.modelfree.normalize import INSIDE, Normaliser, carve, device_views
from posenet.modelfree.references import References

__all__ = ["FieldSettings", "fit_field", "new_field"]

Progress = Callable[[int, int, dict], None]


@dataclass(frozen=True)
class FieldSettings:
    """How the field is trained (defaults: the paper's where it gives them).

    Attributes:
        steps: optimisation steps (the paper: about 2000). 500 here: on the benchmark mugs more steps bought little
            for their time (docs/performance.md, "Model-free reconstruction").
        rays: rays per step (the paper: 2048).
        object_fraction: share of the rays through the object's mask with valid depth (the rest: background).
        free_samples: samples per object ray in front of the band (and per background ray).
        band_samples: samples per object ray in the band around the observed depth.
        colour_rays: object rays per step whose colour is rendered (their band samples also get the eikonal term).
        hull_points: cube points per step labelled by carving.
        truncation: lambda, metres (the paper: 0.01).
        alpha: sharpness of the colour weights, per metre of SDF.
        lr_grid, lr_mlp: Adam learning rates of the grids and the MLPs (cosine decay to 10 %).
        w_surface, w_empty, w_colour, w_eikonal, w_background, w_hull: loss weights.
        resolutions, features, width: the field (:class:`posenet.modelfree.field.ObjectField`).
        seed: the sampling and initialisation seed.
    """

    steps: int = 500
    rays: int = 512
    object_fraction: float = 0.75
    free_samples: int = 8
    band_samples: int = 8
    colour_rays: int = 128
    hull_points: int = 2048
    truncation: float = 0.01
    alpha: float = 1000.0
    lr_grid: float = 1e-2
    lr_mlp: float = 5e-3
    w_surface: float = 1000.0
    w_empty: float = 1.0
    w_colour: float = 100.0
    w_eikonal: float = 0.01
    w_background: float = 1.0
    w_hull: float = 10.0
    resolutions: tuple[int, ...] = (16, 32, 64, 128)
    features: int = 2
    width: int = 64
    seed: int = 0

    def to_json(self) -> dict:
        d = asdict(self)
        d["resolutions"] = list(self.resolutions)
        return d


class _Rays:
    """Every usable reference pixel as a ray in the normalised cube, on the device.

    ``o`` (N, 3) camera centres and ``d`` (N, 3) directions with x_norm(z) = o + z d for planar depth z (metres);
    ``norm`` (P,) the ray length per metre of planar depth (metres); object pixels carry their depth and colour.
    """

    def __init__(self, refs: References, norm: Normaliser, device: torch.device, margin: float = 0.25):
        from scipy.ndimage import binary_erosion

        obj_v, obj_px, bg_v, bg_px = [], [], [], []
        h, w = refs.shape
        occ = refs.occluders()
        for n in range(len(refs)):
            m = refs.mask[n]
            inner = binary_erosion(m, iterations=1)
            ys, xs = np.nonzero(m)
            y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
            my, mx = int(margin * (y1 - y0)) + 2, int(margin * (x1 - x0)) + 2
            box = np.zeros_like(m)
            box[max(0, y0 - my):min(h, y1 + my), max(0, x0 - mx):min(w, x1 + mx)] = True
            obj = np.flatnonzero(inner & (refs.depth[n] > 0))
            bg = np.flatnonzero(box & ~m & ~occ[n])  # not through other objects: the object may be behind them
            obj_v.append(np.full(len(obj), n)), obj_px.append(obj)
            bg_v.append(np.full(len(bg), n)), bg_px.append(bg)
        self.device = device
        self.obj = self._rays(refs, norm, np.concatenate(obj_v), np.concatenate(obj_px), with_obs=True)
        self.bg = self._rays(refs, norm, np.concatenate(bg_v), np.concatenate(bg_px), with_obs=False)

    def _rays(self, refs: References, norm: Normaliser, views: np.ndarray, px: np.ndarray, with_obs: bool) -> dict:
        h, w = refs.shape
        v, u = np.divmod(px, w)
        pix = np.stack([u, v, np.ones_like(u)], -1).astype(np.float64)
        Kinv = np.linalg.inv(refs.K[views])
        d_cam = np.einsum("nij,nj->ni", Kinv, pix)  # z = 1
        R = refs.T_cam_ref[views, :3, :3]
        t = refs.T_cam_ref[views, :3, 3]
        centre = -np.einsum("nji,nj->ni", R, t)
        d_ref = np.einsum("nji,nj->ni", R, d_cam)
        out = {"o": (centre - norm.centre) / norm.scale, "d": d_ref / norm.scale,
               "norm": np.linalg.norm(d_cam, axis=-1)}
        if with_obs:
            out["depth"] = refs.depth[views, v, u]
            out["rgb"] = refs.rgb[views, v, u].astype(np.float64) / 255.0
        near, far = _cube_hits(out["o"], out["d"])
        out["near"], out["far"] = near, far
        return {k: torch.as_tensor(a, dtype=torch.float32, device=self.device) for k, a in out.items()}

    def draw(self, which: str, n: int, gen: torch.Generator) -> dict:
        rays = self.obj if which == "obj" else self.bg
        total = len(rays["o"])
        idx = torch.randint(total, (n,), generator=gen, device=gen.device).to(self.device)
        return {k: a[idx] for k, a in rays.items()}


def _cube_hits(o: np.ndarray, d: np.ndarray, bound: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(near, far) planar depths (metres) where rays o + z d enter and leave [-bound, bound]^3 (slab method);
    near >= 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
    t0, t1 = (-bound - o) * inv, (bound - o) * inv
    near = np.maximum(np.minimum(t0, t1).max(-1), 0.0)
    far = np.maximum(t0, t1).min(-1)
    return near, np.maximum(far, near)


def _stratified(lo: torch.Tensor, hi: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """(R, n) depths, one uniform draw in each of n equal bins of [lo, hi] per ray."""
    u = (torch.arange(n, device=lo.device) + torch.rand(len(lo), n, generator=gen, device=gen.device).to(lo.device)) / n
    return lo[:, None] + (hi - lo)[:, None] * u


def new_field(settings: FieldSettings) -> ObjectField:
    """The untrained field of ``settings`` (on the CPU), initialised from ``settings.seed`` without touching the
    caller's torch random state: what :func:`fit_field` starts from when given no field."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(settings.seed))
        return ObjectField(settings.resolutions, settings.features, settings.width)


def fit_field(refs: References, norm: Normaliser, settings: FieldSettings = FieldSettings(), device: str = "cpu",
              progress: Progress | None = None, field: ObjectField | None = None, start_step: int = 0
              ) -> tuple[ObjectField, list[dict]]:
    """Train an :class:`ObjectField` on ``refs`` in the cube of ``norm`` (module docstring).

    Returns the field (on ``device``, eval mode) and the loss history (one dict per 50 steps and the last: step,
    seconds, each term and the total). ``progress(step, steps, losses)`` is called after every step. ``field`` and
    ``start_step`` continue an earlier run (the learning-rate schedule resumes at ``start_step``).
    """
    s = settings
    dev = torch.device(device)
    torch_gen = torch.Generator(device="cpu").manual_seed(int(s.seed) + start_step)
    if field is None:
        field = new_field(s)
    field = field.to(dev).train()
    rays = _Rays(refs, norm, dev)
    views = device_views(refs, dev)
    opt = torch.optim.Adam(parameter_groups(field, s.lr_grid, s.lr_mlp), fused=True)
    base = [g["lr"] for g in opt.param_groups]
    lam = float(s.truncation)
    scale = float(norm.scale)
    n_obj = max(1, int(round(s.rays * s.object_fraction)))
    n_bg = max(0, s.rays - n_obj)
    n_col = min(s.colour_rays, n_obj)
    history: list[dict] = []
    t0 = time.perf_counter()
    for step in range(start_step, s.steps):
        f = cosine_factor(step, s.steps)
        for g, lr in zip(opt.param_groups, base):
            g["lr"] = lr * f
        terms = _losses(field, rays, views, norm, s, torch_gen, n_obj, n_bg, n_col, lam, scale)
        total = (s.w_surface * terms["surface"] + s.w_empty * terms["empty"] + s.w_colour * terms["colour"]
                 + s.w_eikonal * terms["eikonal"] + s.w_background * terms["background"] + s.w_hull * terms["hull"])
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        if not torch.isfinite(total):
            raise FloatingPointError(f"the field's loss became {float(total)} at step {step}")
        values = {k: float(v.detach()) for k, v in terms.items()}
        values["total"] = float(total.detach())
        if progress is not None:
            progress(step + 1, s.steps, values)
        if step % 50 == 0 or step == s.steps - 1:
            history.append({"step": step + 1, "seconds": time.perf_counter() - t0, **values})
    return field.eval(), history


def _losses(field: ObjectField, rays: _Rays, views: dict, norm: Normaliser, s: FieldSettings, gen: torch.Generator,
            n_obj: int, n_bg: int, n_col: int, lam: float, scale: float) -> dict[str, torch.Tensor]:
    """The loss terms of one step (module docstring). Every point of the step goes through the field in one
    batch (one grid look-up per level, so the grids' gradients are allocated and accumulated once)."""
    dev = rays.device
    zero = torch.zeros((), device=dev)
    # object rays: empty space in front of the band, and the band itself
    r = rays.draw("obj", n_obj, gen)
    dD = r["depth"]
    z_free = _stratified(r["near"], torch.maximum(r["near"], dD - lam), s.free_samples, gen)
    z_band = _stratified(dD - lam, dD + 0.5 * lam, s.band_samples, gen)
    x_free = (r["o"][:, None] + z_free[..., None] * r["d"][:, None]).reshape(-1, 3)
    x_band = (r["o"][:, None] + z_band[..., None] * r["d"][:, None]).reshape(-1, 3)
    x_fd = field.tetra_points(x_band[:n_col * s.band_samples])  # normals of the colour rays' band samples
    parts = [x_free, x_band, x_fd]
    if n_bg:  # background rays: free all along
        b = rays.draw("bg", n_bg, gen)
        zb = _stratified(b["near"], b["far"], s.free_samples, gen)
        parts.append((b["o"][:, None] + zb[..., None] * b["d"][:, None]).reshape(-1, 3))
    state = None
    if s.hull_points:  # carved hull: signs where the views agree
        xh = torch.rand(s.hull_points, 3, generator=gen, device=gen.device).to(dev) * 2 - 1
        state = carve(views, xh, norm, lam)
        parts.append(xh[state != 0])
        state = state[state != 0]
    sdf_n, feat = field.geometry_features(torch.cat(parts))
    sdf_all = torch.split(sdf_n * scale, [len(p) for p in parts])
    sdf_free = sdf_all[0].reshape(z_free.shape)
    sdf_band = sdf_all[1].reshape(z_band.shape)
    free_ok = (z_free < (dD - lam)[:, None]) & (z_free > r["near"][:, None])
    empty = (torch.abs(sdf_free - lam) * free_ok).sum() / free_ok.sum().clamp(min=1)
    target = (dD[:, None] - z_band) * r["norm"][:, None]
    surface = ((sdf_band - target) ** 2).mean()
    # colour and eikonal at the first n_col rays' band samples
    grad = field.tetra_gradient(sdf_all[2] / scale)
    gnorm = grad.norm(dim=-1)
    eikonal = ((gnorm - 1.0) ** 2).mean()
    normal = grad / gnorm.clamp(min=1e-6)[:, None]
    view_dir = r["d"][:n_col] / r["d"][:n_col].norm(dim=-1, keepdim=True)
    view_dir = view_dir[:, None].expand(-1, s.band_samples, -1).reshape(-1, 3)
    n_c = n_col * s.band_samples
    f_band = feat[len(x_free):len(x_free) + n_c].detach()
    rgb = field.color(f_band, normal.detach(), view_dir).reshape(n_col, s.band_samples, 3)
    a = s.alpha * sdf_band[:n_col].detach()  # the colour term trains the appearance, not the surface's place
    w = torch.sigmoid(a) * torch.sigmoid(-a)
    c = (w[..., None] * rgb).sum(1) / w.sum(1, keepdim=True).clamp(min=1e-8)
    colour = ((c - r["rgb"][:n_col]) ** 2).sum(-1).mean()
    background = torch.relu(-sdf_all[3]).mean() if n_bg else zero
    hull = zero
    if state is not None and len(state):
        sdf_h = sdf_all[-1]
        hull = torch.where(state == INSIDE, torch.relu(sdf_h), torch.relu(-sdf_h)).mean()
    return {"surface": surface, "empty": empty, "colour": colour, "eikonal": eikonal, "background": background,
            "hull": hull}
