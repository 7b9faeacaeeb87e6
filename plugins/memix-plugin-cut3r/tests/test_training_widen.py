"""``training/widen.py``: the decoder side doubled in width, the function unchanged."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="module")
def tr(training_modules):
    """The training modules, imported from training/."""
    return training_modules("widen", "model_io", "rollout")


@pytest.fixture(scope="module")
def micro(tr):
    torch.manual_seed(0)
    model, cfg = tr["model_io"].build_model("micro")
    with torch.no_grad():  # move every parameter off its initial value (LN weights are 1)
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    return model.eval(), cfg


def test_copies_duplicates_each_block_in_place(tr) -> None:
    m = tr["widen"].copies(2, 3)  # two blocks of width 3 → new width 12
    assert m.tolist() == [[0, 3], [1, 4], [2, 5], [6, 9], [7, 10], [8, 11]]


@pytest.mark.parametrize(("noise", "tol"), [(0.0, 1e-10), (0.5, 1e-5)])
def test_widened_network_computes_the_same_outputs(tr, micro, noise, tol) -> None:
    """Exact in float64 without ε; with ε only the float32 rounding of w/2 ± ε remains."""
    model, cfg = micro
    wide, wcfg = tr["widen"].widen(model, cfg, noise=noise, seed=1)
    assert wcfg["dec_embed_dim"] == 2 * cfg["dec_embed_dim"]
    assert wcfg["dec_num_heads"] == 2 * cfg["dec_num_heads"]
    assert wcfg["state_dec_num_heads"] == 2 * cfg["state_dec_num_heads"]
    # in float64, so that what is compared is the function, not float32 arithmetic
    imgs = torch.rand(2, 5, 3, *cfg["img_size"], dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        a = tr["rollout"].rollout(model.double(), imgs)
        b = tr["rollout"].rollout(wide.double(), imgs)
    model.float()
    for k in ("pts_self", "conf_self", "pts_world", "conf_world", "pose"):
        x, y = getattr(a, k), getattr(b, k)  # world points of this random net reach ~1e5
        assert float((x - y).abs().max()) <= tol * float(x.abs().max()), k


def test_encoder_side_is_copied_and_split_weights_differ(tr, micro) -> None:
    model, cfg = micro
    wide, _ = tr["widen"].widen(model, cfg, noise=1e-2, seed=1)
    old, new = model.state_dict(), wide.state_dict()
    for k in ("enc_blocks.0.attn.qkv.weight", "patch_embed.proj.weight", "register_tokens.weight"):
        assert torch.equal(new[k], old[k])
    d = cfg["dec_embed_dim"]
    w_old, w_new = old["dec_blocks.0.mlp.fc2.weight"], new["dec_blocks.0.mlp.fc2.weight"]
    assert w_new.shape == (2 * d, 2 * w_old.shape[1])
    m_in = tr["widen"].copies(w_old.shape[1] // d, d)
    halves = w_new[:d][:, m_in[:, 0]], w_new[:d][:, m_in[:, 1]]
    torch.testing.assert_close(halves[0] + halves[1], w_old)  # the split sums to the weight
    assert not torch.equal(halves[0], halves[1])  # ε breaks the symmetry of the copies
    # the points head's output (4·p² values per token) and the 7-vector pose keep their size
    assert (
        new["downstream_head.proj.fc2.weight"].shape[0]
        == old["downstream_head.proj.fc2.weight"].shape[0]
    )
    assert new["downstream_head.pose_head.mlp.fc2.weight"].shape[0] == 7


def test_cli_writes_loadable_weights_and_refuses_a_missing_file(
    tr, micro, tmp_path, capsys
) -> None:
    model, cfg = micro
    src, dst = tmp_path / "in.safetensors", tmp_path / "out.safetensors"
    tr["model_io"].save_weights(model, cfg, src, {})
    assert tr["widen"].main([str(src), str(dst), "--noise", "0"]) == 0
    assert "dec_embed_dim 64" in capsys.readouterr().out
    _, wcfg = tr["model_io"].load_weights(dst)
    assert wcfg["dec_embed_dim"] == 2 * cfg["dec_embed_dim"]
    from memix_cut3r.loading import build_model  # the plugin rebuilds it from the metadata

    assert build_model(None, dst) is not None
    with pytest.raises(SystemExit, match="no such weights file"):
        tr["widen"].main([str(tmp_path / "missing.safetensors"), str(dst)])


def test_copy_divergence_is_zero_after_widening_and_sees_drift(tr, micro, tmp_path, capsys) -> None:
    model, cfg = micro
    widen = tr["widen"]
    d = cfg["dec_embed_dim"]
    wide, wcfg = widen.widen(model, cfg, noise=0.5, seed=2)
    sd = {k: v.clone() for k, v in wide.state_dict().items()}
    div = widen.copy_divergence(sd, d)
    assert div and max(div.values()) < 1e-6  # large ε, yet the copies compute the same
    assert "dec_blocks.0.mlp.fc2.weight" in div and "enc_blocks.0.mlp.fc2.weight" not in div
    sd["dec_blocks.0.mlp.fc2.weight"][0] += 1.0  # one copy of one output unit moves
    moved = widen.copy_divergence(sd, d)
    assert moved["dec_blocks.0.mlp.fc2.weight"] > 0.01
    assert moved["dec_blocks.0.mlp.fc1.weight"] == div["dec_blocks.0.mlp.fc1.weight"]
    path = tmp_path / "wide.safetensors"
    tr["model_io"].save_weights(wide, wcfg, path, {})
    assert widen.main([str(path), "--report"]) == 0
    assert "copy divergence median 0.0000" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="2"):
        widen.main([str(path)])  # neither DST nor --report


def test_rgb_head_keeps_its_output_and_other_heads_are_refused(tr) -> None:
    mio = tr["model_io"]
    cfg = {**mio.CONFIGS["micro"], "rgb_head": True}
    model = tr["widen"].TinyCUT3R(mio.tiny_config_from(cfg)).eval()
    wide, _ = tr["widen"].widen(model, cfg, noise=0.5)  # strict load: shapes must fit
    assert wide.state_dict()["downstream_head.rgb_proj.fc2.weight"].shape[0] == 3 * 8 * 8
    with pytest.raises(ValueError, match="only the linear head"):
        tr["widen"].widen(model, {**cfg, "head_type": "dpt"})
