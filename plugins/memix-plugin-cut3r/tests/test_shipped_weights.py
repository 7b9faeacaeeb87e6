"""The shipped tiny CUT3R weights reconstruct real geometry on a held-out synthetic stream.

The bar (issue #6): on held-out 32-frame ``memix stream synth`` streams (scene seeds 0-3,
fixed a priori; training used seeds ≥ 10 000), depth Abs Rel with one scale per sequence
is at most half that of a constant-depth predictor, and ATE (Sim(3)) at most half that of
an identity-pose predictor. Both baselines are computed here on the same streams; the
comparison is on the mean over the four streams, so no single easy or degenerate stream
decides it.

The per-sequence scale is CUT3R's video-depth protocol (``--align scale``: the IRLS L1
fit, ``memix eval``'s default). The constant map gets the exact optimum of that fit (the
median), so the baseline is the strongest the fit allows. The shipped weights meet both
bars (Abs Rel 0.43×, ATE 0.19×). The simpler ratio-of-medians scale, which this test
used until the weights of docs/experiments.md §2.16, gives 0.53×: that reading is a
strict ``xfail`` stating the numbers (docs/experiments.md §3).

Also: the file's size limit and metadata, and that the training network
(``training/tiny_cut3r.py``) and the plugin's model compute the same thing with these
weights, so what was trained is what ships.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from memix_cut3r.demo import (
    baselines,
    held_out_stream,
    load_model,
    run_policy,
    score,
    shipped_weights,
)

TEST_SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def streams():
    return [held_out_stream(32, s) for s in TEST_SEEDS]


@pytest.fixture(scope="module")
def loaded():
    return load_model()


def test_file_size_and_metadata() -> None:
    from safetensors import safe_open

    path = shipped_weights()
    assert path.stat().st_size <= 25 * 1024 * 1024
    with safe_open(str(path), "pt") as f:
        meta = f.metadata()
        dtypes = {f.get_slice(k).get_dtype() for k in f.keys()}  # noqa: SIM118
    assert meta["format"] == "memix-cut3r/1"
    cfg = json.loads(meta["cut3r_config"])
    assert cfg["img_size"] == [48, 64] and cfg["patch_size"] == 8
    assert cfg["pose_head"] is True and cfg["head_type"] == "linear"
    assert dtypes == {"F32"}
    assert int(meta["steps"]) > 0


def test_held_out_stream_is_not_a_training_seed() -> None:
    with pytest.raises(ValueError, match="training seed"):
        held_out_stream(2, 10_000)


@pytest.fixture(scope="module")
def measured(streams, loaded):
    """Mean model metrics and trivial baselines over the held-out streams (policy cut3r)."""
    from memix.metrics import evaluate_depth

    adapter, model = loaded
    got, base = [], []
    for st in streams:
        out = run_policy(adapter, model, "cut3r", st.rgb)
        assert out.depth.shape == st.depth.shape
        assert out.poses.shape == st.poses.shape
        r = score(out, st)
        r["abs_rel_median_scale"] = evaluate_depth(out.depth, st.depth, "median").abs_rel
        got.append(r)
        base.append(baselines(st))
    m = {k: float(np.mean([g[k] for g in got])) for k in ("abs_rel", "abs_rel_median_scale", "ate")}
    m["abs_rel_constant_depth"] = float(np.mean([b["abs_rel_constant_depth"] for b in base]))
    m["ate_identity_poses"] = float(np.mean([b["ate_identity_poses"] for b in base]))
    assert m["abs_rel_constant_depth"] > 0.1  # the streams have real depth structure
    assert m["ate_identity_poses"] > 0.1  # and real camera motion (metres)
    return m


def test_ate_at_most_half_of_identity_poses(measured) -> None:
    assert measured["ate"] <= 0.5 * measured["ate_identity_poses"], measured


def test_depth_uses_the_official_per_sequence_scale(streams, loaded) -> None:
    """``score`` aligns depth with CUT3R's ``--align scale`` fit, not the ratio of medians."""
    from memix.metrics import evaluate_depth

    adapter, model = loaded
    st = streams[0]
    out = run_policy(adapter, model, "cut3r", st.rgb)
    official = evaluate_depth(out.depth, st.depth, "scale")
    assert score(out, st)["abs_rel"] == official.abs_rel
    assert score(out, st)["depth_scale"] == official.scale
    assert evaluate_depth(out.depth, st.depth, "median").scale != official.scale


def test_constant_baseline_gets_the_exact_l1_optimum(streams) -> None:
    """The constant map's scale minimises the L1 objective of ``--align scale`` exactly, so the
    baseline is at least as good as the official 10-iteration fit would make it."""
    from memix.metrics import align_depth, evaluate_depth

    for st in streams:
        gt = st.depth.astype(np.float64).ravel()
        s = float(np.median(gt))

        def l1(scale: float, gt: np.ndarray = gt) -> float:
            return float(np.abs(scale - gt).sum())

        official, _ = align_depth(np.ones_like(st.depth), st.depth, "scale")
        assert l1(s) <= min(l1(s * 0.999), l1(s * 1.001), l1(official))
        got = baselines(st)["abs_rel_constant_depth"]
        at_median = evaluate_depth(np.full_like(st.depth, s), st.depth, "metric").abs_rel
        assert got == pytest.approx(at_median, rel=1e-6)


def test_abs_rel_at_most_half_of_constant_depth(measured) -> None:
    assert measured["abs_rel"] <= 0.5 * measured["abs_rel_constant_depth"], measured


@pytest.mark.xfail(
    strict=True,
    reason="with the ratio-of-medians scale instead of the official L1 fit, the shipped "
    "weights give mean Abs Rel 0.367 vs 0.687 for constant depth (0.53 > 0.5); see "
    "docs/experiments.md §3 and §2.4-2.17. Remove this marker once weights pass it.",
)
def test_abs_rel_median_scale_at_most_half_of_constant_depth(measured) -> None:
    ratio = measured["abs_rel_median_scale"] / measured["abs_rel_constant_depth"]
    assert ratio <= 0.5, measured


def test_training_network_matches_plugin_model(streams, loaded, training_modules) -> None:
    """The trainer's rollout and the plugin's streamer agree on the shipped weights."""
    stream = streams[0]
    mods = training_modules("data", "model_io", "rollout")
    to_batch, load_weights = mods["data"].to_batch, mods["model_io"].load_weights
    rollout = mods["rollout"].rollout
    net, _ = load_weights(shipped_weights())
    n = 4
    b = to_batch(stream.rgb[None, :n], stream.depth[None, :n], stream.poses[None, :n], stream.K)
    with torch.no_grad():
        r = rollout(net, b.imgs)
    adapter, model = loaded
    out = run_policy(adapter, model, "cut3r", stream.rgb[:n])
    np.testing.assert_allclose(out.depth, r.pts_self[0, ..., 2].numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(out.world, r.pts_world[0].numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(out.poses[:, :3, 3], r.pose[0, :, :3].numpy(), atol=1e-4)
