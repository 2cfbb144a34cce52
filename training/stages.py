"""Training stages: what is trained, from which batches, with which loss (the trainer in ``training.trainer`` runs them).

Stages (``configs/stage/*.yaml``, DESIGN "refiner training" / "ranker training"):

* ``refine``: the refiner alone, one refinement iteration per example. Batches are the data pipeline's
  refiner batches (``mode=refine``: one perturbed hypothesis, crop ratio 1.2, rendered in the loader);
  loss: L2 on ``dt`` and ``dR`` (``training.losses.refiner_loss``). Paper: 50 epochs.
* ``rank``: the ranker alone on ranker batches (``mode=rank``: K = 5 hypotheses, crop ratio 1.1, rendered
  in the loader); loss: pose-conditioned triplet with contrast validation (or InfoNCE). Paper: 25 epochs.
* ``e2e``: both networks. The refiner refines each of the K hypotheses once (its L2 loss against the
  targets of the batch's hypotheses), the ranker scores the *refined* poses (re-rendered, observed crops
  re-cut around them by :class:`training.recrop.PairBuilder`, rotation errors recomputed up to symmetry);
  loss = weighted sum. Paper: 5 epochs.

Refiner targets come from :func:`posenet.pose_update.targets` with the refiner's own rotation bound
(``max_rotation``, from its ``max_rotation_deg`` argument), computed here from the batch's ``T_hyp``,
``T_gt`` and ``radius`` (:func:`refiner_targets`); with ``stage.loss.symmetry_aware`` they point at the
symmetric equivalent of the ground truth closest to the hypothesis.

A stage is built from the composed config (``build_stage(cfg)``, i.e. ``STAGES[cfg.stage.name].from_config``;
every setting is read from ``configs/stage/*.yaml`` and ``configs/data``, where its default is stated) and
exposes ``networks`` (names of the networks it builds and updates, in checkpoint order),
``data_config(cfg.data)`` (the data config its loader needs), ``render_in_loader`` and
``loss(nets, batch, amp) -> {"loss": scalar, ...scalars to log}``. Network forward passes run inside
``amp()`` (autocast on CUDA); the pose update and every loss run in float32 outside it.
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, ContextManager

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn

from dataset.layout import MODELS
from dataset.models import TARGET_SYMMETRY_STEPS
from geometry.errors import ConfigError
from posenet.models import unwrap_model
from posenet.pose_update import apply_update, bounded_rotation, compose_T, rotation_angle, targets
from training.data.batch import flatten_hypotheses
from training.data.meshes import ObjectModels
from training.data.render import HypothesisRenderer
from training.losses import REFINER_LOSSES, point_matching_loss, ranking_loss, refiner_loss
from training.profile_config import input_rules
from training.recrop import PairBuilder, wide_data_config

Amp = Callable[[], ContextManager]


def no_amp() -> ContextManager:
    """The ``amp`` of full-precision runs."""
    return contextlib.nullcontext()


# ----------------------------------------------------------------------------- symmetries and targets

class Symmetries:
    """Object symmetries of a dataset (``ObjectModels.symmetries``, continuous ones sampled every
    ``360 / continuous_steps`` deg), cached per obj_id: symmetry-aware rotation errors and targets."""

    def __init__(self, models: ObjectModels, continuous_steps: int = TARGET_SYMMETRY_STEPS):
        self.models, self.continuous_steps = models, int(continuous_steps)
        self._sym: dict[int, np.ndarray] = {}

    def of(self, obj_id: int) -> np.ndarray:
        """(S, 3, 3) object-frame symmetry rotations of ``obj_id``, identity included."""
        obj_id = int(obj_id)
        if obj_id not in self._sym:
            self._sym[obj_id] = self.models.symmetries(obj_id, self.continuous_steps)
        return self._sym[obj_id]

    def error(self, obj_ids: Sequence[int], R_est: Tensor, R_gt: Tensor) -> Tensor:
        """(N,) float32 rotation errors (rad) ``min_S angle(R_gt S, R_est)`` for (N, 3, 3) inputs, on R_est's device."""
        from geometry.rotations import symmetric_distance

        Re = R_est.detach().double().cpu().numpy()
        Rg = R_gt.detach().double().cpu().numpy()
        out = np.array([symmetric_distance(Rg[i], Re[i], self.of(o)) for i, o in enumerate(obj_ids)])
        return torch.as_tensor(out, dtype=torch.float32, device=R_est.device)

    def closest_gt(self, obj_ids: Sequence[int], R_gt: Tensor, R_ref: Tensor) -> Tensor:
        """(N, 3, 3) ``R_gt S`` with the symmetry S that brings it closest to ``R_ref`` (the pose it is seen from)."""
        from geometry.se3 import geodesic_distance

        Rg = R_gt.detach().double().cpu().numpy()
        Rr = R_ref.detach().double().cpu().numpy()
        out = np.empty_like(Rg)
        for i, o in enumerate(obj_ids):
            cand = Rg[i] @ self.of(o)  # (S, 3, 3)
            out[i] = cand[int(np.argmin(geodesic_distance(cand, Rr[i])))]
        return torch.as_tensor(out, dtype=R_gt.dtype, device=R_gt.device)


