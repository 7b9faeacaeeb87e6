"""The hook file attaches to the official ``ARCroco3DStereo`` (CUT3R/CUT3R code) without
editing it, and gives the same result as on our model.

Skips when the upstream code is not importable. Point ``MEMIX_CUT3R_UPSTREAM`` at a CUT3R
checkout (its ``src`` and ``src/croco`` are put on ``sys.path``) to run it; without the
compiled RoPE kernel the upstream pure-PyTorch RoPE cannot take the pose token's negative
position, so the test substitutes the fixtures' documented fix (angles ``pos · inv_freq``)
for the duration of the test.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

pytest.importorskip("memix.session")

import memix

from memix_cut3r import oracle
from memix_cut3r.adapter import Cut3rAdapter


def _upstream(monkeypatch):
    root = os.environ.get("MEMIX_CUT3R_UPSTREAM")
    if root:
        for sub in ("src/croco", "src"):
            monkeypatch.syspath_prepend(os.path.join(root, sub))
    try:
        import models.pos_embed as pos_embed  # type: ignore
        from dust3r.model import ARCroco3DStereo, ARCroco3DStereoConfig  # type: ignore
    except Exception as e:  # not installed, or its dependencies are missing
        pytest.skip(f"upstream CUT3R code (dust3r.model) is not importable: {e}")
    rope = pos_embed.RoPE2D
    if hasattr(rope, "get_cos_sin"):  # the pure-PyTorch fallback

        def apply_rope1d(self, tokens, pos1d, cos, sin):
            d = tokens.shape[-1]
            inv = 1.0 / (self.base ** (torch.arange(0, d, 2).float().to(tokens.device) / d))
            ang = (pos1d.float()[..., None] * inv).to(tokens.dtype)
            ang = torch.cat((ang, ang), dim=-1)[:, None]
            return tokens * ang.cos() + self.rotate_half(tokens) * ang.sin()

        monkeypatch.setattr(rope, "apply_rope1d", apply_rope1d)
        monkeypatch.setattr(rope, "get_cos_sin", lambda self, *a: (None, None))
    return ARCroco3DStereo, ARCroco3DStereoConfig


def _fixture():
    for p in oracle.discover_fixtures():
        if p.name == "cut3r_tiny224linear":
            return oracle.load_fixture(p)
    pytest.skip("no cut3r_tiny224linear oracle fixture")


@pytest.mark.parametrize("policy_name", ["cut3r", "ttt3r_memix", "ttt3r_memix_per_layer"])
def test_attach_to_upstream_model_matches_ours(monkeypatch, policy_name):
    ARCroco3DStereo, ARCroco3DStereoConfig = _upstream(monkeypatch)
    fx = _fixture()
    raw = fx.config["model_config"]
    mc = {k: (float(v) if v in ("inf", "-inf") else v) for k, v in raw.items()}
    for key in ("depth_mode", "conf_mode", "pose_mode", "img_size"):
        mc[key] = tuple(float(x) if x in ("inf", "-inf") else x for x in mc[key])
    upstream = ARCroco3DStereo(ARCroco3DStereoConfig(**mc)).eval()
    mw = oracle._make_weights_module(fx.path.parent)
    upstream.load_state_dict(mw.build_state_dict(str(fx.path / "keys.json"), seed=0), strict=True)
    ad = Cut3rAdapter()
    assert ad.matches(upstream)
    policy = memix.load_policy(policy_name)
    if "memix" in policy_name:
        policy = policy.override({"selector.params.k": 52})
    views = oracle.fixture_views(fx)
    with memix.attach(upstream, policy, adapter=ad) as h, torch.no_grad():
        theirs, _ = upstream.forward_recurrent(views, "cpu")
        rec = h.session.last_step
    L = len(upstream.dec_blocks_state)
    assert rec.attention_calls == (L if "ttt3r" in policy_name else 0)
    assert rec.layer_calls == (L if "per_layer" in policy_name else 0)
    assert "_recurrent_rollout" not in upstream.__dict__ and "_init_state" not in upstream.__dict__
    ours_model = oracle.build_fixture_model(fx)  # float16 encoder numerics, as upstream
    with memix.attach(ours_model, policy, adapter=Cut3rAdapter()), torch.no_grad():
        ours = ours_model.forward_recurrent(views)
    for a, b in zip(ours, theirs, strict=True):
        for k in oracle.OUTPUT_KEYS:
            s = oracle.frame_statistic(a[k].numpy(), b[k].numpy(), "p999")
            assert s <= 1e-3, (k, s)


def test_adapter_recognises_the_upstream_class_name(tiny_linear):
    """The upstream model is matched by class name and structure (a stand-in class here)."""
    stand_in = type("ARCroco3DStereo", (type(tiny_linear),), {})
    m = stand_in.__new__(stand_in)
    m.__dict__.update(tiny_linear.__dict__)
    assert Cut3rAdapter().matches(m)
    assert not Cut3rAdapter().matches(torch.nn.Linear(2, 2))
    np.testing.assert_equal(Cut3rAdapter().state_spec(m).num_tokens, 56)
