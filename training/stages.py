"""Training stages: what is trained, from which batches, with which loss (the trainer in ``training.train`` runs them).

Stages (``configs/stage/*.yaml``, DESIGN "refiner training" / "ranker training"):

* ``refine``: the refiner alone, one refinement iteration per example. Batches are the data pipeline's
  refiner batches (``mode=refine``: one perturbed hypothesis, crop ratio 1.2, rendered in the loader);
  loss: L2 on ``dt`` and ``dR`` (``training.losses.refiner_loss``). Paper: 50 epochs.
* ``rank``: the ranker alone on ranker batches (``mode=rank``: K = 5 hypotheses, crop ratio 1.1, rendered
  in the loader); loss: pose-conditioned triplet with contrast validation (or InfoNCE). Paper: 25 epochs.
* ``e2e``: both networks. The refiner refines each of the K hypotheses once (its L2 loss against the
  batch's targets), the ranker scores the *refined* poses (re-rendered, observed crops re-cut around them,
  rotation errors recomputed up to symmetry); loss = weighted sum. Paper: 5 epochs.

Re-cropping (e2e and validation): the loader reads observed crops ``context`` times wider than the
network's window (crop side ``context * S`` px, crop ratio ``context * ratio``), with the xyz map left
unclipped; :class:`PairBuilder` cuts the S x S window of any pose out of that wide crop (an exact
pinhole re-crop: ``uv_new = K_new K_wide^-1 uv_wide``), re-centres and clips the xyz map on the new
translation, and renders the pose in the same window. Only parts of a new window outside the wide
crop read as 0, so iterated refinement sees what a crop of the full image would show.

A stage is built from the composed config (``build_stage(cfg)``) and exposes ``networks`` (names of
the networks it builds and updates), ``data_config(cfg.data)`` (the data config its loader needs,
with ``render_in_loader``) and ``loss(nets, batch, amp) -> {"loss": scalar, ...scalars to log}``.
Network forward passes run inside ``amp()`` (autocast on CUDA); the pose update and every loss run
in float32 outside it.
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, ContextManager

import kornia
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn

from training.data.batch import flatten_hypotheses
from posenet.crops import XYZ_CLIP, crop_boxes, crop_K, inverse_K, normalize_xyz
from training.data.meshes import ObjectModels
from training.data.render import HypothesisRenderer
from training.losses import ranking_loss, refiner_loss
from geometry.errors import ConfigError
from posenet.models import ExportedModelError, load_exported, model_from_config, model_spec, unwrap_model
from posenet.pose_update import apply_update

Amp = Callable[[], ContextManager]
UNCLIPPED_XYZ = 1.0e4
"""``data.target.xyz_clip`` of wide loaders: keep every observed point, :class:`PairBuilder` clips after re-centring."""
MIN_WINDOW_DEPTH = 0.01
"""Windows of poses with t_z below this (m; a diverged refinement) are centred at this depth instead."""


def no_amp() -> ContextManager:
    """The ``amp`` of full-precision runs."""
    return contextlib.nullcontext()


# ----------------------------------------------------------------------------- poses, errors, re-cropping

def compose_T(R: Tensor, t: Tensor) -> Tensor:
    """4x4 poses (..., 4, 4) from R (..., 3, 3) and t (..., 3)."""
    top = torch.cat([R, t[..., None]], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


class Symmetries:
    """Object symmetries of a dataset (``ObjectModels.symmetries``, continuous ones sampled every
    ``360 / continuous_steps`` deg), cached per obj_id: symmetry-aware rotation errors and targets."""

    def __init__(self, models: ObjectModels, continuous_steps: int = 360):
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


def symmetric_refiner_targets(sym: Symmetries, obj_ids: Sequence[int], T_hyp: Tensor, T_gt: Tensor, radius: Tensor,
                              max_rot: float) -> tuple[Tensor, Tensor]:
    """Refiner targets ``(dt, dR)`` (N, 3) towards the symmetric equivalent of the GT closest to each hypothesis.

    ``dt`` in object radii; ``dR = tanh(w_target)``: the rotation vector in units of ``max_rot``, components
    clipped to (-1, 1) (``posenet.pose_update.targets``). For an object without symmetries these
    equal the data pipeline's ``dt``/``dR`` (up to that clipping). Rotation about a symmetry axis cannot be
    seen in the crops, so without this reduction its target is noise the network cannot fit.
    """
    from posenet.pose_update import targets

    R_gt = sym.closest_gt(obj_ids, T_gt[:, :3, :3].float(), T_hyp[:, :3, :3].float())
    dt, w = targets(T_hyp[:, :3, :3].float(), T_hyp[:, :3, 3].float(), R_gt, T_gt[:, :3, 3].float(),
                    radius.float(), max_rot)
    return dt, torch.tanh(w)


def window_intrinsics(t: Tensor, K: Tensor, radius: Tensor, crop_ratio: float, size: int) -> Tensor:
    """(N, 3, 3) intrinsics of the ``size``-px pose-conditioned windows (posenet.crops) of translations
    t (N, 3) m, full-image K (N, 3, 3), radii (N,) m."""
    t_np = t.detach().double().cpu().numpy().copy()
    t_np[:, 2] = np.maximum(t_np[:, 2], MIN_WINDOW_DEPTH)
    K_np = K.detach().double().cpu().numpy()
    boxes = crop_boxes(t_np, K_np, 2.0 * radius.detach().double().cpu().numpy(), crop_ratio)
    return torch.as_tensor(crop_K(K_np, boxes, size), dtype=torch.float32, device=t.device)


def recrop_observed(observed: Tensor, K_src: Tensor, t_src: Tensor, K_dst: Tensor, t_dst: Tensor, radius: Tensor,
                    size: int, clip: float = XYZ_CLIP) -> Tensor:
    """Observed network input (N, 6, size, size) of new windows, cut out of wider observed crops.

    Args:
        observed: (N, 6, Sw, Sw) RGB [0, 1] and xyz normalised on ``t_src`` (``(xyz - t_src) / radius``,
            0 where invalid; unclipped, see ``UNCLIPPED_XYZ``).
        K_src, K_dst: (N, 3, 3) intrinsics of the source crops and of the new windows (same camera).
        t_src, t_dst: (N, 3) translations (m) the source and the new xyz maps are centred on.
        radius: (N,) object radii, m.
        size: side of the new windows, px.
        clip: normalised xyz components with abs >= clip zero their pixel (after re-centring).
    """
    dev = observed.device
    K_src64, K_dst64 = K_src.detach().double().cpu().numpy(), K_dst.detach().double().cpu().numpy()
    M = torch.as_tensor(K_dst64 @ inverse_K(K_src64), dtype=torch.float32, device=dev)[:, :2]  # src px -> dst px
    rgb, xyz_n = observed[:, :3].float(), observed[:, 3:].float()
    valid = (xyz_n != 0).any(dim=1, keepdim=True)
    xyz_cam = torch.where(valid, xyz_n * radius[:, None, None, None] + t_src[:, :, None, None], torch.zeros_like(xyz_n))
    warp = kornia.geometry.transform.warp_affine
    rgb_w = warp(rgb, M, (size, size), mode="bilinear", padding_mode="zeros", align_corners=True)
    geo = warp(torch.cat([xyz_cam, valid.float()], 1), M, (size, size), mode="nearest", padding_mode="zeros",
               align_corners=True)
    xyz_w = normalize_xyz(geo[:, :3], t_dst.float(), radius.float(), geo[:, 3:] > 0.5, clip)
    return torch.cat([rgb_w, xyz_w], dim=1)


class PairBuilder:
    """(rendered, observed) network inputs for arbitrary poses, re-cut from a wide batch (module docstring).

    Args:
        renderer: renders hypotheses into windows (its device is where the outputs live).
        size: network input side S, px.
        clip: normalised-xyz clip of the network inputs (data.target.xyz_clip of the training data, 2).
    """

    def __init__(self, renderer: HypothesisRenderer, size: int, clip: float = XYZ_CLIP):
        self.renderer, self.size, self.clip = renderer, int(size), float(clip)

    def __call__(self, src: Mapping[str, Any], T: Tensor, crop_ratio: float) -> dict[str, Tensor]:
        """Inputs for poses T (N, 4, 4) from a flat wide batch ``src`` (N items with observed, K_crop, T_hyp, K,
        radius, obj_id).

        Returns ``rendered``, ``observed`` (N, 6, S, S), ``render_mask`` (N, 1, S, S) bool, ``K_crop`` (N, 3, 3).
        """
        T = T.detach().float()
        radius = src["radius"].float()
        K_new = window_intrinsics(T[:, :3, 3], src["K"], radius, crop_ratio, self.size)
        observed = recrop_observed(src["observed"], src["K_crop"], src["T_hyp"][:, :3, 3].float(), K_new,
                                   T[:, :3, 3], radius, self.size, self.clip)
        rendered, mask = self.renderer.render_inputs(src["obj_id"].tolist(), T, K_new, radius)
        dev = observed.device
        return {"rendered": rendered.to(dev), "observed": observed, "render_mask": mask.to(dev), "K_crop": K_new}


def wide_data_config(data: DictConfig, context: float, size: int) -> DictConfig:
    """Copy of a data config whose observed crops are ``context`` times wider (for :class:`PairBuilder`).

    Crop side ``round(context * size)`` px and crop ratios x ``context`` keep the pixel density of the
    network's windows; the xyz map is not clipped (``UNCLIPPED_XYZ``).
    """
    if context < 1.0:
        raise ConfigError(f"context must be >= 1 (observed crops at least as wide as the network's window), "
                          f"got {context}")
    cfg = OmegaConf.create(OmegaConf.to_container(data, resolve=True))
    cfg.crop_size = int(round(context * size))
    cfg.refine.crop_ratio = float(data.refine.crop_ratio) * context
    cfg.rank.crop_ratio = float(data.rank.crop_ratio) * context
    cfg.target.xyz_clip = UNCLIPPED_XYZ
    return cfg


# ----------------------------------------------------------------------------- stages

class RefineStage:
    """The refiner alone on refiner batches (module docstring)."""

    name = "refine"
    networks = ("refiner",)
    render_in_loader = True

    def __init__(self, weight_trans: float = 1.0, weight_rot: float = 1.0, symmetries: Symmetries | None = None):
        self.weight_trans, self.weight_rot = float(weight_trans), float(weight_rot)
        self.symmetries = symmetries

    def data_config(self, data: DictConfig) -> DictConfig:
        return _with_mode(data, "refine")

    def loss(self, nets: Mapping[str, nn.Module], batch: Mapping[str, Any], amp: Amp = no_amp) -> dict[str, Tensor]:
        return self.forward(nets["refiner"], batch, amp)[0]

    def forward(self, refiner: nn.Module, batch: Mapping[str, Any], amp: Amp = no_amp
                ) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """(losses, float32 predictions {"dt", "w"}) of ``refiner`` on a refiner-shaped batch.

        With ``symmetries``, the targets point at the closest symmetric equivalent of the GT
        (:func:`symmetric_refiner_targets`), else they are the batch's ``dt`` / ``dR``.
        """
        with amp():
            out = refiner(batch["rendered"], batch["observed"])
        pred = {k: v.float() for k, v in out.items()}
        if self.symmetries is not None:
            dt, dR = symmetric_refiner_targets(self.symmetries, batch["obj_id"].tolist(), batch["T_hyp"],
                                               batch["T_gt"], batch["radius"], unwrap_model(refiner).max_rotation)
        else:
            dt, dR = batch["dt"], batch["dR"]
        return refiner_loss(pred, dt, dR, self.weight_trans, self.weight_rot), pred


class RankStage:
    """The ranker alone on ranker batches (module docstring)."""

    name = "rank"
    networks = ("ranker",)
    render_in_loader = True

    def __init__(self, kind: str = "triplet", margin: float = 0.1, temperature: float = 1.0,
                 positive_threshold: float = math.radians(10.0)):
        self.kind, self.margin, self.temperature = kind, float(margin), float(temperature)
        self.positive_threshold = float(positive_threshold)
        ranking_loss(kind, torch.zeros(1, 2), torch.zeros(1, 2))  # validates kind early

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
        renderer: renders hypotheses in the training process (on the training device).
        symmetries: the dataset's object symmetries (rotation errors of refined poses, refiner targets).
        size: network input side, px.
        refine_crop_ratio, rank_crop_ratio: window ratios (paper 1.2 and 1.1).
        context: how much wider the loader's observed crops are (``wide_data_config``).
        clip: normalised-xyz clip of the network inputs.
        weight_trans, weight_rot, kind, margin, temperature, positive_threshold: the two losses' settings.
        weight_refiner, weight_ranker: loss = weight_refiner * refiner loss + weight_ranker * ranker loss.
        symmetry_aware: refiner targets towards the closest symmetric equivalent of the GT.
    """

    name = "e2e"
    networks = ("refiner", "ranker")
    render_in_loader = False

    def __init__(self, renderer: HypothesisRenderer, symmetries: Symmetries, size: int, refine_crop_ratio: float = 1.2,
                 rank_crop_ratio: float = 1.1, context: float = 1.5, clip: float = XYZ_CLIP,
                 weight_trans: float = 1.0, weight_rot: float = 1.0, kind: str = "triplet", margin: float = 0.1,
                 temperature: float = 1.0, positive_threshold: float = math.radians(10.0),
                 weight_refiner: float = 1.0, weight_ranker: float = 1.0, symmetry_aware: bool = True):
        self.pairs = PairBuilder(renderer, size, clip)
        self.symmetries = symmetries
        self.size, self.context = int(size), float(context)
        self.refine_crop_ratio, self.rank_crop_ratio = float(refine_crop_ratio), float(rank_crop_ratio)
        self.refine = RefineStage(weight_trans, weight_rot, symmetries if symmetry_aware else None)
        self.rank = RankStage(kind, margin, temperature, positive_threshold)
        self.weight_refiner, self.weight_ranker = float(weight_refiner), float(weight_ranker)

    def data_config(self, data: DictConfig) -> DictConfig:
        return wide_data_config(_with_mode(data, "rank"), self.context, self.size)

    def loss(self, nets: Mapping[str, nn.Module], batch: Mapping[str, Any], amp: Amp = no_amp) -> dict[str, Tensor]:
        B, K = batch["T_hyp"].shape[:2]
        flat = flatten_hypotheses(dict(batch))
        T_hyp = flat["T_hyp"].float()
        ref_in = self.pairs(flat, T_hyp, self.refine_crop_ratio)
        ref, out = self.refine.forward(nets["refiner"], {**flat, **ref_in}, amp)
        max_rot = unwrap_model(nets["refiner"]).max_rotation
        with torch.no_grad():
            R1, t1 = apply_update(T_hyp[:, :3, :3], T_hyp[:, :3, 3], out["dt"], out["w"],
                                  flat["radius"].float(), max_rot)
        T1 = compose_T(R1, t1)
        rank_in = self.pairs(flat, T1, self.rank_crop_ratio)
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


