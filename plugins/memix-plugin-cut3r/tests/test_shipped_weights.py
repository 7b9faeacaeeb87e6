"""The shipped tiny CUT3R weights reconstruct real geometry on a held-out synthetic stream.

The bar (issue #6): on a held-out 32-frame ``memix stream synth`` stream (scene seed < 10 000;
training used seeds ≥ 10 000), depth Abs Rel with one median scale per sequence is at most
half that of a constant-depth predictor, and ATE (Sim(3)) at most half that of an
identity-pose predictor. Both baselines are computed here on the same stream.

Also: the file's size limit and metadata, and that the training network
(``training/tiny_cut3r.py``) and the plugin's model compute the same thing with these
weights, so what was trained is what ships.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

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

TEST_SEED = 3
TRAINING_DIR = Path(__file__).resolve().parents[1] / "training"


@pytest.fixture(scope="module")
def stream():
    return held_out_stream(32, TEST_SEED)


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


def test_beats_trivial_predictors_by_half(stream, loaded) -> None:
    adapter, model = loaded
    out = run_policy(adapter, model, "cut3r", stream.rgb)
    assert out.depth.shape == stream.depth.shape
    assert out.poses.shape == stream.poses.shape
    s = score(out, stream)
    b = baselines(stream)
    assert b["abs_rel_constant_depth"] > 0.1  # the stream has real depth structure
    assert b["ate_identity_poses"] > 0.1  # and real camera motion (metres)
    assert s["abs_rel"] <= 0.5 * b["abs_rel_constant_depth"], (s, b)
    assert s["ate"] <= 0.5 * b["ate_identity_poses"], (s, b)


def test_training_network_matches_plugin_model(stream, loaded) -> None:
    """The trainer's rollout and the plugin's streamer agree on the shipped weights."""
    sys.path.insert(0, str(TRAINING_DIR))
    try:
        from data import to_batch
        from model_io import load_weights
        from rollout import rollout
    finally:
        sys.path.remove(str(TRAINING_DIR))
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
