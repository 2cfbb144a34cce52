"""The key layout of FoundationPose's released checkpoints and the mapping to ours, both ways.

A released state dict (``RefineNet`` / ``ScoreNetMultiPair`` of NVlabs/FoundationPose, facts read from its public
code) and the state dict of :class:`posenet.models.FoundationPoseRefiner` /
:class:`~posenet.models.FoundationPoseRanker` hold the same function under other names. :func:`to_ours` and
:func:`to_released` convert with four transforms, each a function here with a test of its own:

* **bias folding** (:func:`fold_conv_bias`): the released convolutions carry a bias and are followed by a
  BatchNorm; ours have none. ``BN(conv(x) + b)`` with running mean ``m`` equals ``BN(conv(x))`` with running mean
  ``m - b`` in eval mode, and in training mode the batch mean absorbs ``b`` (its gradient is 0 there), so the
  folded network is the same function in both modes and its running mean keeps tracking ``m - b``. The reverse
  writes a zero bias (:func:`unfold_conv_bias`).
* **renames** (:func:`rename_attention`, :func:`rename_encoder_layer`): ``nn.MultiheadAttention``'s ``in_proj_*`` /
  ``out_proj.*`` are our ``qkv.*`` / ``proj.*`` (:class:`posenet.models.blocks.SelfAttention`);
  ``nn.TransformerEncoderLayer``'s ``self_attn``, ``linear1``, ``linear2``, ``norm1``, ``norm2`` are our
  ``attn``, ``ff.0``, ``ff.3``, ``norm1``, ``norm2``; the encoder's ``encodeA`` / ``encoderA`` and ``encodeAB`` /
  ``encoderAB`` are our ``encoder.crop_stem`` and ``encoder.fused``.
* **positional buffer** (:func:`copy_positional`): the released ``pos_embed.pe`` (1, 400, D) holds rows for up to
  400 tokens; ours is its first ``(S / 8)^2`` rows. The reverse pads with :func:`fixed_positional_embedding`.
* **rotation sign** (:func:`flip_rotation`): the released predictor applies ``exp(tanh(rot) * bound)^T @ R``;
  ours applies ``exp(tanh(w) * bound) @ R``, and ``exp(v)^T = exp(-v)`` with ``tanh`` odd, so ``w = -rot``: the
  rotation head's last linear layer is negated (weights and bias), both ways.

Both directions are exact (no arithmetic beyond negation and a subtraction); ``to_ours(to_released(s)) == s``
bit for bit (the released biases are written as 0).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor

from geometry.errors import DataError
from posenet.models.foundationpose import RELEASED_MAX_TOKENS, fixed_positional_embedding

BN_KEYS = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
LINEAR_KEYS = ("weight", "bias")

RELEASED_ROLE_KEYS = {
    "refiner": ("encodeA.0.net.0.weight", "trans_head.0.self_attn.in_proj_weight", "rot_head.1.weight"),
    "ranker": ("encoderA.0.net.0.weight", "att.in_proj_weight", "att_cross.in_proj_weight", "linear.weight"),
}
"""Keys only the released refiner (``RefineNet``) / scorer (``ScoreNetMultiPair``) has: how a file is told apart."""
RELEASED_CLASS = {"refiner": "RefineNet", "ranker": "ScoreNetMultiPair"}


class ReleasedLayoutError(DataError):
    """A state dict that is not in the released layout of the expected network (missing or extra keys, shapes)."""


# ----------------------------------------------------------------------------- the transforms

def fold_conv_bias(bias: Tensor, running_mean: Tensor) -> Tensor:
    """The BatchNorm running mean (C,) that makes a bias-free convolution equal one with ``bias`` (C,): ``m - b``."""
    return running_mean - bias


def unfold_conv_bias(running_mean: Tensor) -> tuple[Tensor, Tensor]:
    """The reverse of :func:`fold_conv_bias` for a bias-free convolution: ``(bias = 0, running_mean)``."""
    return torch.zeros_like(running_mean), running_mean.clone()


def rename_attention(theirs: str, ours: str) -> dict[str, str]:
    """``{our key: released key}`` of one ``nn.MultiheadAttention`` at ``theirs`` and a SelfAttention at ``ours``."""
    return {f"{ours}.qkv.weight": f"{theirs}.in_proj_weight", f"{ours}.qkv.bias": f"{theirs}.in_proj_bias",
            f"{ours}.proj.weight": f"{theirs}.out_proj.weight", f"{ours}.proj.bias": f"{theirs}.out_proj.bias"}


def rename_encoder_layer(theirs: str, ours: str) -> dict[str, str]:
    """``{our key: released key}`` of one ``nn.TransformerEncoderLayer`` and a :class:`TransformerLayer`."""
    out = rename_attention(f"{theirs}.self_attn", f"{ours}.attn")
    for mine, their in (("ff.0", "linear1"), ("ff.3", "linear2"), ("norm1", "norm1"), ("norm2", "norm2")):
        out.update({f"{ours}.{mine}.{k}": f"{theirs}.{their}.{k}" for k in LINEAR_KEYS})
    return out


def copy_positional(pe: Tensor, tokens: int, dim: int, where: str) -> Tensor:
    """Our fixed buffer (1, tokens, dim): the first ``tokens`` rows of the released ``pe`` (1, >= tokens, dim).

    The released rows are checked against the sinusoid they were made from (within 1e-4), so a file whose buffer
    is something else is refused rather than copied.
    """
    if pe.dim() != 3 or pe.shape[0] != 1 or pe.shape[1] < tokens or pe.shape[2] != dim:
        raise ReleasedLayoutError(f"{where}: pos_embed.pe must be (1, >= {tokens}, {dim}), got {tuple(pe.shape)}")
    ours = pe[:, :tokens].clone().float()
    err = float((ours - fixed_positional_embedding(tokens, dim)).abs().max())
    if err > 1e-4:
        raise ReleasedLayoutError(f"{where}: pos_embed.pe is not the fixed sinusoidal buffer of the released networks "
                                  f"(differs by {err:.3g})")
    return ours


def pad_positional(pe: Tensor, rows: int = RELEASED_MAX_TOKENS) -> Tensor:
    """The released buffer (1, rows, D) from ours (1, N, D): our rows, then the sinusoid's rows N..rows-1."""
    n, dim = pe.shape[1], pe.shape[2]
    full = fixed_positional_embedding(max(rows, n), dim)
    full[:, :n] = pe
    return full