def build_stage(cfg: DictConfig, renderer: HypothesisRenderer | None = None) -> RefineStage | RankStage | E2EStage:
    """The stage of a composed training config (``cfg.stage``); ``renderer`` is needed for e2e.

    ``stage.loss.symmetry_aware`` (default true): refiner targets towards the closest symmetric
    equivalent of the GT (reads the object symmetries of ``data.root/models``).
    """
    name = cfg.stage.name
    loss = cfg.stage.get("loss") or {}
    pos = math.radians(float(cfg.data.rank.positive_deg))

    def symmetries() -> Symmetries:
        return Symmetries(ObjectModels(Path(cfg.data.root) / "models"))

    sym_aware = bool(loss.get("symmetry_aware", True))
    if name == "refine":
        return RefineStage(loss.get("weight_trans", 1.0), loss.get("weight_rot", 1.0),
                           symmetries() if sym_aware else None)
    if name == "rank":
        return RankStage(loss.get("kind", "triplet"), loss.get("margin", 0.1), loss.get("temperature", 1.0), pos)
    if name == "e2e":
        if renderer is None:
            raise ValueError("build_stage: stage e2e renders refined poses and needs a renderer")
        return E2EStage(renderer, symmetries(), int(cfg.data.crop_size),
                        float(cfg.data.refine.crop_ratio), float(cfg.data.rank.crop_ratio),
                        float(cfg.stage.get("context", 1.5)), float(cfg.data.target.xyz_clip),
                        loss.get("weight_trans", 1.0), loss.get("weight_rot", 1.0), loss.get("kind", "triplet"),
                        loss.get("margin", 0.1), loss.get("temperature", 1.0), pos,
                        loss.get("weight_refiner", 1.0), loss.get("weight_ranker", 1.0), sym_aware)
    raise ConfigError(f"stage.name must be one of {sorted(STAGES)}, got {name!r} (configs/stage/*.yaml)")


