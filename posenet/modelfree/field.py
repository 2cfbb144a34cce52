"""The neural object field: a truncated signed distance and a colour at every point of the normalised cube.

FoundationPose's geometry network (paper, Sec. 3.2): a multi-resolution grid encoding of x (4 levels, 16 to 128
cells per axis, 2 features per level) and a 2-layer MLP of width 64 giving the truncated SDF and a geometry
feature; its appearance network: a 3-layer MLP of width 64 over the geometry feature, the surface normal and the
view direction (second-order spherical harmonics), sigmoid output. With 4 dense levels every level fits in memory,
so the encoding is trilinear interpolation of dense grids by ``torch.nn.functional.grid_sample`` (autograd on the
CPU and on CUDA alike; no custom kernel).

Coordinates: ``x`` (..., 3) in the normalised cube [-1, 1]^3 (``posenet.modelfree.normalize``); the SDF is in the
same normalised units (metres = value * the normaliser's scale), positive outside. Normals are the SDF's gradient
by central differences on a tetrahedron (4 evaluations; first-order autograd only, so the eikonal term and the
normal input of the appearance network need no double backward).
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["GridEncoding", "ObjectField", "sh2"]

_TETRA = torch.tensor([[1.0, -1.0, -1.0], [-1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, 1.0, 1.0]])


class GridEncoding(nn.Module):
    """Dense multi-resolution feature grids, trilinearly interpolated.

    Args:
        resolutions: cells per axis of each level (e.g. 16, 32, 64, 128).
        features: features per level.
        init_scale: grids start uniform in [-init_scale, init_scale].
    """

    def __init__(self, resolutions: Sequence[int] = (16, 32, 64, 128), features: int = 2, init_scale: float = 1e-4):
        super().__init__()
        self.resolutions = tuple(int(r) for r in resolutions)
        self.features = int(features)
        self.grids = nn.ParameterList(
            nn.Parameter(torch.empty(1, self.features, r, r, r).uniform_(-init_scale, init_scale))
            for r in self.resolutions)

    @property
    def out_dim(self) -> int:
        return self.features * len(self.resolutions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(P, 3) points in [-1, 1]^3 -> (P, levels * features); points outside read the border cells."""
        g = x.reshape(1, 1, 1, -1, 3)  # grid_sample's (x, y, z) index (W, H, D): a grid cell [d, h, w] is at (w, h, d)
        out = [F.grid_sample(grid, g, mode="bilinear", padding_mode="border", align_corners=True).reshape(
            self.features, -1) for grid in self.grids]
        return torch.cat(out, dim=0).t()


def sh2(d: torch.Tensor) -> torch.Tensor:
    """Real spherical harmonics up to degree 2 of unit directions (P, 3) -> (P, 9)."""
    x, y, z = d.unbind(-1)
    c0, c1, c2, c3, c4 = 0.28209479, 0.48860251, 1.09254843, 0.31539157, 0.54627421
    return torch.stack([torch.full_like(x, c0), -c1 * y, c1 * z, -c1 * x, c2 * x * y, -c2 * y * z,
                        c3 * (3 * z * z - 1), -c2 * x * z, c4 * (x * x - y * y)], dim=-1)


