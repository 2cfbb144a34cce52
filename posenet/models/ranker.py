"""Hierarchical pose ranker (FoundationPose's selection network): the model and its variants.

For each of K pose hypotheses of one object, a (rendered, observed) crop pair is encoded by the same
pair encoder as the refiner; a transformer layer attends over that pair's tokens and their mean is
its 512-feature; a second transformer layer attends across the K features (no positional encoding,
so the scores are permutation-equivariant in K); a linear layer scores each hypothesis. Higher is
better.

The two levels are public: :meth:`Ranker.forward_features` encodes any number of pairs independently
(so inference can run it in chunks) and :meth:`Ranker.forward_head` scores groups of K features
together; ``forward`` is one after the other.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from posenet.models.blocks import (PairNet, PooledHead, TransformerLayer, check_crops, init_weights,
                                    sincos_pos_embed, to_tokens)


class Ranker(PairNet):
    """Scores (B, K) for K hypotheses per object.

    Args:
        in_channels: channels of each crop (6: RGB + xyz).
        width: channel multiplier of the encoder and attention layers (1.0 = the paper: 512 features).
        input_size: crop side S in pixels, a multiple of 8 (paper: 160).
        heads: attention heads per transformer layer (must divide the feature width).
        pair_layers: transformer layers over each pair's tokens (with learned positional embedding).
        hypothesis_layers: transformer layers across the K hypothesis features (no positional encoding).
        ff_ratio: feed-forward width as a multiple of the feature width.
        dropout: dropout inside the transformer layers.
    """

    architecture = "ranker"
    role = "ranker"
    input_names = ("rendered", "observed")
    output_names = ("scores",)

    def __init__(
        self,
        in_channels: int = 6,
        width: float = 1.0,
        input_size: int = 160,
        heads: int = 4,
        pair_layers: int = 1,
        hypothesis_layers: int = 1,
        ff_ratio: float = 1.0,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        dim = self._build_encoder("Ranker", in_channels, width, input_size, heads=heads, pair_layers=pair_layers,
                                  hypothesis_layers=hypothesis_layers, ff_ratio=ff_ratio, dropout=dropout)
        ff_dim = int(round(dim * ff_ratio))
        self.pos_embed = nn.Parameter(sincos_pos_embed(input_size // 8, dim))
        self.pair_head = PooledHead(dim, heads, ff_dim, pair_layers, out_dim=None, dropout=dropout)
        self.across = nn.Sequential(*(TransformerLayer(dim, heads, ff_dim, dropout) for _ in range(hypothesis_layers)))
        self.score = nn.Linear(dim, 1)
        self.apply(init_weights)  # Linear layers only: the positional embedding keeps its sin-cos start

    def forward(self, rendered: Tensor, observed: Tensor) -> Tensor:
        """(B, K, C, S, S) x 2 -> scores (B, K)."""
        check_crops(rendered, observed, self.in_channels, self.input_size, 2, "Ranker")
        B, K = rendered.shape[0], rendered.shape[1]
        pair = self.forward_features(rendered.flatten(0, 1), observed.flatten(0, 1))  # (B*K, D)
        return self.forward_head(pair.reshape(B, K, -1))

    def forward_features(self, rendered: Tensor, observed: Tensor) -> Tensor:
        """Per-pair features (N, D) of N independent (rendered, observed) pairs (N, C, S, S) x 2."""
        check_crops(rendered, observed, self.in_channels, self.input_size, 1, "Ranker.forward_features")
        feat = self.encoder(rendered, observed)  # (N, D, h, w)
        return self.pair_head(to_tokens(feat) + self.pos_embed)

    def forward_head(self, features: Tensor) -> Tensor:
        """Scores (B, K) of B groups of K hypothesis features (B, K, D), attending across each group."""
        if features.dim() != 3:
            raise ValueError(f"Ranker.forward_head: features must be (B, K, D), got {tuple(features.shape)}")
        return self.score(self.across(features)).squeeze(-1)

    def example_inputs(self, batch: int = 2, k: int = 3, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Random crops (batch, k, C, S, S) x 2, for shape checks and export tracing."""
        shape = (batch, k, self.in_channels, self.input_size, self.input_size)
        return torch.randn(shape, generator=generator), torch.randn(shape, generator=generator)

    def describe(self) -> dict:
        """What ``config.json`` records about inputs and outputs."""
        return {
            "inputs": {n: ["B", "K", self.in_channels, self.input_size, self.input_size] for n in self.input_names},
            "outputs": {"scores": ["B", "K"]},
            "rotation_representation": None,
            "pose_update": None,
        }


# Variants: a name for a set of arguments.
VARIANTS = {
    "ranker_paper": dict(in_channels=6, width=1.0, input_size=160, heads=4, pair_layers=1, hypothesis_layers=1,
                         ff_ratio=1.0, dropout=0.1),
    "ranker_small": dict(in_channels=6, width=0.25, input_size=96, heads=4, pair_layers=1, hypothesis_layers=1,
                         ff_ratio=1.0, dropout=0.0),
}
