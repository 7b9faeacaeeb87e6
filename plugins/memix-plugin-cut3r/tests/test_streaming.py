"""Streaming API: per-frame predictions, bit-identical save/restore, flat memory."""

from __future__ import annotations

import gc
import warnings

import numpy as np
import pytest
import torch
from memix.evaluation.procmem import peak_rss_bytes

from memix_cut3r.adapter import Cut3rAdapter
from memix_cut3r.stream_snapshot import STATE_FIELDS
from memix_cut3r.streaming import Cut3rStreamer
from memix_cut3r.testing import make_frames


def _preds_equal(a, b) -> bool:
    return all(
        np.array_equal(getattr(a, k), getattr(b, k))
        for k in ("depth", "pts3d_self", "pts3d_world", "conf", "camera_pose", "rgb")
    )


def test_frame_prediction_conventions(tiny_linear):
    stream = Cut3rStreamer(tiny_linear, size=64)  # 512-rule at 64: 48x64 input
    p = stream.step(make_frames(1)[0])
    assert p.depth.shape == (48, 64) and p.depth.dtype == np.float32
    assert p.pts3d_self.shape == p.pts3d_world.shape == (48, 64, 3)
    np.testing.assert_array_equal(p.depth, p.pts3d_self[..., 2])
    assert p.camera_pose.shape == (4, 4) and p.camera_pose.dtype == np.float64
    np.testing.assert_allclose(
        p.camera_pose[:3, :3] @ p.camera_pose[:3, :3].T, np.eye(3), atol=1e-5
    )
    assert np.array_equal(p.camera_pose[3], [0, 0, 0, 1])
    assert p.rgb.shape == (48, 64, 3) and p.rgb.dtype == np.uint8
    assert (p.conf >= 1).all()


def test_streamer_matches_the_model_loop(tiny_linear):
    from memix_cut3r.preprocess import preprocess

    frames = make_frames(4, seed=5)
    stream = Cut3rStreamer(tiny_linear, size=64)
    preds = [stream.step(f) for f in frames]
    rs = None
    with torch.no_grad():
        for f, p in zip(frames, preds, strict=True):
            x, _ = preprocess(f, size=64)
            res, rs = tiny_linear.forward_step({"img": x}, rs)
            np.testing.assert_array_equal(res["pts3d_in_self_view"][0].numpy(), p.pts3d_self)
            np.testing.assert_array_equal(res["pts3d_in_other_view"][0].numpy(), p.pts3d_world)


@pytest.mark.parametrize("policy", [None, "ttsa3r_memix", "ttt3r_memix_randomk"])
def test_save_restore_is_bit_identical_over_20_frames(tiny_linear, tmp_path, policy):
    pytest.importorskip("memix.session")
    frames = make_frames(20, seed=2)
    with Cut3rStreamer(tiny_linear, policy=policy, size=64) as ref:
        full = [ref.step(f) for f in frames]
    with Cut3rStreamer(tiny_linear, policy=policy, size=64) as first:
        for f in frames[:8]:
            first.step(f)
        first.save_state(tmp_path / "s.safetensors")
        # keep going after the snapshot: the snapshot must not alias live tensors
        after = [first.step(f) for f in frames[8:]]
    assert all(_preds_equal(a, b) for a, b in zip(after, full[8:], strict=True))
    with Cut3rStreamer(tiny_linear, policy=policy, size=64) as resumed:
        resumed.load_state(tmp_path / "s.safetensors")
        assert resumed.frames == 8
        rest = [resumed.step(f) for f in frames[8:]]
    assert all(_preds_equal(a, b) for a, b in zip(rest, full[8:], strict=True))


def test_restore_refuses_a_mismatched_snapshot(tiny_linear, tiny_dpt, tmp_path):
    pytest.importorskip("memix.session")
    with Cut3rStreamer(tiny_linear, policy="ttt3r", size=64) as s:
        s.step(make_frames(1)[0])
        s.save_state(tmp_path / "p.safetensors")
        snap = s.snapshot_state()
    assert set(snap) == {"started", *STATE_FIELDS, "frames"}  # the backbone state only
    with (
        pytest.raises(ValueError, match="holds adapter and session state this stream has no"),
        Cut3rStreamer(tiny_linear, size=64) as plain,
    ):
        plain.load_state(tmp_path / "p.safetensors")
    broken = dict(snap, state_feat=torch.zeros(1, 10, 96))
    with (
        pytest.raises(ValueError, match="snapshot state"),
        Cut3rStreamer(tiny_linear, policy="ttt3r", size=64) as s2,
    ):
        s2.restore_state(broken)


def test_run_yields_the_same_predictions_as_step(tiny_linear):
    frames = make_frames(3, seed=9)
    a = list(Cut3rStreamer(tiny_linear, size=64).run(iter(frames)))
    s = Cut3rStreamer(tiny_linear, size=64)
    b = [s.step(f) for f in frames]
    assert len(a) == 3 and all(_preds_equal(x, y) for x, y in zip(a, b, strict=True))


def test_reset_starts_a_new_stream(tiny_linear):
    frames = make_frames(3, seed=7)
    s = Cut3rStreamer(tiny_linear, size=64)
    a = [s.step(f) for f in frames]
    s.reset()
    b = [s.step(f) for f in frames]
    assert all(_preds_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[1].pts3d_self, a[2].pts3d_self)


def test_adapter_build_and_streamer_api():
    ad = Cut3rAdapter()
    assert set(ad.configs()) >= {
        "cut3r-224-linear",
        "cut3r-512-dpt",
        "cut3r-tiny-224linear",
        "cut3r-mini",
    }
    with pytest.raises(ValueError, match="did you mean"):
        ad.build("cut3r-224-linaer")
    m = ad.build("cut3r-tiny-224linear", seed=3, encoder_rope_dtype="float32")
    assert m.config.encoder_rope_dtype == "float32" and not m.training
    s = ad.streamer(m, size=64)
    assert s.step(make_frames(1)[0]).depth.shape == (48, 64)


def test_memory_is_flat_over_500_frames(tiny_linear):
    """Peak RSS and the number of live tensors do not grow with the stream length."""
    pytest.importorskip("memix.session")
    frame = make_frames(1, h=32, w=64)[0]

    def live_tensors() -> int:
        gc.collect()
        # isinstance on torch's deprecated module aliases (torch.distributed.reduce_op)
        # warns; only the count matters here
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            return sum(1 for o in gc.get_objects() if isinstance(o, torch.Tensor))

    with Cut3rStreamer(tiny_linear, policy="ttt3r_memix", size=64) as s:
        for _ in range(100):
            s.step(frame)
        n0, peak0 = live_tensors(), peak_rss_bytes()
        for _ in range(400):
            s.step(frame)
        n1, peak1 = live_tensors(), peak_rss_bytes()
        assert s.frames == 500
    assert n1 == n0, f"live tensors grew from {n0} to {n1} over 400 frames"
    # keeping every frame's state would cost 400 x 33 KB = 13 MiB; allow allocator noise only
    assert peak1 - peak0 < 6 * 2**20, f"peak RSS grew by {(peak1 - peak0) / 2**20:.1f} MiB"
