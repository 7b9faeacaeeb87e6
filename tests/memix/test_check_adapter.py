"""memix.testing.check_adapter on the toy adapter, and on deliberately broken adapters."""

from __future__ import annotations

import re

import pytest

from memix.testing import ToyAdapter, check_adapter, random_frames
from memix.testing.toy_adapter import ToyAdapter as _Base

pytestmark = pytest.mark.usefixtures("one_torch_thread")


FRAMES = random_frames(3)


def _results(adapter):
    return {r.name: r for r in check_adapter(adapter, lambda: _Base().build(), FRAMES)}


def test_toy_adapter_passes_every_check() -> None:
    results = _results(ToyAdapter())
    assert set(results) == {
        "identity_no_grad",
        "identity_grad",
        "detach_restores_model",
        "attach_twice_refused",
        "no_capture_when_not_needed",
        "per_layer_write_back",
        "attention_capture",
    }
    assert all(r.passed for r in results.values()), [str(r) for r in results.values()]


class LeakyAdapter(_Base):
    """Forgets to return one of its hooks, so detach cannot remove it."""

    def install(self, model, engine):
        handles = list(super().install(model, engine))
        if engine.needs_layers:
            handles.pop()
        return handles


class LayerlessAdapter(_Base):
    """Never installs layer seams and captures attention even when not needed."""

    def install(self, model, engine):
        from memix.patching import capture_sdpa

        class Proxy:
            needs_attention = engine.needs_attention
            needs_layers = False

            def __getattr__(self, name):
                return getattr(engine, name)

        handles = list(super().install(model, Proxy()))
        if not engine.needs_attention:
            handles.append(
                capture_sdpa(
                    [b.cross_attn for b in model.dec_blocks_state],
                    lambda i, q, k, s: engine.attention(i, q, k, s),
                )
            )
        return handles


def test_broken_adapters_fail_the_right_checks() -> None:
    leaky = _results(LeakyAdapter())
    assert not leaky["detach_restores_model"].passed
    # the layer seams are one removable (pre-hook on the last layer, forward hooks): leaking
    # it leaves hooks of either kind behind
    assert re.search(r"_forward(_pre)?_hooks differ", leaky["detach_restores_model"].detail)
    layerless = _results(LayerlessAdapter())
    assert not layerless["per_layer_write_back"].passed
    assert not layerless["no_capture_when_not_needed"].passed
    assert layerless["identity_no_grad"].passed and layerless["attention_capture"].passed
