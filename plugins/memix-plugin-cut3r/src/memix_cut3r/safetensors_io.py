"""Strict, memory-mapped loading of safetensors weights into a model.

:func:`mmap_safetensors` maps a file copy-on-write (nothing is read until used);
:func:`load_safetensors` checks names, shapes, dtype kinds and finiteness against the model
and lists every mismatch in one :class:`~memix_cut3r.errors.CheckpointError`.
"""

from __future__ import annotations

import json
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

__all__ = ["check_state_dict", "load_safetensors", "mmap_safetensors"]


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

_ST_DTYPES = {
    "F64": torch.float64,
    "F32": torch.float32,
    "F16": torch.float16,
    "BF16": torch.bfloat16,
    "I64": torch.int64,
    "I32": torch.int32,
    "I16": torch.int16,
    "I8": torch.int8,
    "U8": torch.uint8,
    "BOOL": torch.bool,
}


def mmap_safetensors(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Tensors of a safetensors file backed by a private (copy-on-write) memory map.

    Nothing is read until a tensor's pages are touched, and in-place changes never reach the
    file. A tensor whose data does not start on a :data:`TENSOR_ALIGNMENT` boundary is
    copied into memory of torch's own (aligned) allocation instead.
    """
    import mmap
    import struct

    path = Path(path)
    existing_file(path)
    with open(path, "rb") as f:
        try:
            (n,) = struct.unpack("<Q", f.read(8))
            if n > os.fstat(f.fileno()).st_size - 8:
                raise ValueError(f"header length {n} exceeds the file size")
            header = json.loads(f.read(n))
            if not isinstance(header, dict):
                raise ValueError("the header is not a JSON object")
        except Exception as e:
            raise not_safetensors(path, e) from None
        size = os.fstat(f.fileno()).st_size
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_COPY) if size > 8 + n else None
    out: dict[str, torch.Tensor] = {}
    base = 8 + n
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        try:
            dtype = _ST_DTYPES.get(entry.get("dtype"))
            shape = tuple(int(d) for d in entry["shape"])
            start, end = (int(x) for x in entry["data_offsets"])
        except (AttributeError, KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{path}: tensor {name}: malformed header entry ({e})") from None
        if dtype is None:
            raise CheckpointError(
                f"{path}: tensor {name} has unsupported dtype {entry.get('dtype')}; "
                f"supported: {', '.join(_ST_DTYPES)}"
            )
        count = 1
        for d in shape:
            count *= d
        itemsize = torch.empty((), dtype=dtype).element_size()
        if end - start != count * itemsize or base + end > size:
            raise CheckpointError(f"{path}: tensor {name}: data offsets do not match its shape")
        if count == 0 or mm is None:
            out[name] = torch.empty(shape, dtype=dtype)
            continue
        offset = base + start
        if offset % TENSOR_ALIGNMENT:
            t = torch.empty(count, dtype=dtype)
            raw = torch.frombuffer(mm, dtype=torch.uint8, count=end - start, offset=offset)
            t.view(torch.uint8).copy_(raw)
        else:
            t = torch.frombuffer(mm, dtype=dtype, count=count, offset=offset)
        out[name] = t.view(shape)
    return out


def load_safetensors(
    model: torch.nn.Module, path: str | os.PathLike, *, assign: bool = False
) -> None:
    """Load weights into ``model`` from a memory-mapped safetensors file, strictly.

    ``assign=True`` (for a model built on the meta device) adopts the mapped tensors instead
    of copying them into existing parameters: float32 weights that lie on a
    :data:`TENSOR_ALIGNMENT` boundary in the file are then never copied."""
    import warnings

    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # frombuffer on a copy-on-write map
        sd = mmap_safetensors(path)
    model_sd = model.state_dict()
    expected = {k: tuple(v.shape) for k, v in model_sd.items()}
    check_state_dict(sd, expected, str(path))
    kinds = [
        f"{k}: file {sd[k].dtype} vs model {v.dtype}"
        for k, v in model_sd.items()
        if sd[k].is_floating_point() != v.is_floating_point()
        or (sd[k].dtype == torch.bool) != (v.dtype == torch.bool)
    ]
    if kinds:
        more = f"; ... and {len(kinds) - 10} more" if len(kinds) > 10 else ""
        raise CheckpointError(
            f"{path}: {len(kinds)} tensor(s) have the wrong kind of dtype (floating-point weights "
            f"need F16, BF16, F32 or F64): " + "; ".join(kinds[:10]) + more
        )
    nonfinite = non_finite_tensors(sd)
    if nonfinite:
        raise CheckpointError(f"{path}: {non_finite_text(nonfinite)}")
    # half-precision files are widened to the model's float32 (assign would adopt their dtype)
    sd = {
        k: v.float() if v.is_floating_point() and v.dtype != torch.float32 else v
        for k, v in sd.items()
    }
    model.load_state_dict(sd, strict=True, assign=assign)
