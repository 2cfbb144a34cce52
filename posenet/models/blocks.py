"""Building blocks shared by the refiner and the ranker: conv layers, the pair encoder, attention.

Tensors are NCHW for images and (B, N, D) for token sequences. Attention is written with plain
matmuls (no ``nn.MultiheadAttention``) so the networks export to ONNX with the TorchScript
exporter and give the same numbers in onnxruntime.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn


def scaled_channels(channels: int, width: float, multiple: int = 8) -> int:
    """``channels * width`` rounded to the nearest multiple of ``multiple`` (at least ``multiple``)."""
    return max(multiple, int(round(channels * width / multiple)) * multiple)


class ConvBNReLU(nn.Sequential):
    """Conv (no bias, 'same'-style padding) -> BatchNorm -> ReLU; halves H and W when stride is 2."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int, stride: int = 1) -> None:
        super().__init__(
            nn.Conv2d(in_ch, out_ch, kernel, stride=stride, padding=kernel // 2, bias=False),
            nn.BatchNorm2d(out_ch),
            nn.ReLU(inplace=True),
        )


class BasicBlock(nn.Module):
    """ResNet basic block at constant width: relu(x + BN(conv3x3(relu(BN(conv3x3(x))))))."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        y = self.relu(self.bn1(self.conv1(x)))
        return self.relu(x + self.bn2(self.conv2(y)))


class PairEncoder(nn.Module):
    """Shared CNN on two crops, fused into a token grid (DESIGN.md, "refiner net").

    Per crop: ConvBNReLU 7x7/2 to c64, ConvBNReLU 3x3/2 to c128, 2 basic blocks (shared weights
    for both crops). Then channel concatenation to 2 * c128, 2 basic blocks, ConvBNReLU 3x3/2 to
    c512, 2 basic blocks. ``cN`` is ``N`` scaled by ``width``. An input of S x S gives
    (S / 8) x (S / 8) tokens of c512 channels (20 x 20 x 512 for the paper's 160 x 160).
    """

    def __init__(self, in_channels: int = 6, width: float = 1.0) -> None:
        super().__init__()
        c64, c128, c512 = (scaled_channels(c, width) for c in (64, 128, 512))
        self.crop_stem = nn.Sequential(
            ConvBNReLU(in_channels, c64, 7, stride=2),
            ConvBNReLU(c64, c128, 3, stride=2),
            BasicBlock(c128),
            BasicBlock(c128),
        )
        self.fused = nn.Sequential(
            BasicBlock(2 * c128),
            BasicBlock(2 * c128),
            ConvBNReLU(2 * c128, c512, 3, stride=2),
            BasicBlock(c512),
            BasicBlock(c512),
        )
        self.out_channels = c512

    def forward(self, a: Tensor, b: Tensor) -> Tensor:
        """(B, C, S, S) x 2 -> (B, c512, S/8, S/8). Both crops go through the stem as one batch."""
        n = a.shape[0]
        feats = self.crop_stem(torch.cat([a, b], dim=0))
        # Slicing by the traced batch size (not chunk, whose split sizes ONNX tracing freezes).
        return self.fused(torch.cat([feats[:n], feats[n:]], dim=1))


class PairNet(nn.Module):
    """Base of the refiner and ranker networks: each starts with the same checks and the shared pair encoder."""

    def _build_encoder(self, who: str, in_channels: int, width: float, input_size: int, **more) -> int:
        """Check the crop side, record ``args`` (these first, then ``more``) and build ``self.encoder``.

        Returns the encoder's output width, the token width of the rest of the network.
        """
        if input_size % 8:
            raise ValueError(f"{who}: input_size must be a multiple of 8, got {input_size}")
        self.args = dict(in_channels=in_channels, width=width, input_size=input_size, **more)
        self.in_channels, self.input_size = in_channels, input_size
        self.encoder = PairEncoder(in_channels, width)
        return self.encoder.out_channels


def to_tokens(feat: Tensor) -> Tensor:
    """(B, D, h, w) -> (B, h * w, D), row-major over (h, w)."""
    return feat.flatten(2).transpose(1, 2)


class SelfAttention(nn.Module):
    """Multi-head self-attention over (B, N, D) tokens; every token attends to all N.

    The same function as ``nn.MultiheadAttention(dim, heads, batch_first=True)`` called as ``(x, x, x)``:
    ``qkv`` holds its ``in_proj_weight``/``in_proj_bias`` (q, k, v stacked in that order) and ``proj`` its
    ``out_proj``. ``dropout`` acts on the attention weights in training mode, as that module's ``dropout``.
    """

    def __init__(self, dim: int, heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"SelfAttention: dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.attn_drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        B, N, D = x.shape
        q, k, v = self.qkv(x).reshape(B, N, 3, self.heads, D // self.heads).permute(2, 0, 3, 1, 4).unbind(0)
        attn = self.attn_drop(torch.softmax((q @ k.transpose(-1, -2)) * (D // self.heads) ** -0.5, dim=-1))
        return self.proj((attn @ v).transpose(1, 2).reshape(B, N, D))


class TransformerLayer(nn.Module):
    """Transformer-encoder layer, post-norm as in ``nn.TransformerEncoderLayer``'s default:
    ``x = LN(x + drop(attn(x)))``, ``x = LN(x + drop(W2 relu(W1 x)))``. (B, N, D) -> (B, N, D).

    ``attn_dropout`` drops attention weights (``nn.TransformerEncoderLayer`` uses its ``dropout`` there too)."""

    def __init__(self, dim: int, heads: int, ff_dim: int, dropout: float = 0.0, attn_dropout: float = 0.0) -> None:
        super().__init__()
        self.attn = SelfAttention(dim, heads, attn_dropout)
        self.norm1 = nn.LayerNorm(dim)
        self.ff = nn.Sequential(nn.Linear(dim, ff_dim), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ff_dim, dim))
        self.norm2 = nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        x = self.norm1(x + self.drop(self.attn(x)))
        return self.norm2(x + self.drop(self.ff(x)))


class PooledHead(nn.Module):
    """``layers`` transformer layers over (B, N, D) tokens, then the mean over N: (B, D);
    with ``out_dim``, a final linear layer to (B, out_dim)."""

    def __init__(self, dim: int, heads: int, ff_dim: int, layers: int, out_dim: int | None = None,
                 dropout: float = 0.0, attn_dropout: float = 0.0) -> None:
        super().__init__()
        self.layers = nn.Sequential(*(TransformerLayer(dim, heads, ff_dim, dropout, attn_dropout)
                                      for _ in range(layers)))
        self.out = nn.Linear(dim, out_dim) if out_dim is not None else nn.Identity()

    def forward(self, tokens: Tensor) -> Tensor:
        return self.out(self.layers(tokens).mean(dim=1))


def sincos_pos_embed(grid: int, dim: int) -> Tensor:
    """2-D sine-cosine positional embedding (1, grid * grid, dim), row-major like :func:`to_tokens`.

    Half the channels encode the token row, half its column, each as sin/cos pairs at geometric
    frequencies (the Transformer's 1 / 10000^(2i/d)), values in [-1, 1]. The networks start their
    learned embedding from it: FoundationPose uses a fixed sinusoidal one, and a near-zero random start
    leaves the mean-pooled heads blind to where in the crop a difference lies, which is what the
    rotation depends on (measured: with std-0.02 init the rotation loss of model=small barely moves in
    1000 steps). ``dim`` must be a multiple of 4.
    """
    if dim % 4:
        raise ValueError(f"sincos_pos_embed: dim must be a multiple of 4, got {dim}")
    freqs = 1.0 / 10000.0 ** (torch.arange(dim // 4, dtype=torch.float64) / (dim // 4))
    pos = torch.arange(grid, dtype=torch.float64)[:, None] * freqs[None]  # (grid, dim/4)
    enc = torch.cat([pos.sin(), pos.cos()], dim=1)  # (grid, dim/2)
    rows = enc[:, None, :].expand(grid, grid, dim // 2)
    cols = enc[None, :, :].expand(grid, grid, dim // 2)
    return torch.cat([rows, cols], dim=-1).reshape(1, grid * grid, dim).float()


def check_crops(rendered: Tensor, observed: Tensor, channels: int, size: int, lead: int, who: str) -> None:
    """Raise a ValueError unless both crops are (*lead dims, channels, size, size) with equal shapes."""
    want = f"(... {channels}, {size}, {size}) with {lead} leading dim(s)"
    for name, x in (("rendered", rendered), ("observed", observed)):
        if x.dim() != lead + 3 or tuple(x.shape[-3:]) != (channels, size, size):
            raise ValueError(f"{who}: {name} must be {want}, got {tuple(x.shape)}")
    if rendered.shape != observed.shape:
        raise ValueError(f"{who}: rendered {tuple(rendered.shape)} and observed {tuple(observed.shape)} differ")


def init_weights(module: nn.Module) -> None:
    """Linear layers: truncated normal (std 0.02), zero bias; convs keep PyTorch's Kaiming default."""
    if isinstance(module, nn.Linear):
        nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