def target_rotation(T_hyp: Tensor, T_gt: Tensor, symmetries: Symmetries | None = None,
                    obj_ids: Sequence[int] | None = None) -> Tensor:
    """(N, 3, 3) ground-truth rotations the refiner is trained towards: ``R_gt``, or with ``symmetries`` (and the
    ``obj_ids``) its symmetric equivalent closest to each hypothesis ``T_hyp`` (N, 4, 4): rotation about a symmetry
    axis cannot be seen in the crops, so without this reduction its target is noise the network cannot fit."""
    R_gt = T_gt[:, :3, :3].float()
    if symmetries is None:
        return R_gt
    if obj_ids is None:
        raise ValueError("refiner_targets: symmetry-aware targets need the obj_ids")
    return symmetries.closest_gt(obj_ids, R_gt, T_hyp[:, :3, :3].float())


def refiner_targets(T_hyp: Tensor, T_gt: Tensor, radius: Tensor, max_rotation: float,
                    symmetries: Symmetries | None = None, obj_ids: Sequence[int] | None = None) -> tuple[Tensor, Tensor]:
    """Refiner targets ``(dt, dR)`` (N, 3) float32 that take hypotheses ``T_hyp`` (N, 4, 4) onto ``T_gt`` (N, 4, 4).

    ``dt`` in object radii (``radius`` (N,) m); ``dR = bounded_rotation(w_target)``: the rotation vector in
    units of ``max_rotation`` (the refiner's bound, rad), components clipped to (-1, 1)
    (:func:`posenet.pose_update.targets`), towards :func:`target_rotation` (symmetry-aware with ``symmetries``).
    """
    R_gt = target_rotation(T_hyp, T_gt, symmetries, obj_ids)
    dt, w = targets(T_hyp[:, :3, :3].float(), T_hyp[:, :3, 3].float(), R_gt, T_gt[:, :3, 3].float(), radius.float(),
                    max_rotation)
    return dt, bounded_rotation(w)


# ----------------------------------------------------------------------------- stages

