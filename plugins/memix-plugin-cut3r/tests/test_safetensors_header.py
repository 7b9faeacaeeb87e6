"""A damaged safetensors header is one :class:`CheckpointError` naming the file and the tensor,
on every loading path: with ``--config`` the header is read only by memix's own
``mmap_safetensors``, which must check what the safetensors library would (entries, dtypes,
byte ranges that tile the data section), never load one tensor from another's bytes."""

from __future__ import annotations

import copy
import json
import re
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import save_file

from memix_cut3r.checkpoint import CheckpointError, mmap_safetensors
from memix_cut3r.loading import build_model

CONFIG = "cut3r-tiny-224linear"
NAME = "decoder_embed.weight"  # a 2-D float32 tensor


@pytest.fixture(scope="module")
def good(tiny_linear, tmp_path_factory) -> tuple[dict[str, Any], bytes]:
    """The header (a dict) and data section of a valid file of ``tiny_linear``'s weights."""
    path = tmp_path_factory.mktemp("hdr") / "good.safetensors"
    save_file({k: v.contiguous() for k, v in tiny_linear.state_dict().items()}, str(path))
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    return json.loads(raw[8 : 8 + n]), raw[8 + n :]


def _write(path: Path, header: dict[str, Any], body: bytes) -> Path:
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    path.write_bytes(struct.pack("<Q", len(text)) + text + body)
    return path


def _other(header: dict[str, Any], size: int) -> str:
    """A tensor other than NAME with at least ``size`` bytes."""
    return next(
        k
        for k, e in header.items()
        if k not in (NAME, "__metadata__") and e["data_offsets"][1] - e["data_offsets"][0] >= size
    )


def _overlap(h: dict[str, Any]) -> None:
    begin, end = h[NAME]["data_offsets"]
    o = h[_other(h, end - begin)]["data_offsets"][0]
    h[NAME]["data_offsets"] = [o, o + end - begin]


def _set(field: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(h: dict[str, Any]) -> None:
        h[NAME][field] = value(h[NAME][field]) if callable(value) else value

    return edit


CASES: list[tuple[str, Callable[[dict[str, Any]], None], str]] = [
    ("overlap", _overlap, r"overlap tensor .*'s \[\d+, \d+\]; each tensor must have bytes"),
    (
        "negative offsets",
        _set("data_offsets", lambda o: [o[0] - o[1], 0]),
        r"data_offsets \[-\d+, 0\] is not two integers \[begin, end\] with 0 ≤ begin ≤ end",
    ),
    (
        "begin after end",
        _set("data_offsets", lambda o: [o[1], o[0]]),
        r"is not two integers \[begin, end\] with 0 ≤ begin ≤ end",
    ),
    (
        "float offsets",
        _set("data_offsets", lambda o: [float(o[0]), float(o[1])]),
        "is not two integers",
    ),
    (
        "negative shape",
        _set("shape", lambda s: [-d for d in s]),
        r"shape \[-\d+, -\d+\] is not a list of integers ≥ 0",
    ),
    ("float shape", _set("shape", lambda s: [s[0] + 0.5, s[1]]), "is not a list of integers ≥ 0"),
    ("bool shape", _set("shape", [True, True]), "is not a list of integers ≥ 0"),
    ("string shape", _set("shape", "96,96"), "is not a list of integers ≥ 0"),
    (
        "size mismatch",
        _set("shape", lambda s: [s[0] // 2, s[1]]),
        r"data_offsets \[\d+, \d+\] span \d+ bytes; shape \[\d+, \d+\] of F32 needs \d+",
    ),
    (
        "past the end",
        _set("data_offsets", lambda o: [o[0] + 10**9, o[1] + 10**9]),
        r"run past the end of the data section \(\d+ bytes\)",
    ),
    (
        "unknown dtype",
        _set("dtype", "F8_E5M2"),
        "dtype 'F8_E5M2' is not supported; supported: F64, F32, F16",
    ),
    ("dtype not a string", _set("dtype", 4), "dtype 4 is not supported"),
    ("entry a list", lambda h: h.__setitem__(NAME, [1, 2]), "the header entry is a list"),
    ("missing field", lambda h: h[NAME].pop("shape"), "the header entry lacks shape"),
]


@pytest.mark.parametrize(("case", "edit", "message"), CASES, ids=[c[0] for c in CASES])
def test_a_damaged_entry_names_the_tensor(good, tmp_path, case, edit, message) -> None:
    header, body = good
    h = copy.deepcopy(header)
    edit(h)
    path = _write(tmp_path / "bad.safetensors", h, body)
    for load in (lambda: mmap_safetensors(path), lambda: build_model(CONFIG, str(path))):
        with pytest.raises(CheckpointError) as exc:
            load()
        text = str(exc.value)
        assert text.startswith(f"{path}: tensor ") and "\n" not in text
        assert any(f"tensor {k}:" in text for k in h), text
        assert re.search(message, text), text


def test_ranges_must_tile_the_data_section(good, tmp_path) -> None:
    """No gap between tensors, no trailing bytes, no name twice, string metadata only."""
    header, body = good
    path = tmp_path / "bad.safetensors"
    h = copy.deepcopy(header)  # shift every tensor by 8 bytes: a gap before the first
    for k, e in h.items():
        if k != "__metadata__":
            e["data_offsets"] = [x + 8 for x in e["data_offsets"]]
    _write(path, h, b"\0" * 8 + body)
    with pytest.raises(CheckpointError, match=r"leave bytes \[0, 8\) of the data section"):
        mmap_safetensors(path)
    _write(path, header, body + b"\0" * 8)
    with pytest.raises(CheckpointError, match="the file has trailing bytes that belong to no"):
        build_model(CONFIG, str(path))
    twice = f'{{"{NAME}": {json.dumps(header[NAME])}, '
    text = json.dumps(header).replace("{", twice, 1).encode()
    path.write_bytes(struct.pack("<Q", len(text)) + text + body)
    with pytest.raises(CheckpointError, match=f"the header names '{NAME}' twice") as exc:
        mmap_safetensors(path)
    assert "not a readable safetensors file" in str(exc.value)
    _write(path, dict(header, __metadata__={"format": 1}), body)
    with pytest.raises(CheckpointError, match="__metadata__ must be a JSON object of strings"):
        build_model(CONFIG, str(path))


def test_a_valid_file_with_an_empty_tensor_loads(good, tmp_path) -> None:
    """Zero-size tensors (begin = end) are part of the tiling, not overlaps."""
    header, body = good
    h = dict(header, empty={"dtype": "F32", "shape": [0, 3], "data_offsets": [0, 0]})
    mapped = mmap_safetensors(_write(tmp_path / "ok.safetensors", h, body))
    assert mapped["empty"].shape == (0, 3)
    ref = {k: v for k, v in mapped.items() if k != "empty"}
    model = build_model(CONFIG, str(_write(tmp_path / "same.safetensors", header, body)))
    assert all(torch.equal(model.state_dict()[k], v) for k, v in ref.items())
