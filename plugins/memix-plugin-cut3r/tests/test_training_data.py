"""The trainer's data module (``training/data.py``): the sequence cache, batches, masking."""

from __future__ import annotations

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def data(training_modules):
    """``training/data.py``, imported from training/."""
    return training_modules("data")["data"]


def test_batches_are_a_function_of_seed_and_step(data) -> None:
    n, length = 3, 10
    rng = np.random.default_rng(1)
    cache = data.Cache(
        rng.integers(0, 255, (n, length, 6, 8, 3), dtype=np.uint8),
        rng.uniform(1, 2, (n, length, 6, 8)).astype(np.float32),
        np.tile(np.eye(4), (n, length, 1, 1)),
        np.eye(3),
    )
    for step in range(20):
        a = data.sample_batch(cache, 0, step, 4, 8, 16, 3)
        b = data.sample_batch(cache, 0, step, 4, 8, 16, 3)
        assert torch.equal(a.imgs, b.imgs)
        bsz, t = a.imgs.shape[:2]
        assert 4 <= t <= 8 and bsz == max(1, 16 // t)
        assert float(a.imgs.min()) >= -1.0 and float(a.imgs.max()) <= 1.0
    c = data.sample_batch(cache, 1, 0, 4, 8, 16, 3)
    d = data.sample_batch(cache, 0, 0, 4, 8, 16, 3)
    assert c.imgs.shape != d.imgs.shape or not torch.equal(c.imgs, d.imgs)


def test_cache_rendered_on_two_processes_equals_one_process(data, tmp_path, monkeypatch) -> None:
    """Same sequences in the same order, a skipped seed replaced by the next one, and no
    seed rendered that one process would not render."""
    real, rendered = data.render_sequence, tmp_path / "rendered"
    rendered.mkdir()

    def render_logging(source: str, seed: int, num_frames: int):
        (rendered / str(seed)).touch()  # visible from forked workers too
        if seed == 10_001:
            raise ValueError("no scene for this seed")
        return real(source, seed, num_frames)

    monkeypatch.setattr(data, "render_sequence", render_logging)
    one = data.build_cache(tmp_path / "one.npz", 3, 4, procs=1)
    seen_by_one = sorted(p.name for p in rendered.iterdir())
    for p in rendered.iterdir():
        p.unlink()
    two = data.build_cache(tmp_path / "two.npz", 3, 4, procs=2)
    assert sorted(p.name for p in rendered.iterdir()) == seen_by_one == [
        "10000", "10001", "10002", "10003"
    ]  # fmt: skip
    for field in ("rgb", "depth", "c2w", "K"):
        assert np.array_equal(getattr(one, field), getattr(two, field)), field
    assert one.rgb.shape[:2] == (3, 4)
    assert np.array_equal(one.rgb[1], real("synth", 10_002, 4).rgb)  # 10 001 was skipped


def test_mask_patches_blanks_whole_patches_after_the_first_frame(data) -> None:
    imgs = torch.rand(3, 4, 3, 48, 64) * 2 - 1 + 1e-3  # no exact zeros before masking
    out = data.mask_patches(imgs, 0.4, 8, 0, 7)
    assert torch.equal(out[:, 0], imgs[:, 0])  # a window always starts from a full view
    blank = (out == 0).all(dim=2)  # [B, T, H, W]: all three channels blanked together
    assert torch.equal(out[~(out == 0)], imgs[~(out == 0)])
    grid = blank.reshape(3, 4, 6, 8, 8, 8)  # every patch is blanked whole or kept whole
    per_patch = grid.float().mean(dim=(3, 5))
    assert set(per_patch.unique().tolist()) <= {0.0, 1.0}
    assert 0.25 < float(per_patch[:, 1:].mean()) < 0.55
    assert torch.equal(out, data.mask_patches(imgs, 0.4, 8, 0, 7))  # same step, same mask
    assert not torch.equal(out, data.mask_patches(imgs, 0.4, 8, 0, 8))
    assert data.mask_patches(imgs, 0.0, 8, 0, 7) is imgs
    with pytest.raises(ValueError, match=r"mask fraction must be in \[0, 1\)"):
        data.mask_patches(imgs, 1.0, 8, 0, 7)
    with pytest.raises(ValueError, match="not a whole number of 5-pixel patches"):
        data.mask_patches(imgs, 0.5, 5, 0, 7)