def _mlp(sizes: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class ObjectField(nn.Module):
    """Truncated SDF and colour of one object in the normalised cube (module docstring).

    Args:
        resolutions, features: the grid encoding (:class:`GridEncoding`).
        width: hidden width of both MLPs.
        geo_features: size of the geometry feature passed to the appearance network.
        prior_radius: the SDF starts as a sphere of this radius (normalised units) plus the network's output, so an
            untrained field already has an inside and an outside.
    """

    def __init__(self, resolutions: Sequence[int] = (16, 32, 64, 128), features: int = 2, width: int = 64,
                 geo_features: int = 15, prior_radius: float = 0.5):
        super().__init__()
        self.args = {"resolutions": list(resolutions), "features": int(features), "width": int(width),
                     "geo_features": int(geo_features), "prior_radius": float(prior_radius)}
        self.encoding = GridEncoding(resolutions, features)
        self.geometry = _mlp([self.encoding.out_dim + 3, width, width, 1 + geo_features])
        self.appearance = _mlp([geo_features + 3 + 9, width, width, width, 3])
        self.prior_radius = float(prior_radius)
        self.fd_step = 1.0 / max(resolutions)  # half a cell of the finest level (the cube is 2 wide)

    def geometry_features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(sdf (P,), feature (P, geo_features)) at points x (P, 3)."""
        h = self.geometry(torch.cat([self.encoding(x), x], dim=-1))
        prior = 0.25 * (x.norm(dim=-1) - self.prior_radius)
        return h[:, 0] + prior, h[:, 1:]

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        """(P,) truncated SDF (normalised units) at points x (P, 3)."""
        return self.geometry_features(x)[0]

    def gradient(self, x: torch.Tensor) -> torch.Tensor:
        """(P, 3) SDF gradient by tetrahedral central differences (step :attr:`fd_step`)."""
        return self.tetra_gradient(self.sdf(self.tetra_points(x)))

    def tetra_points(self, x: torch.Tensor) -> torch.Tensor:
        """(4 P, 3): the 4 tetrahedron corners around each point x (P, 3) whose SDF values give the gradient
        (:meth:`tetra_gradient`); lets a caller evaluate them in one batch with other points."""
        return (x[:, None, :] + self.fd_step * _TETRA.to(x)[None]).reshape(-1, 3)

    def tetra_gradient(self, values: torch.Tensor) -> torch.Tensor:
        """(P, 3) gradient from the SDF (4 P,) at :meth:`tetra_points`."""
        v = _TETRA.to(values)
        return (values.reshape(-1, 4)[..., None] * v[None]).sum(1) / (4.0 * self.fd_step)

    def color(self, feature: torch.Tensor, normal: torch.Tensor, view_dir: torch.Tensor) -> torch.Tensor:
        """(P, 3) colour in [0, 1] from geometry features, unit normals and unit view directions (towards the
        surface), all (P, .)."""
        return torch.sigmoid(self.appearance(torch.cat([feature, normal, sh2(view_dir)], dim=-1)))

    @torch.no_grad()
    def sdf_grid(self, axes: Sequence[torch.Tensor], chunk: int = 1 << 18) -> torch.Tensor:
        """SDF on the grid ``axes`` = (xs, ys, zs) of normalised coordinates -> (len(xs), len(ys), len(zs))."""
        xs, ys, zs = axes
        out = torch.empty(len(xs), len(ys), len(zs), device=xs.device)
        plane = torch.stack(torch.meshgrid(ys, zs, indexing="ij"), dim=-1).reshape(-1, 2)
        rows = max(1, chunk // len(plane))
        for i in range(0, len(xs), rows):
            xi = xs[i:i + rows]
            pts = torch.cat([xi[:, None, None].expand(-1, len(plane), 1), plane[None].expand(len(xi), -1, -1)], -1)
            out[i:i + rows] = self.sdf(pts.reshape(-1, 3)).reshape(len(xi), len(ys), len(zs))
        return out


def parameter_groups(field: ObjectField, lr_grid: float, lr_mlp: float) -> list[dict]:
    """Adam parameter groups: the grids (large learning rate) and the MLPs."""
    grids = list(field.encoding.parameters())
    ids = {id(p) for p in grids}
    rest = [p for p in field.parameters() if id(p) not in ids]
    return [{"params": grids, "lr": lr_grid, "eps": 1e-15}, {"params": rest, "lr": lr_mlp}]


def cosine_factor(step: int, steps: int, final: float = 0.1) -> float:
    """Learning-rate factor: cosine from 1 to ``final`` over ``steps``."""
    return final + (1 - final) * 0.5 * (1 + math.cos(math.pi * min(step, steps) / max(steps, 1)))
