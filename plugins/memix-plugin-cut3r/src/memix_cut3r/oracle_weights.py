"""The oracle fixtures' seeded random weights (recipe ``oracle-init-v2``), and their checksum.

A fixture ships no weights: every tensor is a pure function of its state-dict name, its
shape and the seed in ``config.json → weights.seed`` (the oracle README, section 3):

* draw ``n = randn(shape)`` in float32 from a CPU generator seeded with
  ``(seed · 1 000 003 + crc32(name)) mod 2⁶³``;
* then, by the first rule that matches: an alias (``keys.json`` names ``alias_of``) is the
  very same tensor as its canonical name; a ``bias`` is ``0.02·n``; a token (``token`` in
  the name, or a last name component other than ``weight``) is ``n``; a 1-D ``weight`` (a
  LayerNorm) is ``0.1·n + 1``; any other ``weight`` is ``n / sqrt(prod(shape[1:]))``.

The checksum is the sha256 of the float32 little-endian bytes of every ``keys.json`` entry,
aliases included, in ``keys.json`` order. ``torch.randn`` is only guaranteed to repeat on
CPU with the same torch major version, so callers compare it with the fixture's.
"""

from __future__ import annotations

import hashlib
import json
import math
import zlib
from pathlib import Path

import torch

RECIPE = "oracle-init-v2"
_SEED_MULTIPLIER = 1_000_003


class FixtureWeightsError(ValueError):
    """The fixture's weights cannot be rebuilt (unknown recipe, bad manifest, bad checksum)."""


def seed_for(name: str, seed: int) -> int:
    """The generator seed of the tensor called ``name``."""
    return (seed * _SEED_MULTIPLIER + zlib.crc32(name.encode("utf-8"))) % 2**63


def _value(name: str, shape: tuple[int, ...], seed: int) -> torch.Tensor:
    gen = torch.Generator(device="cpu").manual_seed(seed_for(name, seed))
    n = torch.randn(shape, generator=gen, dtype=torch.float32)
    last = name.rsplit(".", 1)[-1]
    if last == "bias":
        return n * 0.02
    if "token" in name or last != "weight":
        return n
    if len(shape) == 1:
        return n * 0.1 + 1.0
    return n * (1.0 / math.sqrt(math.prod(shape[1:])))


def read_manifest(path: Path) -> list[tuple[str, tuple[int, ...], str | None]]:
    """``keys.json``: ``[name, shape, alias_of]`` entries in state-dict order."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise FixtureWeightsError(f"{path}: cannot read the state-dict manifest: {e}") from e
    out = []
    for i, entry in enumerate(raw if isinstance(raw, list) else []):
        if not (isinstance(entry, list) and len(entry) == 3 and isinstance(entry[0], str)):
            raise FixtureWeightsError(
                f"{path}: entry {i} is {entry!r}, expected [name, shape, alias_of]"
            )
        name, shape, alias = entry
        if not (isinstance(shape, list) and all(isinstance(d, int) and d >= 0 for d in shape)):
            raise FixtureWeightsError(f"{path}: {name}: shape {shape!r} is not a list of sizes")
        out.append((name, tuple(shape), alias))
    if not out:
        raise FixtureWeightsError(f"{path}: expected a non-empty list of [name, shape, alias_of]")
    return out


def build_state_dict(keys_json: Path, seed: int) -> dict[str, torch.Tensor]:
    """The fixture state dict; an alias is the same tensor object as its canonical name."""
    sd: dict[str, torch.Tensor] = {}
    for name, shape, alias in read_manifest(keys_json):
        if alias is None:
            sd[name] = _value(name, shape, seed)
            continue
        if alias not in sd:
            raise FixtureWeightsError(
                f"{keys_json}: {name} is an alias of {alias}, not listed before it"
            )
        if tuple(sd[alias].shape) != shape:
            raise FixtureWeightsError(
                f"{keys_json}: {name} has shape {shape} but its alias {alias} has "
                f"{tuple(sd[alias].shape)}"
            )
        sd[name] = sd[alias]
    return sd


def state_dict_sha256(sd: dict[str, torch.Tensor]) -> str:
    """sha256 of every tensor's float32 little-endian bytes, in ``sd``'s order."""
    h = hashlib.sha256()
    for t in sd.values():
        h.update(t.detach().to(torch.float32).contiguous().numpy().astype("<f4").tobytes())
    return h.hexdigest()
