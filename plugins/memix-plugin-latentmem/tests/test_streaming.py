"""LatentMem's streamer and builder: predictions, reset, bit-identical resume."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from memix.attach import attach

from memix_latentmem.adapter import LatentMemAdapter


def _images(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, size=(64, 96, 3), dtype=np.uint8) for _ in range(n)]


def test_build_configs_and_errors() -> None:
    adapter = LatentMemAdapter()
    assert set(adapter.configs()) == {"latentmem-tiny", "latentmem-small"}
    model = adapter.build("latentmem-small", seed=2)
    assert not model.training and model.config.num_latents == 64 and model.config.seed == 2
    with pytest.raises(ValueError, match="latentmem-tiny"):
        adapter.build("nope")


def test_prediction_conventions() -> None:
    adapter = LatentMemAdapter()
    streamer = adapter.streamer(adapter.build())
    pred = streamer.step(_images(1)[0])
    assert pred.depth.shape == (32, 48) and pred.depth.dtype == np.float32
    assert pred.pts3d_self.shape == (32, 48, 3) and pred.conf.shape == (32, 48)
    assert pred.camera_pose.shape == (4, 4) and pred.camera_pose.dtype == np.float64
    assert pred.rgb.shape == (32, 48, 3) and pred.rgb.dtype == np.uint8
    np.testing.assert_array_equal(pred.pts3d_self[..., 2], pred.depth)
    rot, trans = pred.camera_pose[:3, :3], pred.camera_pose[:3, 3]
    expected = pred.pts3d_self.astype(np.float64) @ rot.T + trans
    np.testing.assert_allclose(pred.pts3d_world, expected, rtol=1e-5, atol=1e-5)


def test_reset_restarts_the_stream() -> None:
    adapter = LatentMemAdapter()
    streamer = adapter.streamer(adapter.build())
    a = [streamer.step(im).depth for im in _images(2)]
    streamer.reset()
    b = [streamer.step(im).depth for im in _images(2)]
    np.testing.assert_array_equal(a[1], b[1])


def test_snapshot_resume_is_bit_identical_with_policy_state() -> None:
    from memix.snapshots import restore, take

    adapter = LatentMemAdapter()
    images = _images(5)
    model = adapter.build()
    with attach(model, "ttsa3r_memix", adapter=adapter) as handle:
        ref = adapter.streamer(model)
        for im in images[:2]:
            ref.step(im)
        assert set(ref.snapshot_state()) == {"memory"}  # the backbone state only
        snap = take({"model": ref, **handle.snapshot_pieces()})
        assert "model.memory" in snap and "session.frame_index" in snap
        tail = [ref.step(im) for im in images[2:]]
    model2 = adapter.build()
    with attach(model2, "ttsa3r_memix", adapter=adapter) as handle:
        resumed = adapter.streamer(model2)
        restore({"model": resumed, **handle.snapshot_pieces()}, snap)
        assert handle.session.frame_index == 2
        again = [resumed.step(im) for im in images[2:]]
    for x, y in zip(tail, again, strict=True):
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.camera_pose, y.camera_pose)
    assert torch.equal(ref.memory, resumed.memory)
