"""Adapter API v2 on the tiny CUT3R: the pose-memory slot, MeMix's k ≤ 0 freeze, the pose
sparse read (``prefix_read: selected``) and TTT3R's batch-averaged gate.

Expected values come from the rules of docs/method.md §5 and the official code's logic, computed
here independently of memix (the sparse read's selection and masked attention are rebuilt in
the test from the frame's S_{t−1} and image tokens).
"""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("memix.session")

import memix
from memix.errors import PolicyError
from memix.slots import StateSlot

from memix_cut3r.adapter import Cut3rAdapter
from memix_cut3r.testing import make_views

S = 56  # cut3r-tiny state size
K = 52  # round(56 · 708 / 768)


def run(model, views, policy=None, batch=1):
    """Outputs, committed states, pose memories (initial first) and records per frame."""
    handle = None
    if policy is not None:
        policy = memix.load_policy(policy) if isinstance(policy, str) else policy
        handle = memix.attach(model, policy, adapter=Cut3rAdapter())
    outs, states, mems, recs = [], [], [], []
    try:
        with torch.no_grad():
            rs = model.initial_state(batch)
            states.append(rs.state_feat)
            mems.append(rs.mem)
            for v in views:
                res, rs = model.forward_step(v, rs)
                outs.append(res)
                states.append(rs.state_feat)
                mems.append(rs.mem)
                if handle is not None:
                    recs.append(handle.session.last_step)
    finally:
        if handle is not None:
            handle.detach()
    return outs, states, mems, recs


def bitwise(a, b) -> bool:
    return (
        a.dtype == b.dtype
        and a.shape == b.shape
        and torch.equal(a.view(torch.int32), b.view(torch.int32))
    )


def memix_k(k, **changes):
    return memix.load_policy("cut3r_memix").override({"selector.params.k": k, **changes})


@pytest.fixture(scope="module")
def views():
    # an update=False frame and a reset inside the stream
    return make_views(6, update={2: False}, reset={4: True})


# ------------------------------------------------------------------ slots
def test_cut3r_declares_state_and_pose_memory_slots(tiny_linear):
    slots = Cut3rAdapter().state_slots(tiny_linear)
    c = tiny_linear.config
    assert [s.name for s in slots] == ["state", "pose_memory"]
    assert slots[0].shape == (S, c.dec_embed_dim)
    assert slots[1].shape == (c.local_mem_size, 2 * c.dec_embed_dim)
    assert all(isinstance(s, StateSlot) and s.written_at for s in slots)


def test_dense_default_and_with_state_at_k_positive_keep_todays_memory(tiny_linear, views):
    _, _, mem_plain, _ = run(tiny_linear, views)
    _, _, mem_cut3r, _ = run(tiny_linear, views, memix.load_policy("cut3r"))
    _, _, mem_default, _ = run(tiny_linear, views, memix_k(K))
    _, _, mem_dense, _ = run(tiny_linear, views, memix_k(K, **{"slots.pose_memory": "dense"}))
    _, _, mem_with, _ = run(tiny_linear, views, memix_k(K, **{"slots.pose_memory": "with_state"}))
    assert all(bitwise(a, b) for a, b in zip(mem_plain, mem_cut3r, strict=True))
    for a, b, c in zip(mem_default, mem_dense, mem_with, strict=True):
        assert bitwise(a, b) and bitwise(a, c)
    assert not bitwise(mem_default[1], mem_default[0])  # the memory really is written
    assert bitwise(mem_default[3], mem_default[2])  # but not on the update=False frame 2


