"""``Cut3rStreamer.load_state`` keeps its contract: a snapshot that does not fit is one
:class:`CheckpointError` naming the file and the entry (never a bare KeyError, never a load
that fails later in ``step``), and a refused snapshot leaves the streamer as it was."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from memix_cut3r.errors import CheckpointError
from memix_cut3r.streaming import Cut3rStreamer
from memix_cut3r.testing import make_frames

pytest.importorskip("memix.session")

Edit = Callable[[dict[str, torch.Tensor]], None]


def _put(key: str, make: Callable[[torch.Tensor], torch.Tensor]) -> Edit:
    def edit(snap: dict[str, torch.Tensor]) -> None:
        snap[key] = make(snap[key])

    return edit


def _nan(t: torch.Tensor) -> torch.Tensor:
    t = t.clone()
    t.view(-1)[1] = float("nan")
    return t


CASES: list[tuple[str, Edit, str]] = [
    ("f16", _put("model.state_feat", torch.Tensor.half), "model.state_feat is float16; this mod"),
    ("f64", _put("model.mem", torch.Tensor.double), "model.mem is float64; this model's state"),
    ("int", _put("model.init_state_feat", torch.Tensor.long), "model.init_state_feat is int64"),
    ("nan", _put("model.state_feat", _nan), "model.state_feat holds NaN or inf values"),
    ("frames<0", _put("model.frames", lambda t: -t), "model.frames is -1; expected an integer"),
    ("frames float", _put("model.frames", torch.Tensor.float), "model.frames is float32"),
    ("flag u8", _put("model.after_reset", torch.Tensor.byte), "model.after_reset is uint8"),
    ("pos", _put("model.state_pos", lambda t: t + 1), "model.state_pos differs from this model"),
    ("missing", lambda s: s.pop("model.mem"), "the snapshot lacks model.mem"),
    ("clock", _put("adapter.prev_reset", torch.Tensor.float), "adapter.prev_reset is float32"),
    (
        "counts",
        _put("policy.write_counts", lambda t: t.float() + 0.5),
        "the snapshot's policy state does not fit: session snapshot: write_counts is float32",
    ),
    (
        "frame index",
        _put("policy.frame_index", lambda t: t - 100),
        "session snapshot: frame_index is -99; expected an integer scalar ≥ 0",
    ),
    (
        "generator",
        _put("policy.generator", lambda t: torch.zeros_like(t)),
        "generator is not a valid CPU generator state",
    ),
]


@pytest.fixture(scope="module")
def snapshot(tiny_linear) -> dict[str, torch.Tensor]:
    """A snapshot after one frame (the second frame reads the memory: pose retriever)."""
    with Cut3rStreamer(tiny_linear, policy="ttt3r", size=64) as s:
        s.step(make_frames(1)[0])
        return s.state_tensors()


@pytest.mark.parametrize(("case", "edit", "message"), CASES, ids=[c[0] for c in CASES])
def test_an_unfit_snapshot_is_refused_and_changes_nothing(
    tiny_linear, snapshot, tmp_path, case, edit, message
) -> None:
    frames = make_frames(3, seed=4)
    with Cut3rStreamer(tiny_linear, policy="ttt3r", size=64) as ref:
        want = [ref.step(f) for f in frames]
    bad = {k: v.clone() for k, v in snapshot.items()}
    edit(bad)
    path = tmp_path / "bad.safetensors"
    save_file(bad, str(path))
    with Cut3rStreamer(tiny_linear, policy="ttt3r", size=64) as s:
        s.step(frames[0])
        with pytest.raises(CheckpointError) as exc:
            s.load_state(path)
        text = str(exc.value)
        assert text.startswith(f"{path}: ") and message in text, text
        assert s.frames == 1  # the refused snapshot changed nothing: the stream goes on
        got = [s.step(f) for f in frames[1:]]
    for a, b in zip(got, want[1:], strict=True):
        assert np.array_equal(a.pts3d_world, b.pts3d_world)


def test_a_toy_backbone_snapshot_is_a_checkpoint_error(tiny_linear, tmp_path) -> None:
    from memix.testing.toy_adapter import ToyAdapter

    toy = ToyAdapter()
    st = toy.streamer(toy.build("toy-tiny"))
    st.step(np.zeros((16, 16, 3), np.uint8))
    path = tmp_path / "toy.safetensors"
    save_file(st.state_tensors(), str(path))
    with Cut3rStreamer(tiny_linear, size=64) as s, pytest.raises(CheckpointError) as exc:
        s.load_state(path)
    assert str(exc.value).startswith(
        f"{path}: not a CUT3R stream snapshot: 'stream.started' is missing (found frame, "
    )
