"""The hook file attaches to the official ``ARCroco3DStereo`` (CUT3R/CUT3R code) without
editing it, and gives the same result as on our model. Skips when upstream is absent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("memix.session")

import memix

from memix_cut3r import oracle
from memix_cut3r.adapter import Cut3rAdapter


def _upstream():
    try:
        from dust3r.model import ARCroco3DStereo, ARCroco3DStereoConfig  # type: ignore
    except Exception as e:  # not installed, or its dependencies are missing
        pytest.skip(f"upstream CUT3R code (dust3r.model) is not importable: {e}")
    return ARCroco3DStereo, ARCroco3DStereoConfig


def _fixture():
    for p in oracle.discover_fixtures():
        if p.name.startswith("cut3r_tiny224linear"):
            return oracle.load_fixture(p)
    pytest.skip("no cut3r_tiny224linear oracle fixture")


def test_attach_to_upstream_model_matches_ours():
    ARCroco3DStereo, ARCroco3DStereoConfig = _upstream()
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
    policy = memix.load_policy("ttt3r_memix").override({"selector.params.k": 52})
    views = oracle.fixture_views(fx)
    with memix.attach(upstream, policy, adapter=ad) as h, torch.no_grad():
        theirs, _ = upstream.forward_recurrent(views, "cpu")
        assert h.session.last_step.attention_calls == len(upstream.dec_blocks_state)
    assert "_recurrent_rollout" not in upstream.__dict__
    ours_model = oracle.build_fixture_model(fx)
    with memix.attach(ours_model, policy, adapter=Cut3rAdapter()), torch.no_grad():
        ours = ours_model.forward_recurrent(views)
    for a, b in zip(ours, theirs, strict=True):
        for k in oracle.OUTPUT_KEYS:
            s = oracle.frame_statistic(a[k].numpy(), b[k].numpy(), "p999")
            assert s <= 5e-3, (k, s)


def test_adapter_recognises_the_upstream_class_name(tiny_linear):
    """The upstream model is matched by class name and structure (a stand-in class here)."""
    stand_in = type("ARCroco3DStereo", (type(tiny_linear),), {})
    m = stand_in.__new__(stand_in)
    m.__dict__.update(tiny_linear.__dict__)
    assert Cut3rAdapter().matches(m)
    assert not Cut3rAdapter().matches(torch.nn.Linear(2, 2))
    np.testing.assert_equal(Cut3rAdapter().state_spec(m).num_tokens, 56)
