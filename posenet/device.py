"""The one choice behind ``device="auto"``, for training, inference and texture synthesis alike."""
from __future__ import annotations

import torch


def resolve_device(device: str) -> tuple[str, str | None]:
    """``(device, why)``: ``"auto"`` becomes ``"cuda"`` when torch sees a GPU, else ``"cpu"`` (``why`` says so);
    any other value is returned as given (``why`` None), for the caller to check."""
    if str(device) != "auto":
        return str(device), None
    if torch.cuda.is_available():
        return "cuda", f"device auto: CUDA GPU {torch.cuda.get_device_name(0)}"
    return "cpu", "device auto: no CUDA GPU"