def flip_rotation(weight: Tensor, bias: Tensor) -> tuple[Tensor, Tensor]:
    """The rotation head's last linear layer with the other sign convention (``w = -rot``); its own inverse."""
    return -weight, -bias


# ----------------------------------------------------------------------------- the layout

@dataclass(frozen=True)
class _ConvBN:
    """One convolution followed by a BatchNorm: module paths on our side and on the released side."""

    ours_conv: str
    ours_bn: str
    theirs_conv: str  # carries a bias on the released side
    theirs_bn: str


def _layout(role: str) -> tuple[list[_ConvBN], dict[str, str], str, str | None]:
    """(conv + BN pairs, plain ``{our key: released key}`` renames, released positional key, flipped linear prefix)."""
    a, ab = ("encodeA", "encodeAB") if role == "refiner" else ("encoderA", "encoderAB")
    # ConvBNReLU: ours is an nn.Sequential (0 conv, 1 BN), theirs wraps one in ``.net``.
    convs = [_ConvBN(f"{o}.0", f"{o}.1", f"{t}.net.0", f"{t}.net.1")
             for o, t in (("encoder.crop_stem.0", f"{a}.0"), ("encoder.crop_stem.1", f"{a}.1"),
                          ("encoder.fused.2", f"{ab}.2"))]
    # Basic blocks: conv1 -> bn1, conv2 -> bn2 on both sides.
    for o, t in (("encoder.crop_stem.2", f"{a}.2"), ("encoder.crop_stem.3", f"{a}.3"), ("encoder.fused.0", f"{ab}.0"),
                 ("encoder.fused.1", f"{ab}.1"), ("encoder.fused.3", f"{ab}.3"), ("encoder.fused.4", f"{ab}.4")):
        convs += [_ConvBN(f"{o}.conv{i}", f"{o}.bn{i}", f"{t}.conv{i}", f"{t}.bn{i}") for i in (1, 2)]
    renames: dict[str, str] = {}
    if role == "refiner":
        for head in ("trans_head", "rot_head"):
            renames.update(rename_encoder_layer(f"{head}.0", f"{head}.layers.0"))
            renames.update({f"{head}.out.{k}": f"{head}.1.{k}" for k in LINEAR_KEYS})
        flipped = "rot_head.out"
    else:
        renames.update(rename_attention("att", "pair_attn"))
        renames.update(rename_attention("att_cross", "across"))
        renames.update({f"score.{k}": f"linear.{k}" for k in LINEAR_KEYS})
        flipped = None
    return convs, renames, "pos_embed.pe", flipped


