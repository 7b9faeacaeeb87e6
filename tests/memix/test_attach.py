"""memix.attach: detection, double attach, exact detach, handles."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from torch import nn

import memix
from memix.attach import AlreadyAttachedError, AttachError, get_handle
from memix.testing import (
    ToyAdapter,
    ToyRecurrentModel,
    fingerprint_difference,
    model_fingerprint,
    random_frames,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_attach_auto_detects_the_toy_backbone_and_detaches_exactly() -> None:
    model = ToyRecurrentModel("toy-tiny")
    before = model_fingerprint(model)
    step_attr = "step" in vars(model)
    handle = memix.attach(model, "ttsa3r_memix")
    assert isinstance(handle.adapter, ToyAdapter) and get_handle(model) is handle
    assert handle.session.needs_attention and handle.attached
    assert "step" in vars(model) and model._forward_hooks == {}
    assert len(model.dec_blocks_state[0].cross_attn._forward_pre_hooks) == 1
    handle.detach()
    handle.detach()  # idempotent
    assert ("step" in vars(model)) is step_attr
    assert fingerprint_difference(before, model_fingerprint(model)) is None
    assert get_handle(model) is None and not handle.attached
    assert not model.dec_blocks_state[0].cross_attn._forward_pre_hooks


def test_attach_twice_is_refused_with_a_clear_error() -> None:
    model = ToyRecurrentModel()
    with (
        memix.attach(model, memix.load_policy("cut3r")),
        pytest.raises(AlreadyAttachedError, match="already has memix attached"),
    ):
        memix.attach(model, "ttt3r")
    with memix.attach(model, "ttt3r") as h:  # fine once detached
        assert h.session.needs_attention


def test_attach_unknown_model_and_bad_adapter() -> None:
    with pytest.raises(AttachError, match="no registered backbone adapter matches a Linear"):
        memix.attach(nn.Linear(2, 2), "cut3r")
    with pytest.raises(TypeError, match="adapter must be"):
        memix.attach(ToyRecurrentModel(), "cut3r", adapter=3)
    h = memix.attach(ToyRecurrentModel(), "cut3r", adapter="toy")
    assert repr(h).startswith("<AttachHandle toy:cut3r attached")
    h.detach()


def test_preset_by_path_and_record(tmp_path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(memix.load_policy("cut3r_memix").to_yaml())
    model = ToyRecurrentModel()
    with memix.attach(model, str(path), record=True) as h:
        streamer = ToyAdapter().streamer(model)
        with torch.no_grad():
            for f in random_frames(3):
                streamer.step(f)
        assert len(h.session.diagnostics.masks) == 3
        assert h.last_step is h.session.last_step


def test_import_memix_stays_cheap() -> None:
    code = "import sys, memix; memix.__version__; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_toy_build_loads_safetensors_weights(tmp_path) -> None:
    from safetensors.torch import save_file

    src = ToyRecurrentModel("toy-tiny")
    with torch.no_grad():
        for p in src.parameters():
            p.add_(0.01)
    path = tmp_path / "toy.safetensors"
    save_file({k: v.contiguous() for k, v in src.state_dict().items()}, str(path))
    built = ToyAdapter().build("toy-tiny", weights=str(path))
    assert all(
        torch.equal(a, b) for a, b in zip(src.state_dict().values(), built.state_dict().values())
    )
    with pytest.raises(ValueError, match="unknown config 'huge'"):
        ToyAdapter().build("huge")


def test_attach_takes_a_mapping_and_names_bad_policies_and_models() -> None:
    """A dict (documented: anything load_policy accepts) used to reach the session and fail
    with ``AttributeError: 'dict' object has no attribute 'to_dict'``."""
    from memix.errors import PolicyError

    model = ToyRecurrentModel("toy-tiny")
    with memix.attach(model, {"selector": {"name": "bottom_k", "params": {"k": 3}}}) as handle:
        assert handle.policy.selector.params == {"k": 3}
    with pytest.raises(PolicyError, match=r"^<dict>: selectr: unknown key 'selectr'"):
        memix.attach(model, {"selectr": {"name": "all"}})
    with pytest.raises(TypeError, match=r"^load_policy: expected a preset name, .*; got int 3"):
        memix.attach(model, 3)
    with pytest.raises(TypeError, match=r"^attach: model must be a model instance .*got object"):
        memix.attach(object(), "cut3r")  # was "cannot create weak reference to 'object' object"
    assert get_handle(model) is None
