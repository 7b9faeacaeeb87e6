"""Tests of the example ``last_layers`` writer (run from this folder with the plugin installed,
or from the repository's tests/examples/test_last_layers_writer_plugin.py)."""

from __future__ import annotations

import pytest
import torch
from memix.adapter import StateSpec
from memix.errors import PolicyError
from memix.plugins import create_plugin_manager
from memix.policy import load_policy
from memix.registry import Registries
from memix.testing import ToyAdapter, random_frames

import memix_last_layers.plugin
from memix_last_layers.writer import LastLayersWriter


@pytest.fixture
def registries() -> Registries:
    pm = create_plugin_manager(entry_points=False, dev_modules=False, strict=True)
    pm.add_plugin(memix_last_layers.plugin, "last_layers")
    return Registries.from_plugin_manager(pm)


def test_blends_only_in_the_last_n_layers() -> None:
    spec = StateSpec(num_tokens=4, dim=2, num_layers=3)
    w = LastLayersWriter(LastLayersWriter.Params(n=2), spec)
    x, y = torch.zeros(1, 4, 2), torch.ones(1, 4, 2)
    assert w.layer_blend(0, x, y, None) is None
    assert w.layer_blend(1, x, y, None) == (x, y)
    assert w.layer_blend(2, x, y, None) == (x, y)
    assert w.commit_blend(x, y, None) is None


def test_n_beyond_the_layers_is_refused_naming_the_field(registries: Registries) -> None:
    adapter = ToyAdapter()
    model = adapter.build()
    too_many = "writer: {name: last_layers, params: {n: 99}}"
    with pytest.raises(PolicyError, match="writer 'last_layers' cannot be used"):
        from memix.attach import attach

        attach(model, load_policy(too_many, registries=registries), registries=registries)


@torch.no_grad()
def test_runs_on_the_toy_backbone(registries: Registries) -> None:
    from memix.attach import attach

    adapter = ToyAdapter()
    model = adapter.build()
    policy = load_policy("writer: {name: last_layers, params: {n: 1}}", registries=registries)
    with attach(model, policy, adapter=adapter, registries=registries) as h:
        streamer = adapter.streamer(model)
        for frame in random_frames(3):
            streamer.step(frame)
        assert h.session.last_step.layer_calls == model.config.dec_depth
        assert len(h.session.last_step.layers) == 1