@pytest.mark.parametrize("k", [0, -3])
def test_k_nonpositive_with_state_freezes_state_and_pose_memory(tiny_linear, views, k):
    """MeMix: k ≤ 0 zeroes the update mask, so neither the state nor the pose memory is ever
    written (the reset on frame 4 restores the initial values, which they still hold)."""
    pol = memix_k(max(k, 0), first_frame="masked", **{"slots.pose_memory": "with_state"})
    _, states, mems, recs = run(tiny_linear, views, pol)
    for t in range(1, len(states)):
        assert bitwise(states[t], states[0]), f"state written on frame {t - 1}"
        assert bitwise(mems[t], mems[0]), f"pose memory written on frame {t - 1}"
    assert all(not bool(r.mask.any()) for r in recs)
    # today's default (dense): k = 0 freezes only the state
    _, states, mems, _ = run(tiny_linear, views, memix_k(0, first_frame="masked"))
    assert bitwise(states[-1], states[0]) and not bitwise(mems[1], mems[0])


def test_frozen_rule_keeps_the_initial_memory_while_the_state_moves(tiny_linear, views):
    _, states, mems, _ = run(tiny_linear, views, memix_k(K, **{"slots.pose_memory": "frozen"}))
    assert all(bitwise(m, mems[0]) for m in mems)
    assert not bitwise(states[1], states[0])


def test_slot_rules_are_checked_against_the_backbone(tiny_linear):
    with pytest.raises(
        PolicyError, match=r"slots.pose_mem: this backbone declares no such.*pose_memory"
    ):
        memix.attach(tiny_linear, memix_k(K, **{"slots.pose_mem": "frozen"}))
    with pytest.raises(PolicyError, match="the token state is written by the policy"):
        memix.attach(tiny_linear, memix_k(K, **{"slots.state": "frozen"}))
    with pytest.raises(PolicyError, match="with_state"):
        memix_k(K, **{"slots.pose_memory": "sometimes"})
    assert "_recurrent_rollout" not in tiny_linear.__dict__  # nothing left installed


def test_detach_removes_the_v2_seams(tiny_linear, views):
    pol = memix_k(K, prefix_read="selected", **{"slots.pose_memory": "with_state"})
    run(tiny_linear, views[:2], pol)
    assert "update_mem" not in tiny_linear.pose_retriever.__dict__
    assert not any(b.cross_attn._forward_pre_hooks for b in tiny_linear.dec_blocks)


# ------------------------------------------------------------------ pose sparse read
class _ReferenceSparseRead:
    """The official MeMix pose sparse read rebuilt from its rules: before the decoder, score
    ⟨S_{t−1}[j], mean_i decoder_embed(feat_t)[i]⟩, take the k lowest (torch.topk,
    largest=False); the pose query row of each image-stream cross-attention then attends
    only to those state keys (explicit softmax over them). Installed on F.sdpa directly."""

    def __init__(self, model, k):
        self.model, self.k, self.keys = model, k, None
        self.pre = model.dec_blocks[0].register_forward_pre_hook(self._frame_start)
        self.sdpa = torch.nn.functional.scaled_dot_product_attention

    def _frame_start(self, _m, args):
        x, s_prev = args[0], args[1]  # image stream [pose; X_t], state S_{t−1}
        xbar = x[:, 1:].mean(dim=1, keepdim=True)
        score = (s_prev * xbar).sum(dim=-1)
        idx = torch.topk(score, self.k, dim=1, largest=False).indices
        self.keys = torch.zeros_like(score, dtype=torch.bool).scatter_(1, idx, True)

    def __call__(self, q, k, v, *args, **kwargs):
        out = self.sdpa(q, k, v, *args, **kwargs)
        if k.shape[-2] == S and q.shape[-2] != S:  # the image stream reading the state
            logits = (q[:, :, :1] @ k.transpose(-1, -2)) * kwargs["scale"]
            logits = logits.masked_fill(~self.keys[:, None, None, :], float("-inf"))
            out = out.clone()
            out[:, :, :1] = logits.softmax(dim=-1) @ v
        return out


