"""Image preprocessing exactly as the official CUT3R demo and evaluation scripts.

``size == 224``: resize so the *short* side becomes 224 (long edge
``round(224·max(W/H, H/W))``), then centre-crop (or, with ``crop=False``, resize) to the
largest centred square. Otherwise (512): resize so the *long* side becomes ``size``, then
centre-crop (or resize) to the largest multiples of 16 around the centre; a square image
becomes 4:3 (e.g. 512×384) unless ``square_ok``. Resampling: LANCZOS when shrinking,
BICUBIC when enlarging (the second resize of ``crop=False`` is LANCZOS). Pixels are then
mapped to [−1, 1]: ``(x / 255 − 0.5) / 0.5``.

A frame below 16×16 pixels (one patch) is refused with :class:`memix.errors.FrameSizeError`
instead of being upsampled, and so is one so elongated that the resize leaves less than a
patch on its short side (4000×10 at size 512).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from memix.errors import FrameSizeError
from memix.frame_checks import check_frame_size
from PIL import Image

MIN_SIDE = 16
"""The smallest frame side CUT3R takes, in pixels: one 16×16 patch (smaller is refused rather
than upsampled)."""


def _resize_long_edge(img: Image.Image, long_edge: int) -> Image.Image:
    s = max(img.size)
    interp = Image.LANCZOS if s > long_edge else Image.BICUBIC
    new_size = tuple(round(x * long_edge / s) for x in img.size)
    return img.resize(new_size, interp)


def _as_pil(image: Any) -> Image.Image:
    if isinstance(image, Image.Image):
        return image.convert("RGB")
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise TypeError(f"expected a uint8 RGB image, got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"expected an image of shape [H, W, 3] (RGB), got {tuple(arr.shape)}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"empty image of shape {tuple(arr.shape)}")
    return Image.fromarray(np.ascontiguousarray(arr), mode="RGB")


def preprocess_pil(
    image: Any, size: int = 512, crop: bool = True, square_ok: bool = False
) -> Image.Image:
    """The resized / cropped PIL image the model sees (official ``load_images`` rules)."""
    if size < 16:
        raise ValueError(f"preprocessing size must be at least 16, got {size}")
    img = _as_pil(image)
    w1, h1 = img.size
    check_frame_size(h1, w1, MIN_SIDE, MIN_SIDE, "cut3r")
    if size == 224:
        img = _resize_long_edge(img, round(size * max(w1 / h1, h1 / w1)))
    else:
        img = _resize_long_edge(img, size)
    w, h = img.size
    cx, cy = w // 2, h // 2
    if size == 224:
        half = min(cx, cy)
        halfw = halfh = half
    else:
        halfw, halfh = ((2 * cx) // 16) * 8, ((2 * cy) // 16) * 8
        if not square_ok and w == h:
            halfh = 3 * halfw / 4
    if halfw < 8 or halfh < 8:
        raise FrameSizeError(
            f"a {w1}x{h1} (WxH) frame becomes {w}x{h} at size {size}: too small to give at "
            f"least one 16x16 patch per side (the aspect ratio must stay within {size}:16); "
            "use a larger or less elongated image, or another size"
        )
    if crop:
        img = img.crop((cx - halfw, cy - halfh, cx + halfw, cy + halfh))
    else:
        img = img.resize((int(2 * halfw), int(2 * halfh)), Image.LANCZOS)
    out_w, out_h = img.size
    if out_w % 16 or out_h % 16:
        raise ValueError(f"preprocessing gave {out_h}x{out_w}, not a multiple of 16")
    return img


def to_model_input(img: Image.Image) -> torch.Tensor:
    """PIL RGB → [1, 3, H, W] float32 in [−1, 1] (ToTensor + Normalize(0.5, 0.5))."""
    arr = torch.from_numpy(np.asarray(img, dtype=np.uint8).copy())
    t = arr.permute(2, 0, 1).float().div(255)
    return ((t - 0.5) / 0.5)[None]


def preprocess(
    image: Any, size: int = 512, crop: bool = True, square_ok: bool = False
) -> tuple[torch.Tensor, np.ndarray]:
    """uint8 [H, W, 3] RGB → (model input [1, 3, H', W'] in [−1, 1], uint8 [H', W', 3]).

    Raises ``TypeError`` / ``ValueError`` naming the problem for an image it cannot take
    (not uint8, not 3-channel, too small).
    """
    img = preprocess_pil(image, size=size, crop=crop, square_ok=square_ok)
    return to_model_input(img), np.asarray(img, dtype=np.uint8).copy()
