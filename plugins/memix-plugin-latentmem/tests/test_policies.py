"""Every memix policy on LatentMem, through memix.attach, with exact equivalences."""

from __future__ import annotations

import pytest
import torch
from latentmem import LatentMem
from memix.attach import attach
from memix.policy import list_presets, load_policy

from memix_latentmem.adapter import LatentMemAdapter

S = 16  # latentmem-tiny's num_latents


@pytest.fixture(scope="module")
def model() -> LatentMem:
    return LatentMem().eval()


def _frames(n: int = 4) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    return [torch.rand(2, 3, 32, 48, generator=g) * 2 - 1 for _ in range(n)]


@torch.no_grad()
def _run(model: LatentMem, policy: object | None = None, record: bool = False) -> dict:
    handle = None
    if policy is not None:
        handle = attach(model, policy, adapter=LatentMemAdapter(), record=record)
    memory, depths, memories, prevs = None, [], [], []
    try:
        for f in _frames():
            prevs.append(model.init_memory(2) if memory is None else memory)
            out, memory = model(f, memory)
            depths.append(out.depth)
            memories.append(memory)
    finally:
        session = None if handle is None else handle.session
        if handle is not None:
            handle.detach()
    return {"depth": depths, "memory": memories, "prev": prevs, "session": session}


def _same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("preset", list_presets())
def test_every_preset_runs_and_preserves_unwritten_tokens(model: LatentMem, preset: str) -> None:
    policy = load_policy(preset)
    res = _run(model, policy, record=True)
    session = res["session"]
    assert session.diagnostics.frames == 4
    for t, (prev, new, gate) in enumerate(
        zip(res["prev"], res["memory"], session.diagnostics.gates, strict=True)
    ):
        assert new.shape == (2, S, 32) and torch.isfinite(new).all(), (preset, t)
        if policy.writer.name == "single":
            frozen = gate == 0
            assert torch.equal(new[frozen], prev[frozen]), (preset, t)


def test_identity_is_bit_exact(model: LatentMem) -> None:
    base, ident = _run(model), _run(model, "cut3r")
    assert _same(base["memory"], ident["memory"]) and _same(base["depth"], ident["depth"])


def test_memix_with_k_equal_s_is_cut3r(model: LatentMem) -> None:
    full = load_policy("cut3r_memix").override({"selector.params.k": S})
    assert _same(_run(model, full)["memory"], _run(model)["memory"])


def test_ttt3r_memix_with_k_equal_s_is_ttt3r_from_frame_1(model: LatentMem) -> None:
    full = load_policy("ttt3r_memix").override({"selector.params.k": S, "first_frame": "full"})
    a, b = _run(model, full)["memory"], _run(model, "ttt3r")["memory"]
    assert _same(a, b)
    assert not _same(a, _run(model)["memory"])  # the ttt3r gate does change the memory


def test_no_update_freezes_memory(model: LatentMem) -> None:
    res = _run(model, "ttt3r_memix_no_update")
    for memory in res["memory"]:
        assert torch.equal(memory, model.init_memory(2))


def test_single_writer_keeps_current_frame_outputs_per_layer_changes_them(
    model: LatentMem,
) -> None:
    base = _run(model)
    single = _run(model, "ttt3r_memix")
    per_layer = _run(model, "ttt3r_memix_per_layer")
    assert torch.equal(single["depth"][0], base["depth"][0])
    assert not torch.equal(single["depth"][1], base["depth"][1])
    assert not torch.equal(per_layer["depth"][0], base["depth"][0])
    assert per_layer["session"].last_step.layer_calls == 3


def test_attention_reported_only_when_needed(model: LatentMem) -> None:
    assert _run(model, "cut3r_memix")["session"].last_step.attention_calls == 0
    step = _run(model, "ttt3r_memix_attn")["session"].last_step
    assert step.attention_calls == 3
    assert step.attention_shapes[0] == ((2, 4, S, 8), (2, 4, 24, 8))


def test_bottom_k_writes_exactly_k_tokens(model: LatentMem) -> None:
    policy = load_policy("cut3r_memix").override({"selector.params.k": 5})
    res = _run(model, policy, record=True)
    for mask in res["session"].diagnostics.masks:
        assert mask.sum(dim=1).tolist() == [5, 5]


def test_grid_partition_is_refused_clearly(model: LatentMem) -> None:
    from memix.errors import PolicyError

    policy = load_policy("partition: {name: grid, params: {block: [2, 2]}}")
    with pytest.raises(PolicyError, match="grid is None"):
        attach(model, policy, adapter=LatentMemAdapter())


def test_random_k_is_reproducible_and_seed_dependent(model: LatentMem) -> None:
    def masks(seed: int) -> list[torch.Tensor]:
        policy = load_policy("ttt3r_memix_randomk").override({"seed": seed})
        return _run(model, policy, record=True)["session"].diagnostics.masks

    assert _same(masks(0), masks(0))
    assert not _same(masks(0), masks(1))


def test_declares_one_state_slot_and_refuses_rules_for_others(model: LatentMem) -> None:
    """Adapter API v2: LatentMem keeps one memory, declared as the single default slot."""
    from memix.errors import PolicyError

    slots = LatentMemAdapter().state_slots(model)
    assert [(s.name, s.shape) for s in slots] == [
        ("state", (model.config.num_latents, model.config.width))
    ]
    policy = load_policy("cut3r_memix").override({"slots.pose_memory": "with_state"})
    with pytest.raises(PolicyError, match=r"declares no such state slot.*none"):
        attach(model, policy, adapter=LatentMemAdapter())
