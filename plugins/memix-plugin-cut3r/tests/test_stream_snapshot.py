"""``Cut3rStreamer.load_state`` keeps its contract: a snapshot that does not fit is one
:class:`CheckpointError` naming the file and the entry (never a bare KeyError, never a load
that fails later in ``step``), and a refused snapshot leaves the streamer as it was."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
from memix.snapshots import take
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
    ("f16", _put("model.state_feat", torch.Tensor.half), "model: the snapshot does not fit"),
    ("f64", _put("model.mem", torch.Tensor.double), "mem is float64; this model's state"),
    ("int", _put("model.init_state_feat", torch.Tensor.long), "init_state_feat is int64"),
    ("nan", _put("model.state_feat", _nan), "tensor(s) model.state_feat hold NaN or inf"),
    ("frames<0", _put("model.frames", lambda t: -t), "frames is -1; expected an integer"),
    ("frames float", _put("model.frames", torch.Tensor.float), "frames is float32"),
    ("flag u8", _put("model.after_reset", torch.Tensor.byte), "after_reset is uint8"),
    ("pos", _put("model.state_pos", lambda t: t + 1), "state_pos differs from this model"),
    ("missing", lambda s: s.pop("model.mem"), "namespace 'model' holds 8 entries, the snapshot"),
    ("clock", _put("adapter.prev_reset", torch.Tensor.float), "adapter: CUT3R stream clock: prev"),
    (
        "counts",
        _put("session.write_counts", lambda t: t.float() + 0.5),
        "session: session snapshot: write_counts is float32",
    ),
    (
        "frame index",
        _put("session.frame_index", lambda t: t - 100),
        "session snapshot: frame_index is -99; expected an integer scalar ≥ 0",
    ),
    (
        "generator",
        _put("session.generator", lambda t: torch.zeros_like(t)),
        "generator is not a valid CPU generator state",
    ),
    ("version", _put("format.version", lambda t: t * 0 + 1), "has format version 1;"),
    ("flat", lambda s: s.pop("format.version"), "has no format version;"),
    (
        "no session",
        lambda s: [s.pop(k) for k in list(s) if k.startswith("session.") or k.endswith(".session")],
        "lacks the namespace(s) session",
    ),
]


@pytest.fixture(scope="module")
def snapshot(tiny_linear) -> dict[str, torch.Tensor]:
    """A snapshot after one frame (the second frame reads the memory: pose retriever)."""
    with Cut3rStreamer(tiny_linear, policy="ttt3r", size=64) as s:
        s.step(make_frames(1)[0])
        return take(s.snapshot_pieces())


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
    save_file(take({"model": st}), str(path))
    with Cut3rStreamer(tiny_linear, size=64) as s, pytest.raises(CheckpointError) as exc:
        s.load_state(path)
    assert str(exc.value).startswith(
        f"{path}: model: not a CUT3R stream state: 'started' is missing (found frame, "
    )
