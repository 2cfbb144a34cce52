"""Validation on held-out objects (``val_root``: a dataset generated with ``--split val``).

Refiner: for the perturbed hypotheses of the val split (the training perturbation, fixed seed), the
mean rotation error (deg, up to object symmetry), translation error (mm), ADD and ADD-S (mm, over up
to ``val.add_points`` model vertices) and the ADD-S < 0.1 diameter recall, before refinement and after
each of ``val.iterations`` refinement steps (default 1 and 3). Each step re-cuts the observed window
around the current pose (``training.recrop.PairBuilder``) and renders the pose in it, as inference does.

Ranker: for K hypotheses per object (the ranker perturbation, at least one within 10 deg), the top-1
accuracy of picking the hypothesis with the smallest rotation error (chance: 1/K), the mean Spearman
rank correlation between scores and negated rotation errors, and the rotation error of the pick next
to the best and the mean one.

Metric names (flat keys of the returned dict)::

    refiner_rot_deg@N, refiner_trans_mm@N, refiner_add_mm@N, refiner_adds_mm@N, refiner_adds01d@N (means),
    refiner_rot_deg_median@N, refiner_trans_mm_median@N, and the same over the objects without symmetries,
    refiner_rot_deg_median_asym@N, refiner_trans_mm_median_asym@N; refiner_count, refiner_count_asym
        (N = 0: the hypotheses before refinement; N = 1, 3, ...: after N steps)
    ranker_top1, ranker_chance, ranker_spearman, ranker_picked_rot_deg, ranker_best_rot_deg, ranker_mean_rot_deg,
    ranker_count

Image panels (uint8 HWC arrays): ``refiner`` rows = observed crop, render at the hypothesis, render at the
refined pose, refined render blended over the observed crop of its window, one column per example;
``ranker`` rows = observed crop, render of the top-scored hypothesis, render of the best hypothesis.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn

from dataset.layout import MODELS
from training.data.batch import flatten_hypotheses
from training.data.meshes import ObjectModels
from training.data.pipeline import build_loader, hypothesis_renderer
from posenet.models import unwrap_model
from posenet.pose_update import apply_update, compose_T
from training.recrop import wide_data_config
from training.stages import Amp, Symmetries, no_amp, pair_builder


class Validator:
    """Fixed validation batches from ``val_root`` and the metrics of the networks on them (module docstring).

    Args:
        cfg: the composed training config (uses ``data``, ``val``, ``val_root``).
        device: where the networks run and hypotheses are rendered.
        amp: autocast context of the networks' forward passes.
    """

    def __init__(self, cfg: DictConfig, device: torch.device | str = "cpu", amp: Amp = no_amp):
        if not cfg.val_root:
            raise ValueError("validation needs val_root=DIR (a dataset generated with --split val)")
        self.root = Path(cfg.val_root)
        self.device, self.amp = torch.device(device), amp
        self.val = cfg.val
        self.size = int(cfg.data.crop_size)
        self.clip = float(cfg.data.target.xyz_clip)
        self.refine_ratio, self.rank_ratio = float(cfg.data.refine.crop_ratio), float(cfg.data.rank.crop_ratio)
        self.iterations = sorted({int(i) for i in self.val.iterations})
        if not self.iterations or self.iterations[0] < 1:
            raise ValueError(f"val.iterations must be positive step counts, got {list(self.val.iterations)}")
        data = OmegaConf.create(OmegaConf.to_container(cfg.data, resolve=True))
        data.root = str(self.root)
        instances = dict(self.val.get("instances") or {})
        allowed = set(data.instances) - {"object_split"}  # val.object_split sets that one
        if set(instances) - allowed:
            raise ValueError(f"val.instances: unknown key(s) {sorted(set(instances) - allowed)}; expected keys of "
                             f"data.instances other than object_split (val.object_split sets that): {sorted(allowed)}")
        overrides = {"batch_size": int(self.val.batch_size), "seed": int(self.val.seed), "errors": "raise",
                     "augment": {"enabled": False}, "shuffle": {"views": 0, "examples": 0},
                     "shards": {"resample": False, "epochs": 1},
                     "instances": {**instances, "object_split": self.val.object_split},
                     "loader": {"num_workers": 0, "persistent_workers": False}}
        data = OmegaConf.merge(data, overrides)
        for mode in ("refine", "rank"):  # val.perturb.MODE: validation hypotheses other than the training ones
            if "near_fraction" in data[mode].perturb:  # a training curriculum, not the hypotheses to measure on
                data[mode].perturb.near_fraction = 0.0
            if self.val.perturb[mode] is not None:
                data[mode].perturb = OmegaConf.merge(data[mode].perturb, self.val.perturb[mode])
        # Refinement moves the pose, so its observed crops are read wider; ranker hypotheses stay where they are.
        self.data = {"refine": wide_data_config(data, float(self.val.context), self.size),
                     "rank": wide_data_config(data, 1.0, self.size)}
        self.models = ObjectModels(self.root / MODELS)
        self.symmetries = Symmetries(self.models)
        # The renderer draws the network's S x S windows with the training clip (not the wide loader's settings).
        self.pairs = pair_builder(data, hypothesis_renderer(data, self.root, str(self.device)))
        self._batches: dict[str, list[dict[str, Any]]] = {}
        self._points: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ data
    def batches(self, mode: str) -> list[dict[str, Any]]:
        """The cached validation batches of ``mode`` (refine | rank), read once (observed crops stored as float16)."""
        if mode not in self._batches:
            loader = build_loader(self.data[mode], mode=mode, device=str(self.device), num_workers=0, rank=0,
                                  world_size=1)
            loader.stream.renderer = loader.renderer = None  # renders are made per pose by PairBuilder
            loader.stream.drop_last = False  # every example of the one pass, the short last batch too
            out = []
            for batch in loader:
                batch["observed"] = batch["observed"].half()
                out.append(batch)
                if len(out) >= int(self.val.max_batches):
                    break
            if not out:
                raise ValueError(f"val_root={self.root}: no validation examples in mode {mode!r} "
                                 "(check val.object_split, val.instances and data.instances)")
            self._batches[mode] = out
        return self._batches[mode]

    def points(self, obj_id: int) -> np.ndarray:
        """(P, 3) model vertices (m) for ADD, at most ``val.add_points``, a fixed subset."""
        if obj_id not in self._points:
            v = self.models.load(obj_id).vertices
            n = int(self.val.add_points)
            if len(v) > n:
                v = v[np.random.default_rng(obj_id).choice(len(v), n, replace=False)]
            self._points[obj_id] = np.asarray(v, dtype=np.float64)
        return self._points[obj_id]

    # ------------------------------------------------------------------ metrics
    @torch.no_grad()
    def __call__(self, nets: Mapping[str, nn.Module], panels: int = 0
                 ) -> tuple[dict[str, float], dict[str, np.ndarray]]:
        """(metrics, image panels) of the networks in ``nets`` (``refiner`` and/or ``ranker``), module docstring."""
        metrics: dict[str, float] = {}
        images: dict[str, np.ndarray] = {}
        for name, fn in (("refiner", self.refiner), ("ranker", self.ranker)):
            if name in nets:
                net = unwrap_model(nets[name])
                was_training = net.training
                net.eval()
                try:
                    m, p = fn(net, panels)
                finally:
                    net.train(was_training)
                metrics.update(m)
                if p is not None:
                    images[name] = p
        return metrics, images

    def refiner(self, net: nn.Module, panels: int = 0) -> tuple[dict[str, float], np.ndarray | None]:
        """Refiner metrics before and after each of ``val.iterations`` steps, and its image panel."""
        acc: dict[str, list[np.ndarray]] = {}
        panel = None
        for bi, b in enumerate(self.batches("refine")):
            src = self._float(b)
            T = src["T_hyp"].float()
            self._errors(acc, 0, src, T)
            first = None
            for it in range(1, self.iterations[-1] + 1):
                inp = self.pairs(src, T, self.refine_ratio)
                with self.amp():
                    out = net(inp["rendered"], inp["observed"])
                R, t = apply_update(T[:, :3, :3], T[:, :3, 3], out["dt"].float(), out["w"].float(),
                                    src["radius"].float(), net.max_rotation)
                if first is None:
                    first = inp
                T = compose_T(R, t)
                if it in self.iterations:
                    self._errors(acc, it, src, T)
            if bi == 0 and panels > 0:
                last = self.pairs(src, T, self.refine_ratio)
                n = min(panels, len(T))
                obs = last["observed"][:n, :3]
                ren = last["rendered"][:n, :3]
                blend = torch.where(last["render_mask"][:n], 0.5 * obs + 0.5 * ren, obs)
                panel = _grid([first["observed"][:n, :3], first["rendered"][:n, :3], ren, blend])
        metrics = {k: float(np.mean(np.concatenate(v))) for k, v in acc.items() if not k.startswith("_")}
        asym = np.concatenate(acc["_asymmetric"])
        for key in [k for k in acc if k.startswith(("refiner_rot_deg@", "refiner_trans_mm@"))]:
            name, it = key.split("@")
            values = np.concatenate(acc[key])
            metrics[f"{name}_median@{it}"] = float(np.median(values))
            if asym.any():
                metrics[f"{name}_median_asym@{it}"] = float(np.median(values[asym]))
        metrics["refiner_count"] = float(len(asym))
        metrics["refiner_count_asym"] = float(asym.sum())
        return metrics, panel

    def _errors(self, acc: dict[str, list[np.ndarray]], it: int, src: Mapping[str, Any], T: Tensor) -> None:
        from geometry.metrics import add, adds

        obj_ids = src["obj_id"].tolist()
        T_gt = src["T_gt"].float()
        rot = torch.rad2deg(self.symmetries.error(obj_ids, T[:, :3, :3], T_gt[:, :3, :3])).cpu().numpy()
        trans = 1000.0 * torch.linalg.vector_norm(T[:, :3, 3] - T_gt[:, :3, 3], dim=-1).cpu().numpy()
        Te, Tg = T.double().cpu().numpy(), T_gt.double().cpu().numpy()
        a = np.array([add(Te[i, :3, :3], Te[i, :3, 3], Tg[i, :3, :3], Tg[i, :3, 3], self.points(o))
                      for i, o in enumerate(obj_ids)])
        s = np.array([adds(Te[i, :3, :3], Te[i, :3, 3], Tg[i, :3, :3], Tg[i, :3, 3], self.points(o))
                      for i, o in enumerate(obj_ids)])
        diam = np.array([self.models.diameter(o) for o in obj_ids])
        if it == 0:
            acc.setdefault("_asymmetric", []).append(np.array([len(self.symmetries.of(o)) == 1 for o in obj_ids]))
        for key, val in (("rot_deg", rot), ("trans_mm", trans), ("add_mm", 1000.0 * a), ("adds_mm", 1000.0 * s),
                         ("adds01d", (s < 0.1 * diam).astype(np.float64))):
            acc.setdefault(f"refiner_{key}@{it}", []).append(np.asarray(val, dtype=np.float64))

    def ranker(self, net: nn.Module, panels: int = 0) -> tuple[dict[str, float], np.ndarray | None]:
        """Top-1 accuracy (and chance), Spearman correlation and pick errors of the ranker, and its image panel."""
        top1, spear, picked, best, mean = [], [], [], [], []
        panel = None
        K = None
        for bi, b in enumerate(self.batches("rank")):
            B, K = b["T_hyp"].shape[:2]
            src = self._float(flatten_hypotheses(b))
            inp = self.pairs(src, src["T_hyp"].float(), self.rank_ratio, "ranker")
            S = self.size
            with self.amp():
                scores = net(inp["rendered"].reshape(B, K, 6, S, S), inp["observed"].reshape(B, K, 6, S, S))
            scores = scores.float().cpu()
            err = b["rot_err"].float().cpu()
            pick, gt_best = scores.argmax(-1), err.argmin(-1)
            top1.append((pick == gt_best).float().numpy())
            spear.append(spearman(scores, -err).numpy())
            picked.append(np.rad2deg(err.gather(-1, pick[:, None])[:, 0].numpy()))
            best.append(np.rad2deg(err.min(-1).values.numpy()))
            mean.append(np.rad2deg(err.mean(-1).numpy()))
            if bi == 0 and panels > 0:
                n = min(panels, B)
                rows = torch.arange(n)
                ren = inp["rendered"].reshape(B, K, 6, S, S)[:n, :, :3]
                obs = inp["observed"].reshape(B, K, 6, S, S)[:n, :, :3]
                panel = _grid([obs[rows, gt_best[:n]], ren[rows, pick[:n]], ren[rows, gt_best[:n]]])
        cat = np.concatenate
        return {"ranker_top1": float(cat(top1).mean()), "ranker_chance": 1.0 / K,
                "ranker_spearman": float(np.nanmean(cat(spear))), "ranker_picked_rot_deg": float(cat(picked).mean()),
                "ranker_best_rot_deg": float(cat(best).mean()), "ranker_mean_rot_deg": float(cat(mean).mean()),
                "ranker_count": float(len(cat(top1)))}, panel

    def _float(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        out = dict(batch)
        out["observed"] = batch["observed"].float()
        return out


def spearman(a: Tensor, b: Tensor) -> Tensor:
    """Spearman rank correlation along the last axis of a, b (..., K) (ties broken by order); NaN when constant."""
    ra = a.argsort(-1).argsort(-1).double()
    rb = b.argsort(-1).argsort(-1).double()
    ra, rb = ra - ra.mean(-1, keepdim=True), rb - rb.mean(-1, keepdim=True)
    den = torch.sqrt((ra * ra).sum(-1) * (rb * rb).sum(-1))
    return (ra * rb).sum(-1) / den


def _grid(rows: list[Tensor]) -> np.ndarray:
    """uint8 (rows * S, n * S, 3) image from rows of (n, 3, S, S) RGB [0, 1] crops, 2 px white gutters."""
    n, _, S, _ = rows[0].shape
    g = 2
    img = np.full((len(rows) * (S + g) - g, n * (S + g) - g, 3), 255, dtype=np.uint8)
    for r, row in enumerate(rows):
        arr = (row.detach().float().clamp(0, 1).cpu().numpy().transpose(0, 2, 3, 1) * 255).round().astype(np.uint8)
        for c in range(n):
            img[r * (S + g):r * (S + g) + S, c * (S + g):c * (S + g) + S] = arr[c]
    return img


def summary_lines(metrics: Mapping[str, float]) -> list[str]:
    """Human-readable lines for the refiner and ranker metrics present in ``metrics``."""
    lines = []
    its = sorted({int(k.split("@")[1]) for k in metrics if k.startswith("refiner_rot_deg@")})
    if its:
        lines.append(f"refiner on {int(metrics.get('refiner_count', 0))} held-out examples:")
        for it in its:
            label = "before" if it == 0 else f"after {it} it"
            median = ""
            if f"refiner_rot_deg_median@{it}" in metrics:
                median = (f" (median rot {metrics[f'refiner_rot_deg_median@{it}']:5.2f} deg, trans "
                          f"{metrics[f'refiner_trans_mm_median@{it}']:5.2f} mm)")
            lines.append(f"  {label:>10}: rot {metrics[f'refiner_rot_deg@{it}']:6.2f} deg, trans "
                         f"{metrics[f'refiner_trans_mm@{it}']:6.2f} mm, ADD {metrics[f'refiner_add_mm@{it}']:6.2f} mm, "
                         f"ADD-S {metrics[f'refiner_adds_mm@{it}']:6.2f} mm, ADD-S<0.1d "
                         f"{100 * metrics[f'refiner_adds01d@{it}']:5.1f} %{median}")
    if "ranker_top1" in metrics:
        lines.append(f"ranker on {int(metrics['ranker_count'])} held-out objects: "
                     f"top-1 {100 * metrics['ranker_top1']:.1f} % "
                     f"(chance {100 * metrics['ranker_chance']:.1f} %), Spearman {metrics['ranker_spearman']:.3f}, "
                     f"picked {metrics['ranker_picked_rot_deg']:.2f} deg (best {metrics['ranker_best_rot_deg']:.2f}, "
                     f"mean {metrics['ranker_mean_rot_deg']:.2f})")
    return lines