def test_sparse_read_matches_the_official_rule(tiny_linear, views, monkeypatch):
    ref = _ReferenceSparseRead(tiny_linear, K)
    try:
        monkeypatch.setattr(torch.nn.functional, "scaled_dot_product_attention", ref)
        want, want_states, want_mems, _ = run(tiny_linear, views, memix_k(K))
    finally:
        monkeypatch.undo()
        ref.pre.remove()
    got, got_states, got_mems, _ = run(tiny_linear, views, memix_k(K, prefix_read="selected"))
    dense, _, _, _ = run(tiny_linear, views, memix_k(K))
    for t, (g, w, d) in enumerate(zip(got, want, dense, strict=True)):
        for key in ("pts3d_in_self_view", "camera_pose", "conf"):
            torch.testing.assert_close(g[key], w[key], rtol=1e-4, atol=1e-5, msg=f"frame {t} {key}")
        if t > 0:  # from frame 1 on, the restricted pose query changes the pose
            assert not torch.allclose(g["camera_pose"], d["camera_pose"], rtol=1e-4, atol=1e-5)
    for g, w in zip(got_states + got_mems, want_states + want_mems, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("k", [0, S])
def test_sparse_read_is_unrestricted_when_nothing_or_everything_is_selected(tiny_linear, views, k):
    a, sa, _, _ = run(tiny_linear, views[:3], memix_k(k))
    b, sb, _, _ = run(tiny_linear, views[:3], memix_k(k, prefix_read="selected"))
    for x, y in zip(a, b, strict=True):
        assert all(bitwise(x[key], y[key]) for key in ("pts3d_in_self_view", "camera_pose"))
    assert all(bitwise(x, y) for x, y in zip(sa, sb, strict=True))


def test_sparse_read_refuses_a_score_that_needs_the_decoder(tiny_linear):
    pol = memix_k(K, prefix_read="selected", **{"score.params.tokens": "decoded"})
    with pytest.raises(PolicyError, match=r"prefix_read: selected: score .* decoded"):
        memix.attach(tiny_linear, pol)


# ------------------------------------------------------------------ TTT3R batch gate
def _batch_views(n):
    a, b = make_views(n, seed=0), make_views(n, seed=7)
    return [{k: torch.cat([x[k], y[k]]) for k in x} for x, y in zip(a, b, strict=True)]


def test_ttt3r_batch_mean_equals_per_item_on_one_stream(tiny_linear):
    views = make_views(4, seed=2)
    _, s1, _, r1 = run(tiny_linear, views, "ttt3r")
    mean = memix.load_policy("ttt3r").override({"gate.params.batch": "mean"})
    _, s2, _, r2 = run(tiny_linear, views, mean)
    assert all(bitwise(a, b) for a, b in zip(s1, s2, strict=True))
    assert all(bitwise(a.gate, b.gate) for a, b in zip(r1, r2, strict=True))


def test_ttt3r_batch_mean_shares_the_official_gate_on_two_streams(tiny_linear):
    """Official TTT3R: one gate σ(mean over batch, layers, heads, keys) for every item.
    On frame 1 both runs carry the same states (frame 0 is a full write), so the expected
    gate is σ of the batch mean of the per-item logit means (the ``attn`` score)."""
    views = _batch_views(4)
    _, _, _, per_item = run(tiny_linear, views, "ttt3r", batch=2)
    stat = memix.load_policy("ttt3r_memix_attn").override({"selector.params.k": S})
    _, _, _, with_scores = run(tiny_linear, views[:2], stat, batch=2)
    mean = memix.load_policy("ttt3r").override({"gate.params.batch": "mean"})
    _, _, _, shared = run(tiny_linear, views, mean, batch=2)
    logit_means = with_scores[1].scores  # [2, S]: per-item mean logits on frame 1
    expected = torch.sigmoid(logit_means.mean(dim=0, keepdim=True)).expand(2, -1)
    torch.testing.assert_close(shared[1].gate, expected, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(per_item[1].gate, torch.sigmoid(logit_means), rtol=1e-6, atol=1e-6)
    for rec in shared[1:]:
        assert bitwise(rec.gate[0], rec.gate[1])  # one gate for the whole batch
    assert not torch.allclose(per_item[1].gate[0], per_item[1].gate[1])  # two real streams
    assert not torch.allclose(shared[1].gate, per_item[1].gate)
    assert bitwise(shared[0].gate, per_item[0].gate)  # frame 0: full write either way
