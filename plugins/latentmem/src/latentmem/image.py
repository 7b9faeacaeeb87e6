"""Image preprocessing and pinhole unprojection for LatentMem."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from latentmem.config import LatentMemConfig


def preprocess(image: np.ndarray, config: LatentMemConfig) -> tuple[Tensor, np.ndarray]:
    """Resize an RGB image to the network input.

    Args:
        image: [H, W, 3] uint8 RGB.
        config: the model configuration (its ``image_size`` is the target size).

    Returns:
        ``(tensor, rgb)``: tensor [1, 3, h, w] float32 in [-1, 1]; rgb [h, w, 3] uint8, the
        resized image the network saw.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"expected an [H, W, 3] uint8 RGB image, got shape {image.shape} dtype {image.dtype}"
        )
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float()
    if tuple(x.shape[-2:]) != config.image_size:
        x = F.interpolate(x, size=config.image_size, mode="bilinear", antialias=True)
    x = x.clamp(0.0, 255.0)
    rgb = x[0].round().to(torch.uint8).permute(1, 2, 0).numpy()
    return x / 127.5 - 1.0, rgb


def intrinsics(config: LatentMemConfig) -> Tensor:
    """The 3×3 pinhole matrix assumed by the model (principal point at the image centre)."""
    h, w = config.image_size
    f = config.focal
    return torch.tensor([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])


def unproject(depth: Tensor, k: Tensor) -> Tensor:
    """Points in camera coordinates (OpenCV) from depth [..., H, W] and intrinsics [3, 3].

    Returns [..., H, W, 3]; pixel centres are at integer + 0.5.
    """
    h, w = depth.shape[-2:]
    v, u = torch.meshgrid(
        torch.arange(h, dtype=depth.dtype) + 0.5,
        torch.arange(w, dtype=depth.dtype) + 0.5,
        indexing="ij",
    )
    x = (u - k[0, 2]) / k[0, 0] * depth
    y = (v - k[1, 2]) / k[1, 1] * depth
    return torch.stack([x, y, depth], dim=-1)
