"""Synthetic inputs for tests and demos of the CUT3R backbone (no data files needed)."""

from __future__ import annotations

import numpy as np
import torch


def make_frames(n: int, h: int = 48, w: int = 64, seed: int = 0) -> list[np.ndarray]:
    """Smooth random uint8 RGB frames seen through a sliding window (consecutive overlap)."""
    g = np.random.default_rng(seed)
    base = g.random((h // 4 + n, w // 4 + n, 3))
    big = np.kron(base, np.ones((4, 4, 1)))
    return [
        (255 * big[i : i + h, 2 * i : 2 * i + w]).clip(0, 255).astype(np.uint8)
        if 2 * i + w <= big.shape[1]
        else (255 * big[:h, :w]).astype(np.uint8)
        for i in range(n)
    ]


def make_views(n: int, h: int = 48, w: int = 64, seed: int = 0, **flags: dict) -> list[dict]:
    """Model views (img in [−1, 1]) with optional per-frame flags, e.g. reset={3: True}."""
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(1, 3, h // 8 + n, w // 8 + n, generator=g)
    base = torch.nn.functional.interpolate(base, scale_factor=8, mode="bilinear")
    views = []
    for i in range(n):
        img = base[:, :, i : i + h, i : i + w] * 2 - 1
        v = {
            "img": img.contiguous(),
            "img_mask": torch.tensor([True]),
            "ray_mask": torch.tensor([False]),
            "update": torch.tensor([bool(flags.get("update", {}).get(i, True))]),
            "reset": torch.tensor([bool(flags.get("reset", {}).get(i, False))]),
        }
        views.append(v)
    return views
