"""Tests of the LatentMem model on its own (no memix)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from latentmem import CONFIGS, LatentMem, LatentMemConfig, intrinsics, preprocess, unproject


@pytest.fixture
def model() -> LatentMem:
    return LatentMem(CONFIGS["latentmem-tiny"]).eval()


def _frames(n: int, batch: int = 2, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.rand(batch, 3, 32, 48, generator=g) * 2 - 1 for _ in range(n)]


def test_shapes_and_ranges(model: LatentMem) -> None:
    with torch.no_grad():
        out, memory = model(_frames(1)[0])
    assert out.depth.shape == (2, 32, 48)
    assert out.conf.shape == (2, 32, 48)
    assert memory.shape == (2, 16, 32)
    assert bool((out.depth > 0).all()) and bool((out.conf >= 1).all())
    rot = out.cam_to_world[:, :3, :3]
    eye = torch.eye(3).expand(2, 3, 3)
    torch.testing.assert_close(rot @ rot.transpose(1, 2), eye, atol=1e-5, rtol=0)
    assert torch.equal(out.cam_to_world[:, 3], torch.tensor([[0.0, 0, 0, 1]] * 2))


def test_functional_api_stores_no_state(model: LatentMem) -> None:
    frames = _frames(3)
    with torch.no_grad():
        memory = None
        for f in frames:
            _, memory = model(f, memory)
        first = memory.clone()
        memory = None
        for f in frames:
            _, memory = model(f, memory)
    assert torch.equal(first, memory)


def test_none_memory_is_initial_latents(model: LatentMem) -> None:
    x = _frames(1)[0]
    with torch.no_grad():
        a, ma = model(x)
        b, mb = model(x, model.init_memory(2))
    assert torch.equal(ma, mb) and torch.equal(a.depth, b.depth)


def test_memory_changes_outputs(model: LatentMem) -> None:
    f0, f1 = _frames(2)
    with torch.no_grad():
        _, m0 = model(f0)
        fresh, _ = model(f1)
        carried, _ = model(f1, m0)
    assert not torch.allclose(fresh.depth, carried.depth)


def test_init_is_seeded_and_leaves_global_rng() -> None:
    state = torch.random.get_rng_state()
    a, b = LatentMem(), LatentMem()
    assert torch.equal(torch.random.get_rng_state(), state)
    for (na, pa), (_, pb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(pa, pb), na
    c = LatentMem(LatentMemConfig(seed=1))
    assert not torch.equal(a.latents, c.latents)


def test_wrong_size_raises(model: LatentMem) -> None:
    with pytest.raises(ValueError, match=r"\(32, 48\)"):
        model(torch.zeros(1, 3, 16, 16))


def test_preprocess_and_unproject() -> None:
    cfg = CONFIGS["latentmem-tiny"]
    img = np.full((64, 96, 3), 255, dtype=np.uint8)
    x, rgb = preprocess(img, cfg)
    assert x.shape == (1, 3, 32, 48) and rgb.shape == (32, 48, 3)
    torch.testing.assert_close(x, torch.ones_like(x))
    k = intrinsics(cfg)
    pts = unproject(torch.full((32, 48), 2.0), k)
    # pixel (row 16, col 24) has centre (24.5, 16.5): x = (24.5 - 24) / 40 * 2
    torch.testing.assert_close(pts[16, 24], torch.tensor([0.025, 0.025, 2.0]))
    with pytest.raises(ValueError, match="uint8"):
        preprocess(img.astype(np.float32), cfg)
