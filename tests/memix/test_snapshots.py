"""Snapshot checks (``memix.snapshots``) and ``memix run --resume`` with a damaged snapshot:
a wrong dtype, NaN, a fractional count or a negative frame index is an ``InputError`` naming
``.work/snapshot.safetensors`` and the tensor, never a torch error deep inside the next frame,
never a resumed run that silently continues from broken state."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from memix.errors import InputError
from memix.evaluation.resume_state import sha256_of
from memix.snapshots import bool_problem, count_problem, float_problem, non_finite_keys

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_problem_texts_name_the_entry_and_what_is_valid() -> None:
    f32 = torch.zeros(2, 3)
    assert float_problem("s", f32, torch.float32) is None
    assert float_problem("s", f32.half(), torch.float32) == (
        "s is float16; this model's state is float32"
    )
    assert "s holds NaN or inf" in str(float_problem("s", f32 / 0, torch.float32))
    assert count_problem("n", torch.tensor(3), scalar=True) is None
    assert count_problem("n", torch.tensor(-3), scalar=True) == (
        "n is -3; expected an integer scalar ≥ 0"
    )
    assert count_problem("n", torch.tensor([1, 2]), scalar=True) == (
        "n has shape (2,); expected an integer scalar ≥ 0"
    )
    assert count_problem("c", torch.tensor([1.0]), scalar=False) == (
        "c is float32; expected an integer tensor of counts ≥ 0"
    )
    assert count_problem("c", torch.tensor([True]), scalar=False) is not None
    assert bool_problem("b", torch.tensor(True)) is None
    assert bool_problem("b", torch.tensor(1)) == "b is int64; expected bool"
    assert bool_problem("b", torch.tensor([True]), ()) == "b has shape (1,); expected ()"
    assert non_finite_keys({"a": f32, "b": f32 / 0, "c": torch.tensor([1]), "d": 3}) == ["b"]


def _stream(path: Path, frames: int = 6) -> Path:
    from memix_stream import Recorder

    rng = np.random.default_rng(0)
    with Recorder(path) as rec:
        for i in range(frames):
            rec.add_frame(1_000 + i, rng.integers(0, 256, (16, 16, 3), dtype=np.uint8))
    return path


Tamper = Callable[[dict[str, torch.Tensor]], None]


def _set(key: str, make: Callable[[torch.Tensor], torch.Tensor]) -> Tamper:
    def edit(sd: dict[str, torch.Tensor]) -> None:
        sd[key] = make(sd[key])

    return edit


def _nan(t: torch.Tensor) -> torch.Tensor:
    t = t.clone()
    t[0, 3, :] = float("nan")
    return t


CASES: list[tuple[str, Tamper, str]] = [
    ("f16", _set("model.state_feat", torch.Tensor.half), "state_feat is float16; this model's"),
    ("f64", _set("model.state_feat", torch.Tensor.double), "state_feat is float64; this model's"),
    ("int", _set("model.state_feat", torch.Tensor.long), "state_feat is int64; this model's"),
    ("nan", _set("model.state_feat", _nan), "tensor(s) model.state_feat hold NaN or inf values"),
    (
        "counts",
        _set("session.write_counts", lambda t: t.float() + 0.5),
        "session snapshot: write_counts is float32; expected an integer tensor of counts ≥ 0",
    ),
    (
        "frame index",
        _set("session.frame_index", lambda t: torch.tensor(-7)),
        "session snapshot: frame_index is -7; expected an integer scalar ≥ 0",
    ),
    (
        "generator",
        _set("session.generator", lambda t: t[:10].clone()),
        "session snapshot: generator is uint8 (10,); expected the CPU generator state",
    ),
]


@pytest.mark.parametrize(("case", "tamper", "message"), CASES, ids=[c[0] for c in CASES])
def test_resume_refuses_a_damaged_snapshot_naming_file_and_tensor(
    tmp_path, case, tamper, message
) -> None:
    from memix.evaluation.run_cmd import run_stream

    stream = _stream(tmp_path / "s.mcap")
    kw = dict(backbone="toy", policy="ttt3r_memix", stream=str(stream), out=tmp_path / "run")
    kw.update(frames=6, snapshot_every=2, threads=1, progress=False, points_per_frame=10)
    run_stream(stop_after=3, **kw)
    work = tmp_path / "run" / ".work"
    snap = work / "snapshot_00000002.safetensors"
    sd = load_file(str(snap))
    tamper(sd)
    save_file(sd, str(snap))
    # committed as if a faulty writer had produced it (else the checksum refuses it first)
    prog = json.loads((work / "progress.json").read_text())
    prog["snapshot_sha256"] = sha256_of(snap)
    (work / "progress.json").write_text(json.dumps(prog))
    with pytest.raises(InputError) as exc:
        run_stream(resume=True, **kw)
    text = str(exc.value)
    assert f"{snap}: " in text and message in text, text
    assert "rerun with --restart instead of --resume" in text
    run_stream(restart=True, **kw)  # what the message says works
    assert (tmp_path / "run" / "run.json").is_file()


def test_one_namespaced_layout_with_a_format_version() -> None:
    from memix.snapshots import SNAPSHOT_VERSION, VERSION_KEY, compose, split

    snap = compose({"model": {"state": torch.ones(2)}, "session": {"frame_index": torch.tensor(3)}})
    assert set(snap) == {
        VERSION_KEY,
        "format.entries.model",
        "format.entries.session",
        "model.state",
        "session.frame_index",
    }
    assert int(snap[VERSION_KEY]) == SNAPSHOT_VERSION
    parts = split(snap, "s.safetensors")
    assert parts["model"]["state"].tolist() == [1.0, 1.0] and parts["adapter"] == {}
    with pytest.raises(ValueError, match="namespace 'gates' is not one of"):
        compose({"gates": {}})
    with pytest.raises(InputError, match=r"s\.safetensors: entry 'policy\.x' is outside"):
        split({**snap, "policy.x": torch.ones(1)}, "s.safetensors")


@pytest.mark.parametrize(
    ("version", "said"), [(None, "has no format version"), (7, "has format version 7")]
)
def test_a_snapshot_of_another_format_version_is_refused(version, said) -> None:
    from memix.snapshots import VERSION_KEY, check_version, compose

    snap = compose({"model": {"state": torch.ones(2)}})
    if version is None:
        del snap[VERSION_KEY]
    else:
        snap[VERSION_KEY] = torch.tensor(version)
    with pytest.raises(InputError, match=rf"old\.safetensors: the snapshot {said}.*reads snapshot"):
        check_version(snap, "old.safetensors")


def test_the_cut3r_stream_clock_belongs_to_the_attachment() -> None:
    """The clock was kept by the adapter in a dict keyed by id(model): two attachments of the
    same adapter object to models that reuse an id shared it."""
    import memix

    if "cut3r" not in memix.get_registries().backbones.names():
        pytest.skip("memix-plugin-cut3r not installed")
    adapter_cls = memix.get_registries().backbones.get("cut3r")
    adapter = adapter_cls()
    assert not hasattr(adapter, "_clocks")
    model = adapter.build("cut3r-mini", None)
    handle = memix.attach(model, "cut3r", adapter=adapter)
    try:
        seams = handle.snapshot_pieces()["adapter"]
        clock = seams.snapshot_state()
        assert set(clock) == {"pending_first", "prev_reset"} and bool(clock["pending_first"])
        flags = {"pending_first": torch.tensor(False), "prev_reset": torch.tensor(True)}
        seams.restore_state(flags)
        assert not bool(handle.snapshot_pieces()["adapter"].snapshot_state()["pending_first"])
        other = memix.attach(adapter.build("cut3r-mini", None), "cut3r", adapter=adapter)
        try:  # a second attachment of the same adapter object has its own clock
            assert bool(other.snapshot_pieces()["adapter"].snapshot_state()["pending_first"])
        finally:
            other.detach()
        with pytest.raises(InputError, match="prev_reset is float32; expected bool"):
            seams.restore_state({**flags, "prev_reset": torch.tensor(1.0)})
        with pytest.raises(KeyError, match="lacks"):
            seams.restore_state({"pending_first": torch.tensor(True)})
        assert not bool(seams.snapshot_state()["pending_first"])  # refused: unchanged
    finally:
        handle.detach()
