"""State-dict manifests of both full configurations, built on the meta device."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from memix_cut3r.adapter import Cut3rAdapter
from memix_cut3r.model import Cut3rModel, get_config
from memix_cut3r.oracle import default_oracle_dir

REFERENCE = default_oracle_dir().parent / "reference"

CASES = [
    ("cut3r-224-linear", "cut3r_224_linear_keys.json", 1056, 748_443_655),
    ("cut3r-512-dpt", "cut3r_512_dpt_keys.json", 1248, 793_307_858),
]


@pytest.mark.parametrize(("name", "keys_file", "n_keys", "n_params"), CASES)
def test_state_dict_matches_official_manifest(name, keys_file, n_keys, n_params):
    path = REFERENCE / keys_file
    if not path.is_file():
        pytest.skip(f"{path} not available")
    ref = json.loads(Path(path).read_text())
    with torch.device("meta"):
        model = Cut3rModel(get_config(name))
    sd = model.state_dict()
    mine = [(k, list(v.shape), str(v.dtype).replace("torch.", "")) for k, v in sd.items()]
    assert len(mine) == n_keys
    assert [tuple(r) for r in ref] == [tuple(m) for m in mine]  # names, shapes, dtypes, order
    assert sum(p.numel() for p in model.parameters()) == n_params  # aliases counted once


def test_dpt_alias_keys_share_one_tensor():
    with torch.device("meta"):
        model = Cut3rModel(get_config("cut3r-512-dpt"))
    sd = model.state_dict(keep_vars=True)
    for head in ("dpt_self", "dpt_cross", "dpt_rgb"):
        for k in range(1, 5):
            a = sd[f"downstream_head.{head}.scratch.layer{k}_rn.weight"]
            b = sd[f"downstream_head.{head}.scratch.layer_rn.{k - 1}.weight"]
            assert a is b


@pytest.mark.parametrize("name", ["cut3r-224-linear", "cut3r-512-dpt"])
def test_released_state_spec(name):
    with torch.device("meta"):
        model = Cut3rModel(get_config(name))
    spec = Cut3rAdapter().state_spec(model)
    assert (spec.num_tokens, spec.dim, spec.num_layers) == (768, 768, 12)
    assert spec.grid == (28, 28)  # 768 tokens, 28 per row, last row holds 12
    assert spec.num_prefix_keys == 1
