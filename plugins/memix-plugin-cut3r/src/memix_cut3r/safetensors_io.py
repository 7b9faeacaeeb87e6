"""Strict, memory-mapped loading of safetensors weights into a model.

:func:`mmap_safetensors` reads a file through the safetensors library (``safe_open``);
:func:`load_safetensors` checks names, shapes, dtype kinds and finiteness (after narrowing to the
model's float32) against the model and lists every mismatch in one
:class:`~memix_cut3r.errors.CheckpointError`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from .errors import (
    CheckpointError,
    existing_file,
    non_finite_tensors,
    non_finite_text,
    not_safetensors,
)
from .safetensors_header import check_unique_names, read_header

__all__ = [
    "TENSOR_ALIGNMENT",
    "check_state_dict",
    "dtype_kind_problems",
    "float32_state",
    "load_safetensors",
    "mmap_safetensors",
    "weight_problems",
]


def check_state_dict(sd: dict[str, Any], expected: dict[str, tuple[int, ...]], source: str) -> None:
    """Raise :class:`CheckpointError` listing missing, unexpected and mis-shaped tensors."""
    missing = [k for k in expected if k not in sd]
    unexpected = [k for k in sd if k not in expected]
    shaped = [
        f"{k}: file {tuple(sd[k].shape)} vs model {expected[k]}"
        for k in expected
        if k in sd and tuple(sd[k].shape) != expected[k]
    ]
    if missing or unexpected or shaped:
        lines = [f"{source}: the checkpoint does not match the model"]
        for title, items in (
            ("missing", missing),
            ("unexpected", unexpected),
            ("mis-shaped", shaped),
        ):
            if items:
                lines.append(f"  {len(items)} {title}: " + "; ".join(items[:20]))
                if len(items) > 20:
                    lines.append(f"    ... and {len(items) - 20} more")
        raise CheckpointError("\n".join(lines))


TENSOR_ALIGNMENT = 64
"""Bytes; the alignment of torch's CPU allocator. Tensors are adopted from the map only
at this alignment, because some BLAS kernels give alignment-dependent last bits (MKL's
small-matrix GEMM on AMD EPYC, seen): a model loaded from a file then computes exactly
what the same weights compute in memory."""


def mmap_safetensors(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Every tensor of a safetensors file, read by the safetensors library (``safe_open``).

    The library parses and validates the header (entries, dtypes, byte ranges that tile the
    data section) and reads the tensors. memix adds what it does not check or say: a name that
    the header lists twice is refused (the library keeps one of them silently), and when the
    library refuses a file, :func:`~memix_cut3r.safetensors_header.read_header` names the
    tensor at fault (the library's message often does not). Tensors are copies owned by torch
    (64-byte aligned, see :data:`TENSOR_ALIGNMENT`); the file is never written.
    """
    from safetensors import SafetensorError, safe_open

    existing_file(path)
    path = Path(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        check_unique_names(f, path, size)
    try:
        with safe_open(str(path), framework="pt") as st:
            out = {k: _aligned(st.get_tensor(k)) for k in st.keys()}  # noqa: SIM118
    except SafetensorError as exc:
        with open(path, "rb") as f:
            read_header(f, path, size)  # raises naming the tensor when it can
        raise not_safetensors(path, exc) from None
    return out


def _aligned(t: torch.Tensor) -> torch.Tensor:
    """``t``, or a copy of it in torch's own (aligned) memory if its data is not aligned."""
    if t.numel() and t.data_ptr() % TENSOR_ALIGNMENT:
        return t.clone()
    return t


def float32_state(sd: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """``sd`` with every floating-point tensor as float32, and what is wrong with its values.

    The problems (empty if none) are one line for the tensors holding NaN or ±inf in the file
    and one for float64 tensors holding a finite value that float32 cannot represent (it would
    become inf): finiteness is checked *after* narrowing, so nothing non-finite is loaded.
    float16 / bfloat16 values always fit float32.
    """
    out = {
        k: v.float() if v.is_floating_point() and v.dtype != torch.float32 else v
        for k, v in sd.items()
    }
    nonfinite = non_finite_tensors(out)
    overflow = [
        k for k in nonfinite if sd[k].dtype == torch.float64 and bool(torch.isfinite(sd[k]).all())
    ]
    damaged = [k for k in nonfinite if k not in overflow]
    problems = [non_finite_text(damaged)] if damaged else []
    if overflow:
        top = torch.finfo(torch.float32).max
        values = ", ".join(
            f"tensor {k}: value {sd[k].abs().max().item():.6g} overflows float32"
            for k in overflow[:5]
        )
        more = f" and {len(overflow) - 5} more" if len(overflow) > 5 else ""
        problems.append(
            f"{len(overflow)} float64 tensor(s) hold values beyond float32's range (±{top:.6g}): "
            f"{values}{more}"
        )
    return out, problems


def load_safetensors(
    model: torch.nn.Module, path: str | os.PathLike, *, assign: bool = False
) -> None:
    """Load weights into ``model`` from a safetensors file, strictly.

    ``assign=True`` (for a model built on the meta device) adopts the read tensors instead of
    copying them into existing parameters."""
    path = Path(path)
    sd = mmap_safetensors(path)
    model_sd = model.state_dict()
    expected = {k: tuple(v.shape) for k, v in model_sd.items()}
    check_state_dict(sd, expected, str(path))
    kinds = dtype_kind_problems(sd, model_sd)
    if kinds:
        raise CheckpointError(f"{path}: " + kinds[0])
    sd, problems = float32_state(sd)  # the model is float32 (assign would adopt file dtypes)
    if problems:
        raise CheckpointError(f"{path}: " + "; ".join(problems))
    model.load_state_dict(sd, strict=True, assign=assign)


def dtype_kind_problems(sd: dict[str, torch.Tensor], model_sd: dict[str, Any]) -> list[str]:
    """One line (or none) naming the tensors of ``sd`` whose dtype is of another kind than the
    model's (an integer where a float weight belongs, a float where a bool flag belongs)."""
    kinds = [
        f"{k}: file {sd[k].dtype} vs model {v.dtype}"
        for k, v in model_sd.items()
        if k in sd
        and (
            sd[k].is_floating_point() != v.is_floating_point()
            or (sd[k].dtype == torch.bool) != (v.dtype == torch.bool)
        )
    ]
    if not kinds:
        return []
    more = f"; ... and {len(kinds) - 10} more" if len(kinds) > 10 else ""
    return [
        f"{len(kinds)} tensor(s) have the wrong kind of dtype (floating-point weights need F16, "
        "BF16, F32 or F64): " + "; ".join(kinds[:10]) + more
    ]


def weight_problems(
    sd: dict[str, torch.Tensor], model_sd: dict[str, Any], source: str
) -> list[str]:
    """Everything :func:`load_safetensors` would refuse in ``sd`` for a model whose state dict
    is ``model_sd`` (meta tensors are enough), as lines, in the order loading checks them:
    names and shapes, dtype kinds, values (NaN / inf, float64 beyond float32). ``memix cut3r
    info`` reports these, so it flags exactly what loading refuses."""
    problems: list[str] = []
    try:
        check_state_dict(sd, {k: tuple(v.shape) for k, v in model_sd.items()}, source)
    except CheckpointError as exc:
        problems += [line.strip() for line in str(exc).splitlines()[1:]]
    problems += dtype_kind_problems(sd, model_sd)
    problems += float32_state(sd)[1]
    return problems