class RefineStage:
    """The refiner alone on refiner batches (module docstring).

    Args:
        weight_trans, weight_rot: loss = weight_trans * translation term + weight_rot * rotation term.
        symmetries: the dataset's object symmetries for symmetry-aware targets; None: plain targets.
        kind: ``stage.loss.refiner``: ``"l2"``, the paper's L2 on the update (:func:`training.losses.refiner_loss`), or ``"points"``, the
            disentangled point-matching loss (:func:`training.losses.point_matching_loss`) on ``points``.
        iterations: refinement steps each example is trained through. 1: the paper (the loader's hypothesis);
            N > 1: steps 2..N start from the refiner's own (detached) output of the step before, re-cut and
            re-rendered by ``pairs`` as at inference, and the loss is the mean over the N steps.
        pairs: re-cuts the inputs of a refined pose out of the loader's wide crops (needed when iterations > 1).
        crop_ratio, context: the refiner's window ratio and how much wider the loader's crops are (iterations > 1).
        points: model points (obj_id -> (P, 3) m) of the point-matching loss (needed for ``kind="points"``).
    """

    name = "refine"
    networks = ("refiner",)

    def __init__(self, weight_trans: float, weight_rot: float, symmetries: Symmetries | None, kind: str = "l2",
                 iterations: int = 1, pairs: PairBuilder | None = None, crop_ratio: float = 1.2,
                 context: float = 1.0, points: "ModelPoints | None" = None):
        if kind not in REFINER_LOSSES:
            raise ConfigError(f"stage.loss.refiner must be one of {REFINER_LOSSES}, got {kind!r}")
        if int(iterations) < 1:
            raise ConfigError(f"stage.iterations must be >= 1 refinement steps, got {iterations}")
        if int(iterations) > 1 and pairs is None:
            raise ValueError("RefineStage: training through iterations re-renders refined poses and needs pairs")
        if kind == "points" and points is None:
            raise ValueError("RefineStage: the point-matching loss needs the model points")
        self.weight_trans, self.weight_rot = float(weight_trans), float(weight_rot)
        self.symmetries, self.kind, self.iterations = symmetries, kind, int(iterations)
        self.pairs, self.crop_ratio, self.context, self.points = pairs, float(crop_ratio), float(context), points

    @property
    def render_in_loader(self) -> bool:
        """The loader renders the one hypothesis of a one-step stage; with iterations the stage renders each step."""
        return self.iterations == 1

    @classmethod
    def from_config(cls, cfg: DictConfig, renderer: HypothesisRenderer | None = None) -> "RefineStage":
        """From ``stage.loss`` (``refiner``, ``weight_trans``, ``weight_rot``, ``symmetry_aware``), ``stage.iterations``
        and ``stage.context`` of a composed config; ``renderer`` draws the refined poses (iterations > 1)."""
        loss, iterations = cfg.stage.loss, stage_iterations(cfg)
        kind = str(loss.get("refiner", "l2"))
        pairs = None
        if iterations > 1:
            if renderer is None:
                raise ValueError("build_stage: stage refine with iterations > 1 renders refined poses and needs a "
                                 "renderer")
            pairs = pair_builder(cfg.data, renderer)
        points = ModelPoints(ObjectModels(Path(cfg.data.root) / MODELS)) if kind == "points" else None
        return cls(loss.weight_trans, loss.weight_rot, _symmetries(cfg) if loss.symmetry_aware else None, kind,
                   iterations, pairs, float(cfg.data.refine.crop_ratio), float(cfg.stage.get("context", 1.0)),
                   points)

    def data_config(self, data: DictConfig) -> DictConfig:
        refine = _with_mode(data, "refine")
        return refine if self.iterations == 1 else wide_data_config(refine, self.context, int(data.crop_size))

    def loss(self, nets: Mapping[str, nn.Module], batch: Mapping[str, Any], amp: Amp = no_amp) -> dict[str, Tensor]:
        refiner = nets["refiner"]
        if self.iterations == 1:
            return self.forward(refiner, batch, amp)[0]
        max_rotation = unwrap_model(refiner).max_rotation
        T = batch["T_hyp"].float()
        steps = []
        for _ in range(self.iterations):
            inputs = self.pairs(batch, T, self.crop_ratio, "refiner")
            losses, pred = self.forward(refiner, {**batch, **inputs, "T_hyp": T}, amp)
            steps.append(losses)
            with torch.no_grad():
                R, t = apply_update(T[:, :3, :3], T[:, :3, 3], pred["dt"], pred["w"], batch["radius"].float(),
                                    max_rotation)
                T = compose_T(R, t)
        out = {k: torch.stack([s[k] for s in steps]).mean() for k in steps[0]}
        out["rot_err_out_deg"] = steps[-1]["rot_err_out_deg"]  # after the last step, as inference ends
        out["rot_err_in_deg"] = steps[0]["rot_err_in_deg"]  # of the loader's hypotheses
        return out

    def forward(self, refiner: nn.Module, batch: Mapping[str, Any], amp: Amp = no_amp
                ) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """(losses, float32 predictions {"dt", "w"}) of ``refiner`` on a refiner-shaped batch.

        Targets: those of :func:`refiner_targets` with the refiner's ``max_rotation`` (symmetry-aware with
        ``symmetries``). Besides the loss terms, ``rot_err_in_deg`` and ``rot_err_out_deg`` (the batch's mean rotation error
        before and after the predicted step, towards the same ground truth as the targets) are logged.
        """
        with amp():
            out = refiner(batch["rendered"], batch["observed"])
        pred = {k: v.float() for k, v in out.items()}
        net = unwrap_model(refiner)
        T_hyp, T_gt, radius = batch["T_hyp"].float(), batch["T_gt"].float(), batch["radius"].float()
        obj_ids = batch["obj_id"].tolist()
        R_gt = target_rotation(T_hyp, T_gt, self.symmetries, obj_ids)
        if self.kind == "l2":
            dt, w = targets(T_hyp[:, :3, :3], T_hyp[:, :3, 3], R_gt, T_gt[:, :3, 3], radius, net.max_rotation)
            losses = refiner_loss(pred, dt, bounded_rotation(w), self.weight_trans, self.weight_rot)
        else:
            losses = point_matching_loss(pred, T_hyp, R_gt, T_gt[:, :3, 3], radius, net.max_rotation,
                                         self.points.of(obj_ids, T_hyp.device), self.weight_trans, self.weight_rot)
        with torch.no_grad():
            R_out = apply_update(T_hyp[:, :3, :3], T_hyp[:, :3, 3], pred["dt"], pred["w"], radius,
                                 net.max_rotation)[0]
            losses["rot_err_in_deg"] = torch.rad2deg(rotation_angle(T_hyp[:, :3, :3], R_gt)).mean()
            losses["rot_err_out_deg"] = torch.rad2deg(rotation_angle(R_out, R_gt)).mean()
        return losses, pred


