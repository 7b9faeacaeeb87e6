"""Selectors: ``bottom_k``, ``top_k``, ``random_k``, ``all``, ``none`` (docs/method.md §3.3).

A selector maps patch scores [B, P] to a write mask BoolTensor [B, P] (True = write), for every
batch item independently, with tensor ops only (no Python loop over patches).

``k`` (k-selectors) is one of
  * an int ≥ 0: a count (0 → nothing written); a policy whose int k exceeds the eligible
    patches is refused when it is built for a backbone (:func:`memix.policy.build_components`),
    while the selector itself, called directly, writes all eligible patches for such a k;
  * a float in (0, 1]: a fraction of P, count = round(k·P);
  * a string ``"a/b"`` with 0 ≤ a ≤ b, b > 0: a ratio, count = round(a·P/b) (``"708/768"`` →
    708 at P = 768, 52 at P = 56).
``round`` is Python's (half to even), computed exactly with fractions of the number as written:
a float k is read as its shortest decimal form (``repr``), so ``0.45`` of 10 patches is 4.5 →
4, not its binary neighbour 0.450000000000000011… → 5.
``anchor`` is one patch index that is never written (eligible = P − 1).
"""

from __future__ import annotations

import re
from fractions import Fraction
from typing import TYPE_CHECKING, ClassVar

from pydantic import BaseModel, ConfigDict, field_validator

if TYPE_CHECKING:
    import torch
    from torch import Tensor

    from memix.adapter import StateSpec

__all__ = [
    "AllSelector",
    "BottomKSelector",
    "KParams",
    "NoneSelector",
    "RandomKSelector",
    "TopKSelector",
    "resolve_k",
]

_RATIO = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")


def resolve_k(k: int | float | str, num_patches: int) -> int:
    """Turn a ``k`` parameter into a patch count for P = ``num_patches`` (see module doc)."""
    if isinstance(k, bool):
        raise TypeError("k must be an int, a float in (0, 1] or an 'a/b' string, not a bool")
    if isinstance(k, int):
        return k
    if isinstance(k, float):
        # the decimal the user wrote (repr is the shortest round-trip form), not the binary
        # double: Fraction(0.45) is a hair above 9/20, which would round 4.5 up to 5
        return round(Fraction(repr(float(k))) * num_patches)
    m = _RATIO.match(k)
    if m is None and _is_number(k):
        raise ValueError(
            f"k {k!r} is a string: YAML reads a number in exponent form without a '.' (1e-3) "
            f"as text; write it as a decimal ({float(k)!r}) or as 1.0e-3"
        )
    if m is None or int(m.group(2)) == 0:
        raise ValueError(f"k {k!r}: a string k must be a ratio 'a/b' with b > 0, e.g. '708/768'")
    if int(m.group(1)) > int(m.group(2)):
        raise ValueError(
            f"k {k!r}: a ratio is a fraction of the patches and must be at most 1 (a ≤ b, as "
            "a float k must be in (0, 1]); write an int k for a count"
        )
    return round(Fraction(int(m.group(1)), int(m.group(2))) * num_patches)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


class KParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    k: int | float | str
    """Patches written per frame: int count ≥ 0, float fraction in (0, 1], or ratio "a/b"."""

    anchor: int | None = None
    """Patch index never written (None: no anchor). Must be in 0..P−1."""

    @field_validator("k")
    @classmethod
    def _check_k(cls, v: int | float | str) -> int | float | str:
        if isinstance(v, int) and not isinstance(v, bool) and v < 0:
            raise ValueError(f"an int k is a patch count and must be >= 0, got {v}")
        if isinstance(v, float) and not (0.0 < v <= 1.0):
            raise ValueError(
                f"a float k is a fraction of the patches and must be in (0, 1], got {v}"
            )
        if isinstance(v, str):
            resolve_k(v, 1)  # validates the format
        return v

    @field_validator("anchor")
    @classmethod
    def _check_anchor(cls, v: int | None) -> int | None:
        if v is not None and v < 0:
            raise ValueError(f"anchor must be a patch index ≥ 0, got {v}")
        return v


def _eligible(num_patches: int, anchor: int | None, device: torch.device) -> Tensor | None:
    import torch

    if anchor is None:
        return None
    if anchor >= num_patches:
        raise ValueError(
            f"selector anchor {anchor} is out of range: the partition has {num_patches} patches "
            f"(valid anchors 0..{num_patches - 1})"
        )
    idx = torch.arange(num_patches, device=device)
    return idx[idx != anchor]