def build_networks(cfg: DictConfig, names: Sequence[str],
                   report: Callable[[str], None] | None = None) -> dict[str, nn.Module]:
    """The networks ``names`` from ``cfg.model``, each initialised from ``cfg.init[name]`` when that is set.

    ``init.NAME`` is a training checkpoint (``.pt``, e.g. the previous stage's ``checkpoints/last.pt``) or an
    exported model folder; its architecture and arguments must equal ``cfg.model.NAME``'s. ``report`` (e.g. a
    logger's ``info``) gets one line per network initialised from ``init.*``: which key, file, network and step.
    """
    nets = {}
    for name in names:
        if name not in cfg.model:
            raise ConfigError(f"model config has no {name!r} section (configs/model/*.yaml needs refiner and ranker)")
        net = model_from_config(OmegaConf.to_container(cfg.model[name], resolve=True))
        init = cfg.get("init") or {}
        if name == "ranker" and init.get("ranker_encoder") and not init.get("ranker"):
            line = copy_pair_encoder(net, init["ranker_encoder"])
            if report is not None:
                report(line)
        if init.get(name):
            line = load_init(net, init[name], name)
            if report is not None:
                report(line)
        nets[name] = net
    check_compatible(cfg, nets)
    return nets


def load_init(net: nn.Module, src: str | Path, name: str) -> str:
    """Load weights into ``net`` from a training checkpoint file or an exported folder; clear error on mismatch.

    Returns the line that says what was loaded (``init.refiner: refiner weights from FILE (step 500)``).
    """
    from training.checkpoint import CheckpointError, load_checkpoint

    src = Path(src)
    if src.is_dir():
        try:
            other = load_exported(src)
        except ExportedModelError as exc:
            raise ConfigError(f"init.{name}={src}: {exc}") from exc
        if model_spec(other) != model_spec(net):
            raise ConfigError(f"init.{name}={src}: exported {model_spec(other)} but the config builds "
                              f"{model_spec(net)}; pick the matching model=... option")
        net.load_state_dict(other.state_dict())
        from posenet.models import read_export_config

        step = (read_export_config(src).get("extra") or {}).get("checkpoint_step")
        return f"init.{name}: {model_spec(net)[0]} weights from exported folder {src}" + \
            (f" (step {step})" if step is not None else "")
    try:
        ckpt = load_checkpoint(src, net, restore_rng=False)
    except CheckpointError as exc:
        hint = None if isinstance(exc, FileNotFoundError) else \
            "pick the model=... option the checkpoint was trained with"
        raise ConfigError(f"init.{name}={src}: {exc}", hint=hint) from exc
    stage = (ckpt.get("extra") or {}).get("stage")
    return f"init.{name}: {ckpt['model_name']} weights from {src} (step {ckpt['step']}" + \
        (f" of stage {stage})" if stage else ")")


