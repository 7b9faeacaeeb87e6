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
    adapter = LatentMemAdapter()
    images = _images(5)
    model = adapter.build()
    with attach(model, "ttsa3r_memix", adapter=adapter):
        ref = adapter.streamer(model)
        for im in images[:2]:
            ref.step(im)
        snap = ref.state_tensors()
        assert "memory" in snap and "policy.frame_index" in snap
        tail = [ref.step(im) for im in images[2:]]
    model2 = adapter.build()
    with attach(model2, "ttsa3r_memix", adapter=adapter) as handle:
        resumed = adapter.streamer(model2)
        resumed.load_state_tensors(snap)
        assert handle.session.frame_index == 2
        again = [resumed.step(im) for im in images[2:]]
    for x, y in zip(tail, again, strict=True):
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.camera_pose, y.camera_pose)
    assert torch.equal(ref.memory, resumed.memory)


def test_build_options_and_bad_weights_are_one_input_error(tmp_path) -> None:
    """``device`` (passed by ``memix run --device``) reached LatentMemConfig as a field, and bad
    weights were a SafetensorError / OSError / load_state_dict traceback."""
    from memix.errors import InputError, MemixError
    from safetensors.torch import save_file

    adapter = LatentMemAdapter()
    assert not adapter.build(device="cpu").training  # was: unexpected keyword 'device'
    with pytest.raises(InputError, match=r"^latentmem backbone: unknown build options \['foo'\]"):
        adapter.build(foo=1)
    garbage = tmp_path / "g.safetensors"
    garbage.write_bytes(b"\xff" * 16)
    other = tmp_path / "other.safetensors"
    save_file({"a": torch.zeros(2)}, str(other))
    for weights, message in (
        ("", "--weights: empty path; give a .safetensors weights file"),
        (str(tmp_path), f"--weights {tmp_path}: is a folder; give a .safetensors file"),
        (str(tmp_path / "nope"), f"--weights {tmp_path / 'nope'}: no such file"),
        (str(garbage), f"--weights {garbage}: not a readable safetensors file: "),
        (
            str(other),
            f"--weights {other}: does not fit latentmem config 'latentmem-tiny': missing "
            "pos_embed; missing latents; ",
        ),
    ):
        with pytest.raises(MemixError) as exc:  # InputError, or InputFileNotFoundError
            adapter.build(weights=weights)
        assert str(exc.value).startswith(message), str(exc.value)
    good = tmp_path / "good.safetensors"
    save_file(adapter.build().state_dict(), str(good))
    assert not adapter.build(weights=str(good)).training
