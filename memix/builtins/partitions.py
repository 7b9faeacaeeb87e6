"""Built-in partitions: ``contiguous`` and ``grid`` (docs/method.md §3.2).

A partition groups the S state tokens into P patches; a selector then picks patches and every
token of a picked patch is written. ``patch_of_token`` is a LongTensor [S] with values 0..P−1,
every patch owning at least one token.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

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

    block: tuple[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1)]]
    """Patch size (rows, cols) in state-grid cells, each ≥ 1 (checked when the policy is
    validated, before any backbone). Edge patches are smaller when the grid is not divisible by
    the block."""


class GridPartition:
    """2D blocks over ``StateSpec.grid`` (row-major token order).

    Token j at grid cell (r, c) = (j // cols, j % cols) belongs to block
    ``(r // block_r) · ceil(cols / block_c) + c // block_c``. The last grid row may be partial
    (CUT3R's 768 state tokens lie on a 28-wide grid: 27 full rows and 12 tokens), so the grid
    must satisfy ``rows == ceil(S / cols)``; blocks that hold no token are dropped and the rest
    renumbered in order, so every patch is non-empty. Errors if the backbone declares no grid.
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
        if cols < 1 or rows != -(-spec.num_tokens // cols):
            raise ValueError(
                f"grid partition: StateSpec.grid {spec.grid} does not lay out "
                f"{spec.num_tokens} state tokens row-major (expected rows = "
                f"ceil({spec.num_tokens} / {cols}) = {-(-spec.num_tokens // max(cols, 1))})"
            )
        br, bc = params.block  # each ≥ 1 (GridParams)
        j = torch.arange(spec.num_tokens, dtype=torch.long)
        per_row = -(-cols // bc)
        block_of_token = (j // cols // br) * per_row + (j % cols) // bc
        # Renumber so that blocks left empty by a partial last row do not become patches.
        _, self.patch_of_token = torch.unique(block_of_token, sorted=True, return_inverse=True)
        self.num_patches = int(self.patch_of_token.max()) + 1