def _check_scores(patch_scores: Tensor) -> None:
    if patch_scores.dim() != 2:
        raise ValueError(f"selector: patch_scores must be [B, P], got {tuple(patch_scores.shape)}")


def _mask_from_ranking(
    values: Tensor, count: int, anchor: int | None, largest: bool, device: torch.device
) -> Tensor:
    """Write the ``count`` patches with the largest/smallest ``values`` [B, P], per row."""
    import torch

    b, p = values.shape
    eligible = _eligible(p, anchor, values.device)
    n_eligible = p if eligible is None else p - 1
    k = min(count, n_eligible)
    mask = torch.zeros(b, p, dtype=torch.bool, device=device)
    if k <= 0:
        return mask
    if k >= n_eligible:
        mask.fill_(True)
        if anchor is not None:
            mask[:, anchor] = False
        return mask
    sub = values if eligible is None else values.index_select(1, eligible)
    idx = torch.topk(sub, k, dim=1, largest=largest, sorted=False).indices
    if eligible is not None:
        idx = eligible[idx]
    return mask.scatter_(1, idx.to(device), True)


class _KSelector:
    Params = KParams
    supports_k: ClassVar[bool] = True
    needs_scores: ClassVar[bool] = True
    largest: ClassVar[bool] = False

    def __init__(self, params: KParams, spec: StateSpec) -> None:
        self.params = params
        self.spec = spec

    def count(self, num_patches: int, k: int | None = None) -> int:
        """Patches to write at P = ``num_patches`` (``k`` overrides the policy's k)."""
        return resolve_k(self.params.k if k is None else k, num_patches)

    def __call__(
        self, patch_scores: Tensor, generator: torch.Generator, k: int | None = None
    ) -> Tensor:
        _check_scores(patch_scores)
        count = self.count(patch_scores.shape[1], k)
        return _mask_from_ranking(
            patch_scores, count, self.params.anchor, self.largest, patch_scores.device
        )


class BottomKSelector(_KSelector):
    """Write the k lowest-scoring patches per batch item (MeMix's default, ``largest=False``).

    Ties follow ``torch.topk``. NaN scores rank above every number, so NaN patches are written
    last."""

    largest = False


class TopKSelector(_KSelector):
    """Write the k highest-scoring patches per batch item (paper ablation)."""

    largest = True


class RandomKSelector(_KSelector):
    """Write k patches drawn uniformly without replacement, independently per batch item.

    Uses only the passed generator: one ``torch.rand(B, P, generator=g)`` draw per frame (on
    the generator's device; memix passes a CPU generator so the masks are the same on every
    machine), with the anchor's draw set below every uniform value, ranked with ``topk``.
    Nothing is drawn when k writes none or all eligible patches."""

    needs_scores = False

    def __call__(
        self, patch_scores: Tensor, generator: torch.Generator, k: int | None = None
    ) -> Tensor:
        import torch

        _check_scores(patch_scores)
        b, p = patch_scores.shape
        count = self.count(p, k)
        anchor = self.params.anchor
        n_eligible = p - (anchor is not None)
        if anchor is not None:
            _eligible(p, anchor, patch_scores.device)
        if 0 < count < n_eligible:
            draw = torch.rand(b, p, generator=generator, device=generator.device)
            if anchor is not None:
                draw[:, anchor] = -1.0  # below every uniform draw: never among the k largest
            idx = torch.topk(draw, count, dim=1, largest=True, sorted=False).indices
            mask = torch.zeros(b, p, dtype=torch.bool, device=patch_scores.device)
            return mask.scatter_(1, idx.to(patch_scores.device), True)
        return _mask_from_ranking(patch_scores, count, anchor, True, patch_scores.device)


class EmptyParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class _ConstantSelector:
    """A selector whose mask ignores the scores: every patch written, or none."""

    Params = EmptyParams
    supports_k: ClassVar[bool] = False
    needs_scores: ClassVar[bool] = False
    write: ClassVar[bool]

    def __init__(self, params: EmptyParams, spec: StateSpec) -> None:
        self.params = params

    def __call__(self, patch_scores: Tensor, generator: torch.Generator) -> Tensor:
        import torch

        _check_scores(patch_scores)
        return torch.full(
            patch_scores.shape, self.write, dtype=torch.bool, device=patch_scores.device
        )


class AllSelector(_ConstantSelector):
    """Write every patch (the CUT3R/TTT3R/TTSA3R rule)."""

    write = True


class NoneSelector(_ConstantSelector):
    """Write nothing: the state is frozen (paper "no-update" ablation)."""

    write = False
