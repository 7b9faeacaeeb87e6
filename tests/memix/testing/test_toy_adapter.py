"""``ToyAdapter.build``: a weights file is checked against the model before it is used."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import save_file

from memix.errors import InputError, InputFileNotFoundError
from memix.testing.toy import ToyRecurrentModel
from memix.testing.toy_adapter import ToyAdapter


@pytest.fixture()
def state() -> dict[str, torch.Tensor]:
    return {
        k: v.clone().contiguous() for k, v in ToyRecurrentModel("toy-tiny").state_dict().items()
    }


def test_good_weights_load_exactly(state, tmp_path) -> None:
    path = tmp_path / "w.safetensors"
    save_file(state, str(path))
    model = ToyAdapter().build("toy-tiny", str(path))
    assert all(torch.equal(v, state[k]) for k, v in model.state_dict().items())


def test_bad_weights_are_refused_naming_file_and_tensor(state, tmp_path) -> None:
    first = next(iter(state))
    path = tmp_path / "w.safetensors"
    nan = dict(state, **{first: torch.full_like(state[first], float("nan"))})
    save_file(nan, str(path))
    with pytest.raises(InputError) as exc:
        ToyAdapter().build("toy-tiny", str(path))
    assert str(exc.value) == (
        f"--weights {path}: does not fit toy config 'toy-tiny': {first}: has NaN or inf values"
    )
    wrong = dict(state, **{first: state[first].double()}, extra=torch.zeros(2))
    del wrong[list(state)[1]]
    save_file(wrong, str(path))
    with pytest.raises(InputError) as exc:
        ToyAdapter().build("toy-tiny", str(path))
    text = str(exc.value)
    assert f"missing {list(state)[1]}" in text and "unexpected extra" in text
    assert f"{first}: file torch.float64 {tuple(state[first].shape)} vs model torch.float32" in text
    path.write_bytes(b"\x10" + bytes(7) + b"{}")
    with pytest.raises(InputError, match="not a readable safetensors file"):
        ToyAdapter().build("toy-tiny", str(path))
    with pytest.raises(InputFileNotFoundError, match="no such file"):
        ToyAdapter().build("toy-tiny", str(tmp_path / "absent.safetensors"))


def test_streamer_refuses_an_empty_image() -> None:
    import numpy as np

    adapter = ToyAdapter()
    streamer = adapter.streamer(adapter.build())
    with pytest.raises(
        ValueError, match=r"expected uint8 \[H, W, 3\] with H, W ≥ 1, got uint8 \(0, 64, 3\)"
    ):
        streamer.step(np.zeros((0, 64, 3), np.uint8))


def test_build_honours_device_and_refuses_unknown_options() -> None:
    model = ToyAdapter().build("toy-tiny", device="meta")  # the device is used, not ignored
    assert next(model.parameters()).device.type == "meta"
    with pytest.raises(InputError, match=r"unknown build options \['dtype'\]; valid: \['device'\]"):
        ToyAdapter().build("toy-tiny", dtype="float16")


def test_snapshot_of_another_toy_size_is_refused() -> None:
    import numpy as np

    adapter = ToyAdapter()
    small = adapter.streamer(adapter.build("toy-small"))
    small.step(np.zeros((16, 16, 3), np.uint8))
    snap = small.snapshot_state()
    tiny = adapter.streamer(adapter.build("toy-tiny"))
    with pytest.raises(InputError) as exc:
        tiny.restore_state(snap)
    text = str(exc.value)
    assert text.startswith("toy streamer: the snapshot does not fit this model (state_feat: ")
    del snap["mem"]
    with pytest.raises(InputError, match=r"\(missing mem; "):
        tiny.restore_state(snap)


@pytest.mark.parametrize(
    ("key", "make", "message"),
    [
        ("state_feat", torch.Tensor.half, "state_feat is float16; this model's state is float32"),
        ("mem", torch.Tensor.double, "mem is float64; this model's state is float32"),
        ("init_state_feat", torch.Tensor.long, "init_state_feat is int64; this model's state"),
        ("state_feat", lambda t: t * float("nan"), "state_feat holds NaN or inf values"),
        ("frame", lambda t: t - 5, "frame is -4; expected an integer scalar ≥ 0"),
        ("frame", torch.Tensor.float, "frame is float32; expected an integer scalar ≥ 0"),
    ],
)
def test_a_snapshot_of_another_dtype_or_with_nan_is_refused(key, make, message) -> None:
    import numpy as np

    adapter = ToyAdapter()
    streamer = adapter.streamer(adapter.build("toy-tiny"))
    streamer.step(np.zeros((16, 16, 3), np.uint8))
    snap = streamer.snapshot_state()
    snap[key] = make(snap[key])
    fresh = adapter.streamer(adapter.build("toy-tiny"))
    with pytest.raises(InputError) as exc:
        fresh.restore_state(snap)
    assert str(exc.value).startswith("toy streamer: the snapshot does not fit this model (")
    assert message in str(exc.value)
    assert fresh.stream is None  # nothing was restored
