"""docs/method.md §10 equivalences and write-back semantics on the toy model, end to end."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import memix
from memix.testing import ToyAdapter, random_frames

pytestmark = pytest.mark.usefixtures("one_torch_thread")


FRAMES = random_frames(5)
ADAPTER = ToyAdapter()
S = 12  # toy-tiny state tokens


def _model():
    return ADAPTER.build("toy-tiny")


def _run(model, policy=None, n=None, record=False):
    """Predictions and carried states per frame (unattached if policy is None)."""
    handle = None if policy is None else memix.attach(model, policy, record=record)
    try:
        streamer = ADAPTER.streamer(model)
        preds, states = [], []
        with torch.no_grad():
            for f in FRAMES[: n or len(FRAMES)]:
                preds.append(streamer.step(f))
                states.append(streamer.stream.state_feat.clone())
        return preds, states, (None if handle is None else handle.session)
    finally:
        if handle is not None:
            handle.detach()


def _same(a, b) -> bool:
    return all(
        np.array_equal(getattr(x, f), getattr(y, f))
        for x, y in zip(a, b)
        for f in ("depth", "pts3d_world", "conf", "camera_pose")
    )


def test_cut3r_preset_is_the_unattached_model() -> None:
    model = _model()
    p0, s0, _ = _run(model)
    p1, s1, _ = _run(model, "cut3r")
    assert _same(p0, p1) and all(torch.equal(a, b) for a, b in zip(s0, s1))


def test_cut3r_memix_with_k_equal_s_is_cut3r() -> None:
    model = _model()
    p0, s0, _ = _run(model, "cut3r")
    dense = memix.load_policy("cut3r_memix").override({"selector.params.k": S})
    p1, s1, _ = _run(model, dense)
    assert _same(p0, p1) and all(torch.equal(a, b) for a, b in zip(s0, s1))


@pytest.mark.parametrize("base", ["ttt3r", "ttsa3r"])
def test_memix_with_k_equal_s_is_its_gate_alone(base) -> None:
    """M ⊙ β with k = P is β (TTT3R, and TTSA3R with its per-stream memory)."""
    model = _model()
    p0, s0, a = _run(model, base, record=True)
    dense = memix.load_policy(f"{base}_memix").override({"selector.params.k": S})
    p1, s1, b = _run(model, dense, record=True)
    assert _same(p0[1:], p1[1:]) and all(torch.equal(x, y) for x, y in zip(s0[1:], s1[1:]))
    assert all(torch.equal(x, y) for x, y in zip(a.diagnostics.gates, b.diagnostics.gates))
    assert float(a.diagnostics.gates[1].max()) < 1.0  # the gate really is soft


def test_k_zero_freezes_the_state() -> None:
    model = _model()
    frozen = memix.load_policy("cut3r_memix").override({"selector.params.k": 0})
    _, states, session = _run(model, frozen)
    init = model.init_stream(1).state_feat
    assert all(torch.equal(s, init) for s in states)
    assert int(session.diagnostics.write_counts.sum()) == 0


def test_ttt3r_gate_on_toy_matches_materialized_logits() -> None:
    model = _model()
    logits: list[torch.Tensor] = []

    def hook(module, args, output):
        query, key, _ = args
        b, _, d = query.shape
        h = module.heads

        def split(t):
            return t.reshape(b, t.shape[1], h, d // h).transpose(1, 2)

        q, k = split(module.projq(query)), split(module.projk(key))
        logits.append((q @ k.transpose(-1, -2)) * (d // h) ** -0.5)  # [B, H, S, 1+N]

    hooks = [blk.cross_attn.register_forward_hook(hook) for blk in model.dec_blocks_state]
    with memix.attach(model, "ttt3r") as h:
        streamer = ADAPTER.streamer(model)
        with torch.no_grad():
            for t, f in enumerate(FRAMES[:3]):
                logits.clear()
                streamer.step(f)
                if t == 0:
                    assert torch.equal(h.session.last_step.gate, torch.ones(1, S))
                    continue
                ref = torch.sigmoid(torch.stack(logits).mean(dim=(0, 2, 4)))
                torch.testing.assert_close(h.session.last_step.gate, ref, atol=1e-6, rtol=0)
    for hk in hooks:
        hk.remove()


@pytest.mark.parametrize("preset", ["ttt3r_memix", "cut3r_memix", "ttsa3r_memix"])
def test_single_writer_never_changes_the_current_frame(preset) -> None:
    model = _model()
    p0, _, _ = _run(model, "cut3r", n=1)
    p1, _, _ = _run(model, preset, n=2)
    assert _same(p0, p1[:1])  # frame 0 outputs unchanged even with a masked first frame
    p2, _, _ = _run(model, "cut3r", n=2)
    assert not _same(p2[1:], p1[1:])  # ...but the next frame sees the gated state


def test_per_layer_writer_changes_the_current_frame() -> None:
    model = _model()
    p0, _, _ = _run(model, "cut3r", n=1)
    p1, _, session = _run(model, "ttt3r_memix_per_layer", n=2)
    assert not _same(p0, p1[:1])
    assert session.last_step.layer_calls == 3 and len(session.last_step.layers) == 3


def test_per_layer_with_everything_selected_is_cut3r() -> None:
    model = _model()
    p0, s0, _ = _run(model, "cut3r")
    dense = memix.load_policy("ttt3r_memix_per_layer").override(
        {"selector.params.k": S, "gate": "none"}
    )
    p1, s1, _ = _run(model, dense)
    assert _same(p0, p1) and all(torch.equal(a, b) for a, b in zip(s0, s1))


@pytest.mark.parametrize("preset", ["ttsa3r_memix", "ttt3r_memix_randomk"])
def test_snapshot_restore_is_bit_identical(preset, tmp_path) -> None:
    from safetensors.torch import load_file, save_file

    model = _model()
    full, _, _ = _run(model, preset)
    from memix.snapshots import restore, take

    with memix.attach(model, preset) as handle:
        streamer = ADAPTER.streamer(model)
        with torch.no_grad():
            head = [streamer.step(f) for f in FRAMES[:2]]
        path = tmp_path / "snap.safetensors"
        save_file(take({"model": streamer, **handle.snapshot_pieces()}), str(path))
    other = _model()
    with memix.attach(other, preset) as handle:
        streamer = ADAPTER.streamer(other)
        restore({"model": streamer, **handle.snapshot_pieces()}, load_file(str(path)), path)
        with torch.no_grad():
            tail = [streamer.step(f) for f in FRAMES[2:]]
    assert _same(full, head + tail)
