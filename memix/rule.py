"""Pure tensor math of the gated state update (no state, no components).

Everything here is a function of tensors only, so it can be tested in isolation and reused by
any engine. Shapes: B batch, S state tokens, D channels, P patches.

The update rule is ``S_t = G ⊙ Ŝ_t + (1 − G) ⊙ S_{t−1}`` with one gate value per state token.
:func:`blend` guarantees the two exact cases the contract relies on:

* where ``G == 0`` the token is **copied** from ``S_{t−1}`` (``torch.where``), so NaN, ±inf and
  ``−0.0`` survive bit-exactly;
* where ``G == 1`` the token is exactly ``Ŝ_t``.

Fractional gates use the same arithmetic order as CUT3R/TTT3R's commit,
``Ŝ_t · G + S_{t−1} · (1 − G)``: every product and the sum rounded separately (never a fused
multiply-add). On the CPU, float32/float64 blends run through NumPy views of the same memory
in L2-sized row chunks (one read of each input, one write of the result), bit-identical to
the torch expression.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "blend",
    "combine_mask_and_gate",
    "contiguous_patch_of_token",
    "is_identity_partition",
    "patch_scores",
    "token_mask",
]


def contiguous_patch_of_token(num_tokens: int, num_patches: int) -> tuple[Tensor, int]:
    """Map token index → patch index for ``torch.chunk`` semantics.

    Args:
        num_tokens: S.
        num_patches: requested P (clamped to [1, S]).

    Returns:
        ``(patch_of_token, actual_patches)``: LongTensor [S] with values in 0..P'−1 where
        chunk size is ``ceil(S / P)`` and ``P' = ceil(S / chunk)`` (possibly fewer than P, exactly
        as ``torch.chunk(x, P)`` gives), and ``P'``.
    """
    if num_tokens <= 0:
        raise ValueError(f"num_tokens must be positive, got {num_tokens}")
    p = max(1, min(int(num_patches), num_tokens))
    chunk = -(-num_tokens // p)
    actual = -(-num_tokens // chunk)
    return torch.arange(num_tokens, dtype=torch.long) // chunk, actual


def is_identity_partition(patch_of_token: Tensor, num_patches: int) -> bool:
    """True if every token is its own patch (``patch_of_token == arange(S)``). Syncs once."""
    s = patch_of_token.shape[0]
    ident = torch.arange(s, device=patch_of_token.device)
    return num_patches == s and bool(torch.equal(patch_of_token, ident))


def patch_scores(
    token_scores: Tensor,
    patch_of_token: Tensor,
    num_patches: int,
    identity: bool | None = None,
) -> Tensor:
    """Mean token score per patch.

    Args:
        token_scores: [B, S] float.
        patch_of_token: LongTensor [S], values 0..P−1; every patch must own ≥ 1 token.
        num_patches: P.
        identity: whether the partition is one token per patch in order (see
            :func:`is_identity_partition`); None → checked here (a device sync on GPUs, so
            engines pass it precomputed).

    Returns:
        [B, P] float32: ``mean_{j: patch(j) = p} token_scores[:, j]``. When every patch is a
        single token (P = S with the identity map) the scores are returned unchanged (as
        float32), so ranking equals token ranking bit-exactly.
    """
    if token_scores.dim() != 2:
        raise ValueError(f"token_scores must be [B, S], got shape {tuple(token_scores.shape)}")
    scores = token_scores.to(torch.float32)
    b, s = scores.shape
    if patch_of_token.shape != (s,):
        raise ValueError(
            f"patch_of_token has shape {tuple(patch_of_token.shape)}, expected ({s},) to match "
            "the scores"
        )
    idx = patch_of_token.to(device=scores.device)
    if identity is None:
        identity = is_identity_partition(idx, num_patches)
    if identity:
        return scores.clone()
    sums = torch.zeros(b, num_patches, dtype=torch.float32, device=scores.device)
    sums.index_add_(1, idx, scores)
    counts = torch.bincount(idx, minlength=num_patches).to(torch.float32)
    return sums / counts.clamp_min(1.0)


def token_mask(patch_mask: Tensor, patch_of_token: Tensor) -> Tensor:
    """Expand a patch mask [B, P] (bool) to a token mask [B, S] via ``patch_of_token`` [S]."""
    if patch_mask.dim() != 2:
        raise ValueError(f"patch_mask must be [B, P], got shape {tuple(patch_mask.shape)}")
    return patch_mask.index_select(1, patch_of_token.to(patch_mask.device)).to(torch.bool)


def combine_mask_and_gate(mask: Tensor, gate: Tensor | None, dtype: torch.dtype) -> Tensor:
    """The per-token write gate ``G = M ⊙ β``.

    Args:
        mask: BoolTensor [B, S]; False → G = 0 exactly.
        gate: [B, S] soft gate β in [0, 1], or None (β = 1 everywhere).
        dtype: dtype of the result (the state's dtype).

    Returns:
        [B, S] tensor of ``dtype``: 0 where the mask is False, β (or 1) where it is True.
    """
    if gate is None:
        return mask.to(dtype)
    if gate.shape != mask.shape:
        raise ValueError(
            f"gate has shape {tuple(gate.shape)} but the mask has {tuple(mask.shape)}; gates "
            "must return [B, S]"
        )
    g = gate.to(device=mask.device, dtype=dtype)
    return torch.where(mask, g, 0.0)  # a Python scalar: no zero tensor to build per frame


def blend(prev: Tensor, candidate: Tensor, gate: Tensor, scratch: Tensor | None = None) -> Tensor:
    """``G ⊙ Ŝ + (1 − G) ⊙ S_prev`` with exact copies where G is 0 or 1.

    Args:
        prev: S_{t−1}, [B, S, D].
        candidate: Ŝ_t, [B, S, D], same dtype/device as ``prev``.
        gate: G, [B, S] (any float dtype; cast to the state dtype).
        scratch: optional reusable buffer shaped like ``prev`` for the ``(1 − G) ⊙ S_prev``
            temporary (saves an allocation per frame; never part of the result). Ignored when
            autograd records the blend.

    Returns:
        A new [B, S, D] tensor; inputs are not mutated. Tokens with G == 0 are bit-identical to
        ``prev``, tokens with G == 1 to ``candidate``.
    """
    if prev.shape != candidate.shape:
        raise ValueError(
            f"prev_state {tuple(prev.shape)} and candidate {tuple(candidate.shape)} differ in shape"
        )
    if gate.shape != prev.shape[:2]:
        raise ValueError(f"gate has shape {tuple(gate.shape)}, expected {tuple(prev.shape[:2])}")
    g = gate.to(device=prev.device, dtype=candidate.dtype).unsqueeze(-1)
    if torch.is_grad_enabled() and (
        candidate.requires_grad or prev.requires_grad or g.requires_grad
    ):
        keep, take = g == 0, g == 1
        mixed = candidate * g + prev * (1 - g)
        return torch.where(keep, prev, torch.where(take, candidate, mixed))
    if scratch is not None and (
        scratch.shape != prev.shape or scratch.dtype != prev.dtype or scratch.device != prev.device
    ):
        scratch = None
    if _numpy_ok(prev, candidate, g):
        return _blend_rows_numpy(prev, candidate, g, scratch)
    keep, take = g == 0, g == 1
    if prev.device.type == "cpu":
        return _blend_rows(prev, candidate, g, keep, take, scratch)
    return _blend_branch_free(prev, candidate, g, keep, take, scratch)


_NUMPY_DTYPES = (torch.float32, torch.float64)
_CHUNK_BYTES = 192 * 1024  # per-chunk working set of one operand: stays in L2 across 3 passes


def _numpy_ok(*ts: Tensor) -> bool:
    """Plain CPU float32/float64 tensors without autograd: NumPy views share their memory."""
    return all(
        type(t) is torch.Tensor
        and t.device.type == "cpu"
        and t.dtype in _NUMPY_DTYPES
        and not t.requires_grad
        and not t.is_neg()
        for t in ts
    )


def _blend_rows_numpy(
    prev: Tensor, candidate: Tensor, g: Tensor, scratch: Tensor | None = None
) -> Tensor:
    """CPU blend through NumPy views of the tensors (same memory, no copies).

    The arithmetic is the same IEEE sequence as :func:`_blend_rows` — ``candidate * g``,
    ``prev * (1 − g)``, their sum, each rounded (separate ufuncs, no fused multiply-add) — so the
    bits are identical; what changes is the traffic: the rows are processed in L2-sized chunks,
    so each input is read from memory once and the result written once, and NumPy's calls cost
    about a microsecond each. Rows with G == 0 / G == 1 are then copied exactly. ``g`` is
    [B, S, 1]."""
    d = prev.shape[-1]
    n = prev.numel() // d if d else 0
    out = torch.empty(prev.shape, dtype=prev.dtype)
    if n == 0 or d == 0:
        return out
    o = out.view(n, d).numpy()
    c = candidate.reshape(n, d).numpy()
    p = prev.reshape(n, d).numpy()
    gn = g.reshape(n, 1).numpy()
    flat = gn.reshape(n)
    keep = np.flatnonzero(flat == 0)
    take = np.flatnonzero(flat == 1)
    if keep.size + take.size == n:  # binary gate: start from the larger side, copy the other
        base, other, rows = (p, c, take) if 2 * keep.size >= n else (c, p, keep)
        np.copyto(o, base)
        if rows.size:
            o[rows] = other[rows]
        return out
    one_minus = np.subtract(gn.dtype.type(1), gn)  # the same rounding as torch's ``1 - g``
    rows_per_chunk = max(1, min(n, _CHUNK_BYTES // (d * o.itemsize)))
    if scratch is not None:
        tmp = scratch.view(n, d)[:rows_per_chunk].numpy()
    else:
        tmp = np.empty((rows_per_chunk, d), dtype=o.dtype)
    mul, add = np.multiply, np.add
    with np.errstate(all="ignore"):  # inf · 0 etc. give NaN silently, as in torch
        for start in range(0, n, rows_per_chunk):
            stop = start + rows_per_chunk
            ob = o[start:stop]
            tb = tmp[: ob.shape[0]]
            mul(c[start:stop], gn[start:stop], out=ob)  # Ŝ · G
            mul(p[start:stop], one_minus[start:stop], out=tb)  # S_prev · (1 − G)
            add(ob, tb, out=ob)  # Ŝ · G + S_prev · (1 − G), in this operand order
    if take.size:
        o[take] = c[take]
    if keep.size:
        o[keep] = p[keep]
    return out


def _prev_part(prev: Tensor, g: Tensor, scratch: Tensor | None) -> Tensor:
    """``prev * (1 − g)``, written into ``scratch`` when given."""
    if scratch is None:
        return prev * (1 - g)
    return torch.mul(prev, 1 - g, out=scratch)


def _blend_branch_free(
    prev: Tensor,
    candidate: Tensor,
    g: Tensor,
    keep: Tensor,
    take: Tensor,
    scratch: Tensor | None = None,
) -> Tensor:
    """Accelerator blend: no data-dependent branch, hence no device sync. ``g``, ``keep`` and
    ``take`` are [B, S, 1]. Same arithmetic as ``candidate * g + prev * (1 − g)``."""
    out = candidate * g
    out.add_(_prev_part(prev, g, scratch))
    torch.where(take, candidate, out, out=out)
    return torch.where(keep, prev, out, out=out)


def _copy_rows(out: Tensor, src: Tensor, rows: Tensor) -> None:
    """``out[rows] = src[rows]`` over the flattened (B·S) token axis; rows: bool [B, S, 1]."""
    idx = rows.reshape(-1).nonzero().squeeze(1)
    if idx.numel():
        d = out.shape[-1]
        out.view(-1, d).index_copy_(0, idx, src.reshape(-1, d).index_select(0, idx))


def _blend_rows(
    prev: Tensor,
    candidate: Tensor,
    g: Tensor,
    keep: Tensor,
    take: Tensor,
    scratch: Tensor | None = None,
) -> Tensor:
    """CPU blend: exact row copies by index instead of full-size ``where`` passes."""
    if bool((keep | take).all()):  # binary gate: start from the larger side, copy the other
        n_keep = int(keep.sum())
        base, other, rows = (
            (prev, candidate, take) if 2 * n_keep >= keep.numel() else (candidate, prev, keep)
        )
        out = base.contiguous().clone()
        _copy_rows(out, other, rows)
        return out
    out = (candidate * g).contiguous()  # a strided candidate gives a strided product
    out.add_(_prev_part(prev, g, scratch))
    _copy_rows(out, candidate, take)
    _copy_rows(out, prev, keep)
    return out
