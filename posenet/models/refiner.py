"""Pose refiner (FoundationPose's refinement network): blocks are in ``blocks.py``; here the model and its variants.

Input: two 6-channel crops of the same window, ``rendered`` (the mesh rendered at the hypothesis) and
``observed`` (the camera image), each RGB plus the xyz map (xyz minus the hypothesis translation, in
object radii). Output: the raw pose update ``dt`` and ``w`` (B, 3), applied by
:func:`posenet.pose_update.apply_update` with this network's ``max_rotation`` (``t+ = t + dt * radius``,
``R+ = exp(tanh(w) * max_rotation) @ R``, camera frame).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from posenet.models.blocks import PairNet, PooledHead, check_crops, init_weights, sincos_pos_embed, to_tokens


class Refiner(PairNet):
    """Shared pair encoder -> (S/8)^2 tokens + learned positional embedding -> two pooled transformer heads.

    Args:
        in_channels: channels of each crop (6: RGB + xyz).
        width: channel multiplier of the encoder and heads (1.0 = the paper: tokens of 512).
        input_size: crop side S in pixels, a multiple of 8 (paper: 160, giving 20 x 20 tokens).
        heads: attention heads per transformer layer (must divide the token width).
        head_layers: transformer-encoder layers in each of the translation and rotation heads.
        ff_ratio: feed-forward width of the head layers as a multiple of the token width (paper: 512 / 512).
        dropout: dropout inside the transformer layers.
        max_rotation_deg: per-component bound of one rotation step, degrees (paper: 20). The one source of
            the bound: ``self.max_rotation`` (rad) is what every caller of ``apply_update`` passes.
    """

    architecture = "refiner"
    role = "refiner"
    input_names = ("rendered", "observed")
    output_names = ("dt", "w")

    def __init__(
        self,
        in_channels: int = 6,
        width: float = 1.0,
        input_size: int = 160,
        heads: int = 4,
        head_layers: int = 1,
        ff_ratio: float = 1.0,
        dropout: float = 0.1,
        max_rotation_deg: float = 20.0,
    ) -> None:
        super().__init__()
        dim = self._build_encoder("Refiner", in_channels, width, input_size, heads=heads, head_layers=head_layers,
                                  ff_ratio=ff_ratio, dropout=dropout, max_rotation_deg=max_rotation_deg)
        self.max_rotation = math.radians(max_rotation_deg)
        ff_dim = int(round(dim * ff_ratio))
        self.pos_embed = nn.Parameter(sincos_pos_embed(input_size // 8, dim))
        self.trans_head = PooledHead(dim, heads, ff_dim, head_layers, out_dim=3, dropout=dropout)
        self.rot_head = PooledHead(dim, heads, ff_dim, head_layers, out_dim=3, dropout=dropout)
        self.apply(init_weights)  # Linear layers only: the positional embedding keeps its sin-cos start

    def forward(self, rendered: Tensor, observed: Tensor) -> dict[str, Tensor]:
        """(B, C, S, S) x 2 -> {"dt": (B, 3) in object radii, "w": (B, 3) raw rotation output}."""
        check_crops(rendered, observed, self.in_channels, self.input_size, 1, "Refiner")
        tokens = to_tokens(self.encoder(rendered, observed)) + self.pos_embed
        return {"dt": self.trans_head(tokens), "w": self.rot_head(tokens)}

    def example_inputs(self, batch: int = 2, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Random crops (batch, C, S, S) x 2, for shape checks and export tracing."""
        shape = (batch, self.in_channels, self.input_size, self.input_size)
        return torch.randn(shape, generator=generator), torch.randn(shape, generator=generator)

    def describe(self) -> dict:
        """What ``config.json`` records about inputs, outputs and the pose update."""
        return {
            "inputs": {n: ["B", self.in_channels, self.input_size, self.input_size] for n in self.input_names},
            "outputs": {"dt": ["B", 3], "w": ["B", 3]},
            "rotation_representation": "axis_angle_tanh",
            "pose_update": {
                "translation": "t_new = t + dt * radius (camera frame, metres; radius = object radius)",
                "rotation": "R_new = so3_exp(tanh(w) * max_rotation_rad) @ R (camera frame)",
                "max_rotation_rad": self.max_rotation,
            },
        }


# Variants: a name for a set of arguments.
VARIANTS = {
    "refiner_paper": dict(in_channels=6, width=1.0, input_size=160, heads=4, head_layers=1, ff_ratio=1.0,
                          dropout=0.1, max_rotation_deg=20.0),
    "refiner_small": dict(in_channels=6, width=0.25, input_size=96, heads=4, head_layers=1, ff_ratio=1.0,
                          dropout=0.0, max_rotation_deg=20.0),
}
