"""FoundationPose's released network layouts as architectures of this project: the model classes and their variants.

NVlabs/FoundationPose released two trained networks, ``RefineNet`` and ``ScoreNetMultiPair`` (read for facts;
no code of theirs is in this project). Both use the pair encoder of :class:`posenet.models.blocks.PairEncoder`
(their convolutions carry biases, which the importer folds into the following BatchNorm's running mean: the
same function, in training and in eval mode) and a *fixed* 1-D sinusoidal positional buffer over the
row-major tokens (:func:`fixed_positional_embedding`), not a learned embedding.

* :class:`FoundationPoseRefiner` (``foundationpose_refiner``): ``RefineNet``. Two heads, each one post-norm
  transformer-encoder layer (4 heads, feed-forward 512, ReLU) then ``Linear(512, 3)``, token mean (the released
  code applies the linear layer per token before the mean; the mean of an affine map is the affine map of the
  mean). Dropout 0.1 where ``nn.TransformerEncoderLayer`` has it (attention weights, after attention, inside and
  after the feed-forward), so fine-tuning trains what the released training trained. Outputs, update and
  everything else are :class:`posenet.models.refiner.Refiner`'s (``{"dt", "w"}``, ``max_rotation``); the
  released rotation output is ``-w`` (it applies the transposed rotation step), which the importer handles.
* :class:`FoundationPoseRanker` (``foundationpose_ranker``): ``ScoreNetMultiPair``. Bare multi-head attention
  (no residual, LayerNorm or feed-forward) over each pair's tokens, then the token mean: the pair's feature;
  bare attention across the K hypotheses of one observation; ``Linear(512, 1)``: the score (the released
  ``score_logit``). The two levels are :class:`posenet.models.ranker.Ranker`'s ``forward_features`` and
  ``forward_head``.

Both keep the interface of their role (``role``: ``"refiner"`` or ``"ranker"``), so training stages, export,
ONNX and inference use them like the others. The key layout of the released checkpoints and the mapping both
ways is :mod:`posenet.released`.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from posenet.models.blocks import PooledHead, SelfAttention, check_crops, init_weights, to_tokens
from posenet.models.ranker import Ranker
from posenet.models.refiner import Refiner

RELEASED_MAX_TOKENS = 400
"""Rows of the released positional buffer (``PositionalEmbedding(d_model=512, max_len=400)``: 20 x 20 tokens)."""


def fixed_positional_embedding(tokens: int, dim: int) -> Tensor:
    """The Transformer's 1-D sinusoidal table (1, tokens, dim) float32 over token index ``n`` (row-major grid).

    ``pe[n, 2i] = sin(n * 10000^(-2i/dim))`` and ``pe[n, 2i + 1] = cos(n * 10000^(-2i/dim))``: the fixed buffer
    FoundationPose adds to its tokens (``dim`` must be even).
    """
    if dim % 2:
        raise ValueError(f"fixed_positional_embedding: dim must be even, got {dim}")
    n = torch.arange(tokens, dtype=torch.float64)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float64) * (-math.log(10000.0) / dim))[None]
    pe = torch.zeros(tokens, dim, dtype=torch.float64)
    pe[:, 0::2] = torch.sin(n * freq)
    pe[:, 1::2] = torch.cos(n * freq)
    return pe[None].float()


class FoundationPoseRefiner(Refiner):
    """The released ``RefineNet`` layout (module docstring); forward, inputs and ``describe`` are Refiner's.

    Args:
        in_channels: channels of each crop (6: RGB + xyz).
        width: channel multiplier (1.0 = the released network: tokens of 512).
        input_size: crop side S in pixels, a multiple of 8 (released: 160, 20 x 20 tokens).
        heads: attention heads (released: 4).
        ff_ratio: feed-forward width / token width (released: 512 / 512).
        dropout: dropout of the head layers, attention weights included (released: 0.1).
        max_rotation_deg: per-component bound of one rotation step, degrees (the run's ``rot_normalizer``).
    """

    architecture = "foundationpose_refiner"

    def __init__(self, in_channels: int = 6, width: float = 1.0, input_size: int = 160, heads: int = 4,
                 ff_ratio: float = 1.0, dropout: float = 0.1, max_rotation_deg: float = 20.0) -> None:
        nn.Module.__init__(self)  # Refiner's layers are not built: this layout has its own heads and buffer
        dim = self._build_encoder("FoundationPoseRefiner", in_channels, width, input_size, heads=heads,
                                  ff_ratio=ff_ratio, dropout=dropout, max_rotation_deg=max_rotation_deg)
        self.max_rotation = math.radians(max_rotation_deg)
        ff_dim = int(round(dim * ff_ratio))
        self.register_buffer("pos_embed", fixed_positional_embedding((input_size // 8) ** 2, dim))
        self.trans_head = PooledHead(dim, heads, ff_dim, 1, out_dim=3, dropout=dropout, attn_dropout=dropout)
        self.rot_head = PooledHead(dim, heads, ff_dim, 1, out_dim=3, dropout=dropout, attn_dropout=dropout)
        self.apply(init_weights)


class FoundationPoseRanker(Ranker):
    """The released ``ScoreNetMultiPair`` layout (module docstring); ``forward``, inputs and ``describe`` are Ranker's.

    Args:
        in_channels: channels of each crop (6: RGB + xyz).
        width: channel multiplier (1.0 = the released network: features of 512).
        input_size: crop side S in pixels, a multiple of 8 (released: 160).
        heads: attention heads of both attention blocks (released: 4).
    """

    architecture = "foundationpose_ranker"

    def __init__(self, in_channels: int = 6, width: float = 1.0, input_size: int = 160, heads: int = 4) -> None:
        nn.Module.__init__(self)  # Ranker's transformer layers are not built: this layout has bare attention
        dim = self._build_encoder("FoundationPoseRanker", in_channels, width, input_size, heads=heads)
        self.register_buffer("pos_embed", fixed_positional_embedding((input_size // 8) ** 2, dim))
        self.pair_attn = SelfAttention(dim, heads)
        self.across = SelfAttention(dim, heads)
        self.score = nn.Linear(dim, 1)
        self.apply(init_weights)

    def forward_features(self, rendered: Tensor, observed: Tensor) -> Tensor:
        """Per-pair features (N, D): bare attention over the pair's tokens (+ the fixed buffer), then their mean."""
        check_crops(rendered, observed, self.in_channels, self.input_size, 1, "FoundationPoseRanker.forward_features")
        tokens = to_tokens(self.encoder(rendered, observed)) + self.pos_embed
        return self.pair_attn(tokens).mean(dim=1)

    def forward_head(self, features: Tensor) -> Tensor:
        """Scores (B, K) of B groups of K features (B, K, D): bare attention across each group, then the linear."""
        if features.dim() != 3:
            raise ValueError(f"FoundationPoseRanker.forward_head: features must be (B, K, D), "
                             f"got {tuple(features.shape)}")
        return self.score(self.across(features)).squeeze(-1)


# Variants: a name for a set of arguments (the released networks).
VARIANTS = {
    "refiner_foundationpose": ("foundationpose_refiner", dict(in_channels=6, width=1.0, input_size=160, heads=4,
                                                              ff_ratio=1.0, dropout=0.1, max_rotation_deg=20.0)),
    "ranker_foundationpose": ("foundationpose_ranker", dict(in_channels=6, width=1.0, input_size=160, heads=4)),
}
"""Variant name -> (architecture, arguments)."""

ARCHITECTURES = {cls.architecture: cls for cls in (FoundationPoseRefiner, FoundationPoseRanker)}
