"""Built-in partitions: ``contiguous`` and ``grid`` (docs/method.md §3.2).

A partition groups the S state tokens into P patches; a selector then picks patches and every
token of a picked patch is written. ``patch_of_token`` is a LongTensor [S] with values 0..P−1,
every patch owning at least one token.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict, Field

from memix.rule import contiguous_patch_of_token

if TYPE_CHECKING:
    from memix.adapter import StateSpec

__all__ = ["ContiguousPartition", "GridPartition"]


class ContiguousParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    num_patches: int | None = Field(default=None, ge=1)
    """Requested number of patches P (None → S, one token per patch). ``torch.chunk``
    semantics: chunk size ceil(S/P), possibly fewer than P chunks; P > S is clamped to S."""


class ContiguousPartition:
    """Contiguous runs of the token index, exactly MeMix's ``torch.chunk(scores, P, dim=1)``.

    Attributes:
        patch_of_token: LongTensor [S].
        num_patches: the actual number of chunks (≤ the requested P).
    """

    Params = ContiguousParams

    def __init__(self, params: ContiguousParams, spec: StateSpec) -> None:
        self.params = params
        requested = spec.num_tokens if params.num_patches is None else params.num_patches
        self.patch_of_token, self.num_patches = contiguous_patch_of_token(
            spec.num_tokens, requested
        )


class GridParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    block: tuple[int, int]
    """Patch size (rows, cols) in state-grid cells. Edge patches are smaller when the grid is
    not divisible by the block."""


class GridPartition:
    """2D blocks over ``StateSpec.grid`` (row-major token order).

    Token j at grid cell (r, c) = (j // cols, j % cols) belongs to patch
    ``(r // block_r) · ceil(cols / block_c) + c // block_c``. Errors if the backbone declares
    no grid or the grid does not cover exactly S tokens.
    """

    Params = GridParams

    def __init__(self, params: GridParams, spec: StateSpec) -> None:
        import torch

        self.params = params
        if spec.grid is None:
            raise ValueError(
                "grid partition: this backbone's StateSpec.grid is None (its state tokens have "
                "no 2D layout); use partition 'contiguous' instead"
            )
        rows, cols = spec.grid
        if rows * cols != spec.num_tokens:
            raise ValueError(
                f"grid partition: StateSpec.grid {spec.grid} covers {rows * cols} tokens, "
                f"but the state has {spec.num_tokens}"
            )
        br, bc = params.block
        if br < 1 or bc < 1:
            raise ValueError(f"grid partition: block must be positive, got {params.block}")
        j = torch.arange(spec.num_tokens, dtype=torch.long)
        per_row = -(-cols // bc)
        self.patch_of_token = (j // cols // br) * per_row + (j % cols) // bc
        self.num_patches = (-(-rows // br)) * per_row