def copy_pair_encoder(ranker: nn.Module, src: str | Path) -> str:
    """Start the ranker's pair encoder and positional embedding from a refiner (``init.ranker_encoder``).

    Both networks share that architecture (DESIGN "ranker net": "same encoder"), so the refiner's
    features, already trained to see how a render differs from the observation, spare the rank stage
    from learning them from its weaker ranking signal. Our addition; the paper trains the ranker from scratch.
    Returns the line that says what was loaded.
    """
    from training.checkpoint import model_from_checkpoint

    from training.checkpoint import read_checkpoint

    src = Path(src)
    step = None
    try:
        if src.is_dir():
            refiner = load_exported(src)
        else:
            ckpt = read_checkpoint(src)
            refiner, step = model_from_checkpoint(ckpt), ckpt["step"]
    except Exception as exc:  # noqa: BLE001 - reported with the config key that named the file
        raise ConfigError(f"init.ranker_encoder={src}: {exc}") from exc
    if model_spec(refiner)[0] != "refiner":
        raise ConfigError(f"init.ranker_encoder={src}: holds a {model_spec(refiner)[0]}, expected a refiner")
    theirs = {k: v for k, v in refiner.state_dict().items() if k.startswith("encoder.") or k == "pos_embed"}
    mine = unwrap_model(ranker).state_dict()
    wrong = [k for k, v in theirs.items() if k not in mine or mine[k].shape != v.shape]
    if wrong:
        raise ConfigError(f"init.ranker_encoder={src}: the refiner's encoder does not fit the ranker's "
                          f"(e.g. {wrong[0]}); both need the same in_channels, width and input_size")
    unwrap_model(ranker).load_state_dict(theirs, strict=False)
    return (f"init.ranker_encoder: ranker pair encoder and positional embedding from the refiner in {src}"
            + (f" (step {step})" if step is not None else ""))


def check_compatible(cfg: DictConfig, nets: Mapping[str, nn.Module]) -> None:
    """Raise ConfigError unless crop size and rotation normaliser of the data config match the networks."""
    size = int(cfg.data.crop_size)
    for name, net in nets.items():
        net = unwrap_model(net)
        if net.input_size != size:
            raise ConfigError(f"data.crop_size={size} but model.{name} takes {net.input_size}x{net.input_size} crops; "
                              f"set data.crop_size={net.input_size}")
        if name == "refiner":
            a = math.degrees(net.max_rotation)
            if not math.isclose(a, float(cfg.data.target.rot_normalizer_deg), rel_tol=1e-6):
                raise ConfigError(f"data.target.rot_normalizer_deg={cfg.data.target.rot_normalizer_deg} but the "
                                  f"refiner's max_rotation_deg is {a:g}; the targets must use the update's bound")


def _with_mode(data: DictConfig, mode: str) -> DictConfig:
    cfg = OmegaConf.create(OmegaConf.to_container(data, resolve=True))
    cfg.mode = mode
    return cfg
