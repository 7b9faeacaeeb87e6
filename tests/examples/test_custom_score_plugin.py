"""examples/custom_score_plugin: usable from YAML in-process, installable in a fresh venv."""

from __future__ import annotations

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
from memix.scaffold.overlay import create_overlay_venv, overlay_env
from memix.testing import ToyAdapter, random_frames

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "custom_score_plugin"


@pytest.fixture
def registries(monkeypatch: pytest.MonkeyPatch) -> Iterator[Registries]:
    """Isolated registries with the built-ins and the example plugin (not installed)."""
    monkeypatch.syspath_prepend(str(EXAMPLE / "src"))
    import memix_state_delta.plugin

    pm = create_plugin_manager(entry_points=False, dev_modules=False, strict=True)
    pm.add_plugin(memix_state_delta.plugin, "state_delta")
    yield Registries.from_plugin_manager(pm)
    for name in [m for m in sys.modules if m.startswith("memix_state_delta")]:
        del sys.modules[name]


@torch.no_grad()
def _stream(policy: object, registries: Registries) -> tuple[list, object]:
    adapter = ToyAdapter()
    model = adapter.build()
    with attach(model, policy, adapter=adapter, registries=registries, record=True) as h:
        streamer = adapter.streamer(model)
        preds = [streamer.step(f) for f in random_frames(4)]
        return preds, h.session


def test_policy_yaml_runs_and_writes_the_most_changed_tokens(registries: Registries) -> None:
    policy = load_policy(EXAMPLE / "policy.yaml", registries=registries)
    _, session = _stream(policy, registries)
    s = session.spec.num_tokens
    k = round(0.75 * s)
    for t, mask in enumerate(session.diagnostics.masks):
        assert mask.sum(dim=1).tolist() == [s if t == 0 else k], t  # first_frame: full
    scores = session.last_step.scores
    written = session.last_step.mask
    # top_k on state_delta: every written token moved at least as far as every kept one
    assert scores[written].min() >= scores[~written].max()


def test_k_equal_s_matches_the_plain_gate(registries: Registries) -> None:
    policy = load_policy(EXAMPLE / "policy.yaml", registries=registries)
    full = policy.override({"selector.params.k": 1.0}, registries=registries)
    a, _ = _stream(full, registries)
    b, _ = _stream(load_policy("ttt3r", registries=registries), registries)
    for x, y in zip(a, b, strict=True):
        assert x.depth.tobytes() == y.depth.tobytes()


def _run(python: Path, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(python), *args], cwd=cwd, env=overlay_env(python), capture_output=True, text=True
    )


@pytest.mark.slow
def test_installs_in_fresh_venv_and_is_usable_from_yaml(tmp_path: Path) -> None:
    python = create_overlay_venv(tmp_path / "venv")
    before = _run(python, ["-m", "memix.cli", "plugins"], tmp_path)
    assert before.returncode == 0 and "state_delta" not in before.stdout
    pip = ["-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "-e", str(EXAMPLE)]
    out = _run(python, pip, tmp_path)
    assert out.returncode == 0, out.stderr
    listed = _run(python, ["-m", "memix.cli", "plugins"], tmp_path)
    assert "state_delta  [memix-score-state-delta 0.1.0]  memix_state_delta.plugin" in listed.stdout
    assert "scores: state_delta" in listed.stdout
    valid = _run(
        python, ["-m", "memix.cli", "policy", "validate", str(EXAMPLE / "policy.yaml")], tmp_path
    )
    assert valid.returncode == 0, valid.stdout + valid.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("score: {name: state_delta, params: {norm: 2.0}}\n", encoding="utf-8")
    invalid = _run(python, ["-m", "memix.cli", "policy", "validate", str(bad)], tmp_path)
    assert invalid.returncode != 0 and "norm" in invalid.stdout + invalid.stderr
    tests = _run(python, ["-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"], EXAMPLE)
    assert tests.returncode == 0, tests.stdout[-3000:]
