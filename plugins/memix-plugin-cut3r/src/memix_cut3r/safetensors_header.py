"""Diagnosis of a safetensors header the library refused: which tensor, and what is wrong.

The safetensors library (``safe_open``) parses, validates and reads every file memix loads
(:func:`memix_cut3r.safetensors_io.mmap_safetensors`). Its errors often do not name the tensor
("invalid shape, data type, or offset for tensor"), and it accepts a header that lists a name
twice. So memix checks the names first (:func:`check_unique_names`) and, only when the library
has refused a file, walks the header here (:func:`read_header`) to name the tensor at fault.

The format (https://github.com/huggingface/safetensors, "Format") requires every entry to be
``{"dtype": str, "shape": [int ≥ 0, ...], "data_offsets": [begin, end]}`` with
``0 ≤ begin ≤ end`` relative to the data section, ``end − begin`` = the tensor's element
count × its dtype's size, and the byte ranges to *tile* the data section: sorted by offset,
each starts where the previous one ends, the first at 0 and the last at the end of the file —
no overlap (one tensor reading another's bytes), no gap, no trailing bytes. ``__metadata__``,
if present, maps strings to strings. :func:`read_header` checks all of it and raises
:class:`~memix_cut3r.errors.CheckpointError` naming the file and the tensor.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import torch

from .errors import CheckpointError, not_safetensors

__all__ = ["ST_DTYPES", "TensorEntry", "read_header"]

ST_DTYPES: dict[str, torch.dtype] = {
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
"""The safetensors dtypes memix reads, by their header name."""

_FIELDS = ("dtype", "shape", "data_offsets")


@dataclass(frozen=True)
class TensorEntry:
    """One validated header entry; ``begin`` / ``end`` are offsets into the data section."""

    name: str
    dtype: torch.dtype
    shape: tuple[int, ...]
    begin: int
    end: int

    @property
    def numel(self) -> int:
        """The element count (``prod(shape)``)."""
        return math.prod(self.shape)


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


class _DuplicateName(ValueError):
    """A header that names one tensor twice."""


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateName(f"the header names {k!r} twice")
        out[k] = v
    return out


def _entry(path: Path, name: str, raw: object, data_size: int) -> TensorEntry:
    """Check one header entry on its own (the tiling is checked by :func:`_check_tiling`)."""
    where = f"{path}: tensor {name}"
    if not isinstance(raw, dict):
        raise CheckpointError(
            f"{where}: the header entry is a {type(raw).__name__}; expected an object with "
            f"{', '.join(_FIELDS)}"
        )
    missing = [f for f in _FIELDS if f not in raw]
    if missing:
        raise CheckpointError(
            f"{where}: the header entry lacks {', '.join(missing)}; each entry needs "
            f"{', '.join(_FIELDS)}"
        )
    dtype = ST_DTYPES.get(raw["dtype"]) if isinstance(raw["dtype"], str) else None
    if dtype is None:
        raise CheckpointError(
            f"{where}: dtype {raw['dtype']!r} is not supported; supported: {', '.join(ST_DTYPES)}"
        )
    shape = raw["shape"]
    if not isinstance(shape, list) or not all(_is_int(d) and d >= 0 for d in shape):
        raise CheckpointError(f"{where}: shape {shape!r} is not a list of integers ≥ 0")
    offsets = raw["data_offsets"]
    if not (
        isinstance(offsets, list)
        and len(offsets) == 2
        and all(_is_int(x) for x in offsets)
        and 0 <= offsets[0] <= offsets[1]
    ):
        raise CheckpointError(
            f"{where}: data_offsets {offsets!r} is not two integers [begin, end] with "
            "0 ≤ begin ≤ end"
        )
    entry = TensorEntry(name, dtype, tuple(shape), offsets[0], offsets[1])
    need = entry.numel * torch.empty((), dtype=dtype).element_size()
    if entry.end - entry.begin != need:
        raise CheckpointError(
            f"{where}: data_offsets {offsets} span {entry.end - entry.begin} bytes; shape "
            f"{list(shape)} of {raw['dtype']} needs {need}"
        )
    if entry.end > data_size:
        raise CheckpointError(
            f"{where}: data_offsets {offsets} run past the end of the data section "
            f"({data_size} bytes): the file is truncated or its header damaged"
        )
    return entry


def _check_tiling(path: Path, entries: list[TensorEntry], data_size: int) -> None:
    """The byte ranges must cover ``[0, data_size)`` exactly once: overlaps (the more telling
    damage: a tensor reading another's bytes) are looked for first, then gaps."""
    ordered = sorted(entries, key=lambda e: (e.begin, e.end))
    last: TensorEntry | None = None  # the range ending furthest so far
    for e in ordered:
        if last is not None and e.begin < last.end:
            raise CheckpointError(
                f"{path}: tensor {e.name}: data_offsets [{e.begin}, {e.end}] overlap tensor "
                f"{last.name}'s [{last.begin}, {last.end}]; each tensor must have bytes of "
                "its own (the ranges tile the data section without overlap)"
            )
        if last is None or e.end >= last.end:
            last = e
    pos = 0
    for e in ordered:
        if e.begin > pos:
            raise CheckpointError(
                f"{path}: tensor {e.name}: data_offsets [{e.begin}, {e.end}] leave bytes "
                f"[{pos}, {e.begin}) of the data section to no tensor; the ranges must tile "
                "the data section without gaps"
            )
        pos = e.end
    if pos != data_size:
        raise CheckpointError(
            f"{path}: the tensors cover {pos} of the data section's {data_size} bytes; "
            "the file has trailing bytes that belong to no tensor"
        )


def check_unique_names(f: BinaryIO, path: Path, file_size: int) -> None:
    """Refuse a header that names a tensor twice (the safetensors library keeps one silently).

    Only the JSON is read; everything else about the header is left to the library.
    """
    import struct

    try:
        head = f.read(8)
        (n,) = struct.unpack("<Q", head) if len(head) == 8 else (file_size,)
        if n <= file_size - 8:
            json.loads(f.read(n), object_pairs_hook=_no_duplicates)
    except _DuplicateName as e:
        raise not_safetensors(path, e) from None
    except Exception:  # not JSON at all: the library says why
        return


def read_header(f: BinaryIO, path: Path, file_size: int) -> tuple[int, list[TensorEntry]]:
    """Read and validate the header of the open safetensors file ``f`` (at offset 0).

    Returns ``(n, entries)``: the data section starts at byte ``8 + n``. Raises
    :class:`CheckpointError` naming ``path`` (and the tensor) for anything the format does
    not allow: an unreadable header, a duplicate name, a malformed entry, an unsupported
    dtype, byte ranges that do not match their shape or do not tile the data section.
    """
    import struct

    try:
        head = f.read(8)
        if len(head) < 8:
            raise ValueError("the file is shorter than the 8-byte header length")
        (n,) = struct.unpack("<Q", head)
        if n > file_size - 8:
            raise ValueError(f"header length {n} exceeds the file size")
        header = json.loads(f.read(n), object_pairs_hook=_no_duplicates)
        if not isinstance(header, dict):
            raise ValueError("the header is not a JSON object")
    except Exception as e:
        raise not_safetensors(path, e) from None
    meta = header.get("__metadata__", {})
    if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
        raise CheckpointError(f"{path}: __metadata__ must be a JSON object of strings")
    data_size = file_size - 8 - n
    entries = [_entry(path, k, v, data_size) for k, v in header.items() if k != "__metadata__"]
    _check_tiling(path, entries, data_size)
    return n, entries
