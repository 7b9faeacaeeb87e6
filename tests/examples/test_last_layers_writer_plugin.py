"""examples/last_layers_writer_plugin: a write-back mode the core never heard of, registered by a
plugin, validated in YAML and run on the toy, cut3r and latentmem backbones.

The plugin is registered without installing it (its ``src/`` on the path, added to an isolated
plugin manager, or through ``MEMIX_PLUGIN_MODULES`` for the CLI), so CI needs no extra step.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from memix.attach import attach
from memix.plugins import create_plugin_manager
from memix.policy import load_policy
from memix.registry import Registries
from memix.testing import random_frames

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "last_layers_writer_plugin"


@pytest.fixture
def registries(monkeypatch: pytest.MonkeyPatch) -> Iterator[Registries]:
    """The installed plugins (cut3r, latentmem, built-ins) plus the example, not installed."""
    monkeypatch.syspath_prepend(str(EXAMPLE / "src"))
    import memix_last_layers.plugin

    pm = create_plugin_manager(dev_modules=False, strict=False)
    pm.add_plugin(memix_last_layers.plugin, "last_layers")
    yield Registries.from_plugin_manager(pm)
    for name in [m for m in sys.modules if m.startswith("memix_last_layers")]:
        del sys.modules[name]


def _backbone(name: str, registries: Registries):
    adapter = registries.backbones.get(name)()
    config = {"cut3r": "cut3r-tiny-224linear"}.get(name)
    model = adapter.build(config) if config else adapter.build()
    return adapter, model


@torch.no_grad()
def _stream(name: str, policy: object, registries: Registries, frames: int = 4):
    adapter, model = _backbone(name, registries)
    with attach(model, policy, adapter=adapter, registries=registries) as h:
        streamer = adapter.streamer(model)
        preds = [streamer.step(f) for f in random_frames(frames, (48, 64))]
        return preds, h.session


def _same(a: list, b: list) -> bool:
    return all(
        x.depth.tobytes() == y.depth.tobytes()
        and x.camera_pose.tobytes() == y.camera_pose.tobytes()
        for x, y in zip(a, b, strict=True)
    )


BASE = "ttt3r_memix_per_layer"


@pytest.mark.parametrize("backbone", ["toy", "cut3r", "latentmem"])
def test_last_layers_blends_in_the_last_n_layers_only(backbone: str, registries) -> None:
    per_layer = load_policy(BASE, registries=registries)
    adapter, model = _backbone(backbone, registries)
    depth = adapter.state_spec(model).num_layers
    assert depth >= 2

    def writer(n: int):
        w = {"writer": {"name": "last_layers", "params": {"n": n}}}
        return per_layer.override(w, registries=registries)

    every, last = writer(depth), writer(1)
    ref, _ = _stream(backbone, per_layer, registries)
    # n = L is per_layer, bit for bit
    same, s_every = _stream(backbone, every, registries)
    assert _same(same, ref)
    # n = 1 blends only in the last layer: one layer record per frame, other outputs
    other, s_last = _stream(backbone, last, registries)
    assert s_last.last_step.layer_calls == depth
    assert [r.layer for r in s_last.last_step.layers] == [depth - 1]
    assert [r.layer for r in s_every.last_step.layers] == list(range(depth))
    assert not _same(other, ref)
    single, _ = _stream(backbone, load_policy("ttt3r_memix", registries=registries), registries)
    assert not _same(other, single)


def test_policy_yaml_validates_and_bad_params_name_the_field(registries: Registries) -> None:
    policy = load_policy(EXAMPLE / "policy.yaml", registries=registries)
    assert policy.writer.name == "last_layers" and policy.writer.params == {"n": 1}
    assert registries.writers.origin("last_layers") == "last_layers"
    from memix.errors import PolicyError

    with pytest.raises(PolicyError, match=r"writer\.params\.m"):
        load_policy("writer: {name: last_layers, params: {m: 1}}", registries=registries)


def _cli(args: list[str]) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(EXAMPLE / "src"), env.get("PYTHONPATH", "")])
    env["MEMIX_PLUGIN_MODULES"] = "last_layers=memix_last_layers.plugin"
    return subprocess.run(
        [sys.executable, "-m", "memix.cli", *args], env=env, capture_output=True, text=True
    )


def test_listed_by_memix_plugins_and_validated_by_the_cli() -> None:
    listed = _cli(["plugins"])
    assert listed.returncode == 0, listed.stderr
    assert "writers: last_layers" in listed.stdout
    valid = _cli(["policy", "validate", str(EXAMPLE / "policy.yaml")])
    assert valid.returncode == 0, valid.stdout + valid.stderr


def test_example_tests_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(EXAMPLE / "src"), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
        cwd=EXAMPLE,
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
