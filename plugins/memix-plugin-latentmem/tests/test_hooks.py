"""The LatentMem hook file against a recording engine (no memix session needed)."""

from __future__ import annotations

from typing import Any, Literal

import pytest
import torch
from latentmem import LatentMem
from memix.adapter import FrameTokens
from torch import nn

from memix_latentmem.adapter import LatentMemAdapter, mha_query_key


class RecordingEngine:
    """An UpdateEngine that records every call and blends nothing (or freezes)."""

    def __init__(self, needs_attention: bool, writer: Literal["single", "per_layer"]) -> None:
        self.needs_attention = needs_attention
        self.needs_layers = writer == "per_layer"
        self.calls: list[tuple[Any, ...]] = []
        self.frames: list[FrameTokens] = []
        self.freeze = False

    def begin_frame(self, tokens: FrameTokens) -> None:
        self.frames.append(tokens)
        self.calls.append(("begin", tokens.first_frame))

    def attention(self, layer: int, q: torch.Tensor, k: torch.Tensor, scale: float) -> None:
        self.calls.append(("attention", layer, tuple(q.shape), tuple(k.shape), scale))

    def layer(self, layer: int, layer_input: torch.Tensor, layer_output: torch.Tensor) -> Any:
        self.calls.append(("layer", layer))
        return layer_output

    def commit(self, prev_state: torch.Tensor, candidate: torch.Tensor) -> torch.Tensor:
        self.calls.append(("commit",))
        self.frames[-1].decoded = self.frames[-1].decoded_tokens()  # type: ignore[attr-defined]
        return prev_state.clone() if self.freeze else candidate


def _frames(n: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return [torch.rand(2, 3, 32, 48, generator=g) * 2 - 1 for _ in range(n)]


@pytest.mark.parametrize(
    ("kdim", "batch_first", "bias_kv"),
    [(None, True, False), (24, True, False), (None, False, True)],
)
def test_recomputed_logits_match_module_softmax(
    kdim: int | None, batch_first: bool, bias_kv: bool
) -> None:
    torch.manual_seed(0)
    mha = nn.MultiheadAttention(
        16, 4, kdim=kdim, vdim=kdim, batch_first=batch_first, add_bias_kv=bias_kv
    )
    q_in, kv = torch.randn(2, 5, 16), torch.randn(2, 7, kdim or 16)
    if not batch_first:
        q_in, kv = q_in.transpose(0, 1), kv.transpose(0, 1)
    _, weights = mha(q_in, kv, kv, need_weights=True, average_attn_weights=False)
    q, k, scale = mha_query_key(mha, q_in, kv)
    assert q.shape == (2, 4, 5, 4) and k.shape == (2, 4, 7 + bias_kv, 4)
    torch.testing.assert_close(torch.softmax(scale * q @ k.transpose(-1, -2), -1), weights)


def test_call_order_and_frame_tokens() -> None:
    model = LatentMem().eval()
    engine = RecordingEngine(needs_attention=True, writer="per_layer")
    handles = LatentMemAdapter().install(model, engine)
    f0, f1 = _frames(2)
    with torch.no_grad():
        _, m0 = model(f0)
        _, _ = model(f1, memory=m0)
    per_frame = [("begin", True)]
    for i in range(3):
        per_frame += [("attention", i, (2, 4, 16, 8), (2, 4, 24, 8), 8**-0.5), ("layer", i)]
    per_frame.append(("commit",))
    assert engine.calls == [*per_frame, ("begin", False), *per_frame[1:]]
    tokens = engine.frames[1]
    assert tokens.prev_state is m0
    with torch.no_grad():
        enc = model.encode(f1)
        torch.testing.assert_close(tokens.encoder_tokens(), enc)
        torch.testing.assert_close(tokens.image_tokens(), model.token_proj(enc))
    assert tokens.decoded.shape == (2, 24, 32)  # type: ignore[attr-defined]
    for h in handles:
        h.remove()


def test_minimal_policy_installs_only_frame_seams_and_removes_cleanly() -> None:
    model = LatentMem().eval()
    before = {
        n: (dict(m._forward_hooks), dict(m._forward_pre_hooks)) for n, m in model.named_modules()
    }
    engine = RecordingEngine(needs_attention=False, writer="single")
    handles = LatentMemAdapter().install(model, engine)
    assert len(handles) == 6
    assert not model.memory_blocks[1].cross_attn._forward_pre_hooks
    engine.freeze = True
    f0, f1 = _frames(2)
    with torch.no_grad():
        _, m0 = model(f0)
        _, m1 = model(f1, m0)
    assert torch.equal(m0, model.init_memory(2)) and torch.equal(m1, m0)
    assert [c[0] for c in engine.calls] == ["begin", "commit"] * 2
    for h in handles:
        h.remove()
    after = {
        n: (dict(m._forward_hooks), dict(m._forward_pre_hooks)) for n, m in model.named_modules()
    }
    assert after == before


def test_matches_and_spec() -> None:
    adapter = LatentMemAdapter()
    model = LatentMem()
    assert adapter.matches(model) and not adapter.matches(nn.Linear(2, 2))
    spec = adapter.state_spec(model)
    assert (spec.num_tokens, spec.dim, spec.num_layers, spec.grid, spec.num_prefix_keys) == (
        16,
        32,
        3,
        None,
        0,
    )


def test_failed_install_leaves_no_hooks() -> None:
    model = LatentMem().eval()
    del model.readout_norm  # a model without one of the seams
    with pytest.raises(AttributeError, match="readout_norm"):
        LatentMemAdapter().install(model, RecordingEngine(True, "per_layer"))
    assert not any(m._forward_hooks or m._forward_pre_hooks for m in model.modules())
