"""Recurrent-loop semantics of the model: update / reset / img_mask / ray_mask flags,
pose query after a reset, the TTSA3R state-write rule, RoPE numerics."""

from __future__ import annotations

import pytest
import torch

from memix_cut3r.model.rope import RoPE2D
from memix_cut3r.testing import make_views


def _run(model, views, **cfg):
    old = model.config
    model.config = old.with_options(**cfg) if cfg else old
    try:
        with torch.no_grad():
            rs = model.initial_state(1)
            trace = [rs]
            auxes = []
            for v in views:
                _, rs, aux = model.forward_step(v, rs, return_aux=True)
                trace.append(rs)
                auxes.append(aux)
    finally:
        model.config = old
    return trace, auxes


def test_update_false_freezes_state_and_memory(tiny_linear):
    views = make_views(4, update={2: False})
    trace, _ = _run(tiny_linear, views)
    assert torch.equal(trace[3].state_feat, trace[2].state_feat)
    assert torch.equal(trace[3].mem, trace[2].mem)
    assert not torch.equal(trace[4].state_feat, trace[3].state_feat)


def test_reset_restores_initial_values_and_pose_query(tiny_linear):
    views = make_views(4, reset={1: True})
    trace, aux = _run(tiny_linear, views)
    assert torch.equal(trace[2].state_feat, trace[0].init_state_feat)
    assert torch.equal(trace[2].mem, trace[0].init_mem)
    token = tiny_linear.pose_token.expand(1, -1, -1)
    assert torch.equal(aux[0]["pose_in"], token)  # frame 0: the learned pose token
    assert not torch.equal(aux[2]["pose_in"], token)  # CUT3R: the retriever after a reset
    with torch.no_grad():
        g = aux[2]["feat"].mean(dim=1, keepdim=True)
        asked = tiny_linear.pose_retriever.inquire(g, trace[0].init_mem)
    assert torch.equal(aux[2]["pose_in"], asked)
    _, aux = _run(tiny_linear, views, pose_query_after_reset="pose_token")  # TTT3R
    assert torch.equal(aux[2]["pose_in"], token)


def test_ttsa3r_write_rule_ignores_update_after_the_first_frame(tiny_linear):
    views = make_views(4, update={0: False, 2: False})
    trace, _ = _run(tiny_linear, views, state_write_rule="ttsa3r")
    assert torch.equal(trace[1].state_feat, trace[0].state_feat)  # frame 0: masked
    assert not torch.equal(trace[3].state_feat, trace[2].state_feat)  # frame 2: written
    assert torch.equal(trace[3].mem, trace[2].mem)  # memory still masked


def test_ray_map_only_view_predicts_without_writing(tiny_linear):
    views = make_views(2)
    ray = torch.randn(1, 48, 64, 6)
    views[1] = dict(
        views[1], ray_map=ray, img_mask=torch.tensor([False]), ray_mask=torch.tensor([True])
    )
    trace, aux = _run(tiny_linear, views)
    with torch.no_grad():
        ref, _ = tiny_linear._encode_ray_map(ray.permute(0, 3, 1, 2))
    assert torch.equal(aux[1]["feat"], ref)
    assert torch.equal(trace[2].state_feat, trace[1].state_feat)


def test_nan_ray_map_is_never_read(tiny_linear):
    views = make_views(1)
    views[0]["ray_map"] = torch.full((1, 48, 64, 6), float("nan"))
    with torch.no_grad():
        res, _ = tiny_linear.forward_step(views[0])
    assert all(torch.isfinite(v).all() for v in res.values())


def test_view_without_image_or_rays_is_refused(tiny_linear):
    v = dict(make_views(1)[0], img_mask=torch.tensor([False]))
    with pytest.raises(ValueError, match="neither an image nor a ray map"):
        tiny_linear.forward_step(v)


def test_rope_matches_the_formula_and_float16_rounds():
    rope = RoPE2D(100.0)
    d = 16
    t = torch.randn(1, 2, 3, d, dtype=torch.float64)
    pos = torch.tensor([[[-1, -1], [0, 2], [3, 1]]])
    out = rope(t.float(), pos).double()
    m = d // 2
    ref = t.clone()
    for half, axis in ((0, 0), (1, 1)):
        seg = t[..., half * m : (half + 1) * m]
        for i in range(m // 2):
            theta = pos[0, :, axis].double() * 100.0 ** (-2 * i / m)
            u, v = seg[..., i], seg[..., i + m // 2]
            ref[..., half * m + i] = u * theta.cos() - v * theta.sin()
            ref[..., half * m + i + m // 2] = v * theta.cos() + u * theta.sin()
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    h = rope(t.float(), pos, torch.float16)
    assert h.dtype == torch.float32
    assert torch.equal(h, h.half().float())  # values are float16-representable
    assert (h.double() - ref).abs().max() > 1e-5  # and differ from the float32 path


@pytest.mark.parametrize("hw", [(64, 48), (80, 48), (48, 80)])
def test_dpt_head_handles_portrait_and_odd_token_grids(tiny_dpt, hw):
    h, w = hw
    with torch.no_grad():
        res, _ = tiny_dpt.forward_step({"img": torch.rand(1, 3, h, w) * 2 - 1})
    for k in ("pts3d_in_self_view", "pts3d_in_other_view", "rgb"):
        assert tuple(res[k].shape) == (1, h, w, 3)
    assert tuple(res["conf"].shape) == (1, h, w)
    assert torch.isfinite(res["pts3d_in_other_view"]).all()


def test_build_options_reach_the_config_and_unknown_ones_are_refused():
    from memix_cut3r.checkpoint import config_name_of
    from memix_cut3r.loading import build_model

    m = build_model("cut3r-tiny-224linear", state_write_rule="ttsa3r", encoder_rope_dtype="float32")
    assert m.config.state_write_rule == "ttsa3r"
    assert m.config.encoder_rope_dtype == "float32"
    assert config_name_of(m.config) == "cut3r-tiny-224linear"
    with pytest.raises(TypeError, match=r"unknown build options \['state_write'\]"):
        build_model("cut3r-tiny-224linear", state_write="ttsa3r")
