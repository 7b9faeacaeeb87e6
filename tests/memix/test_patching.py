"""memix.patching: reversible method seams, hooks, scoped SDPA capture."""

from __future__ import annotations

import inspect

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from memix.patching import PatchError, capture_sdpa, patch_method

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class Thing(nn.Module):
    def work(self, x: int, *, scale: int = 2) -> int:
        """Doc of work."""
        return x * scale


def test_patch_method_wraps_instance_only_and_restores_exactly() -> None:
    a, b = Thing(), Thing()
    before = dict(vars(a))
    calls = []

    def wrapper(original, *args, **kwargs):
        calls.append(args)
        return original(*args, **kwargs) + 1

    handle = patch_method(a, "work", wrapper)
    assert a.work(3) == 7 and b.work(3) == 6 and calls == [(3,)]
    assert a.work.__name__ == "work" and a.work.__doc__ == "Doc of work."
    assert inspect.signature(a.work) == inspect.signature(b.work)
    assert "work" not in vars(Thing()) and Thing.work is Thing.__dict__["work"]
    with pytest.raises(PatchError, match="already patched by memix"):
        patch_method(a, "work", wrapper)
    handle.remove()
    handle.remove()  # idempotent
    assert vars(a) == before and a.work(3) == 6


def test_patch_method_restores_a_shadowing_instance_attribute() -> None:
    a = Thing()
    own = lambda x: -x  # noqa: E731
    a.__dict__["work"] = own
    h = patch_method(a, "work", lambda orig, x: orig(x) * 10)
    assert a.work(2) == -20
    h.remove()
    assert a.__dict__["work"] is own


def test_patch_method_refuses_missing_and_detects_tampering() -> None:
    a = Thing()
    with pytest.raises(PatchError, match="no method 'nope'"):
        patch_method(a, "nope", lambda o: o())
    h = patch_method(a, "work", lambda o, *x: o(*x))
    a.__dict__["work"] = lambda x: x
    with pytest.raises(PatchError, match="replaced after memix installed it"):
        h.remove()


class Attn(nn.Module):
    def __init__(self, scale=None) -> None:
        super().__init__()
        self.scale = scale

    def forward(self, q, k, v):
        if self.scale is None:
            return F.scaled_dot_product_attention(q, k, v)
        return F.scaled_dot_product_attention(q, k, v, scale=self.scale)


def test_capture_sdpa_only_inside_modules_with_scale_and_removal() -> None:
    inside, outside = Attn(), Attn(scale=0.25)
    seen = []
    cap = capture_sdpa([inside, outside], lambda i, q, k, s: seen.append((i, q.shape, k.shape, s)))
    q, k = torch.randn(1, 2, 3, 16), torch.randn(1, 2, 5, 16)
    ref = F.scaled_dot_product_attention(q, k, k)
    assert torch.equal(inside(q, k, k), ref)
    outside(q, k, k)
    F.scaled_dot_product_attention(q, k, k)  # not inside a captured module: not reported
    assert seen == [
        (0, (1, 2, 3, 16), (1, 2, 5, 16), 0.25),
        (1, (1, 2, 3, 16), (1, 2, 5, 16), 0.25),
    ]
    cap.remove()
    inside(q, k, k)
    assert len(seen) == 2
    assert not inside._forward_hooks and not inside._forward_pre_hooks


def test_capture_sdpa_mode_exits_when_forward_raises() -> None:
    class Boom(nn.Module):
        def forward(self, q):
            F.scaled_dot_product_attention(q, q, q)
            raise ValueError("boom")

    seen = []
    m = Boom()
    cap = capture_sdpa([m], lambda *a: seen.append(a))
    q = torch.randn(1, 1, 2, 4)
    with pytest.raises(ValueError, match="boom"):
        m(q)
    F.scaled_dot_product_attention(q, q, q)  # mode must be gone
    assert len(seen) == 1
    cap.remove()