class ModelPoints:
    """Model points of each obj_id for the point-matching loss: ``count`` vertices of its mesh (a fixed subset), m."""

    def __init__(self, models: ObjectModels, count: int = 256):
        self.models, self.count = models, int(count)
        self._points: dict[int, Tensor] = {}

    def of(self, obj_ids: Sequence[int], device: torch.device | str = "cpu") -> Tensor:
        """(N, P, 3) float32 points of each of ``obj_ids`` (object frame, metres) on ``device``."""
        for o in {int(i) for i in obj_ids} - set(self._points):
            v = np.asarray(self.models.load(o).vertices, dtype=np.float64)
            if len(v) > self.count:
                v = v[np.random.default_rng(o).choice(len(v), self.count, replace=False)]
            elif len(v) < self.count:
                v = v[np.arange(self.count) % len(v)]
            self._points[o] = torch.as_tensor(v, dtype=torch.float32)
        return torch.stack([self._points[int(i)] for i in obj_ids]).to(device)


def stage_iterations(cfg: DictConfig) -> int:
    """Refinement steps each refiner example is trained through (``stage.iterations``; 1 where the stage has none)."""
    return int(cfg.stage.get("iterations", 1) or 1)


class RankStage:
    """The ranker alone on ranker batches (module docstring).

    Args:
        kind: ``"triplet"`` (paper) or ``"infonce"``.
        margin: triplet margin; temperature: InfoNCE temperature.
        positive_threshold: rad; hypotheses closer than this to the ground truth can be positives.
    """

    name = "rank"
    networks = ("ranker",)
    render_in_loader = True

    def __init__(self, kind: str, margin: float, temperature: float, positive_threshold: float):
        self.kind, self.margin, self.temperature = kind, float(margin), float(temperature)
        self.positive_threshold = float(positive_threshold)
        ranking_loss(kind, torch.zeros(1, 2), torch.zeros(1, 2))  # validates kind early

    @classmethod
    def from_config(cls, cfg: DictConfig, renderer: HypothesisRenderer | None = None) -> "RankStage":
        """From ``stage.loss`` (``kind``, ``margin``, ``temperature``) and ``data.rank.positive_deg``."""
        loss = cfg.stage.loss
        return cls(loss.kind, loss.margin, loss.temperature, math.radians(float(cfg.data.rank.positive_deg)))

    def data_config(self, data: DictConfig) -> DictConfig:
        return _with_mode(data, "rank")

    def loss(self, nets: Mapping[str, nn.Module], batch: Mapping[str, Any], amp: Amp = no_amp) -> dict[str, Tensor]:
        with amp():
            scores = nets["ranker"](batch["rendered"], batch["observed"])
        out = ranking_loss(self.kind, scores.float(), batch["rot_err"], self.margin, self.temperature,
                           self.positive_threshold)
        top1 = (scores.argmax(-1) == batch["rot_err"].argmin(-1)).float().mean()
        return {"loss": out["loss"], "top1": top1.detach(),
                **{k: out[k].float() for k in ("n_pairs", "n_groups") if k in out}}