def to_ours(state: Mapping[str, Tensor], role: str, tokens: int, where: str) -> dict[str, Tensor]:
    """Our state dict from a released one of ``role`` (``"refiner"``: RefineNet, ``"ranker"``: ScoreNetMultiPair).

    ``tokens`` is our positional buffer's length ``(S / 8)^2``. Raises :class:`ReleasedLayoutError` naming
    ``where`` when a key is missing or left over (no key is silently dropped).
    """
    convs, renames, pos_key, flipped = _layout(role)
    used: set[str] = set()

    def take(key: str) -> Tensor:
        if key not in state:
            raise ReleasedLayoutError(f"{where}: key {key!r} of the released {RELEASED_CLASS[role]} is missing")
        used.add(key)
        return state[key]

    out: dict[str, Tensor] = {}
    for c in convs:
        out[f"{c.ours_conv}.weight"] = take(f"{c.theirs_conv}.weight").clone()
        for k in BN_KEYS:
            out[f"{c.ours_bn}.{k}"] = take(f"{c.theirs_bn}.{k}").clone()
        out[f"{c.ours_bn}.running_mean"] = fold_conv_bias(take(f"{c.theirs_conv}.bias"),
                                                          out[f"{c.ours_bn}.running_mean"])
    for mine, theirs in renames.items():
        out[mine] = take(theirs).clone()
    dim = out["encoder.fused.2.0.weight"].shape[0]
    out["pos_embed"] = copy_positional(take(pos_key), tokens, dim, where)
    if flipped is not None:
        out[f"{flipped}.weight"], out[f"{flipped}.bias"] = flip_rotation(out[f"{flipped}.weight"],
                                                                        out[f"{flipped}.bias"])
    extra = sorted(set(state) - used)
    if extra:
        raise ReleasedLayoutError(f"{where}: {len(extra)} key(s) the released {RELEASED_CLASS[role]} does not have, "
                                  f"e.g. {extra[:3]}")
    return out


def to_released(state: Mapping[str, Tensor], role: str) -> dict[str, Tensor]:
    """The released state dict (RefineNet / ScoreNetMultiPair keys) of our FoundationPose-layout network's ``state``.

    Convolution biases are written as 0 (their effect is in the running means), the positional buffer is padded to
    400 rows, the rotation head is flipped back: :func:`to_ours` of the result gives ``state`` back exactly.
    """
    convs, renames, pos_key, flipped = _layout(role)
    src = dict(state)
    if flipped is not None:
        src[f"{flipped}.weight"], src[f"{flipped}.bias"] = flip_rotation(src[f"{flipped}.weight"],
                                                                        src[f"{flipped}.bias"])
    out: dict[str, Tensor] = {}
    for c in convs:
        out[f"{c.theirs_conv}.weight"] = src[f"{c.ours_conv}.weight"].clone()
        for k in BN_KEYS:
            out[f"{c.theirs_bn}.{k}"] = src[f"{c.ours_bn}.{k}"].clone()
        out[f"{c.theirs_conv}.bias"], out[f"{c.theirs_bn}.running_mean"] = unfold_conv_bias(
            src[f"{c.ours_bn}.running_mean"])
    for mine, theirs in renames.items():
        out[theirs] = src[mine].clone()
    out[pos_key] = pad_positional(src["pos_embed"])
    return out


def released_role(state: Mapping[str, Tensor]) -> str | None:
    """``"refiner"`` / ``"ranker"`` when ``state`` has the keys only that released network has, else None."""
    for role, keys in RELEASED_ROLE_KEYS.items():
        if all(k in state for k in keys):
            return role
    return None
