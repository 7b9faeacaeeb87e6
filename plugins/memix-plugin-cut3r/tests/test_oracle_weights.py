"""The fixtures' weight recipe (``oracle-init-v2``), rebuilt without the oracle's generator."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
import zlib
from pathlib import Path

import pytest
import torch

from memix_cut3r import oracle, oracle_weights

EXTRA_DIR = Path(__file__).resolve().parent / "data" / "oracle_extra"


def _manifest(tmp_path: Path, entries: list) -> Path:
    p = tmp_path / "keys.json"
    p.write_text(json.dumps(entries))
    return p


def _randn(name: str, shape: tuple[int, ...], seed: int) -> torch.Tensor:
    s = (seed * 1_000_003 + zlib.crc32(name.encode())) % 2**63
    return torch.randn(shape, generator=torch.Generator().manual_seed(s))


def test_each_rule_of_the_recipe(tmp_path) -> None:
    keys = _manifest(
        tmp_path,
        [
            ["blocks.0.norm1.weight", [4], None],
            ["blocks.0.norm1.bias", [4], None],
            ["blocks.0.attn.qkv.weight", [6, 4], None],
            ["patch.proj.weight", [3, 2, 2, 2], None],
            ["pose_token", [1, 1, 4], None],
            ["pose_retriever.mem", [2, 4], None],
            ["head.alias.weight", [3, 2, 2, 2], "patch.proj.weight"],
        ],
    )
    sd = oracle_weights.build_state_dict(keys, seed=3)
    assert list(sd) == [
        "blocks.0.norm1.weight",
        "blocks.0.norm1.bias",
        "blocks.0.attn.qkv.weight",
        "patch.proj.weight",
        "pose_token",
        "pose_retriever.mem",
        "head.alias.weight",
    ]
    assert torch.equal(
        sd["blocks.0.norm1.weight"], _randn("blocks.0.norm1.weight", (4,), 3) * 0.1 + 1.0
    )
    assert torch.equal(sd["blocks.0.norm1.bias"], _randn("blocks.0.norm1.bias", (4,), 3) * 0.02)
    w = _randn("blocks.0.attn.qkv.weight", (6, 4), 3) * (1.0 / math.sqrt(4))
    assert torch.equal(sd["blocks.0.attn.qkv.weight"], w)
    conv = _randn("patch.proj.weight", (3, 2, 2, 2), 3) * (1.0 / math.sqrt(8))
    assert torch.equal(sd["patch.proj.weight"], conv)
    assert torch.equal(sd["pose_token"], _randn("pose_token", (1, 1, 4), 3))
    assert torch.equal(sd["pose_retriever.mem"], _randn("pose_retriever.mem", (2, 4), 3))
    assert sd["head.alias.weight"] is sd["patch.proj.weight"]  # the same tensor, no own draw
    # the seed changes every tensor
    other = oracle_weights.build_state_dict(keys, seed=4)
    assert not any(torch.equal(sd[k], other[k]) for k in sd)


def test_bad_manifests_are_refused_with_the_entry(tmp_path) -> None:
    cases = [
        ([["a.weight", [2, "x"], None]], r"a\.weight: shape \[2, 'x'\]"),
        ([["a.weight", [2]]], r"entry 0 is"),
        ([["b.weight", [2], "a.weight"]], r"alias of a\.weight, not listed before it"),
        (
            [["a.weight", [2, 2], None], ["b.weight", [4], "a.weight"]],
            r"shape \(4,\) but its alias",
        ),
        ({"a": 1}, r"non-empty list"),
    ]
    for entries, match in cases:
        with pytest.raises(oracle_weights.FixtureWeightsError, match=match):
            oracle_weights.build_state_dict(_manifest(tmp_path, entries), seed=0)
    (tmp_path / "keys.json").write_text("[not json")
    with pytest.raises(oracle_weights.FixtureWeightsError, match="cannot read"):
        oracle_weights.build_state_dict(tmp_path / "keys.json", seed=0)


def test_matches_the_oracle_generator_and_checksums() -> None:
    """Bit-identical to the shared make_weights.py, on a linear and an aliased DPT manifest."""
    root = oracle.default_oracle_dir()
    if not (root / "make_weights.py").is_file():
        pytest.skip("no shared oracle generator")
    spec = importlib.util.spec_from_file_location("_shared_make_weights", root / "make_weights.py")
    mw = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mw)
    for name in ("cut3r_tiny224linear", "cut3r_tiny512dpt"):
        if not (root / name).is_dir():
            continue
        cfg = json.loads((root / name / "config.json").read_text())
        ours = oracle_weights.build_state_dict(root / name / "keys.json", cfg["weights"]["seed"])
        theirs = mw.build_state_dict(str(root / name / "keys.json"), seed=cfg["weights"]["seed"])
        assert list(ours) == list(theirs)
        assert all(torch.equal(ours[k], theirs[k]) for k in ours)
        assert oracle_weights.state_dict_sha256(ours) == cfg["weights"]["sha256"]


def _extra_fixture_copy(tmp_path: Path, **weights) -> oracle.Fixture:
    src = EXTRA_DIR / "ttsa3r_tiny224linear_flags_stress"
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    cfg = json.loads((dst / "config.json").read_text())
    cfg["weights"].update(weights)
    (dst / "config.json").write_text(json.dumps(cfg))
    return oracle.load_fixture(dst)


def test_fixture_weights_are_checked_against_their_sha256(tmp_path) -> None:
    fx = oracle.load_fixture(EXTRA_DIR / "ttsa3r_tiny224linear_flags_stress")
    sd = oracle.fixture_state_dict(fx)  # no make_weights.py beside it: our recipe, checked
    assert oracle_weights.state_dict_sha256(sd) == fx.config["weights"]["sha256"]
    bad = _extra_fixture_copy(tmp_path, sha256="0" * 64)
    with pytest.raises(oracle_weights.FixtureWeightsError, match="rebuilt weights have sha256"):
        oracle.fixture_state_dict(bad)


def test_unknown_recipe_without_a_generator_is_refused(tmp_path) -> None:
    fx = _extra_fixture_copy(tmp_path, recipe="oracle-init-v9")
    with pytest.raises(
        oracle_weights.FixtureWeightsError, match="'oracle-init-v9' and no make_weights"
    ):
        oracle.fixture_state_dict(fx)
