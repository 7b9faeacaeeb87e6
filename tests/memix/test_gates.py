"""Gates against direct implementations of the TTT3R and TTSA3R formulas (docs/method.md §4),
driven through UpdateSession so the on-the-fly attention reductions are covered too."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from memix.adapter import FrameTokens, StateSpec
from memix.builtins.gates import NoGate, Ttsa3rGate, Ttt3rGate
from memix.builtins.partitions import ContiguousPartition
from memix.builtins.scores import DotScore
from memix.builtins.selectors import AllSelector
from memix.builtins.writers import SingleWriter
from memix.session import UpdateSession

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _session(gate_cls, spec: StateSpec) -> UpdateSession:
    comps = SimpleNamespace(
        score=DotScore(DotScore.Params(), spec),
        partition=ContiguousPartition(ContiguousPartition.Params(), spec),
        selector=AllSelector(AllSelector.Params(), spec),
        gate=gate_cls(gate_cls.Params(), spec),
        writer=SingleWriter(SingleWriter.Params(), spec),
    )
    return UpdateSession(None, spec, components=comps)


def _frame(session, spec, gen, b, h, n, e, first, prev, cand, feat, dh=4):
    """Run one frame with random q/k; return (output state, per-layer logits [B,H,S,K])."""
    session.begin_frame(
        FrameTokens(
            first_frame=first,
            prev_state=prev,
            image_tokens=lambda: torch.zeros(b, n, spec.dim),
            decoded_tokens=lambda: torch.zeros(b, n, spec.dim),
            encoder_tokens=lambda: feat,
        )
    )
    logits = []
    k_len = n + spec.num_prefix_keys
    for layer in range(spec.num_layers):
        q = torch.randn(b, h, spec.num_tokens, dh, generator=gen)
        k = torch.randn(b, h, k_len, dh, generator=gen)
        scale = dh**-0.5
        session.attention(layer, q, k, scale)
        logits.append((q @ k.transpose(-1, -2)) * scale)  # explicit [B, H, S, K]
    return session.commit(prev, cand), logits


def _ttt3r_reference(logits: list[torch.Tensor]) -> torch.Tensor:
    # §4.3 with MeMix's batch fix: mean over (layer, head, key) of stack [L, B, H, S, K]
    return torch.sigmoid(torch.stack(logits).mean(dim=(0, 2, 4)))


def _ttsa3r_reference(cand, prev_cand, feat, prev_feat, logits, n_prefix) -> torch.Tensor:
    # §5.3 literally, for B = 1, applied item by item
    out = []
    for i in range(cand.shape[0]):
        c = torch.norm(cand[i] - prev_cand[i], dim=-1)
        c_hat = c / c.mean()
        tau = torch.sigmoid(c_hat - 1.5)
        f = feat[i] / feat[i].norm(dim=-1, keepdim=True)
        fp = prev_feat[i] / prev_feat[i].norm(dim=-1, keepdim=True)
        delta = 1 - (f * fp).sum(dim=-1)  # [N]
        a = torch.stack([lg[i] for lg in logits])  # [L, H, S, K]
        a = (
            a[:, :, :, n_prefix:]
            .permute(2, 3, 0, 1)
            .reshape(a.shape[2], -1, a.shape[0] * a.shape[1])
        )
        alpha = a.mean(dim=-1).abs()  # [S, N]
        sigma = torch.sigmoid((alpha * delta[None]).max(dim=-1).values)
        out.append(tau * sigma)
    return torch.stack(out)


@settings(max_examples=15, deadline=None)
@given(
    b=st.integers(1, 3),
    s=st.integers(2, 12),
    layers=st.integers(1, 4),
    h=st.integers(1, 4),
    n=st.integers(2, 9),
    seed=st.integers(0, 999),
)
def test_ttt3r_gate_matches_materialized_logits(b, s, layers, h, n, seed) -> None:
    spec = StateSpec(num_tokens=s, dim=6, num_layers=layers, num_prefix_keys=1)
    gen = torch.Generator().manual_seed(seed)
    session = _session(Ttt3rGate, spec)
    prev, cand = torch.randn(b, s, 6, generator=gen), torch.randn(b, s, 6, generator=gen)
    feat = torch.randn(b, n, 5, generator=gen)
    out0, _ = _frame(session, spec, gen, b, h, n, 5, True, prev, cand, feat)
    assert torch.equal(out0, cand)  # β = 1 on the first frame
    out1, logits = _frame(session, spec, gen, b, h, n, 5, False, prev, cand, feat)
    beta = _ttt3r_reference(logits)
    torch.testing.assert_close(session.last_step.gate, beta, atol=1e-6, rtol=0)
    m = session.last_step.gate[..., None]
    assert torch.equal(out1, cand * m + prev * (1 - m))


@settings(max_examples=15, deadline=None)
@given(
    b=st.integers(1, 3),
    s=st.integers(2, 10),
    layers=st.integers(1, 3),
    h=st.integers(1, 3),
    n=st.integers(2, 8),
    seed=st.integers(0, 999),
)
def test_ttsa3r_gate_matches_direct_implementation(b, s, layers, h, n, seed) -> None:
    spec = StateSpec(num_tokens=s, dim=6, num_layers=layers, num_prefix_keys=1)
    gen = torch.Generator().manual_seed(seed)
    session = _session(Ttsa3rGate, spec)
    cands = [torch.randn(b, s, 6, generator=gen) for _ in range(3)]
    feats = [torch.randn(b, n, 5, generator=gen) for _ in range(3)]
    prev = torch.randn(b, s, 6, generator=gen)
    out0, _ = _frame(session, spec, gen, b, h, n, 5, True, prev, cands[0], feats[0])
    assert torch.equal(out0, cands[0])
    for t in (1, 2):
        _, logits = _frame(session, spec, gen, b, h, n, 5, False, prev, cands[t], feats[t])
        expect = _ttsa3r_reference(cands[t], cands[t - 1], feats[t], feats[t - 1], logits, 1)
        torch.testing.assert_close(session.last_step.gate, expect, atol=1e-6, rtol=1e-5)


def test_ttsa3r_batch_items_independent_and_reset_forgets() -> None:
    spec = StateSpec(num_tokens=5, dim=6, num_layers=2, num_prefix_keys=1)
    gen = torch.Generator().manual_seed(0)
    batch = _session(Ttsa3rGate, spec)
    single = _session(Ttsa3rGate, spec)
    c = [torch.randn(2, 5, 6, generator=gen) for _ in range(2)]
    f = [torch.randn(2, 4, 5, generator=gen) for _ in range(2)]
    prev = torch.randn(2, 5, 6, generator=gen)
    g_b, g_s = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    _frame(batch, spec, g_b, 2, 2, 4, 5, True, prev, c[0], f[0])
    _frame(batch, spec, g_b, 2, 2, 4, 5, False, prev, c[1], f[1])
    # item 0 alone, same q/k for item 0: rebuild its logits by slicing a fresh draw
    _frame(single, spec, g_s, 2, 2, 4, 5, True, prev, c[0], f[0])
    c1 = c[1].clone()
    c1[1] = c1[1] * 3 + 1  # a different item 1 must not change item 0's gate
    _frame(single, spec, g_s, 2, 2, 4, 5, False, prev, c1, f[1])
    assert torch.equal(batch.last_step.gate[0], single.last_step.gate[0])
    assert not torch.equal(batch.last_step.gate[1], single.last_step.gate[1])
    batch.reset()
    out, _ = _frame(batch, spec, g_b, 2, 2, 4, 5, False, prev, c[1], f[1])
    assert torch.equal(out, c[1])  # no memory after reset → full write


def test_gate_snapshot_round_trip() -> None:
    spec = StateSpec(num_tokens=4, dim=6, num_layers=1, num_prefix_keys=1)
    gate = Ttsa3rGate(Ttsa3rGate.Params(), spec)
    assert gate.snapshot_state() == {}
    gate._prev_cand[-1] = torch.ones(1, 4, 6)
    gate._cur_feat = torch.zeros(1, 3, 5)
    gate._cur_frame = 7
    other = Ttsa3rGate(Ttsa3rGate.Params(), spec)
    other.restore_state(gate.snapshot_state())
    assert other._cur_frame == 7 and torch.equal(other._prev_cand[-1], gate._prev_cand[-1])
    with pytest.raises(KeyError, match="unexpected snapshot entries"):
        other.restore_state({"bogus": torch.zeros(1)})
    assert NoGate(NoGate.Params(), spec)(None) is None


def test_missing_attention_is_a_clear_error() -> None:
    spec = StateSpec(num_tokens=3, dim=6, num_layers=2, num_prefix_keys=1)
    session = _session(Ttt3rGate, spec)
    x = torch.zeros(1, 3, 6)
    z = torch.zeros(1, 2, 5)
    session.begin_frame(FrameTokens(False, x, lambda: z, lambda: z, lambda: z))
    with pytest.raises(RuntimeError, match=r"ttt3r gate: no state→image cross-attention.*frame 0"):
        session.commit(x, x)


def test_gate_snapshot_entries_are_checked_before_they_are_used() -> None:
    from memix.errors import InputError

    spec = StateSpec(num_tokens=4, dim=6, num_layers=1, num_prefix_keys=1)
    gate = Ttsa3rGate(Ttsa3rGate.Params(), spec)
    for bad, message in [
        ({"cand.x": torch.ones(1, 4, 6)}, "cand.x is not cand.<layer> (an integer layer index"),
        ({"cur_frame": torch.tensor(-2)}, "cur_frame is -2; expected an integer scalar ≥ 0"),
        ({"cur_frame": torch.tensor(1.5)}, "cur_frame is float32; expected an integer scalar"),
        (
            {"prev_feat": torch.ones(1, 3, 5, dtype=torch.long)},
            "prev_feat is int64; expected floating-point",
        ),
    ]:
        with pytest.raises(InputError, match=r"^ttsa3r gate: unfit snapshot entries: ") as exc:
            gate.restore_state(bad)
        assert message in str(exc.value)
    gate.restore_state({"cand.-1": torch.ones(1, 4, 6), "cand.0": torch.ones(1, 4, 6)})
    assert sorted(gate._prev_cand) == [-1, 0]