class E2EStage:
    """Refiner then ranker on the refined poses; both networks update (module docstring).

    Args:
        pairs: re-cuts network inputs for any pose out of the loader's wide crops (renders in the training
            process, on the training device).
        symmetries: the dataset's object symmetries (rotation errors of refined poses).
        refine, rank: the two losses (a :class:`RefineStage` and a :class:`RankStage`).
        refine_crop_ratio, rank_crop_ratio: window ratios (paper 1.2 and 1.1).
        context: how much wider the loader's observed crops are (``training.recrop.wide_data_config``).
        weight_refiner, weight_ranker: loss = weight_refiner * refiner loss + weight_ranker * ranker loss.
    """

    name = "e2e"
    networks = ("refiner", "ranker")
    render_in_loader = False

    def __init__(self, pairs: PairBuilder, symmetries: Symmetries, refine: RefineStage, rank: RankStage,
                 refine_crop_ratio: float, rank_crop_ratio: float, context: float, weight_refiner: float,
                 weight_ranker: float):
        self.pairs, self.symmetries, self.refine, self.rank = pairs, symmetries, refine, rank
        self.size, self.context = pairs.size, float(context)
        self.refine_crop_ratio, self.rank_crop_ratio = float(refine_crop_ratio), float(rank_crop_ratio)
        self.weight_refiner, self.weight_ranker = float(weight_refiner), float(weight_ranker)

    @classmethod
    def from_config(cls, cfg: DictConfig, renderer: HypothesisRenderer | None = None) -> "E2EStage":
        """From ``stage`` (``context``, ``loss.*``) and ``data`` (crop size and ratios, xyz clip); ``renderer``
        draws the refined poses (required)."""
        if renderer is None:
            raise ValueError("build_stage: stage e2e renders refined poses and needs a renderer")
        d, loss = cfg.data, cfg.stage.loss
        symmetries = _symmetries(cfg)
        kind = str(loss.get("refiner", "l2"))
        points = ModelPoints(ObjectModels(Path(d.root) / MODELS)) if kind == "points" else None
        refine = RefineStage(loss.weight_trans, loss.weight_rot, symmetries if loss.symmetry_aware else None, kind,
                             points=points)
        return cls(pair_builder(d, renderer), symmetries, refine,
                   RankStage.from_config(cfg), float(d.refine.crop_ratio), float(d.rank.crop_ratio),
                   float(cfg.stage.context), loss.weight_refiner, loss.weight_ranker)

    def data_config(self, data: DictConfig) -> DictConfig:
        return wide_data_config(_with_mode(data, "rank"), self.context, self.size)

    def loss(self, nets: Mapping[str, nn.Module], batch: Mapping[str, Any], amp: Amp = no_amp) -> dict[str, Tensor]:
        B, K = batch["T_hyp"].shape[:2]
        flat = flatten_hypotheses(dict(batch))
        T_hyp = flat["T_hyp"].float()
        ref_in = self.pairs(flat, T_hyp, self.refine_crop_ratio, "refiner")
        ref, out = self.refine.forward(nets["refiner"], {**flat, **ref_in}, amp)
        with torch.no_grad():
            R1, t1 = apply_update(T_hyp[:, :3, :3], T_hyp[:, :3, 3], out["dt"], out["w"],
                                  flat["radius"].float(), unwrap_model(nets["refiner"]).max_rotation)
        T1 = compose_T(R1, t1)
        rank_in = self.pairs(flat, T1, self.rank_crop_ratio, "ranker")
        rot_err = self.symmetries.error(flat["obj_id"].tolist(), R1, flat["T_gt"][:, :3, :3]).reshape(B, K)
        S = self.size
        rk = self.rank.loss(nets, {"rendered": rank_in["rendered"].reshape(B, K, 6, S, S),
                                   "observed": rank_in["observed"].reshape(B, K, 6, S, S), "rot_err": rot_err}, amp)
        loss = self.weight_refiner * ref["loss"] + self.weight_ranker * rk["loss"]
        return {"loss": loss, "loss_refiner": ref["loss"].detach(), "loss_ranker": rk["loss"].detach(),
                "loss_trans": ref["loss_trans"].detach(), "loss_rot": ref["loss_rot"].detach(), "top1": rk["top1"],
                "rot_err_refined_deg": torch.rad2deg(rot_err).mean(),
                "rot_err_hyp_deg": torch.rad2deg(batch["rot_err"].float()).mean()}


