"""Configurations of the LatentMem model.

All sizes are small on purpose: LatentMem is a tiny, CPU-fast recurrent reconstruction model
with a Perceiver-style latent memory. Its weights are random (seeded) unless a safetensors
file is loaded.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LatentMemConfig:
    """Hyper-parameters of :class:`latentmem.LatentMem`.

    Attributes:
        image_size: ``(height, width)`` in pixels of the network input; both divisible by
            ``patch_size``.
        patch_size: side of the square image patches, in pixels.
        encoder_dim: E, width of the patch encoder.
        width: D, width of the latent memory and of the projected image tokens.
        num_latents: S, number of memory tokens.
        num_heads: attention heads in every attention layer.
        memory_depth: number of memory-update blocks (cross-attention read + latent
            self-attention + gated update + MLP) run per frame.
        readout_depth: number of readout blocks (image tokens attend to the new memory).
        focal: focal length in pixels of the pinhole camera assumed for unprojection
            (principal point at the image centre).
        seed: seed of the deterministic random initialisation.
    """

    image_size: tuple[int, int] = (32, 48)
    patch_size: int = 8
    encoder_dim: int = 48
    width: int = 32
    num_latents: int = 16
    num_heads: int = 4
    memory_depth: int = 3
    readout_depth: int = 1
    focal: float = 40.0
    seed: int = 0

    def __post_init__(self) -> None:
        """Check that the sizes fit together."""
        h, w = self.image_size
        if h % self.patch_size or w % self.patch_size:
            raise ValueError(
                f"image_size {self.image_size} must be divisible by patch_size {self.patch_size}"
            )
        if self.width % self.num_heads:
            raise ValueError(f"width {self.width} must be divisible by num_heads {self.num_heads}")
        if self.memory_depth < 1:
            raise ValueError(f"memory_depth must be >= 1, got {self.memory_depth}")

    @property
    def grid(self) -> tuple[int, int]:
        """``(rows, cols)`` of the patch grid."""
        return self.image_size[0] // self.patch_size, self.image_size[1] // self.patch_size

    @property
    def num_patches(self) -> int:
        """N, number of image patch tokens."""
        rows, cols = self.grid
        return rows * cols


CONFIGS: dict[str, LatentMemConfig] = {
    "latentmem-tiny": LatentMemConfig(),
    "latentmem-small": LatentMemConfig(
        image_size=(64, 96),
        encoder_dim=96,
        width=64,
        num_latents=64,
        num_heads=4,
        memory_depth=4,
        readout_depth=2,
        focal=80.0,
    ),
}
"""Named configurations."""
