"""Weights are loaded as the model's float32: finiteness is checked after narrowing, so a
float64 value beyond float32's range is refused (naming the tensor and the value) instead of
silently becoming inf; ``info`` and ``convert`` report the same problem."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import save_file

from memix_cut3r.checkpoint import META_CONFIG, CheckpointError, convert, info
from memix_cut3r.loading import build_model
from memix_cut3r.safetensors_io import float32_state

CONFIG = "cut3r-tiny-224linear"
NAME = "decoder_embed.weight"


def _meta(model) -> dict[str, str]:
    return {META_CONFIG: json.dumps(model.config.to_dict())}


def _f64(state: dict[str, torch.Tensor], value: float) -> dict[str, torch.Tensor]:
    t = state[NAME].double()
    t[0, 0] = value
    return dict(state, **{NAME: t})


def test_a_float64_value_beyond_float32_is_refused(tmp_path, state, tiny_linear) -> None:
    path = tmp_path / "f64.safetensors"
    save_file(_f64(state, 1e300), str(path), _meta(tiny_linear))
    want = (
        f"{path}: 1 float64 tensor(s) hold values beyond float32's range (±3.40282e+38): "
        f"tensor {NAME}: value 1e+300 overflows float32"
    )
    for config in (None, CONFIG):  # the stored configuration, or --config
        with pytest.raises(CheckpointError) as exc:
            build_model(config, str(path))
        assert str(exc.value) == want
    assert info(path)["problems"] == [want.split(": ", 1)[1]]


def test_float64_weights_in_range_load_narrowed(tmp_path, state, tiny_linear) -> None:
    """Just below float32's maximum (rounds to it) and ordinary values load as float32."""
    path = tmp_path / "f64ok.safetensors"
    big = float(torch.finfo(torch.float32).max)
    save_file(_f64(state, big), str(path), _meta(tiny_linear))
    model = build_model(CONFIG, str(path))
    w = model.state_dict()[NAME]
    assert w.dtype == torch.float32 and w[0, 0].item() == big
    assert torch.equal(w.flatten()[1:], state[NAME].flatten()[1:])
    assert info(path)["problems"] == []


def test_float32_state_tells_nan_from_overflow(state) -> None:
    nan = state[NAME].double()
    nan[0, 0] = float("nan")
    sd = {"a": _f64(state, -1e40)[NAME], "b": nan, "c": state[NAME].half()}
    out, problems = float32_state(sd)
    assert all(v.dtype == torch.float32 for v in out.values())
    assert problems[0].startswith("1 tensor(s) hold NaN or inf values: b;")
    assert problems[1].endswith("tensor a: value 1e+40 overflows float32")


def test_convert_refuses_what_loading_would_refuse(tmp_path, state) -> None:
    torch.save(_f64(state, 1e300), tmp_path / "f64.pth")
    out = tmp_path / "f64.safetensors"
    with pytest.raises(CheckpointError, match=f"tensor {NAME}: value 1e\\+300 overflows float32"):
        convert(tmp_path / "f64.pth", out, config=CONFIG)
    assert not out.exists()