STAGES = {"refine": RefineStage, "rank": RankStage, "e2e": E2EStage}
"""Stage name (``stage.name``) -> stage class; ``STAGES[name].networks`` are the networks a run of it trains."""


def build_stage(cfg: DictConfig, renderer: HypothesisRenderer | None = None) -> RefineStage | RankStage | E2EStage:
    """The stage of a composed training config (``STAGES[cfg.stage.name].from_config``); e2e needs ``renderer``."""
    name = cfg.stage.name
    if name not in STAGES:
        raise ConfigError(f"stage.name must be one of {sorted(STAGES)}, got {name!r} (configs/stage/*.yaml)")
    return STAGES[name].from_config(cfg, renderer)


def pair_builder(data: DictConfig, renderer: HypothesisRenderer) -> PairBuilder:
    """The :class:`PairBuilder` of a data config: its crop size and xyz clip, the profile's rules of both roles."""
    rules = {role: input_rules(data, role) for role in ("refiner", "ranker")}
    return PairBuilder(renderer, int(data.crop_size), float(data.target.xyz_clip),
                       {role: r.xyz for role, r in rules.items()}, rules["refiner"].window)


def _symmetries(cfg: DictConfig) -> Symmetries:
    """The object symmetries of ``data.root/models``."""
    return Symmetries(ObjectModels(Path(cfg.data.root) / MODELS))


def _with_mode(data: DictConfig, mode: str) -> DictConfig:
    cfg = OmegaConf.create(OmegaConf.to_container(data, resolve=True))
    cfg.mode = mode
    return cfg
